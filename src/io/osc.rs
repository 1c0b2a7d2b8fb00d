//! The OSC sender: one [`OscSink`] per destination, each with its own [`OscMode`], implementing
//! the pipeline's [`Sink`].
//!
//! Per frame the sink encodes with [`FramePacker`] into its one reused batch buffer (datagrams
//! back to back) and sends them on a **connected, non-blocking** UDP socket, so a failed
//! destination costs a failed syscall and nothing more: a full socket buffer is `WouldBlock`
//! (the datagrams are dropped and counted — waiting would delay every other destination), and a
//! destination with no listener makes Linux report the ICMP port-unreachable as
//! `ConnectionRefused` on a later send (counted; the sink keeps sending, so a renderer started
//! later just starts receiving). No error stops the sink. Nothing is allocated per frame
//! (`tests/osc_gso.rs` and `tests/pipeline_noalloc.rs` count).
//!
//! # UDP GSO (Linux 4.18+)
//!
//! A mesh frame is many datagrams (the ICT mask: ~82 of 1472 bytes), and one `send` each made
//! the syscalls the emitter's largest cost. With [`GsoMode::Auto`] (the default) the sink
//! hands the kernel each *run* of consecutive datagrams of equal length — plus at most one
//! shorter last one — in ONE `sendmsg` with a `UDP_SEGMENT` control message carrying the
//! segment size; the kernel (or the NIC) cuts it back into exactly those datagrams, so every
//! receiver gets the same bytes in the same order as with one send per datagram. The packer
//! makes runs long: every mesh chunk but a frame's first and last fills a datagram of
//! [`FramePacker::full_chunk_datagram`] bytes. A run holds at most
//! [`OscSinkConfig::gso_max_segments`] (default [`GSO_MAX_SEGMENTS`] = 64, the kernel's
//! `UDP_MAX_SEGMENTS` until Linux 6.11 raised it to 128) datagrams and at most
//! [`GSO_MAX_BYTES`] = 65,507 bytes (an IPv4 datagram's 65,535 minus its headers: the kernel
//! checks the whole run against it). An ICT mesh frame goes out in 3 syscalls instead of ~82.
//!
//! The control message is encoded by hand into a fixed array (no `unsafe`, no allocation; see
//! [`segment_cmsg`]) and sent with `socket2`'s `sendmsg`. At set-up the sink asks the kernel for
//! `UDP_SEGMENT` (`getsockopt`): a kernel without it would *ignore* the control message and send
//! one oversized datagram, so that destination never tries GSO. If the kernel refuses a GSO send
//! (`EINVAL`, `EIO` on a device without checksum offload, `EMSGSIZE` when a segment exceeds the
//! path MTU, `ENOPROTOOPT`/`EOPNOTSUPP`), the sink switches that destination to one send per
//! datagram for good, resends the refused run that way so nothing is lost, counts it in
//! [`OscCounters::gso_fallbacks`] and logs once. [`GsoMode::Off`] (`osc.gso = "off"`,
//! `--osc-gso off`) sends one datagram per syscall from the start.
//!
//! # `mesh16`
//!
//! A `mesh16` destination sends the mask vertices as 16-bit offsets from their rest positions
//! ([`AvatarLayout::rest`], see [`crate::wire::osc::Quantizer`]): about 6 instead of 12 bytes a
//! vertex, through the same GSO path. Clamped coordinates are counted in
//! [`OscCounters::saturated`]. With [`AvatarLayout::offsets`] (the bridge always sets it) it
//! sends only the vertices that move (a non-zero LBS weight; ICT: 8,808 of 9,409, 39 datagrams
//! instead of `mesh`'s 82) and blends their offsets from the frame's feature points straight
//! into the quantiser ([`crate::deform::MaskOffsets`]), reading no frame vertices — unless the
//! frame brings them blended ([`SolvedFrame::offsets`]: the bridge's solver does it when the
//! sinks have an emitter thread of their own), when it only quantises them
//! ([`OscCounters::blended`] / [`OscCounters::preblended`] count which).
//!
//! # `mesh` deformed in the sink
//!
//! With [`OscSinkConfig::deform`] a `mesh` destination deforms each frame itself: it recomputes
//! the solver's displacements from the frame's feature points (`points − fp_neutral`, the same
//! bits), completes the jaw cage ([`AvatarLayout::jaw`]) and runs the LBS
//! ([`AvatarLayout::lbs`], [`crate::deform::MaskBlend::write_le`]) chunk by chunk straight into
//! the datagrams' blobs, so the vertices are written once instead of written into the frame and
//! copied into the datagrams; the bytes are those of the solver's deformation encoded
//! (`tests/osc_mesh_deform.rs`, [`OscCounters::deformed`] counts). The bridge does it on the
//! live path, where the sinks run on the solver thread (docs/latency.md, session 8).
//!
//! # Retiming
//!
//! With [`OscSinkConfig::retime`] the sink predicts each frame forward to the renderer's "now"
//! ([`Retimer`]: constant velocity over the last two frames, horizon = the frame's measured
//! latency plus the destination's lead, capped) into a frame allocated at set-up, and encodes
//! that; the other destinations are not affected. Counted in [`OscCounters::retimed`].
//!
//! The mesh description (`…/desc…`) goes out with the first frame and then every
//! [`OscSinkConfig::description_interval`], so a renderer that joins late can map mesh chunks to
//! vertex indices. The statistics message (`…/stats`, [`stats_values`]) goes out whenever the
//! pipeline hands the sink its counters ([`Sink::stats`]).

use std::fmt;
use std::io;
use std::net::{SocketAddr, UdpSocket};
use std::sync::atomic::{AtomicU64, Ordering};
use std::sync::Arc;
use std::time::Duration;

use crate::deform::{JawHinge, Lbs, MaskOffsets};
use crate::pipeline::{
    ClockMode, Counts, MalformedReason, Sink, SinkError, SolvedFrame, SolvedLayout,
};
use crate::retarget::retime::{RetimeOptions, Retimer};
use crate::wire::osc::{
    quantize_block, Datagrams, Description, FrameData, FramePacker, OscError, PackerConfig,
    PackerError,
};

