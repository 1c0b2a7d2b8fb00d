//! The bench's receiving end: a thread on a loopback UDP socket that stamps every datagram on
//! [`crate::pipeline::clock`] right after `recv` returns and turns the stream back into frames.
//!
//! * [`ReceiverMode::NatNet`] (null relay phase): every datagram is a NatNet frame the relay
//!   passed on unchanged; the receiver reads its frame number and transmit timestamp. Fanned
//!   out, the frame arrives with the last of its filler datagrams, all of which must come.
//! * [`ReceiverMode::Osc`] (bridge phase): the bridge's OSC schema (docs/osc.md). `P/frame`
//!   carries the frame number, the source transmit ticks and the bridge's own stamps (receive,
//!   parsed, solved, deformed, sent); the frame counts as arrived when its last datagram does
//!   (`P/mesh/end` with every vertex chunk seen in mesh mode, `P/mesh16/end` with every
//!   `P/mesh16` chunk in mesh16 mode, `P/points` in points mode,
//!   `P/head` in fp mode). An incomplete frame is counted, not recorded.
//!
//! Records go into a vector allocated once for the expected number of frames (plus margin);
//! frames beyond it are counted as overflow. The thread records its own thread id for the CPU
//! accounting.
//!
//! # Reading with UDP GRO
//!
//! The bridge sends a mesh frame's runs of equal-sized datagrams with UDP GSO (`src/io/osc.rs`).
//! By default ([`ReadMode::Gro`]) the receiver sets `UDP_GRO` on its socket (Linux 5.0+): the
//! kernel then hands such a run over in ONE read, as the datagrams back to back plus a `UDP_GRO`
//! control message with the segment size, and [`GroSocket`] splits it again
//! ([`segments`]). Every datagram of one read gets that read's arrival stamp (they arrived
//! together). Datagrams sent one by one still arrive one per read. [`ReadMode::Plain`] reads
//! one datagram per `recv`, as a stock OSC receiver (a renderer) does; the kernel then cuts a
//! GSO run into datagrams before queueing it. Both see the same datagrams in the same order.

use std::io;
use std::net::{Ipv4Addr, SocketAddr, SocketAddrV4, UdpSocket};
use std::sync::atomic::{AtomicBool, AtomicU32, Ordering};
use std::sync::Arc;
use std::thread::JoinHandle;
use std::time::{Duration, Instant};

use super::cpu;
use super::oscread::{for_each_message, Message};
use crate::io::udp::{bind_receiver, ReceiverConfig};
use crate::pipeline::clock;
use crate::wire::natnet::{FrameView, Version};

/// What the receiver expects on its socket.
#[derive(Debug, Clone, PartialEq, Eq)]
pub enum ReceiverMode {
    /// Raw NatNet frames.
    NatNet {
        /// Bitstream version the source streams.
        version: Version,
        /// The source's tick frequency (NAT_SERVERINFO HighResClockFrequency).
        tick_hz: u64,
        /// Datagrams per frame: 1 for the plain relay; more for the fan-out relay, whose
        /// frames end with their last filler datagram (`src/bench/relay.rs`).
        fanout: u16,
    },
    /// The bridge's OSC schema under `prefix`, in `mode` (`"mesh"`, `"mesh16"`, `"points"` or
    /// `"fp"`).
    Osc {
        /// Address prefix (default `/facebridge`).
        prefix: String,
        /// OSC mode of the destination.
        mode: String,
    },
}

/// One frame as the receiver saw it. Times are ns on [`crate::pipeline::clock`] except
/// `transmit_ticks` (the source's clock, `tick_hz` per second; the simulator's is wall-clock
/// ns); bridge stamps are 0 in the NatNet mode.
#[derive(Debug, Clone, Copy, PartialEq, Eq, Default)]
pub struct FrameRecord {
    /// Source frame number (NatNet `iFrame`).
    pub frame: u32,
    /// Source transmit timestamp (NatNet 3.0+), 0 when absent.
    pub transmit_ticks: u64,
    /// Ticks per second of `transmit_ticks` (0 = unknown).
    pub tick_hz: u64,
    /// Bridge receive.
    pub recv_ns: u64,
    /// Bridge decode done.
    pub parsed_ns: u64,
    /// Bridge retarget done.
    pub solved_ns: u64,
    /// Bridge deformation done.
    pub deformed_ns: u64,
    /// Bridge emitter started sending.
    pub sent_ns: u64,
    /// The frame's last datagram reached the receiver.
    pub arrived_ns: u64,
}

