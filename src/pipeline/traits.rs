//! The four seams of the pipeline: where packets come from, how they become marker frames, how a
//! marker frame becomes a solved avatar frame, and where solved frames go.
//!
//! The pipeline is generic over [`PacketSource`], [`FrameDecoder`] and [`Solver`] (one of each,
//! moved into their threads, so the per-frame calls are statically dispatched and inlinable), and
//! takes sinks as `Box<dyn Sink + Send>` because a bridge sends to several destinations of
//! different kinds at once. All four traits are object-safe and implemented for `Box<T>`, so a
//! CLI that chooses the source at run time (live NatNet, serial, log replay, simulator) can pass
//! a `Box<dyn PacketSource + Send>` without a second code path.
//!
//! Every method here runs on a real-time thread once per packet or frame: implementations must
//! not allocate, take locks or block other than in the I/O itself (a source's bounded wait).

use std::fmt;

use super::frame::{MarkerFrame, SolvedFrame, SolvedLayout};
use super::stats::{Counts, ErrorText, MalformedReason};

/// Which channel a packet arrived on; NatNet unicast frames may arrive on the command socket as
/// well as the data socket, so a decoder may care.
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
pub enum PacketKind {
    /// The data channel (NatNet data port 1511, a serial stream, a replayed data packet).
    Data,
    /// The command channel (NatNet command port 1510: server info, model definitions, responses).
    Command,
}

/// What [`PacketSource::next_packet`] wrote into the caller's buffer.
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
pub struct Received {
    /// Bytes written at the start of the buffer; never more than the buffer's length.
    pub len: usize,
    /// Receive time on [`crate::pipeline::clock`], taken right after the receive call returned
    /// (a replayed log stamps the time it hands the packet out, or the logged time under a
    /// fixed clock).
    pub recv_ns: u64,
    /// The channel the packet came from.
    pub kind: PacketKind,
}

/// Why a source produced no packet.
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
pub enum SourceError {
    /// Nothing arrived within the source's bounded wait. Not an error: it lets the reader check
    /// its stop flag, so a source must return it at least every few hundred milliseconds.
    Timeout,
    /// The source is exhausted (end of a replayed log); the pipeline drains and finishes.
    End,
    /// A packet did not fit the buffer (`len` is its size as far as the source knows it); it is
    /// counted as malformed and the reader goes on.
    TooLarge {
        /// Size of the packet that was cut, if known (else the buffer size).
        len: usize,
    },
    /// A packet the source received and refused itself, before any decoder saw it (the NatNet
    /// client's checks of sender and header, a serial frame's CRC): it is counted in its bucket
    /// like a packet the decoder refused, so every received packet is in exactly one bucket.
    Rejected(Rejected),
    /// An I/O error. `retry: true` means the reader should go on (the source reconnects by itself
    /// or the error was transient); `false` stops the pipeline.
    Io {
        /// The error's kind.
        kind: std::io::ErrorKind,
        /// Whether calling `next_packet` again can help.
        retry: bool,
    },
}

/// Why a source refused a packet itself ([`SourceError::Rejected`]).
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
pub enum Rejected {
    /// From an address other than the server's: counted *foreign*.
    Foreign,
    /// A valid frame that cannot be used yet (before the server info told the version, or
    /// before the model definitions): counted *awaiting model definitions*.
    Unlabeled,
    /// Not a valid packet: counted *malformed* under `reason`; `error` says what was wrong.
    Malformed {
        /// The bucket's breakdown.
        reason: MalformedReason,
        /// The message, carried to the control side in an [`super::Event::Malformed`].
        error: ErrorText,
    },
}

impl fmt::Display for SourceError {
    fn fmt(&self, f: &mut fmt::Formatter<'_>) -> fmt::Result {
        match self {
            SourceError::Timeout => write!(f, "no packet within the source's wait"),
            SourceError::End => write!(f, "source ended"),
            SourceError::TooLarge { len } => {
                write!(f, "packet of {len} bytes does not fit the receive buffer")
            }
            SourceError::Rejected(Rejected::Foreign) => {
                write!(f, "packet from a foreign source")
            }
            SourceError::Rejected(Rejected::Unlabeled) => {
                write!(f, "frame before the server info or model definitions")
            }
            SourceError::Rejected(Rejected::Malformed { error, .. }) => write!(f, "{error}"),
            SourceError::Io { kind, retry } => write!(
                f,
                "source I/O error: {kind} ({})",
                if *retry { "retrying" } else { "giving up" }
            ),
        }
    }
}