pub use crate::wire::osc::OscMode;

#[cfg(target_os = "linux")]
pub use gso::{segment_cmsg, SEGMENT_CMSG_SPACE};

/// Most datagrams one GSO send carries by default: Linux's `UDP_MAX_SEGMENTS` from 4.18 until
/// 6.11 (which raised it to 128), so the default works on every kernel that has GSO.
pub const GSO_MAX_SEGMENTS: usize = 64;

/// Most bytes one GSO send carries: the kernel checks a whole run against the largest IPv4 UDP
/// payload (65,535 − 20 IP − 8 UDP header bytes) and refuses more with `EMSGSIZE`.
pub const GSO_MAX_BYTES: usize = 65_507;

/// Whether a destination may send runs of datagrams with UDP GSO (see the module docs).
#[derive(Debug, Clone, Copy, PartialEq, Eq, Default)]
pub enum GsoMode {
    /// Use GSO where the kernel supports it; fall back to one send per datagram otherwise.
    #[default]
    Auto,
    /// One send per datagram.
    Off,
}

impl std::str::FromStr for GsoMode {
    type Err = &'static str;
    fn from_str(s: &str) -> Result<Self, Self::Err> {
        match s {
            "auto" => Ok(GsoMode::Auto),
            "off" => Ok(GsoMode::Off),
            _ => Err("`auto` or `off`"),
        }
    }
}

impl fmt::Display for GsoMode {
    fn fmt(&self, f: &mut fmt::Formatter<'_>) -> fmt::Result {
        f.write_str(match self {
            GsoMode::Auto => "auto",
            GsoMode::Off => "off",
        })
    }
}

/// One OSC destination.
#[derive(Debug, Clone, PartialEq)]
pub struct OscSinkConfig {
    /// Where to send (a renderer on this host is `127.0.0.1:<port>`).
    pub destination: SocketAddr,
    /// Encoding: prefix, maximum datagram, timetag, mode.
    pub packer: PackerConfig,
    /// How often the mesh description is repeated.
    pub description_interval: Duration,
    /// Where `sent_unix_ns` comes from: the system clock ([`ClockMode::Live`]), or the log's
    /// start plus `sent_ns` under a replay's fixed clock, so replayed OSC is byte-identical.
    pub clock: ClockMode,
    /// Send runs of datagrams with UDP GSO ([`GsoMode::Auto`], the default) or not.
    pub gso: GsoMode,
    /// Most datagrams per GSO send (default [`GSO_MAX_SEGMENTS`]). More than the kernel's
    /// `UDP_MAX_SEGMENTS` makes the kernel refuse long runs with `EINVAL` and the sink fall back
    /// to one send per datagram (the tests force the fallback that way).
    pub gso_max_segments: usize,
    /// Predict each frame to the renderer's "now" before encoding ([`Retimer`]); `None` (the
    /// default): send frames as solved.
    pub retime: Option<RetimeOptions>,
    /// `mesh` mode: deform the frame here, from its feature points through
    /// [`AvatarLayout::lbs`], straight into the datagrams' blobs instead of encoding
    /// [`SolvedFrame::vertices`], which is then not read (the bridge turns the solver's LBS
    /// off): the vertices are written once instead of written and copied. Needs `lbs` and `fp_neutral` in
    /// the layout and no retiming; the bytes are those of the solver's deformation encoded.
    /// Off by default.
    pub deform: bool,
}

impl OscSinkConfig {
    /// A destination with the default prefix, datagram size and timetag.
    pub fn new(destination: SocketAddr, mode: OscMode) -> Self {
        OscSinkConfig {
            destination,
            packer: PackerConfig {
                mode,
                ..PackerConfig::default()
            },
            description_interval: Duration::from_secs(2),
            clock: ClockMode::Live,
            gso: GsoMode::Auto,
            gso_max_segments: GSO_MAX_SEGMENTS,
            retime: None,
            deform: false,
        }
    }
}

/// What the renderer needs to know about the avatar, shared by all destinations.
#[derive(Debug, Clone, PartialEq, Default)]
pub struct AvatarLayout {
    /// Feature-point names (sanitised into OSC address parts for `fp` mode).
    pub feature_points: Vec<String>,
    /// Vertex count of the whole avatar mesh.
    pub vertex_count: u32,
    /// Indices of the mask vertices, in the order the solved frame carries them.
    pub mask: Vec<u32>,
    /// Rest (neutral) positions of the mask vertices, in mask order: what `mesh16`
    /// destinations send offsets from (and describe in `…/desc/rest`). Must be as long as
    /// `mask` for a `mesh16` destination; unused by the other modes.
    pub rest: Vec<glam::Vec3>,
    /// The avatar's feature points at rest, in `feature_points` order: a frame's displacement
    /// of point `i` is `points[i] − fp_neutral[i]`, what [`AvatarLayout::offsets`] blends.
    pub fp_neutral: Vec<glam::Vec3>,
    /// The avatar's deformation restricted to the mask vertices that move (at least one
    /// non-zero weight; `Lbs::offsets(&Lbs::moving())`). With it (and `fp_neutral`) a `mesh16`
    /// destination sends **only those vertices** and computes their offsets from the frame's
    /// feature points itself, fused with the quantisation — it reads no frame vertices, so the
    /// solver need not deform for it. `None`: every mask vertex, quantised from the frame's
    /// vertices.
    pub offsets: Option<Arc<MaskOffsets>>,
    /// The avatar's jaw hinge, when its jaw parts follow: `offsets` then blends
    /// [`JawHinge::fp_count`] displacements, the feature points' and the jaw cage's that
    /// [`JawHinge::drive_into`] completes from them each frame.
    pub jaw: Option<JawHinge>,
    /// The solver's deformer (its mask is `mask`), for `mesh` destinations that deform the
    /// frame themselves ([`OscSinkConfig::deform`]); it takes the displacements `jaw`
    /// completes, like `offsets`.
    pub lbs: Option<Arc<Lbs>>,
}