/// What the receiver counted.
#[derive(Debug, Clone, Copy, PartialEq, Eq, Default, serde::Serialize)]
pub struct ReceiverCounts {
    /// Datagrams received.
    pub datagrams: u64,
    /// Datagrams that did not parse.
    pub malformed: u64,
    /// Frames whose end arrived without all their parts (a datagram was lost or reordered).
    pub incomplete: u64,
    /// Complete frames.
    pub frames: u64,
    /// Complete frames not recorded because the record vector was full.
    pub overflow: u64,
    /// Reads that returned data (fewer than `datagrams` when UDP GRO coalesced GSO runs).
    pub reads: u64,
}

/// How the receiver reads its socket (see the module docs).
#[derive(Debug, Clone, Copy, PartialEq, Eq, Default)]
pub enum ReadMode {
    /// UDP GRO: a GSO run in one read, split here (plain reads where the kernel lacks it).
    #[default]
    Gro,
    /// One datagram per read, like a stock OSC receiver.
    Plain,
}

/// One read: `len` bytes holding datagrams of `segment` bytes each (the last may be shorter).
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
pub struct Read {
    /// Bytes read.
    pub len: usize,
    /// Segment size: `len` for a single datagram.
    pub segment: usize,
    /// Monotonic time taken right after the read returned.
    pub at: Instant,
    /// The kernel had more than the buffer held (the rest is lost); use 64 KiB buffers.
    pub truncated: bool,
}

/// The datagrams of one read, in order.
pub fn segments(bytes: &[u8], segment: usize) -> std::slice::Chunks<'_, u8> {
    bytes.chunks(if segment == 0 {
        bytes.len().max(1)
    } else {
        segment
    })
}

/// A receiving UDP socket read with or without UDP GRO. Reads block up to the socket's read
/// timeout (`UdpSocket::set_read_timeout`); nothing is allocated per read.
#[derive(Debug)]
pub struct GroSocket {
    socket: UdpSocket,
    gro: bool,
    /// Room for the `UDP_GRO` control message (`CMSG_SPACE(sizeof(int))` = 24 bytes on 64-bit).
    #[cfg_attr(not(target_os = "linux"), allow(dead_code))]
    control: [u8; 64],
}

impl GroSocket {
    /// Wraps `socket`; with [`ReadMode::Gro`] enables `UDP_GRO` if the kernel has it (see
    /// [`GroSocket::gro`]).
    pub fn new(socket: UdpSocket, mode: ReadMode) -> GroSocket {
        let gro = mode == ReadMode::Gro && enable_gro(&socket).is_ok();
        GroSocket {
            socket,
            gro,
            control: [0; 64],
        }
    }

    /// Whether reads use UDP GRO.
    pub fn gro(&self) -> bool {
        self.gro
    }

    /// The socket.
    pub fn socket(&self) -> &UdpSocket {
        &self.socket
    }

    /// Reads once into `buf`; `Ok(None)` when the read timed out (or was interrupted).
    pub fn read(&mut self, buf: &mut [u8]) -> io::Result<Option<Read>> {
        let r = if self.gro {
            self.read_gro(buf)
        } else {
            self.socket.recv(buf).map(|len| Read {
                len,
                segment: len,
                at: Instant::now(),
                truncated: len == buf.len(),
            })
        };
        match r {
            Ok(r) => Ok(Some(r)),
            Err(e) if crate::io::udp::no_datagram_yet(&e) => Ok(None),
            Err(e) => Err(e),
        }
    }

