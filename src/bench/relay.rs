//! The **null relay**: the bridge's sockets and threads with no decoding and no geometry.
//!
//! It runs the same [`crate::pipeline::Pipeline`] (reader → SPSC ring → solver → SPSC ring →
//! emitter, the same parking and wake-ups) with the same packet source as the bridge, but its
//! decoder only copies the datagram into a recycled buffer, its solver does nothing and its sink
//! sends the original bytes on to the receiver. Whatever the bridge costs beyond the relay is the
//! cost of decoding, retargeting, deforming and encoding; what the relay costs is the floor of
//! this machine at this moment (loopback, scheduler wake-ups, ring hand-offs). The bench prints
//! every bridge figure as a ratio to it, because ratios measured in one run survive the drift of
//! a shared machine where absolute numbers do not.
//!
//! # How the bytes travel
//!
//! A [`MarkerFrame`] has no room for raw bytes, so the datagram goes beside it: the decoder
//! (reader thread) pops a free buffer from a *pool* ring, copies the packet in and pushes it on
//! a *bytes* ring to the sink (emitter thread), tagged with a sequence number that it also
//! writes into `MarkerFrame::frame`. The sink pops buffers until it finds the frame's sequence
//! number (earlier ones were superseded or late in the pipeline and are only recycled), sends
//! it and returns every buffer to the pool. Both rings are SPSC (ringbuf), preallocated: the
//! per-frame path allocates nothing and takes no lock, like the bridge's.
//!
//! # A fair floor
//!
//! The sink's socket is set up like the OSC sink's (`src/io/osc.rs`): connected to the
//! receiver and non-blocking, one `send` per frame (a NatNet frame is one datagram, so there is
//! no run for UDP GSO to batch), and the bench's receiver reads both phases the same way (UDP
//! GRO on, which changes nothing for single datagrams). The relay therefore pays exactly one
//! send and one read per frame: the least any bridge output can cost.
//!
//! # The same-bytes floor: fan-out
//!
//! A mesh frame is many datagrams, and moving their bytes through the kernel costs what it costs
//! whoever sends them. [`RelaySink::fan_out`] makes the relay send, after each frame's original
//! NatNet datagram, as many more datagrams as the bridge's frame has, of the bridge's lengths
//! ([`FANOUT_MAGIC`] header, zeros after it), with UDP GSO in runs like the OSC sink's (at most
//! [`crate::io::osc::GSO_MAX_SEGMENTS`] datagrams and [`crate::io::osc::GSO_MAX_BYTES`] bytes a
//! run; one send each where the kernel refuses GSO). The datagrams are built once at set-up;
//! per frame only the sends remain. The receiver counts the frame when its last filler
//! arrives (`ReceiverMode::NatNet` with `fanout`).

use std::fmt;
use std::net::{SocketAddr, UdpSocket};

use ringbuf::traits::{Consumer, Producer, Split};
use ringbuf::{HeapCons, HeapProd, HeapRb};

use crate::pipeline::{
    Decoded, FrameDecoder, MarkerFrame, PacketKind, Received, Sink, SinkError, SolvedFrame,
    SolvedLayout, Solver,
};

/// One pooled packet buffer: sequence number, length, storage.
type Slot = (u32, usize, Box<[u8]>);

/// Why the relay decoder did not pass a packet on.
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
pub enum RelayError {
    /// Every pool buffer is in flight (the sink fell that far behind); the packet is counted as
    /// malformed by the pipeline rather than silently lost.
    PoolEmpty,
    /// The packet is larger than a pool buffer.
    TooLarge {
        /// Its size.
        len: usize,
    },
}

impl fmt::Display for RelayError {
    fn fmt(&self, f: &mut fmt::Formatter<'_>) -> fmt::Result {
        match self {
            RelayError::PoolEmpty => write!(f, "null relay: every packet buffer is in flight"),
            RelayError::TooLarge { len } => {
                write!(f, "null relay: packet of {len} bytes exceeds the buffer")
            }
        }
    }
}

impl std::error::Error for RelayError {}

/// The relay's "decoder": copies the packet, decodes nothing.
pub struct RelayDecoder {
    pool: HeapCons<Slot>,
    bytes: HeapProd<Slot>,
    seq: u32,
    max_packet: usize,
}