/// Set-up failures of an OSC sink.
#[derive(Debug)]
pub enum OscSinkError {
    /// The encoding configuration is invalid.
    Config(PackerError),
    /// A `mesh` destination that deforms ([`OscSinkConfig::deform`]) needs the layout's
    /// deformer over its mask, the feature points' rest positions and no retiming.
    Deform,
    /// A `mesh16` destination needs a rest position per mask vertex.
    Rest {
        /// Rest positions given.
        rest: usize,
        /// Mask vertices.
        mask: usize,
    },
    /// The socket could not be created or connected.
    Socket {
        /// The destination.
        destination: SocketAddr,
        /// The OS error.
        error: io::Error,
    },
}

impl fmt::Display for OscSinkError {
    fn fmt(&self, f: &mut fmt::Formatter<'_>) -> fmt::Result {
        match self {
            OscSinkError::Config(e) => write!(f, "{e}"),
            OscSinkError::Deform => write!(
                f,
                "a deforming mesh destination needs the avatar's deformer over its mask, the \
                 feature points' rest positions and no retiming"
            ),
            OscSinkError::Rest { rest, mask } => write!(
                f,
                "mesh16 needs the rest position of every mask vertex: got {rest} for {mask}"
            ),
            OscSinkError::Socket { destination, error } => {
                write!(f, "OSC destination {destination}: {error}")
            }
        }
    }
}

impl std::error::Error for OscSinkError {}

/// Counters of one sink, readable from any thread. Failures count datagrams (a refused GSO
/// send of 44 datagrams counts 44), so the figures compare across [`GsoMode`]s.
#[derive(Debug, Default)]
pub struct OscCounters {
    /// Datagrams sent.
    pub datagrams: AtomicU64,
    /// Send syscalls made (successful or not): one per datagram without GSO, one per run with.
    pub sends: AtomicU64,
    /// 1 once this destination stopped using GSO (the kernel lacks or refused it), else 0.
    pub gso_fallbacks: AtomicU64,
    /// Bytes sent.
    pub bytes: AtomicU64,
    /// Frames encoded.
    pub frames: AtomicU64,
    /// Sends refused (no listener: ICMP port unreachable).
    pub refused: AtomicU64,
    /// Sends dropped because the socket buffer was full.
    pub would_block: AtomicU64,
    /// Other send errors.
    pub other_errors: AtomicU64,
    /// Mesh descriptions sent.
    pub descriptions: AtomicU64,
    /// `mesh16`: coordinates clamped to ±32767 steps or sent as rest because not finite.
    pub saturated: AtomicU64,
    /// Frames sent predicted ahead (retiming on; the first frame and gaps are not).
    pub retimed: AtomicU64,
    /// `mesh16` frames whose offsets this sink blended from the feature points itself
    /// ([`AvatarLayout::offsets`], fused with the quantisation: the sinks on the solver thread).
    pub blended: AtomicU64,
    /// `mesh16` frames whose offsets came blended with the frame ([`SolvedFrame::offsets`]:
    /// the solver's, when the sinks run on an emitter thread); the sink only quantised them.
    pub preblended: AtomicU64,
    /// `mesh` frames this sink deformed itself, into the datagrams ([`OscSinkConfig::deform`]).
    pub deformed: AtomicU64,
    /// Nanoseconds spent in [`Sink::emit`] encoding and sending frames, summed (the mesh
    /// description it repeats now and then not included).
    pub emit_ns: AtomicU64,
    /// Of `emit_ns`, nanoseconds in the frames' send system calls, summed: the rest is
    /// encoding (and blending or deforming, where the sink does it).
    pub send_ns: AtomicU64,
}

/// A plain copy of [`OscCounters`].
#[derive(Debug, Clone, Copy, PartialEq, Eq, Default)]
pub struct OscStats {
    /// Datagrams sent.
    pub datagrams: u64,
    /// Send syscalls made.
    pub sends: u64,
    /// 1 once the destination stopped using GSO.
    pub gso_fallbacks: u64,
    /// Bytes sent.
    pub bytes: u64,
    /// Frames encoded.
    pub frames: u64,
    /// Sends refused.
    pub refused: u64,
    /// Sends dropped on a full socket buffer.
    pub would_block: u64,
    /// Other send errors.
    pub other_errors: u64,
    /// Mesh descriptions sent.
    pub descriptions: u64,
    /// `mesh16` coordinates clamped (or not finite).
    pub saturated: u64,
    /// Frames sent predicted ahead.
    pub retimed: u64,
    /// `mesh16` frames whose offsets the sink blended.
    pub blended: u64,
    /// `mesh16` frames whose offsets came blended with the frame.
    pub preblended: u64,
    /// `mesh` frames the sink deformed itself.
    pub deformed: u64,
    /// Nanoseconds in `emit`, summed.
    pub emit_ns: u64,
    /// Nanoseconds in send system calls during `emit`, summed.
    pub send_ns: u64,
}

impl OscCounters {
    /// Reads the counters.
    pub fn snapshot(&self) -> OscStats {
        let g = |c: &AtomicU64| c.load(Ordering::Relaxed);
        OscStats {
            datagrams: g(&self.datagrams),
            sends: g(&self.sends),
            gso_fallbacks: g(&self.gso_fallbacks),
            bytes: g(&self.bytes),
            frames: g(&self.frames),
            refused: g(&self.refused),
            would_block: g(&self.would_block),
            other_errors: g(&self.other_errors),
            descriptions: g(&self.descriptions),
            saturated: g(&self.saturated),
            retimed: g(&self.retimed),
            blended: g(&self.blended),
            preblended: g(&self.preblended),
            deformed: g(&self.deformed),
            emit_ns: g(&self.emit_ns),
            send_ns: g(&self.send_ns),
        }
    }
}