    #[cfg(target_os = "linux")]
    fn read_gro(&mut self, buf: &mut [u8]) -> io::Result<Read> {
        use nix::sys::socket::{recvmsg, ControlMessageOwned, MsgFlags};
        use std::os::fd::AsRawFd;
        let fd = self.socket.as_raw_fd();
        let mut iov = [io::IoSliceMut::new(buf)];
        let msg = recvmsg::<()>(fd, &mut iov, Some(&mut self.control), MsgFlags::empty())?;
        let at = Instant::now();
        let len = msg.bytes;
        let mut segment = len;
        for c in msg.cmsgs()? {
            if let ControlMessageOwned::UdpGroSegments(s) = c {
                segment = usize::try_from(s).unwrap_or(len);
            }
        }
        Ok(Read {
            len,
            segment,
            at,
            truncated: msg.flags.contains(MsgFlags::MSG_TRUNC),
        })
    }

    #[cfg(not(target_os = "linux"))]
    fn read_gro(&mut self, _: &mut [u8]) -> io::Result<Read> {
        Err(io::ErrorKind::Unsupported.into())
    }
}

#[cfg(target_os = "linux")]
fn enable_gro(socket: &UdpSocket) -> io::Result<()> {
    use nix::sys::socket::{setsockopt, sockopt::UdpGroSegment};
    setsockopt(socket, UdpGroSegment, &true).map_err(io::Error::from)
}

#[cfg(not(target_os = "linux"))]
fn enable_gro(_: &UdpSocket) -> io::Result<()> {
    Err(io::ErrorKind::Unsupported.into())
}

/// A running receiver.
#[derive(Debug)]
pub struct Receiver {
    addr: SocketAddr,
    stop: Arc<AtomicBool>,
    tid: Arc<AtomicU32>,
    thread: Option<JoinHandle<(Vec<FrameRecord>, ReceiverCounts)>>,
}

impl Receiver {
    /// Binds `127.0.0.1:port` (0 = ephemeral) with a 4 MiB receive buffer and starts the thread,
    /// with room for `capacity` frame records; reads with UDP GRO ([`ReadMode::Gro`]).
    pub fn spawn(mode: ReceiverMode, port: u16, capacity: usize) -> std::io::Result<Receiver> {
        Self::spawn_on(mode, SocketAddrV4::new(Ipv4Addr::LOCALHOST, port), capacity)
    }

    /// Like [`Receiver::spawn`] on any local address (a real renderer's machine would be
    /// measured by a receiver there, not here).
    pub fn spawn_on(
        mode: ReceiverMode,
        bind: SocketAddrV4,
        capacity: usize,
    ) -> std::io::Result<Receiver> {
        Self::spawn_with(mode, bind, capacity, ReadMode::Gro)
    }

    /// Like [`Receiver::spawn_on`], reading as `read` says.
    pub fn spawn_with(
        mode: ReceiverMode,
        bind: SocketAddrV4,
        capacity: usize,
        read: ReadMode,
    ) -> std::io::Result<Receiver> {
        let bound = bind_receiver(&ReceiverConfig::unicast(bind))
            .map_err(|e| std::io::Error::other(e.to_string()))?;
        let addr = bound.local_addr();
        let plain = bound.socket().try_clone()?;
        plain.set_read_timeout(Some(Duration::from_millis(20)))?;
        drop(bound);
        let mut socket = GroSocket::new(plain, read);
        let stop = Arc::new(AtomicBool::new(false));
        let tid = Arc::new(AtomicU32::new(0));
        let thread = {
            let stop = stop.clone();
            let tid = tid.clone();
            std::thread::Builder::new()
                .name("facebridge-bench-rx".into())
                .spawn(move || {
                    tid.store(cpu::current_tid().unwrap_or(0), Ordering::Release);
                    let mut state = State::new(mode, capacity);
                    let mut buf = vec![0u8; 65_536];
                    while !stop.load(Ordering::Acquire) {
                        match socket.read(&mut buf) {
                            Ok(Some(rx)) => {
                                let at = clock::instant_ns(rx.at);
                                state.counts.reads += 1;
                                for d in segments(&buf[..rx.len], rx.segment) {
                                    state.datagram(d, at);
                                }
                            }
                            Ok(None) => {}
                            Err(_) => std::thread::sleep(Duration::from_millis(1)),
                        }
                    }
                    (state.records, state.counts)
                })?
        };
        Ok(Receiver {
            addr,
            stop,
            tid,
            thread: Some(thread),
        })
    }