/// The relay's "solver": does nothing (an empty layout: no points, no vertices).
#[derive(Debug, Default, Clone, Copy)]
pub struct RelaySolver;

/// The relay's sink: sends the original bytes of each frame that reaches it to `dest` (and,
/// fanned out, the filler datagrams after them).
pub struct RelaySink {
    pool: HeapProd<Slot>,
    bytes: HeapCons<Slot>,
    socket: UdpSocket,
    fanout: Option<Fanout>,
}

/// First bytes of every fan-out filler datagram; then the filler's index (1 … count−1) and the
/// datagram count of a frame, both `u16` little-endian; zeros after that.
pub const FANOUT_MAGIC: &[u8; 8] = b"FBFILL\0\0";

/// Bytes of a filler's header: magic, index, count.
pub const FANOUT_HEADER: usize = 12;

/// The filler datagrams of a fanned-out frame, back to back, and how to send them.
struct Fanout {
    bytes: Vec<u8>,
    /// (first filler, byte start, byte end, segment) of each GSO run; `segment == end − start`
    /// for a single datagram.
    runs: Vec<(usize, usize, usize, usize)>,
    /// Filler lengths, for the one-by-one fallback.
    lens: Vec<usize>,
    gso: bool,
}

impl Fanout {
    fn new(lens: &[usize]) -> Fanout {
        let count = u16::try_from(lens.len() + 1).unwrap_or(u16::MAX);
        let mut bytes = Vec::new();
        for (i, &len) in lens.iter().enumerate() {
            let mut d = vec![0u8; len.max(FANOUT_HEADER)];
            d[..8].copy_from_slice(FANOUT_MAGIC);
            d[8..10].copy_from_slice(&u16::try_from(i + 1).unwrap_or(u16::MAX).to_le_bytes());
            d[10..12].copy_from_slice(&count.to_le_bytes());
            bytes.extend_from_slice(&d);
        }
        let lens: Vec<usize> = lens.iter().map(|&l| l.max(FANOUT_HEADER)).collect();
        // The OSC sink's rules: equal lengths, then at most one shorter; segment and byte caps.
        let mut runs = Vec::new();
        let (mut i, mut at) = (0, 0);
        while i < lens.len() {
            let segment = lens[i];
            let (mut j, mut end) = (i + 1, at + segment);
            while j < lens.len()
                && j - i < crate::io::osc::GSO_MAX_SEGMENTS
                && lens[j] <= segment
                && end - at + lens[j] <= crate::io::osc::GSO_MAX_BYTES
            {
                end += lens[j];
                j += 1;
                if lens[j - 1] < segment {
                    break;
                }
            }
            runs.push((i, at, end, segment));
            at = end;
            i = j;
        }
        Fanout {
            bytes,
            runs,
            lens,
            gso: cfg!(target_os = "linux"),
        }
    }

    /// Sends every filler; returns how many sends failed.
    fn send(&mut self, socket: &UdpSocket) -> u32 {
        let mut failed = 0;
        let mut from = (0, 0); // (filler, byte) to send one by one from
        if self.gso {
            for &(first, start, end, segment) in &self.runs {
                let bytes = &self.bytes[start..end];
                let sent = if end - start == segment {
                    socket.send(bytes)
                } else {
                    let seg = u16::try_from(segment).unwrap_or(u16::MAX);
                    crate::io::osc::send_segments(socket, bytes, seg)
                };
                match sent {
                    Ok(_) => {}
                    Err(e)
                        if matches!(
                            e.kind(),
                            std::io::ErrorKind::WouldBlock | std::io::ErrorKind::ConnectionRefused
                        ) =>
                    {
                        failed += 1;
                    }
                    Err(_) => {
                        // The kernel refused GSO: this run and the rest one datagram per send,
                        // and so from now on.
                        self.gso = false;
                        from = (first, start);
                        break;
                    }
                }
            }
            if self.gso {
                return failed;
            }
        }
        let (first, mut at) = from;
        for &len in &self.lens[first..] {
            if socket.send(&self.bytes[at..at + len]).is_err() {
                failed += 1;
            }
            at += len;
        }
        failed
    }
}