/// Sends solved frames to one OSC destination.
pub struct OscSink {
    sender: Sender,
    packer: FramePacker,
    layout: Arc<AvatarLayout>,
    interval_ns: u64,
    last_description_ns: Option<u64>,
    clock: ClockMode,
    /// Retiming: the predictor and the frame it predicts into (allocated at set-up).
    retime: Option<(Retimer, SolvedFrame)>,
    /// `mesh16` from the feature points ([`AvatarLayout::offsets`]): the avatar vertex ids sent
    /// (`…/desc/mask`), and the frame's displacements (allocated at set-up).
    fused: Option<Fused>,
    /// `mesh` deformed here ([`OscSinkConfig::deform`]).
    deform: Option<Deform>,
}

/// A `mesh` destination that deforms the frame into its datagrams.
struct Deform {
    lbs: Arc<Lbs>,
    displacements: Vec<glam::Vec3>,
}

/// A `mesh16` destination that computes its offsets from the feature points.
struct Fused {
    offsets: Arc<MaskOffsets>,
    mask: Vec<u32>,
    displacements: Vec<glam::Vec3>,
}

/// Failed datagrams of one frame: how many, and the first error's kind.
type Failed = (u32, Option<io::ErrorKind>);

/// The socket side of a sink: sends batches of datagrams, with GSO while it works.
struct Sender {
    socket: UdpSocket,
    destination: SocketAddr,
    counters: Arc<OscCounters>,
    /// `Some(most segments per send)` while GSO is in use.
    gso: Option<usize>,
}

/// Where a GSO run starting at datagram `i` ends (exclusive): consecutive datagrams as long as
/// datagram `i`, then at most one shorter one, at most `max_segments` datagrams and
/// [`GSO_MAX_BYTES`] bytes — the kernel's rules for one `UDP_SEGMENT` send.
pub fn gso_run_end(d: &Datagrams<'_>, i: usize, max_segments: usize) -> usize {
    let segment = d.len_of(i);
    let mut total = segment;
    let mut j = i + 1;
    while j < d.len() && j - i < max_segments {
        let len = d.len_of(j);
        if len > segment || total + len > GSO_MAX_BYTES {
            break;
        }
        total += len;
        j += 1;
        if len < segment {
            break;
        }
    }
    j.min(d.len()).max(i + 1)
}

impl Sender {
    fn count_failure(&self, kind: io::ErrorKind, datagrams: u32, failed: &mut Failed) {
        let c = match kind {
            io::ErrorKind::ConnectionRefused => &self.counters.refused,
            io::ErrorKind::WouldBlock => &self.counters.would_block,
            _ => &self.counters.other_errors,
        };
        c.fetch_add(u64::from(datagrams), Ordering::Relaxed);
        failed.0 += datagrams;
        failed.1.get_or_insert(kind);
    }

    fn count_sent(&self, datagrams: usize, bytes: usize) {
        let c = &self.counters;
        c.datagrams.fetch_add(datagrams as u64, Ordering::Relaxed);
        c.bytes.fetch_add(bytes as u64, Ordering::Relaxed);
    }

    /// Sends one datagram, counting the outcome; never blocks.
    fn send_one(&self, bytes: &[u8], failed: &mut Failed) {
        self.counters.sends.fetch_add(1, Ordering::Relaxed);
        match self.socket.send(bytes) {
            Ok(n) => self.count_sent(1, n),
            Err(e) => self.count_failure(e.kind(), 1, failed),
        }
    }

    /// Sends a batch: runs with GSO while it is in use, else one datagram per syscall.
    fn send_batch(&mut self, d: Datagrams<'_>, failed: &mut Failed) {
        let mut i = 0;
        while i < d.len() {
            let Some(max_segments) = self.gso else {
                (i..d.len()).for_each(|k| self.send_one(d.span(k..k + 1), failed));
                return;
            };
            let j = gso_run_end(&d, i, max_segments);
            if j - i == 1 {
                self.send_one(d.span(i..j), failed);
            } else {
                self.send_run(&d, i..j, failed);
            }
            i = j;
        }
    }

    /// One GSO send of datagrams `run` (at least two); on a refusal, falls back for good and
    /// sends them one by one.
    fn send_run(&mut self, d: &Datagrams<'_>, run: std::ops::Range<usize>, failed: &mut Failed) {
        let bytes = d.span(run.clone());
        let count = run.len() as u32;
        let segment = u16::try_from(d.len_of(run.start)).unwrap_or(u16::MAX);
        self.counters.sends.fetch_add(1, Ordering::Relaxed);
        match gso::send(&self.socket, bytes, segment) {
            Ok(n) => self.count_sent(run.len(), n),
            Err(e) if gso::refused(&e) => {
                self.fall_back(&e);
                run.for_each(|k| self.send_one(d.span(k..k + 1), failed));
            }
            Err(e) => self.count_failure(e.kind(), count, failed),
        }
    }

    /// Stops using GSO for good; logs once (a sink falls back at most once).
    fn fall_back(&mut self, error: &io::Error) {
        self.gso = None;
        self.counters.gso_fallbacks.fetch_add(1, Ordering::Relaxed);
        tracing::warn!(
            destination = %self.destination,
            %error,
            "UDP GSO not available for this OSC destination; sending one datagram per syscall"
        );
    }
}

/// Values of the `…/stats` message (docs/osc.md), in order: `received`, the buckets of
/// [`Counts::buckets`] (emitted, superseded, late, duplicate, stale, malformed, foreign,
/// awaiting model definitions, control, failed, withheld, in flight; they sum to `received`), the
/// malformed reasons of [`Counts::malformed_reasons`] (truncated, too large, corrupt,
/// unsupported, unusable, other), then the stream restarts (epochs).
pub const STATS_VALUES: usize = 1 + crate::pipeline::BUCKETS + MalformedReason::ALL.len() + 1;