    /// Where to send.
    pub fn addr(&self) -> SocketAddr {
        self.addr
    }

    /// The receiver thread's kernel id (0 until it started).
    pub fn tid(&self) -> u32 {
        self.tid.load(Ordering::Acquire)
    }

    /// Stops the thread and returns the records (in arrival order) and the counts.
    pub fn stop(mut self) -> (Vec<FrameRecord>, ReceiverCounts) {
        self.stop.store(true, Ordering::Release);
        self.thread
            .take()
            .and_then(|t| t.join().ok())
            .unwrap_or_default()
    }
}

impl Drop for Receiver {
    fn drop(&mut self) {
        self.stop.store(true, Ordering::Release);
        if let Some(t) = self.thread.take() {
            let _ = t.join();
        }
    }
}

/// The parsing state, separate from the socket so it can be tested with plain bytes.
pub(crate) struct State {
    mode: ReceiverMode,
    frame_addr: String,
    points_addr: String,
    head_addr: String,
    mesh_addr: String,
    end_addr: String,
    pending: Option<FrameRecord>,
    /// Fan-out relay: filler datagrams seen since the pending frame's NatNet datagram.
    fillers: u16,
    expected_vertices: u64,
    covered: u64,
    pub(crate) records: Vec<FrameRecord>,
    pub(crate) counts: ReceiverCounts,
}

impl State {
    pub(crate) fn new(mode: ReceiverMode, capacity: usize) -> State {
        let (prefix, mesh) = match &mode {
            ReceiverMode::Osc { prefix, mode } => (
                prefix.trim_end_matches('/').to_owned(),
                if mode == "mesh16" { "mesh16" } else { "mesh" },
            ),
            ReceiverMode::NatNet { .. } => (String::new(), "mesh"),
        };
        State {
            frame_addr: format!("{prefix}/frame"),
            points_addr: format!("{prefix}/points"),
            head_addr: format!("{prefix}/head"),
            mesh_addr: format!("{prefix}/{mesh}"),
            end_addr: format!("{prefix}/{mesh}/end"),
            mode,
            pending: None,
            fillers: 0,
            expected_vertices: 0,
            covered: 0,
            records: Vec::with_capacity(capacity),
            counts: ReceiverCounts::default(),
        }
    }

    fn push(&mut self, r: FrameRecord) {
        self.counts.frames += 1;
        if self.records.len() < self.records.capacity() {
            self.records.push(r);
        } else {
            self.counts.overflow += 1;
        }
    }