impl std::error::Error for SourceError {}

/// Where packets come from: the live NatNet client, a serial reader, a log replayer, the
/// simulator, or a wrapper (recorder, fault injector) around any of them.
pub trait PacketSource {
    /// Waits a bounded time for the next packet and copies it into `buf`.
    fn next_packet(&mut self, buf: &mut [u8]) -> Result<Received, SourceError>;

    /// The stream epoch of the packet `next_packet` returned last: it changes when the source
    /// knows its stream started over (the NatNet client reconnected to a restarted server, a
    /// serial device was re-opened, a replay began a new loop pass). Frame numbers are only
    /// compared within one epoch ([`super::Stats::stale`]); the pipeline also starts a new one
    /// by itself when numbers jump far back. Read once per frame: keep it a field read.
    fn epoch(&self) -> u64 {
        0
    }

    /// Like [`PacketSource::next_packet`], but waits at most `wait` (under a millisecond: a
    /// non-blocking look at what has arrived). The reader's reorder window uses it while a
    /// frame waits for the gap before it ([`super::Config::reorder_window`]), only when
    /// [`PacketSource::can_poll`] says so. The default has nothing to poll: `Timeout` at once.
    fn poll_packet(
        &mut self,
        buf: &mut [u8],
        wait: std::time::Duration,
    ) -> Result<Received, SourceError> {
        let _ = (buf, wait);
        Err(SourceError::Timeout)
    }

    /// Whether [`PacketSource::poll_packet`] really polls (the live NatNet source and wrappers
    /// of it); without it the reader holds no frame back.
    fn can_poll(&self) -> bool {
        false
    }
}

impl<T: PacketSource + ?Sized> PacketSource for Box<T> {
    fn next_packet(&mut self, buf: &mut [u8]) -> Result<Received, SourceError> {
        (**self).next_packet(buf)
    }
    fn epoch(&self) -> u64 {
        (**self).epoch()
    }
    fn poll_packet(
        &mut self,
        buf: &mut [u8],
        wait: std::time::Duration,
    ) -> Result<Received, SourceError> {
        (**self).poll_packet(buf, wait)
    }
    fn can_poll(&self) -> bool {
        (**self).can_poll()
    }
}

/// What a decoder made of a packet.
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
pub enum Decoded {
    /// `out` holds a new marker frame.
    Frame,
    /// The packet was valid but carries no frame (server info, model definitions, a response);
    /// it may have changed the decoder's state (version, labels, model generation).
    Control,
    /// The packet is a valid frame, but the decoder cannot label its markers *yet*: NatNet
    /// frames before the first model definitions (a server streams frames from the moment a
    /// client subscribes, while the client is still asking for the definitions). Nothing reaches
    /// the solver; the pipeline counts it as [`super::Stats::unlabeled`] — not malformed, since
    /// nothing is wrong with the packet.
    Unlabeled,
}

/// Packet bytes → [`MarkerFrame`]. Stateful: it keeps what earlier packets told it (NatNet
/// version from server info, marker labels from model definitions).
pub trait FrameDecoder {
    /// A decode failure; its `Display` text travels in a fixed-size [`super::ErrorText`].
    type Error: fmt::Display;

    /// Decodes `packet` (as described by `rx`). On [`Decoded::Frame`] the decoder has filled
    /// `out` (which the pipeline cleared and stamped with `rx.recv_ns` beforehand).
    fn decode(
        &mut self,
        packet: &[u8],
        rx: &Received,
        out: &mut MarkerFrame,
    ) -> Result<Decoded, Self::Error>;

    /// The *malformed* bucket's breakdown for `error` ([`MalformedReason::Other`] unless the
    /// decoder says better).
    fn reason(&self, error: &Self::Error) -> MalformedReason {
        let _ = error;
        MalformedReason::Other
    }
}