/// The `…/stats` values of `c` (see [`STATS_VALUES`]).
pub fn stats_values(c: &Counts) -> [i64; STATS_VALUES] {
    let v = |n: u64| i64::try_from(n).unwrap_or(i64::MAX);
    let mut out = [0i64; STATS_VALUES];
    out[0] = v(c.received);
    let reasons = c.malformed_reasons();
    let rest = c
        .buckets()
        .into_iter()
        .chain(reasons)
        .map(|(_, n)| v(n))
        .chain([v(c.epochs)]);
    for (o, x) in out[1..].iter_mut().zip(rest) {
        *o = x;
    }
    out
}

/// One `sendmsg` of `bytes` that the kernel cuts into datagrams of `segment` bytes (the last
/// may be shorter) with UDP GSO, on a connected socket; `Unsupported` off Linux. For other
/// senders that must cost what the OSC sink costs (the bench's fan-out relay).
pub fn send_segments(socket: &UdpSocket, bytes: &[u8], segment: u16) -> io::Result<usize> {
    gso::send(socket, bytes, segment)
}

/// The OSC encoder's view of a solved frame (`sent_unix_ns`: the wall-clock send time, from
/// [`ClockMode::unix_ns`] — live or a replay's fixed clock).
pub fn frame_data(frame: &SolvedFrame, sent_unix_ns: u64) -> FrameData<'_> {
    FrameData {
        frame: frame.frame,
        model_generation: frame.model_generation,
        source_timestamp_s: frame.source_time.timestamp_s,
        mid_exposure_ticks: frame.source_time.mid_exposure_ticks,
        transmit_ticks: frame.source_time.transmit_ticks,
        tick_hz: frame.source_time.tick_hz,
        recv_ns: frame.recv_ns,
        parsed_ns: frame.parsed_ns,
        solved_ns: frame.solved_ns,
        deformed_ns: frame.deformed_ns,
        sent_ns: frame.sent_ns,
        sent_unix_ns,
        head_valid: frame.head.valid,
        rotation: frame.head.rotation,
        translation: frame.head.translation,
        points: &frame.points,
        confidence: &frame.confidence,
        vertices: &frame.vertices,
    }
}

impl OscSink {
    /// Validates the configuration, opens a non-blocking UDP socket on an ephemeral port of the
    /// matching address family and connects it to the destination (connecting is what makes
    /// the kernel report a missing listener back to us). With [`GsoMode::Auto`] it checks that
    /// the kernel knows `UDP_SEGMENT`; if not, the destination sends one datagram per syscall
    /// (counted in [`OscCounters::gso_fallbacks`], logged).
    pub fn new(config: OscSinkConfig, layout: Arc<AvatarLayout>) -> Result<OscSink, OscSinkError> {
        let names: Vec<&str> = layout.feature_points.iter().map(String::as_str).collect();
        let mut packer =
            FramePacker::new(config.packer.clone(), &names).map_err(OscSinkError::Config)?;
        let mut fused = None;
        if config.packer.mode == OscMode::Mesh16 {
            if layout.rest.len() != layout.mask.len() {
                return Err(OscSinkError::Rest {
                    rest: layout.rest.len(),
                    mask: layout.mask.len(),
                });
            }
            let fp = layout.feature_points.len();
            let blended = layout.jaw.as_ref().map_or(fp, |j| j.fp_count());
            let jaw_fits = layout.jaw.as_ref().is_none_or(|j| j.first() == fp);
            match &layout.offsets {
                Some(o) if o.fp_count() == blended && jaw_fits && layout.fp_neutral.len() == fp => {
                    // Only the vertices that move; their rest positions and avatar ids.
                    let rest: Vec<glam::Vec3> = o
                        .select()
                        .iter()
                        .map(|&j| layout.rest[j as usize])
                        .collect();
                    packer.set_rest(&rest, None).map_err(OscSinkError::Config)?;
                    fused = Some(Fused {
                        offsets: o.clone(),
                        mask: o
                            .select()
                            .iter()
                            .map(|&j| layout.mask[j as usize])
                            .collect(),
                        displacements: vec![glam::Vec3::ZERO; blended],
                    });
                }
                _ => packer
                    .set_rest(&layout.rest, None)
                    .map_err(OscSinkError::Config)?,
            }
        }
        let mut deform = None;
        if config.deform {
            let fp = layout.feature_points.len();
            let blended = layout.jaw.as_ref().map_or(fp, |j| j.fp_count());
            let jaw_fits = layout.jaw.as_ref().is_none_or(|j| j.first() == fp);
            match &layout.lbs {
                Some(lbs)
                    if config.packer.mode == OscMode::Mesh
                        && config.retime.is_none()
                        && lbs.mask() == &layout.mask[..]
                        && lbs.fp_count() == blended
                        && jaw_fits
                        && layout.fp_neutral.len() == fp =>
                {
                    deform = Some(Deform {
                        lbs: lbs.clone(),
                        displacements: vec![glam::Vec3::ZERO; blended],
                    });
                }
                _ => return Err(OscSinkError::Deform),
            }
        }
        let sock_err = |error| OscSinkError::Socket {
            destination: config.destination,
            error,
        };
        let local: SocketAddr = if config.destination.is_ipv4() {
            ([0, 0, 0, 0], 0).into()
        } else {
            (std::net::Ipv6Addr::UNSPECIFIED, 0).into()
        };
        let socket = UdpSocket::bind(local).map_err(sock_err)?;
        socket.connect(config.destination).map_err(sock_err)?;
        socket.set_nonblocking(true).map_err(sock_err)?;
        let mut sender = Sender {
            socket,
            destination: config.destination,
            counters: Arc::new(OscCounters::default()),
            gso: None,
        };
        if config.gso == GsoMode::Auto && config.gso_max_segments > 1 {
            match gso::supported(&sender.socket) {
                Ok(()) => sender.gso = Some(config.gso_max_segments),
                Err(e) => sender.fall_back(&e),
            }
        }
        let retime = config.retime.map(|o| {
            let points = layout.feature_points.len();
            // A fused mesh16 destination deforms the predicted feature points instead.
            let vertices = match config.packer.mode {
                OscMode::Mesh16 if fused.is_some() => 0,
                OscMode::Mesh | OscMode::Mesh16 => layout.mask.len(),
                OscMode::Points | OscMode::FeaturePoints => 0,
            };
            (
                Retimer::new(points, vertices, o),
                SolvedFrame::new(SolvedLayout { points, vertices }),
            )
        });
        Ok(OscSink {
            retime,
            sender,
            packer,
            layout,
            interval_ns: u64::try_from(config.description_interval.as_nanos()).unwrap_or(u64::MAX),
            last_description_ns: None,
            clock: config.clock,
            fused,
            deform,
        })
    }