    pub(crate) fn datagram(&mut self, d: &[u8], at: u64) {
        self.counts.datagrams += 1;
        match &self.mode {
            ReceiverMode::NatNet {
                version,
                tick_hz,
                fanout,
            } => {
                let fanout = *fanout;
                if d.starts_with(super::relay::FANOUT_MAGIC) && d.len() >= 12 {
                    let index = u16::from_le_bytes([d[8], d[9]]);
                    let count = u16::from_le_bytes([d[10], d[11]]);
                    let Some(p) = self.pending else { return };
                    if count != fanout || index != self.fillers + 1 {
                        // A datagram of the frame was lost or reordered.
                        self.counts.incomplete += 1;
                        self.pending = None;
                        return;
                    }
                    self.fillers = index;
                    if index + 1 == count {
                        self.pending = None;
                        self.push(FrameRecord {
                            arrived_ns: at,
                            ..p
                        });
                    }
                    return;
                }
                match FrameView::parse(d, *version) {
                    Ok(f) => {
                        let r = FrameRecord {
                            frame: f.frame_number() as u32,
                            transmit_ticks: f.suffix().transmit.unwrap_or(0),
                            tick_hz: *tick_hz,
                            arrived_ns: at,
                            ..FrameRecord::default()
                        };
                        if fanout <= 1 {
                            self.push(r);
                        } else {
                            if self.pending.is_some() {
                                self.counts.incomplete += 1;
                            }
                            self.pending = Some(r);
                            self.fillers = 0;
                        }
                    }
                    Err(_) => self.counts.malformed += 1,
                }
            }
            ReceiverMode::Osc { mode, .. } => {
                let complete_on = match mode.as_str() {
                    "points" => 1,
                    "fp" => 2,
                    _ => 0,
                };
                let mut done: Option<FrameRecord> = None;
                let mut incomplete = 0;
                let result = for_each_message(d, &mut |m: &Message<'_>| {
                    on_message(
                        m,
                        at,
                        complete_on,
                        &Addrs {
                            frame: &self.frame_addr,
                            points: &self.points_addr,
                            head: &self.head_addr,
                            mesh: &self.mesh_addr,
                            end: &self.end_addr,
                        },
                        &mut Track {
                            pending: &mut self.pending,
                            expected: &mut self.expected_vertices,
                            covered: &mut self.covered,
                        },
                        &mut done,
                        &mut incomplete,
                    )
                });
                if result.is_err() {
                    self.counts.malformed += 1;
                }
                self.counts.incomplete += incomplete;
                if let Some(r) = done {
                    self.push(r);
                }
            }
        }
    }
}

struct Addrs<'a> {
    frame: &'a str,
    points: &'a str,
    head: &'a str,
    mesh: &'a str,
    end: &'a str,
}

struct Track<'a> {
    pending: &'a mut Option<FrameRecord>,
    expected: &'a mut u64,
    covered: &'a mut u64,
}

fn stamp(m: &Message<'_>, i: usize) -> u64 {
    m.long(i).map_or(0, |v| u64::try_from(v).unwrap_or(0))
}

/// One OSC message of the bridge schema (docs/osc.md): `P/frame` is
/// `iidhhhhhhhhhi` = frame, generation, source s, mid-exposure ticks, transmit ticks, tick Hz,
/// receive, parsed, solved, deformed, sent, sent wall, vertex count.
fn on_message(
    m: &Message<'_>,
    at: u64,
    complete_on: u8,
    a: &Addrs<'_>,
    t: &mut Track<'_>,
    done: &mut Option<FrameRecord>,
    incomplete: &mut u64,
) {
    let frame_of = |m: &Message<'_>| m.int(0).map(|f| f as u32);
    if m.address == a.frame {
        if t.pending.take().is_some() {
            // The previous frame never completed.
            *incomplete += 1;
        }
        let Some(frame) = frame_of(m) else { return };
        *t.pending = Some(FrameRecord {
            frame,
            transmit_ticks: stamp(m, 4),
            tick_hz: stamp(m, 5),
            recv_ns: stamp(m, 6),
            parsed_ns: stamp(m, 7),
            solved_ns: stamp(m, 8),
            deformed_ns: stamp(m, 9),
            sent_ns: stamp(m, 10),
            arrived_ns: 0,
        });
        *t.expected = m.int(12).map_or(0, |n| u64::try_from(n).unwrap_or(0));
        *t.covered = 0;
        return;
    }
    let Some(p) = *t.pending else { return };
    if frame_of(m) != Some(p.frame) {
        return;
    }
    let finish = |t: &mut Track<'_>, done: &mut Option<FrameRecord>| {
        let mut r = p;
        r.arrived_ns = at;
        *done = Some(r);
        *t.pending = None;
    };
    match complete_on {
        1 if m.address == a.points => finish(t, done),
        2 if m.address == a.head => finish(t, done),
        0 if m.address == a.mesh => {
            *t.covered += m.int(2).map_or(0, |n| u64::try_from(n).unwrap_or(0));
        }
        0 if m.address == a.end => {
            let total = m.int(1).map_or(0, |n| u64::try_from(n).unwrap_or(0));
            if *t.covered == total && total == *t.expected {
                finish(t, done);
            } else {
                *incomplete += 1;
                *t.pending = None;
            }
        }
        _ => {}
    }
}