impl<T: FrameDecoder + ?Sized> FrameDecoder for Box<T> {
    type Error = T::Error;
    fn decode(
        &mut self,
        packet: &[u8],
        rx: &Received,
        out: &mut MarkerFrame,
    ) -> Result<Decoded, Self::Error> {
        (**self).decode(packet, rx, out)
    }
    fn reason(&self, error: &Self::Error) -> MalformedReason {
        (**self).reason(error)
    }
}

/// [`MarkerFrame`] → [`SolvedFrame`]: label mapping, stabilisation, RBF retarget, LBS deform.
pub trait Solver {
    /// A solve failure (e.g. too few markers visible); the frame is counted as failed.
    type Error: fmt::Display;

    /// The sizes of the frames this solver writes; every [`SolvedFrame`] is allocated with it.
    fn layout(&self) -> SolvedLayout;

    /// Solves `input` into `out` in place. The pipeline has already copied the frame number,
    /// model generation and timestamps into `out`; the solver fills `points`, `vertices`, `head`
    /// and may stamp `solved_ns` between retargeting and deformation. It must not resize the
    /// vectors.
    fn solve_into(&mut self, input: &MarkerFrame, out: &mut SolvedFrame)
        -> Result<(), Self::Error>;

    /// Whether `error` means the solver kept the frame back on purpose rather than failed on
    /// it (the frames of a calibration window, before there is an actor to bridge with): such a
    /// frame is counted as [`super::Stats::withheld`], not as failed, and raises no event.
    fn withheld(&self, error: &Self::Error) -> bool {
        let _ = error;
        false
    }

    /// How many `f32`s of [`SolvedFrame::offsets`] the solver fills per frame (the bridge's
    /// `mesh16` offsets when the sinks run on an emitter thread of their own; default 0: none).
    /// The pipeline allocates them once per slot at set-up; like the layout, the solver must
    /// not resize them.
    fn offsets_len(&self) -> usize {
        0
    }
}

impl<T: Solver + ?Sized> Solver for Box<T> {
    type Error = T::Error;
    fn layout(&self) -> SolvedLayout {
        (**self).layout()
    }
    fn solve_into(
        &mut self,
        input: &MarkerFrame,
        out: &mut SolvedFrame,
    ) -> Result<(), Self::Error> {
        (**self).solve_into(input, out)
    }
    fn withheld(&self, error: &Self::Error) -> bool {
        (**self).withheld(error)
    }
    fn offsets_len(&self) -> usize {
        (**self).offsets_len()
    }
}

/// A sink could not deliver (all or part of) a frame. `Copy`, so it leaves the emitter thread
/// without allocating.
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
pub struct SinkError {
    /// The first error's kind (`ConnectionRefused` for an OSC destination nobody listens on).
    pub kind: std::io::ErrorKind,
    /// How many sends of this frame failed.
    pub failures: u32,
}

impl fmt::Display for SinkError {
    fn fmt(&self, f: &mut fmt::Formatter<'_>) -> fmt::Result {
        write!(f, "{} send(s) failed: {}", self.failures, self.kind)
    }
}

impl std::error::Error for SinkError {}

/// Where solved frames go: OSC destinations, files.
pub trait Sink {
    /// Sends one frame. Must never block and never stop on a failed destination: report the
    /// failure and carry on with the next frame.
    fn emit(&mut self, frame: &SolvedFrame) -> Result<(), SinkError>;

    /// The pipeline's counters, every [`super::Config::stats_interval`] (live clock only) and
    /// once more just before [`Sink::finish`], on the emitter thread: must not allocate or block.
    /// A sink that carries statistics to its receiver (the OSC `…/stats` message) sends them;
    /// the default does nothing.
    fn stats(&mut self, counts: &Counts) -> Result<(), SinkError> {
        let _ = counts;
        Ok(())
    }

    /// Called once when the pipeline stops (flush a file, say goodbye); may block briefly.
    fn finish(&mut self) -> Result<(), SinkError> {
        Ok(())
    }
}

impl<T: Sink + ?Sized> Sink for Box<T> {
    fn emit(&mut self, frame: &SolvedFrame) -> Result<(), SinkError> {
        (**self).emit(frame)
    }
    fn stats(&mut self, counts: &Counts) -> Result<(), SinkError> {
        (**self).stats(counts)
    }
    fn finish(&mut self) -> Result<(), SinkError> {
        (**self).finish()
    }
}