    /// The sink's counters (clone the `Arc` before moving the sink into the pipeline).
    pub fn counters(&self) -> Arc<OscCounters> {
        self.sender.counters.clone()
    }

    /// The local address the sink sends from.
    pub fn local_addr(&self) -> io::Result<SocketAddr> {
        self.sender.socket.local_addr()
    }

    /// Whether the sink currently sends runs of datagrams with UDP GSO.
    pub fn gso_active(&self) -> bool {
        self.sender.gso.is_some()
    }

    /// Sends the mesh description now.
    pub fn send_description(&mut self) -> Result<(), SinkError> {
        let mut failed = (0u32, None);
        let sender = &mut self.sender;
        let d = Description {
            vertex_count: self.layout.vertex_count,
            mask: self.fused.as_ref().map_or(&self.layout.mask, |f| &f.mask),
        };
        let r = self
            .packer
            .pack_description_batches(&d, &mut |b| sender.send_batch(b, &mut failed));
        sender.counters.descriptions.fetch_add(1, Ordering::Relaxed);
        finish(r, failed)
    }
}

/// The solver's displacements recomputed from a frame's feature points (`points − fp_neutral`:
/// the same bits, as the solver derives its own from the points) and the jaw cage completed
/// from them: what [`AvatarLayout::offsets`] and [`AvatarLayout::lbs`] blend.
fn displacements_into(d: &mut [glam::Vec3], points: &[glam::Vec3], layout: &AvatarLayout) {
    for ((d, p), n) in d.iter_mut().zip(points).zip(&layout.fp_neutral) {
        *d = *p - *n;
    }
    if let Some(j) = &layout.jaw {
        // Lengths were matched at set-up, so this cannot fail.
        let _ = j.drive_into(d);
    }
}

fn finish(r: Result<u32, OscError>, failed: (u32, Option<io::ErrorKind>)) -> Result<(), SinkError> {
    match (r, failed) {
        (Err(_), (n, _)) => Err(SinkError {
            kind: io::ErrorKind::InvalidData,
            failures: n + 1,
        }),
        (Ok(_), (0, _)) => Ok(()),
        (Ok(_), (n, kind)) => Err(SinkError {
            kind: kind.unwrap_or(io::ErrorKind::Other),
            failures: n,
        }),
    }
}

impl Sink for OscSink {
    fn stats(&mut self, counts: &Counts) -> Result<(), SinkError> {
        let values = stats_values(counts);
        let mut failed = (0u32, None);
        let sender = &mut self.sender;
        let r = self
            .packer
            .pack_stats(&values, &mut |b| sender.send_batch(b, &mut failed));
        finish(r, failed)
    }

    fn emit(&mut self, frame: &SolvedFrame) -> Result<(), SinkError> {
        let due = match self.last_description_ns {
            None => true,
            Some(t) => frame.sent_ns.saturating_sub(t) >= self.interval_ns,
        };
        let mut desc = Ok(());
        if due {
            self.last_description_ns = Some(frame.sent_ns);
            desc = self.send_description();
        }
        let unix = self.clock.unix_ns(frame.sent_ns);
        let mut data = frame_data(frame, unix);
        // The solver's offsets are those of `frame.points`: not of a prediction.
        let mut preblended = Some(&frame.offsets[..]);
        if let Some((retimer, predicted)) = &mut self.retime {
            if let Some(r) = retimer.predict_into(frame, predicted) {
                if r.predicted {
                    self.sender.counters.retimed.fetch_add(1, Ordering::Relaxed);
                }
                preblended = None;
                data = frame_data(predicted, unix);
                if predicted.vertices.is_empty() {
                    // Points-only destinations: the vertex count as without retiming.
                    data.vertices = &frame.vertices;
                }
            }
        }
        let t0 = crate::pipeline::clock::now_ns();
        let counters = &*self.sender.counters;
        // Which path this frame takes, counted before the sends borrow the sender.
        let preblended = match &self.fused {
            Some(fused) if self.deform.is_none() => {
                // Blended by the solver (12 coordinates a block of four vertices), or here.
                let blocks = fused.offsets.len().div_ceil(4);
                let preblended = preblended.filter(|o| o.len() == 12 * blocks);
                match preblended {
                    Some(_) => counters.preblended.fetch_add(1, Ordering::Relaxed),
                    None => counters.blended.fetch_add(1, Ordering::Relaxed),
                };
                preblended
            }
            _ => None,
        };
        if self.deform.is_some() {
            counters.deformed.fetch_add(1, Ordering::Relaxed);
        }
        let mut send_ns = 0u64;
        let mut failed = (0u32, None);
        let sender = &mut self.sender;
        let mut send = |b: Datagrams<'_>| {
            let t = crate::pipeline::clock::now_ns();
            sender.send_batch(b, &mut failed);
            send_ns += crate::pipeline::clock::now_ns().saturating_sub(t);
        };
        let r = match (&mut self.fused, &mut self.deform) {
            (_, Some(deform)) => {
                // The solver's displacements, then each chunk deformed into its datagram.
                displacements_into(&mut deform.displacements, data.points, &self.layout);
                let (lbs, packer) = (&deform.lbs, &mut self.packer);
                let n = lbs.mask().len();
                let r = lbs.with_frame(&deform.displacements, |blend| {
                    let mut fill = |at: usize, blob: &mut [u8]| blend.write_le(at, blob);
                    packer.pack_frame_mesh_with(&data, n, &mut fill, &mut send)
                });
                // Lengths were matched at set-up, so `with_frame` cannot fail.
                r.unwrap_or(Err(OscError::RestMismatch {
                    rest: n,
                    vertices: deform.displacements.len(),
                }))
            }
            (Some(fused), None) => {
                if preblended.is_none() {
                    displacements_into(&mut fused.displacements, data.points, &self.layout);
                }
                let (offsets, displacements) = (&fused.offsets, &fused.displacements);
                let mut fill = |buf: &mut [u8], inv: f32| {
                    let mut saturated = 0u32;
                    let mut block = |b: usize, xyz: &[f32; 12]| {
                        let at = (24 * b).min(buf.len());
                        let end = (at + 24).min(buf.len());
                        saturated += quantize_block(xyz, inv, &mut buf[at..end]);
                    };
                    match preblended {
                        Some(o) => {
                            for (b, xyz) in o.chunks_exact(12).enumerate() {
                                if let Ok(xyz) = xyz.try_into() {
                                    block(b, xyz);
                                }
                            }
                        }
                        // In batches, so the quantisation runs in a loop of its own (session
                        // 9: 72 → 61 µs a frame for ICT). Lengths were matched at set-up, so
                        // this cannot fail.
                        None => {
                            let _ = offsets.for_each_batch(displacements, |first, blocks| {
                                for (k, xyz) in blocks.iter().enumerate() {
                                    block(first + k, xyz);
                                }
                            });
                        }
                    }
                    saturated
                };
                self.packer.pack_frame16_with(&data, &mut fill, &mut send)
            }
            (None, None) => self.packer.pack_frame_batches(&data, &mut send),
        };
        let counters = &*self.sender.counters;
        counters.frames.fetch_add(1, Ordering::Relaxed);
        if self.packer.config().mode == OscMode::Mesh16 {
            let n = self.packer.last_saturated();
            counters
                .saturated
                .fetch_add(u64::from(n), Ordering::Relaxed);
        }
        let emit_ns = crate::pipeline::clock::now_ns().saturating_sub(t0);
        counters.emit_ns.fetch_add(emit_ns, Ordering::Relaxed);
        counters.send_ns.fetch_add(send_ns, Ordering::Relaxed);
        let sent = finish(r, failed);
        match (desc, sent) {
            (Ok(()), s) => s,
            (Err(d), Ok(())) => Err(d),
            (Err(d), Err(s)) => Err(SinkError {
                kind: s.kind,
                failures: d.failures + s.failures,
            }),
        }
    }
}