#[cfg(test)]
mod tests {
    use super::*;
    use rosc::{encoder, OscBundle, OscMessage, OscPacket, OscTime, OscType};

    fn bundle(msgs: Vec<OscMessage>) -> Vec<u8> {
        encoder::encode(&OscPacket::Bundle(OscBundle {
            timetag: OscTime::from((0, 1)),
            content: msgs.into_iter().map(OscPacket::Message).collect(),
        }))
        .unwrap()
    }

    fn msg(addr: &str, args: Vec<OscType>) -> OscMessage {
        OscMessage {
            addr: addr.into(),
            args,
        }
    }

    fn frame_msg(frame: i32, vertices: i32) -> OscMessage {
        let mut args = vec![
            OscType::Int(frame),
            OscType::Int(1),
            OscType::Double(0.5),
            OscType::Long(0),
            OscType::Long(1_000),
            OscType::Long(1_000_000_000),
        ];
        for t in [10i64, 20, 30, 40, 50, 60] {
            args.push(OscType::Long(t));
        }
        args.push(OscType::Int(vertices));
        msg("/facebridge/frame", args)
    }

    #[test]
    fn mesh_frames_complete_only_with_every_chunk() {
        let mut s = State::new(
            ReceiverMode::Osc {
                prefix: "/facebridge".into(),
                mode: "mesh".into(),
            },
            4,
        );
        let chunk = |f: i32, off: i32, n: i32| {
            msg(
                "/facebridge/mesh",
                vec![
                    OscType::Int(f),
                    OscType::Int(off),
                    OscType::Int(n),
                    OscType::Blob(vec![0; 12 * n as usize]),
                ],
            )
        };
        let end = |f: i32, total: i32| {
            msg(
                "/facebridge/mesh/end",
                vec![OscType::Int(f), OscType::Int(total), OscType::Int(2)],
            )
        };
        s.datagram(&bundle(vec![frame_msg(5, 10), chunk(5, 0, 6)]), 100);
        s.datagram(&bundle(vec![chunk(5, 6, 4), end(5, 10)]), 200);
        // Frame 6 loses a chunk.
        s.datagram(&bundle(vec![frame_msg(6, 10), chunk(6, 0, 6)]), 300);
        s.datagram(&bundle(vec![end(6, 10)]), 400);
        s.datagram(b"garbage", 500);
        assert_eq!(s.records.len(), 1);
        let r = s.records[0];
        assert_eq!(
            (r.frame, r.transmit_ticks, r.tick_hz),
            (5, 1_000, 1_000_000_000)
        );
        assert_eq!(
            (
                r.recv_ns,
                r.parsed_ns,
                r.solved_ns,
                r.deformed_ns,
                r.sent_ns
            ),
            (10, 20, 30, 40, 50)
        );
        assert_eq!(r.arrived_ns, 200);
        assert_eq!(s.counts.incomplete, 1);
        assert_eq!(s.counts.malformed, 1);
        assert_eq!(s.counts.datagrams, 5);
    }