/// Builds the three relay parts with `buffers` pooled buffers of `max_packet` bytes, sending
/// from `socket` (connected to `dest` and made non-blocking here, like the OSC sink's socket:
/// a sink must never block) to `dest`.
pub fn relay(
    buffers: usize,
    max_packet: usize,
    socket: UdpSocket,
    dest: SocketAddr,
) -> std::io::Result<(RelayDecoder, RelaySolver, RelaySink)> {
    socket.connect(dest)?;
    socket.set_nonblocking(true)?;
    let buffers = buffers.max(1);
    let (mut pool_prod, pool_cons) = HeapRb::<Slot>::new(buffers).split();
    let (bytes_prod, bytes_cons) = HeapRb::<Slot>::new(buffers).split();
    for _ in 0..buffers {
        let _ = pool_prod.try_push((0, 0, vec![0u8; max_packet].into_boxed_slice()));
    }
    Ok((
        RelayDecoder {
            pool: pool_cons,
            bytes: bytes_prod,
            seq: 0,
            max_packet,
        },
        RelaySolver,
        RelaySink {
            pool: pool_prod,
            bytes: bytes_cons,
            socket,
            fanout: None,
        },
    ))
}

impl FrameDecoder for RelayDecoder {
    type Error = RelayError;

    fn decode(
        &mut self,
        packet: &[u8],
        rx: &Received,
        out: &mut MarkerFrame,
    ) -> Result<Decoded, RelayError> {
        // Command-channel traffic (server info, model definitions, keep-alive replies) is not
        // part of the frame stream the relay measures.
        if rx.kind == PacketKind::Command {
            return Ok(Decoded::Control);
        }
        if packet.len() > self.max_packet {
            return Err(RelayError::TooLarge { len: packet.len() });
        }
        let Some((_, _, mut buf)) = self.pool.try_pop() else {
            return Err(RelayError::PoolEmpty);
        };
        buf[..packet.len()].copy_from_slice(packet);
        self.seq = self.seq.wrapping_add(1);
        out.frame = self.seq;
        // The bytes ring has as many places as there are buffers: this cannot fail.
        let _ = self.bytes.try_push((self.seq, packet.len(), buf));
        Ok(Decoded::Frame)
    }
}

impl Solver for RelaySolver {
    type Error = RelayError;

    fn layout(&self) -> SolvedLayout {
        SolvedLayout::default()
    }

    fn solve_into(&mut self, _: &MarkerFrame, _: &mut SolvedFrame) -> Result<(), RelayError> {
        Ok(())
    }
}

impl RelaySink {
    /// Fans every frame out (see the module docs): after the original datagram, filler
    /// datagrams of `lens` bytes each (the lengths of a bridge frame's datagrams after its
    /// first). Set-up only; an empty `lens` is the plain one-datagram relay.
    pub fn fan_out(mut self, lens: &[usize]) -> RelaySink {
        self.fanout = (!lens.is_empty()).then(|| Fanout::new(lens));
        self
    }

    /// Datagrams per frame: 1 plus the fillers.
    pub fn datagrams_per_frame(&self) -> usize {
        1 + self.fanout.as_ref().map_or(0, |f| f.lens.len())
    }
}

impl Sink for RelaySink {
    fn emit(&mut self, frame: &SolvedFrame) -> Result<(), SinkError> {
        while let Some((seq, len, buf)) = self.bytes.try_pop() {
            let result = if seq == frame.frame {
                Some(self.socket.send(&buf[..len]))
            } else {
                None
            };
            // Returning a buffer to the pool it came from cannot fail.
            let _ = self.pool.try_push((0, 0, buf));
            match result {
                None => continue,
                Some(Ok(_)) => {
                    let failed = match &mut self.fanout {
                        Some(f) => f.send(&self.socket),
                        None => 0,
                    };
                    if failed > 0 {
                        return Err(SinkError {
                            kind: std::io::ErrorKind::WouldBlock,
                            failures: failed,
                        });
                    }
                    return Ok(());
                }
                Some(Err(e)) => {
                    return Err(SinkError {
                        kind: e.kind(),
                        failures: 1,
                    })
                }
            }
        }
        // The frame's bytes were not found: a decoder/sink mismatch would be a bug; report it
        // as a failed send instead of hiding it.
        Err(SinkError {
            kind: std::io::ErrorKind::NotFound,
            failures: 1,
        })
    }
}