#[cfg(test)]
mod tests {
    use super::*;
    use glam::Vec3;

    /// The runs of an ICT-sized mesh frame follow the kernel's rules and cover every datagram.
    #[test]
    fn runs_follow_the_kernel_rules() {
        let names: Vec<String> = (0..33).map(|i| format!("fp{i}")).collect();
        let names: Vec<&str> = names.iter().map(String::as_str).collect();
        let points = vec![Vec3::ONE; 33];
        for (vertices, max) in [
            (9_409usize, 1472usize),
            (20_000, 1472),
            (3_000, 600),
            (0, 1472),
        ] {
            let verts = vec![Vec3::ZERO; vertices];
            let cfg = PackerConfig {
                max_datagram: max,
                ..PackerConfig::default()
            };
            let mut p = FramePacker::new(cfg, &names).unwrap();
            let f = FrameData {
                frame: 1,
                head_valid: true,
                ..FrameData::blank(&points, &verts)
            };
            let mut runs = Vec::new();
            let mut total = 0;
            p.pack_frame_batches(&f, &mut |d| {
                total += d.len();
                let mut i = 0;
                while i < d.len() {
                    let j = gso_run_end(&d, i, GSO_MAX_SEGMENTS);
                    assert!(j > i && j <= d.len());
                    let seg = d.len_of(i);
                    let lens: Vec<usize> = (i..j).map(|k| d.len_of(k)).collect();
                    assert!(lens[..lens.len() - 1].iter().all(|&l| l == seg), "{lens:?}");
                    assert!(lens[lens.len() - 1] <= seg);
                    assert!(lens.len() <= GSO_MAX_SEGMENTS);
                    assert!(d.span(i..j).len() <= GSO_MAX_BYTES);
                    assert_eq!(d.span(i..j).len(), lens.iter().sum::<usize>());
                    runs.push(j - i);
                    i = j;
                }
            })
            .unwrap();
            assert_eq!(runs.iter().sum::<usize>(), total);
            if vertices == 9_409 && max == 1472 {
                assert_eq!(
                    runs,
                    [1, 44, 36],
                    "ICT frame without P/confidence: 81 datagrams in 3 runs (82 with it)"
                );
                assert_eq!(p.full_chunk_datagram(), 1468);
            }
        }
    }
}

/// UDP GSO on Linux: the `UDP_SEGMENT` control message, the send and the set-up probe.
#[cfg(target_os = "linux")]
mod gso {
    use std::io::{self, IoSlice};
    use std::mem::size_of;
    use std::net::UdpSocket;

    use nix::libc;
    use nix::sys::socket::{getsockopt, sockopt::UdpGsoSegment};
    use socket2::{MsgHdr, SockRef};

    /// Control messages are aligned to `size_t` (glibc's and the kernel's `CMSG_ALIGN`).
    const fn cmsg_align(n: usize) -> usize {
        (n + size_of::<usize>() - 1) & !(size_of::<usize>() - 1)
    }

    /// `sizeof(struct cmsghdr)` on Linux: `size_t cmsg_len; int cmsg_level; int cmsg_type;`
    /// (musl spells `cmsg_len` as a `socklen_t` plus padding: the same bytes on 64-bit
    /// little-endian, the padding zero).
    const HEADER: usize = size_of::<usize>() + 2 * size_of::<i32>();
    /// `CMSG_LEN(sizeof(uint16_t))`: header plus the segment size (18 bytes on 64-bit).
    const LEN: usize = cmsg_align(HEADER) + size_of::<u16>();
    /// `CMSG_SPACE(sizeof(uint16_t))`: what `msg_controllen` must say (24 bytes on 64-bit).
    pub const SEGMENT_CMSG_SPACE: usize = cmsg_align(HEADER) + cmsg_align(size_of::<u16>());