    #[test]
    fn mesh16_frames_from_the_packer_complete_and_a_lost_chunk_is_counted() {
        use crate::wire::osc::{FrameData, FramePacker, OscMode, PackerConfig};
        use glam::Vec3;
        let cfg = PackerConfig {
            mode: OscMode::Mesh16,
            ..PackerConfig::default()
        };
        let mut p = FramePacker::new(cfg, &["a"]).unwrap();
        let rest = vec![Vec3::ZERO; 1000];
        p.set_rest(&rest, None).unwrap();
        let points = [Vec3::ONE];
        let mut frames = Vec::new();
        for frame in [1u32, 2] {
            let f = FrameData {
                frame,
                transmit_ticks: 5,
                tick_hz: 1_000,
                recv_ns: 1,
                sent_ns: 5,
                ..FrameData::blank(&points, &rest)
            };
            let mut d = Vec::new();
            p.pack_frame(&f, &mut |b| d.push(b.to_vec())).unwrap();
            frames.push(d);
        }
        assert!(frames[0].len() >= 4);
        let mut s = State::new(
            ReceiverMode::Osc {
                prefix: "/facebridge".into(),
                mode: "mesh16".into(),
            },
            4,
        );
        for (i, d) in frames[0].iter().enumerate() {
            s.datagram(d, 10 + i as u64);
        }
        // Frame 2 loses its second datagram.
        for (i, d) in frames[1].iter().enumerate().filter(|(i, _)| *i != 1) {
            s.datagram(d, 100 + i as u64);
        }
        assert_eq!(s.records.len(), 1);
        assert_eq!(s.records[0].frame, 1);
        assert_eq!(s.records[0].arrived_ns, 10 + frames[0].len() as u64 - 1);
        assert_eq!((s.counts.incomplete, s.counts.malformed), (1, 0));
    }

    #[test]
    fn fanned_out_relay_frames_end_with_their_last_filler() {
        use crate::sim::natnet::{ServerConfig, ServerCore, SimConfig};
        let version = Version::new(3, 0);
        let perf = SimConfig::default().load_performance().unwrap();
        let mut core = ServerCore::new(
            ServerConfig {
                version,
                ..ServerConfig::default()
            },
            perf,
        )
        .unwrap();
        let mut buf = vec![0u8; 65_536];
        core.prepare_frame(7, 1, 1);
        let n = core.emit_frame(99, &mut buf).unwrap();
        let natnet = buf[..n].to_vec();
        let filler = |i: u16, count: u16| {
            let mut d = vec![0u8; 100];
            d[..8].copy_from_slice(super::super::relay::FANOUT_MAGIC);
            d[8..10].copy_from_slice(&i.to_le_bytes());
            d[10..12].copy_from_slice(&count.to_le_bytes());
            d
        };
        let mut s = State::new(
            ReceiverMode::NatNet {
                version,
                tick_hz: 1_000_000_000,
                fanout: 3,
            },
            4,
        );
        s.datagram(&natnet, 1);
        s.datagram(&filler(1, 3), 2);
        s.datagram(&filler(2, 3), 3);
        // The next frame loses filler 1.
        s.datagram(&natnet, 4);
        s.datagram(&filler(2, 3), 5);
        assert_eq!(s.records.len(), 1);
        assert_eq!(
            (
                s.records[0].frame,
                s.records[0].transmit_ticks,
                s.records[0].arrived_ns
            ),
            (7, 99, 3)
        );
        assert_eq!(s.counts.incomplete, 1);
    }

    #[test]
    fn segments_split_a_gro_buffer() {
        let b: Vec<u8> = (0..25).collect();
        let parts: Vec<&[u8]> = segments(&b, 10).collect();
        assert_eq!(parts, [&b[..10], &b[10..20], &b[20..]]);
        assert_eq!(segments(&b, 25).count(), 1);
        assert_eq!(segments(&b, 0).count(), 1, "no segment size: one datagram");
        assert_eq!(segments(&[], 10).count(), 0);
    }

    #[test]
    fn points_mode_completes_on_points_and_counts_overflow() {
        let mut s = State::new(
            ReceiverMode::Osc {
                prefix: "/facebridge/".into(),
                mode: "points".into(),
            },
            1,
        );
        for f in 0..3 {
            let pts = msg(
                "/facebridge/points",
                vec![OscType::Int(f), OscType::Int(1), OscType::Blob(vec![0; 12])],
            );
            s.datagram(&bundle(vec![frame_msg(f, 0), pts]), 10 * f as u64);
        }
        assert_eq!(s.counts.frames, 3);
        assert_eq!(s.counts.overflow, 2);
        assert_eq!(s.records.len(), 1);
    }
}