#[cfg(test)]
mod tests {
    use super::*;
    use crate::pipeline::clock;

    fn rx(len: usize, kind: PacketKind) -> Received {
        Received {
            len,
            recv_ns: clock::now_ns(),
            kind,
        }
    }

    #[test]
    fn forwards_the_frame_it_is_given_and_recycles_superseded_ones() {
        let out = UdpSocket::bind("127.0.0.1:0").unwrap();
        let dest = UdpSocket::bind("127.0.0.1:0").unwrap();
        dest.set_read_timeout(Some(std::time::Duration::from_secs(2)))
            .unwrap();
        let (mut dec, mut solver, mut sink) =
            relay(3, 64, out, dest.local_addr().unwrap()).unwrap();
        let mut mf = MarkerFrame::default();
        assert_eq!(
            dec.decode(b"cmd", &rx(3, PacketKind::Command), &mut mf),
            Ok(Decoded::Control)
        );
        dec.decode(b"first", &rx(5, PacketKind::Data), &mut mf)
            .unwrap();
        dec.decode(b"second", &rx(6, PacketKind::Data), &mut mf)
            .unwrap();
        let mut sf = SolvedFrame::new(solver.layout());
        solver.solve_into(&mf, &mut sf).unwrap();
        sf.frame = mf.frame;
        // "first" was superseded: only "second" goes out, and both buffers come back.
        sink.emit(&sf).unwrap();
        let mut buf = [0u8; 64];
        let n = dest.recv(&mut buf).unwrap();
        assert_eq!(&buf[..n], b"second");
        for _ in 0..10 {
            let payload = [7u8; 64];
            dec.decode(&payload, &rx(64, PacketKind::Data), &mut mf)
                .unwrap();
            sf.frame = mf.frame;
            sink.emit(&sf).unwrap();
            let n = dest.recv(&mut buf).unwrap();
            assert_eq!(&buf[..n], &payload);
        }
        assert_eq!(
            dec.decode(&[0u8; 65], &rx(65, PacketKind::Data), &mut mf),
            Err(RelayError::TooLarge { len: 65 })
        );
        // Exhaust the pool without emitting: the decoder says so instead of losing data.
        for _ in 0..3 {
            let _ = dec.decode(b"x", &rx(1, PacketKind::Data), &mut mf);
        }
        assert_eq!(
            dec.decode(b"x", &rx(1, PacketKind::Data), &mut mf),
            Err(RelayError::PoolEmpty)
        );
    }

    #[test]
    fn fan_out_sends_the_frame_then_fillers_of_the_given_lengths() {
        let out = UdpSocket::bind("127.0.0.1:0").unwrap();
        let dest = UdpSocket::bind("127.0.0.1:0").unwrap();
        dest.set_read_timeout(Some(std::time::Duration::from_secs(2)))
            .unwrap();
        let (mut dec, solver, sink) = relay(3, 64, out, dest.local_addr().unwrap()).unwrap();
        // An ICT-like mesh16 frame after its first datagram: 39 full, one shorter.
        let mut lens = vec![1468usize; 39];
        lens.push(700);
        let mut sink = sink.fan_out(&lens);
        assert_eq!(sink.datagrams_per_frame(), 41);
        let mut mf = MarkerFrame::default();
        dec.decode(b"natnet", &rx(6, PacketKind::Data), &mut mf)
            .unwrap();
        let mut sf = SolvedFrame::new(solver.layout());
        sf.frame = mf.frame;
        sink.emit(&sf).unwrap();
        let mut buf = [0u8; 2048];
        let n = dest.recv(&mut buf).unwrap();
        assert_eq!(&buf[..n], b"natnet");
        for (i, &len) in lens.iter().enumerate() {
            let n = dest.recv(&mut buf).unwrap();
            assert_eq!(n, len, "filler {i}");
            assert_eq!(&buf[..8], FANOUT_MAGIC);
            assert_eq!(u16::from_le_bytes([buf[8], buf[9]]) as usize, i + 1);
            assert_eq!(u16::from_le_bytes([buf[10], buf[11]]), 41);
        }
        // Runs as the OSC sink's: 44 × 1468 B fit 65,507 bytes, so 39 + the shorter one is one.
        let f = sink.fanout.as_ref().unwrap();
        assert_eq!(f.runs.len(), 1);
    }
}