    /// The `UDP_SEGMENT` control message, encoded by hand so no `unsafe` and no allocation is
    /// needed (nix's `sendmsg` allocates its control buffer per call): native-endian
    /// `cmsg_len = CMSG_LEN(2)` (`size_t`), `cmsg_level = SOL_UDP` (17), `cmsg_type =
    /// UDP_SEGMENT` (103) (`int`s), then the segment size as a native-endian `u16` at
    /// `CMSG_DATA` (offset `CMSG_ALIGN(sizeof(cmsghdr))`), zero padding to
    /// [`SEGMENT_CMSG_SPACE`]. The kernel copies the control buffer before parsing it, so the
    /// array's alignment does not matter.
    pub fn segment_cmsg(segment: u16) -> [u8; SEGMENT_CMSG_SPACE] {
        let mut c = [0u8; SEGMENT_CMSG_SPACE];
        let w = size_of::<usize>();
        c[..w].copy_from_slice(&LEN.to_ne_bytes());
        c[w..w + 4].copy_from_slice(&libc::SOL_UDP.to_ne_bytes());
        c[w + 4..w + 8].copy_from_slice(&libc::UDP_SEGMENT.to_ne_bytes());
        let data = cmsg_align(HEADER);
        c[data..data + 2].copy_from_slice(&segment.to_ne_bytes());
        c
    }

    /// One `sendmsg` of `bytes` cut by the kernel into datagrams of `segment` bytes (the last
    /// may be shorter), on a connected socket.
    pub fn send(socket: &UdpSocket, bytes: &[u8], segment: u16) -> io::Result<usize> {
        let control = segment_cmsg(segment);
        let iov = [IoSlice::new(bytes)];
        let msg = MsgHdr::new().with_buffers(&iov).with_control(&control);
        SockRef::from(socket).sendmsg(&msg, 0)
    }

    /// Whether the kernel knows `UDP_SEGMENT` (4.18+). Older kernels answer `ENOPROTOOPT` —
    /// and would silently ignore the control message, sending one oversized datagram.
    pub fn supported(socket: &UdpSocket) -> io::Result<()> {
        getsockopt(socket, UdpGsoSegment)
            .map(|_| ())
            .map_err(io::Error::from)
    }

    /// The errors with which the kernel refuses GSO itself rather than the send: `EINVAL`
    /// (too many segments, `SO_NO_CHECK`, bad control message), `EIO` (device without checksum
    /// offload, UDP-Lite, IPsec), `EMSGSIZE` (segment larger than the path MTU),
    /// `ENOPROTOOPT` / `EOPNOTSUPP`.
    pub fn refused(e: &io::Error) -> bool {
        matches!(
            e.raw_os_error(),
            Some(libc::EINVAL | libc::EIO | libc::EMSGSIZE | libc::ENOPROTOOPT | libc::EOPNOTSUPP)
        )
    }

    #[cfg(test)]
    mod tests {
        use super::*;

        #[test]
        fn cmsg_layout_matches_the_c_struct() {
            assert_eq!(HEADER, size_of::<libc::cmsghdr>());
            assert_eq!(std::mem::offset_of!(libc::cmsghdr, cmsg_len), 0);
            assert_eq!(
                std::mem::offset_of!(libc::cmsghdr, cmsg_level),
                size_of::<usize>()
            );
            assert_eq!(
                std::mem::offset_of!(libc::cmsghdr, cmsg_type),
                size_of::<usize>() + 4
            );
            assert_eq!((libc::SOL_UDP, libc::UDP_SEGMENT), (17, 103));
            if size_of::<usize>() == 8 {
                assert_eq!((LEN, SEGMENT_CMSG_SPACE), (18, 24));
                let c = segment_cmsg(1468);
                let mut want = [0u8; 24];
                want[..8].copy_from_slice(&18u64.to_ne_bytes());
                want[8..12].copy_from_slice(&17i32.to_ne_bytes());
                want[12..16].copy_from_slice(&103i32.to_ne_bytes());
                want[16..18].copy_from_slice(&1468u16.to_ne_bytes());
                assert_eq!(c, want);
            }
        }

        #[test]
        fn the_kernel_splits_one_send_into_segments() {
            let rx = UdpSocket::bind("127.0.0.1:0").unwrap();
            rx.set_read_timeout(Some(std::time::Duration::from_secs(2)))
                .unwrap();
            let tx = UdpSocket::bind("127.0.0.1:0").unwrap();
            tx.connect(rx.local_addr().unwrap()).unwrap();
            supported(&tx).expect("this kernel has UDP_SEGMENT");
            let bytes: Vec<u8> = (0..1000u32).map(|i| i as u8).collect();
            assert_eq!(send(&tx, &bytes, 300).unwrap(), 1000);
            let mut buf = [0u8; 2048];
            for (k, want) in bytes.chunks(300).enumerate() {
                let n = rx.recv(&mut buf).unwrap();
                assert_eq!(&buf[..n], want, "segment {k}");
            }
            // More segments than the kernel allows (UDP_MAX_SEGMENTS is 64 or 128): refused.
            let many = vec![0u8; 200 * 10];
            let e = send(&tx, &many, 10).unwrap_err();
            assert!(refused(&e), "{e:?}");
        }
    }
}

/// Without Linux's `UDP_SEGMENT`, every destination sends one datagram per syscall.
#[cfg(not(target_os = "linux"))]
mod gso {
    use std::io;
    use std::net::UdpSocket;

    pub fn send(_: &UdpSocket, _: &[u8], _: u16) -> io::Result<usize> {
        Err(io::ErrorKind::Unsupported.into())
    }

    pub fn supported(_: &UdpSocket) -> io::Result<()> {
        Err(io::Error::new(
            io::ErrorKind::Unsupported,
            "UDP GSO is Linux-only",
        ))
    }

    pub fn refused(_: &io::Error) -> bool {
        true
    }
}
