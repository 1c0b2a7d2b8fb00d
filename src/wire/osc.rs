//! OSC 1.0 encoding into caller buffers, and facebridge's frame schema (docs/osc.md) on top.
//!
//! # Why our own encoder
//!
//! rosc 0.11's `encoder::encode_into` writes into a reusable output, but its input is an
//! `OscPacket` whose messages own a `String` address, a `Vec` of arguments and `Vec<u8>` blobs:
//! building one per frame allocates, and keeping prebuilt ones and copying a 26k-vertex mesh into
//! their blob `Vec`s every frame doubles the memory traffic. OSC 1.0 is small (big-endian
//! int32/float32/int64/float64/timetag, NUL-terminated strings and size-prefixed blobs, all padded
//! to 4 bytes; bundles of size-prefixed elements), so [`encode_message`] writes straight from
//! borrowed arguments into `&mut [u8]` and allocates nothing; the tests decode every message with
//! rosc's decoder and compare field by field, and `tests/osc_*.rs` count allocations.
//!
//! Blobs carrying geometry hold **little-endian** f32 / u32 values (the byte order of every
//! renderer's host CPU, so a receiver can reinterpret the blob in place); all OSC framing stays
//! big-endian as the spec requires.
//!
//! # The frame schema
//!
//! [`FramePacker`] turns one solved frame into OSC bundles, each no larger than the configured
//! maximum datagram, greedily packing messages; a mesh is split into `…/mesh` chunks that each
//! carry their frame number and vertex offset, followed by `…/mesh/end`. The address schema is
//! documented (and kept stable) in `docs/osc.md`.
//!
//! The datagrams are written back to back into one batch buffer and handed out as
//! [`Datagrams`] batches ([`FramePacker::pack_frame_batches`]): the OSC sink sends each run of
//! equal-sized datagrams in one UDP GSO syscall straight from that buffer (`src/io/osc.rs`).
//! The bytes of every datagram are the same whichever way they are sent.
//!
//! A frame's bulk is its `…/mesh` (`…/mesh16`) chunks, ~140 of them for ICT: they are written by
//! [`Bundler::push_chunk`] from the address and type tags encoded once at set-up
//! ([`chunk_prefix`]), with the blob written in place — by [`FramePacker::pack_frame_mesh_with`]'s
//! caller, which deforms the vertices straight into it, or copied from the frame — the same
//! bytes [`Bundler::push`] writes (`tests/osc_mesh_deform.rs`).

use std::fmt;

use glam::{Quat, Vec3};

/// Bundle timetag meaning "immediately" (OSC 1.0: 63 zero bits followed by a one).
pub const IMMEDIATELY: u64 = 1;
/// Bytes of a bundle header: `#bundle\0` and the 8-byte timetag.
pub const BUNDLE_HEADER_LEN: usize = 16;
/// Bytes of a bundle element's size prefix.
pub const ELEMENT_PREFIX_LEN: usize = 4;
/// Largest UDP payload over IPv4.
pub const MAX_UDP_PAYLOAD: usize = 65_507;

/// Encoding failures. `Copy`, each saying what did not fit or was invalid.
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
pub enum OscError {
    /// The output buffer is too small: `need` bytes, `have` available.
    BufferTooSmall {
        /// Bytes required.
        need: usize,
        /// Bytes available.
        have: usize,
    },
    /// An address must start with `/` and contain only printable ASCII other than space and the
    /// pattern characters `#*,?[]{}`; `at` is the offending byte's index.
    BadAddress {
        /// Byte index in the address.
        at: usize,
    },
    /// A string argument contains a NUL or non-ASCII byte at `at`.
    BadString {
        /// Byte index in the string.
        at: usize,
    },
    /// A blob longer than `i32::MAX` bytes.
    BlobTooLong,
    /// A single message of `len` bytes cannot fit a datagram of `max` bytes even alone.
    MessageTooLarge {
        /// Encoded message length including its bundle framing.
        len: usize,
        /// The configured maximum datagram size.
        max: usize,
    },
    /// `mesh16` mode: the frame's vertex count differs from the rest mesh the packer was set
    /// up with ([`FramePacker::set_rest`]).
    RestMismatch {
        /// Rest vertices the packer holds.
        rest: usize,
        /// Vertices of the frame.
        vertices: usize,
    },
}

impl fmt::Display for OscError {
    fn fmt(&self, f: &mut fmt::Formatter<'_>) -> fmt::Result {
        match self {
            OscError::BufferTooSmall { need, have } => {
                write!(f, "OSC buffer too small: need {need} bytes, have {have}")
            }
            OscError::BadAddress { at } => write!(f, "invalid OSC address character at byte {at}"),
            OscError::BadString { at } => write!(f, "invalid OSC string byte at {at}"),
            OscError::BlobTooLong => write!(f, "OSC blob longer than 2^31-1 bytes"),
            OscError::MessageTooLarge { len, max } => write!(
                f,
                "OSC message of {len} bytes does not fit a {max}-byte datagram"
            ),
            OscError::RestMismatch { rest, vertices } => write!(
                f,
                "mesh16: frame has {vertices} vertices, the rest mesh {rest}"
            ),
        }
    }
}

impl std::error::Error for OscError {}

/// One OSC argument, borrowed.
#[derive(Debug, Clone, Copy, PartialEq)]
pub enum Arg<'a> {
    /// `i`: int32.
    Int(i32),
    /// `f`: float32.
    Float(f32),
    /// `h`: int64.
    Long(i64),
    /// `d`: float64.
    Double(f64),
    /// `t`: NTP timetag.
    Time(u64),
    /// `s`: ASCII string.
    Str(&'a str),
    /// `b`: raw bytes.
    Blob(&'a [u8]),
    /// `b`: points as consecutive little-endian f32 x, y, z (12 bytes per point).
    Vec3Blob(&'a [Vec3]),
    /// `b`: little-endian u32 values (4 bytes each).
    U32Blob(&'a [u32]),
    /// `b`: little-endian f32 values (4 bytes each).
    F32Blob(&'a [f32]),
}

/// `n` rounded up to a multiple of 4.
pub const fn pad4(n: usize) -> usize {
    (n + 3) & !3
}

fn string_len(s: &str) -> usize {
    pad4(s.len() + 1)
}

impl Arg<'_> {
    fn tag(&self) -> u8 {
        match self {
            Arg::Int(_) => b'i',
            Arg::Float(_) => b'f',
            Arg::Long(_) => b'h',
            Arg::Double(_) => b'd',
            Arg::Time(_) => b't',
            Arg::Str(_) => b's',
            Arg::Blob(_) | Arg::Vec3Blob(_) | Arg::U32Blob(_) | Arg::F32Blob(_) => b'b',
        }
    }

    fn blob_len(&self) -> Option<usize> {
        match self {
            Arg::Blob(b) => Some(b.len()),
            Arg::Vec3Blob(p) => Some(p.len() * 12),
            Arg::U32Blob(v) => Some(v.len() * 4),
            Arg::F32Blob(v) => Some(v.len() * 4),
            _ => None,
        }
    }

    /// Encoded size of the argument's data (without its type tag).
    pub fn encoded_len(&self) -> usize {
        match self {
            Arg::Int(_) | Arg::Float(_) => 4,
            Arg::Long(_) | Arg::Double(_) | Arg::Time(_) => 8,
            Arg::Str(s) => string_len(s),
            _ => 4 + pad4(self.blob_len().unwrap_or(0)),
        }
    }
}

/// Encoded size of a message with this address and these arguments.
pub fn message_len(addr: &str, args: &[Arg<'_>]) -> usize {
    string_len(addr) + pad4(args.len() + 2) + args.iter().map(Arg::encoded_len).sum::<usize>()
}

fn check_address(addr: &str) -> Result<(), OscError> {
    let bytes = addr.as_bytes();
    if bytes.first() != Some(&b'/') {
        return Err(OscError::BadAddress { at: 0 });
    }
    for (at, &b) in bytes.iter().enumerate() {
        let ok = b.is_ascii_graphic() && !b"#*,?[]{}".contains(&b);
        if !ok {
            return Err(OscError::BadAddress { at });
        }
    }
    Ok(())
}

/// Checks that `s` is usable as an OSC address (see [`OscError::BadAddress`]).
pub fn validate_address(addr: &str) -> Result<(), OscError> {
    check_address(addr)
}

/// A cursor over the output buffer; every write is bounds-checked up front by the caller.
struct Out<'b> {
    buf: &'b mut [u8],
    pos: usize,
}

impl Out<'_> {
    fn bytes(&mut self, b: &[u8]) {
        self.buf[self.pos..self.pos + b.len()].copy_from_slice(b);
        self.pos += b.len();
    }
    fn zeros(&mut self, n: usize) {
        self.buf[self.pos..self.pos + n].fill(0);
        self.pos += n;
    }
    fn padded_str(&mut self, s: &[u8]) {
        self.bytes(s);
        self.zeros(pad4(s.len() + 1) - s.len());
    }
}

/// Encodes one OSC message at the start of `buf`; returns its length.
pub fn encode_message(buf: &mut [u8], addr: &str, args: &[Arg<'_>]) -> Result<usize, OscError> {
    check_address(addr)?;
    for a in args {
        match a {
            Arg::Str(s) => {
                if let Some(at) = s.bytes().position(|b| b == 0 || !b.is_ascii()) {
                    return Err(OscError::BadString { at });
                }
            }
            _ => {
                if a.blob_len().is_some_and(|n| n > i32::MAX as usize) {
                    return Err(OscError::BlobTooLong);
                }
            }
        }
    }
    let need = message_len(addr, args);
    if need > buf.len() {
        return Err(OscError::BufferTooSmall {
            need,
            have: buf.len(),
        });
    }
    let mut o = Out { buf, pos: 0 };
    o.padded_str(addr.as_bytes());
    // Type tag string: ',' + one tag per argument, NUL, padding.
    o.bytes(b",");
    for a in args {
        o.bytes(&[a.tag()]);
    }
    o.zeros(pad4(args.len() + 2) - (args.len() + 1));
    for a in args {
        match *a {
            Arg::Int(v) => o.bytes(&v.to_be_bytes()),
            Arg::Float(v) => o.bytes(&v.to_be_bytes()),
            Arg::Long(v) => o.bytes(&v.to_be_bytes()),
            Arg::Double(v) => o.bytes(&v.to_be_bytes()),
            Arg::Time(v) => o.bytes(&v.to_be_bytes()),
            Arg::Str(s) => o.padded_str(s.as_bytes()),
            Arg::Blob(b) => {
                o.bytes(&(b.len() as u32).to_be_bytes());
                o.bytes(b);
                o.zeros(pad4(b.len()) - b.len());
            }
            Arg::Vec3Blob(p) => {
                o.bytes(&((p.len() * 12) as u32).to_be_bytes());
                // One bounds check for the blob, then 12 bytes a point (a mesh frame's bulk).
                let blob = &mut o.buf[o.pos..o.pos + 12 * p.len()];
                for (b, v) in blob.chunks_exact_mut(12).zip(p) {
                    let (x, y, z) = (v.x.to_le_bytes(), v.y.to_le_bytes(), v.z.to_le_bytes());
                    b[0..4].copy_from_slice(&x);
                    b[4..8].copy_from_slice(&y);
                    b[8..12].copy_from_slice(&z);
                }
                o.pos += 12 * p.len();
            }
            Arg::U32Blob(v) => {
                o.bytes(&((v.len() * 4) as u32).to_be_bytes());
                for x in v {
                    o.bytes(&x.to_le_bytes());
                }
            }
            Arg::F32Blob(v) => {
                o.bytes(&((v.len() * 4) as u32).to_be_bytes());
                for x in v {
                    o.bytes(&x.to_le_bytes());
                }
            }
        }
    }
    debug_assert_eq!(o.pos, need);
    Ok(need)
}

/// Bytes of back-to-back datagrams a [`FramePacker`] collects before handing them out as one
/// [`Datagrams`] batch. 256 KiB holds a whole ICT mesh frame (9,409 mask vertices ≈ 115 kB in
/// 1472-byte datagrams), so the sink can cut it into the fewest UDP GSO sends.
pub const BATCH_BYTES: usize = 256 * 1024;

/// Smallest datagram a [`Bundler`] can produce: bundle header, element prefix and the smallest
/// message (a 4-byte address and a 4-byte empty type tag string). Bounds how many datagrams fit
/// a batch, so their end offsets can be preallocated.
const MIN_DATAGRAM: usize = BUNDLE_HEADER_LEN + ELEMENT_PREFIX_LEN + 8;

/// Datagrams written back to back into one buffer, in send order: what a [`Bundler`] hands to
/// its output. Back to back matters for UDP GSO: a run of equal-sized datagrams is one
/// contiguous slice ([`Datagrams::span`]) the kernel can split again, without a copy.
#[derive(Debug, Clone, Copy)]
pub struct Datagrams<'a> {
    bytes: &'a [u8],
    /// End offset of each datagram in `bytes` (strictly increasing, the last is `bytes.len()`).
    ends: &'a [usize],
}

impl<'a> Datagrams<'a> {
    /// Number of datagrams.
    pub fn len(&self) -> usize {
        self.ends.len()
    }

    /// `true` without datagrams.
    pub fn is_empty(&self) -> bool {
        self.ends.is_empty()
    }

    fn start(&self, i: usize) -> usize {
        if i == 0 {
            0
        } else {
            self.ends[i - 1]
        }
    }

    /// Datagram `i`.
    pub fn get(&self, i: usize) -> Option<&'a [u8]> {
        let end = *self.ends.get(i)?;
        Some(&self.bytes[self.start(i)..end])
    }

    /// Length of datagram `i` (0 past the end).
    pub fn len_of(&self, i: usize) -> usize {
        self.ends.get(i).map_or(0, |&end| end - self.start(i))
    }

    /// Datagrams `range` as one contiguous slice (empty if the range is empty or out of bounds).
    pub fn span(&self, range: std::ops::Range<usize>) -> &'a [u8] {
        if range.start >= range.end || range.end > self.ends.len() {
            return &[];
        }
        &self.bytes[self.start(range.start)..self.ends[range.end - 1]]
    }

    /// The datagrams in order.
    pub fn iter(&self) -> impl Iterator<Item = &'a [u8]> + 'a {
        let d = *self;
        (0..d.len()).filter_map(move |i| d.get(i))
    }
}

/// Writes OSC bundles of at most `max` bytes back to back into a borrowed buffer, starting the
/// next bundle when a message does not fit the current one, and hands the finished bundles to
/// `out` as a [`Datagrams`] batch whenever the buffer is full and at [`Bundler::finish`].
pub struct Bundler<'b, 'o> {
    buf: &'b mut [u8],
    ends: &'b mut Vec<usize>,
    max: usize,
    /// Offset of the bundle being written.
    start: usize,
    /// Bytes of the bundle being written (0: none started).
    len: usize,
    timetag: u64,
    out: &'o mut dyn FnMut(Datagrams<'_>),
    datagrams: u32,
}

impl<'b, 'o> Bundler<'b, 'o> {
    /// A bundler over `buf`, producing bundles of at most `min(max, buf.len())` bytes. `ends`
    /// collects the datagrams' end offsets; it is cleared first and never grows past its
    /// capacity (a batch is handed out instead), so reserve `buf.len() / 28 + 1` entries to
    /// allocate nothing here.
    pub fn new(
        buf: &'b mut [u8],
        ends: &'b mut Vec<usize>,
        max: usize,
        timetag: u64,
        out: &'o mut dyn FnMut(Datagrams<'_>),
    ) -> Self {
        let max = max.min(buf.len());
        ends.clear();
        if ends.capacity() == 0 {
            ends.reserve(1);
        }
        Bundler {
            buf,
            ends,
            max,
            start: 0,
            len: 0,
            timetag,
            out,
            datagrams: 0,
        }
    }

    /// Starts a bundle if none is being written, handing out the batch first when the buffer
    /// has no room for another.
    fn begin(&mut self) {
        if self.len != 0 {
            return;
        }
        if self.start + self.max > self.buf.len() || self.ends.len() == self.ends.capacity() {
            self.hand_out();
        }
        let s = self.start;
        self.buf[s..s + 8].copy_from_slice(b"#bundle\0");
        self.buf[s + 8..s + 16].copy_from_slice(&self.timetag.to_be_bytes());
        self.len = BUNDLE_HEADER_LEN;
    }

    /// Bytes a message may take in the current bundle without starting a new one.
    pub fn room(&self) -> usize {
        let used = if self.len == 0 {
            BUNDLE_HEADER_LEN
        } else {
            self.len
        };
        self.max.saturating_sub(used + ELEMENT_PREFIX_LEN)
    }

    /// Bytes a message may take in an empty bundle.
    pub fn capacity(&self) -> usize {
        self.max
            .saturating_sub(BUNDLE_HEADER_LEN + ELEMENT_PREFIX_LEN)
    }

    /// Makes room for a message of `n` bytes — refused if no bundle holds it, else the current
    /// bundle is finished when it has no room left and a new one started — and returns where
    /// the message's body goes (after its element size prefix).
    fn place(&mut self, n: usize) -> Result<usize, OscError> {
        if n > self.capacity() {
            return Err(OscError::MessageTooLarge {
                len: n + BUNDLE_HEADER_LEN + ELEMENT_PREFIX_LEN,
                max: self.max,
            });
        }
        if n > self.room() {
            self.flush();
        }
        self.begin();
        Ok(self.start + self.len + ELEMENT_PREFIX_LEN)
    }

    /// Appends a message, finishing the current bundle first if the message does not fit it.
    pub fn push(&mut self, addr: &str, args: &[Arg<'_>]) -> Result<(), OscError> {
        let body = self.place(message_len(addr, args))?;
        let at = body - ELEMENT_PREFIX_LEN;
        let written = encode_message(&mut self.buf[body..self.start + self.max], addr, args)?;
        self.buf[at..body].copy_from_slice(&(written as u32).to_be_bytes());
        self.len += ELEMENT_PREFIX_LEN + written;
        Ok(())
    }

    /// Appends a chunk message — `prefix` (its address and type tags, encoded once by
    /// [`chunk_prefix`]), then `ints` as int32 and a blob of `len` bytes that `fill` writes in
    /// place, returning how many it wrote (the rest and the padding are zeroed) — with the bytes
    /// [`Bundler::push`] would write for the same message, without validating and encoding its
    /// address and type tags again or staging the blob: the frame's bulk (a mesh frame is ~140
    /// chunks) costs one pass over its bytes.
    pub fn push_chunk(
        &mut self,
        prefix: &[u8],
        ints: [i32; 3],
        len: usize,
        fill: &mut dyn FnMut(&mut [u8]) -> usize,
    ) -> Result<(), OscError> {
        if len > i32::MAX as usize {
            return Err(OscError::BlobTooLong);
        }
        let p = prefix.len();
        let n = p + 16 + pad4(len);
        let body = self.place(n)?;
        let at = body - ELEMENT_PREFIX_LEN;
        let m = &mut self.buf[body..body + n];
        m[..p].copy_from_slice(prefix);
        for (k, v) in ints.into_iter().enumerate() {
            m[p + 4 * k..p + 4 * k + 4].copy_from_slice(&v.to_be_bytes());
        }
        m[p + 12..p + 16].copy_from_slice(&(len as u32).to_be_bytes());
        let blob = &mut m[p + 16..];
        let put = fill(&mut blob[..len]).min(len);
        blob[put..].fill(0);
        self.buf[at..body].copy_from_slice(&(n as u32).to_be_bytes());
        self.len += ELEMENT_PREFIX_LEN + n;
        Ok(())
    }

    /// Ends the current bundle if it holds any message (the next message starts a new one).
    pub fn flush(&mut self) {
        if self.len > BUNDLE_HEADER_LEN {
            self.start += self.len;
            self.ends.push(self.start);
            self.datagrams += 1;
        }
        self.len = 0;
    }

    /// Hands the finished bundles to `out` and starts over at the buffer's beginning.
    fn hand_out(&mut self) {
        if !self.ends.is_empty() {
            (self.out)(Datagrams {
                bytes: &self.buf[..self.start],
                ends: self.ends,
            });
        }
        self.ends.clear();
        self.start = 0;
    }

    /// Ends the current bundle, hands out the batch and returns how many datagrams were
    /// produced in all.
    pub fn finish(mut self) -> u32 {
        self.flush();
        self.hand_out();
        self.datagrams
    }
}

/// What a destination receives.
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
pub enum OscMode {
    /// `…/frame`, `…/head` and `…/points` (feature points as one blob).
    Points,
    /// `points` plus the deformed mask vertices in `…/mesh` chunks and `…/mesh/end`.
    Mesh,
    /// `points` plus the mask vertices as 16-bit fixed-point offsets from their rest positions
    /// in `…/mesh16` chunks and `…/mesh16/end` (half the bytes of `mesh`; see [`Quantizer`]).
    Mesh16,
    /// `…/frame`, `…/head` and one `…/fp/<name> x y z` float message per feature point, for
    /// Max, TouchDesigner and other patchers.
    FeaturePoints,
}

impl std::str::FromStr for OscMode {
    type Err = &'static str;
    fn from_str(s: &str) -> Result<Self, Self::Err> {
        match s {
            "points" => Ok(OscMode::Points),
            "mesh" => Ok(OscMode::Mesh),
            "mesh16" => Ok(OscMode::Mesh16),
            "fp" | "feature-points" => Ok(OscMode::FeaturePoints),
            _ => Err("one of `points`, `mesh`, `mesh16`, `fp`"),
        }
    }
}

impl fmt::Display for OscMode {
    fn fmt(&self, f: &mut fmt::Formatter<'_>) -> fmt::Result {
        f.write_str(match self {
            OscMode::Points => "points",
            OscMode::Mesh => "mesh",
            OscMode::Mesh16 => "mesh16",
            OscMode::FeaturePoints => "fp",
        })
    }
}

/// One frame's data as the OSC schema sends it (borrowed from the pipeline's solved frame).
#[derive(Debug, Clone, Copy)]
pub struct FrameData<'a> {
    /// Source frame number.
    pub frame: u32,
    /// Model-definition generation.
    pub model_generation: u32,
    /// Source timestamp in seconds (`NaN` when absent).
    pub source_timestamp_s: f64,
    /// Camera mid-exposure time in source ticks (0 when absent).
    pub mid_exposure_ticks: u64,
    /// Source transmit time in ticks (0 when absent).
    pub transmit_ticks: u64,
    /// Source tick frequency (0 when unknown).
    pub tick_hz: u64,
    /// Receive, parse, solve, deform and send times on the bridge's monotonic clock (ns).
    pub recv_ns: u64,
    /// See `recv_ns`.
    pub parsed_ns: u64,
    /// See `recv_ns`.
    pub solved_ns: u64,
    /// See `recv_ns`.
    pub deformed_ns: u64,
    /// See `recv_ns`.
    pub sent_ns: u64,
    /// Wall-clock send time (ns since the Unix epoch), so a receiver on the same host can
    /// measure the bridge-to-renderer hop.
    pub sent_unix_ns: u64,
    /// Whether `rotation`/`translation` are from this frame.
    pub head_valid: bool,
    /// Head rotation.
    pub rotation: Quat,
    /// Head translation.
    pub translation: Vec3,
    /// Avatar feature points.
    pub points: &'a [Vec3],
    /// Confidence of each feature point in `[0, 1]` (order of `points`; see
    /// [`crate::retarget::gaps`]). A point without an entry is sent as 1.
    pub confidence: &'a [f32],
    /// Deformed mask vertices (mesh mode).
    pub vertices: &'a [Vec3],
}

/// Set-up parameters of a [`FramePacker`].
#[derive(Debug, Clone, PartialEq)]
pub struct PackerConfig {
    /// Address prefix, default `/facebridge`.
    pub prefix: String,
    /// Largest datagram (UDP payload) produced, default 1472 (an Ethernet MTU minus IPv4 and UDP
    /// headers, and well under the 4096-byte buffer of stock OSC receivers).
    pub max_datagram: usize,
    /// Bundle timetag, default [`IMMEDIATELY`].
    pub timetag: u64,
    /// What this destination gets.
    pub mode: OscMode,
}

impl Default for PackerConfig {
    fn default() -> Self {
        PackerConfig {
            prefix: "/facebridge".to_owned(),
            max_datagram: 1472,
            timetag: IMMEDIATELY,
            mode: OscMode::Mesh,
        }
    }
}

/// Why a [`FramePacker`] cannot be set up.
#[derive(Debug, Clone, PartialEq)]
pub enum PackerError {
    /// `prefix` is not a valid OSC address (or ends with `/`).
    Prefix(OscError),
    /// `max_datagram` out of range.
    MaxDatagram {
        /// The configured value.
        value: usize,
        /// The smallest value that fits this schema's largest fixed message.
        min: usize,
    },
    /// A feature-point name cannot form an OSC address even after sanitising (empty).
    FeaturePointName {
        /// Index of the feature point.
        index: usize,
    },
    /// The `mesh16` quantisation step is not a finite number greater than 0.
    Step {
        /// The step given.
        value: f32,
    },
}

impl fmt::Display for PackerError {
    fn fmt(&self, f: &mut fmt::Formatter<'_>) -> fmt::Result {
        match self {
            PackerError::Prefix(e) => write!(
                f,
                "OSC `prefix` must be an OSC address like `/facebridge` without a trailing `/`: {e}"
            ),
            PackerError::MaxDatagram { value, min } => write!(
                f,
                "OSC `max_datagram` is {value}: must be between {min} and {MAX_UDP_PAYLOAD} bytes"
            ),
            PackerError::FeaturePointName { index } => {
                write!(f, "feature point {index} has an empty name")
            }
            PackerError::Step { value } => write!(
                f,
                "mesh16 quantisation step is {value}: expected a finite number greater than 0"
            ),
        }
    }
}

impl std::error::Error for PackerError {}

/// Replaces characters OSC does not allow in an address part with `_`.
pub fn sanitize_name(name: &str) -> String {
    name.chars()
        .map(|c| {
            if c.is_ascii_graphic() && !"#*,?[]{}/".contains(c) {
                c
            } else {
                '_'
            }
        })
        .collect()
}

/// Addresses of the schema, built once at set-up.
#[derive(Debug, Clone)]
struct Addresses {
    frame: String,
    head: String,
    points: String,
    confidence: String,
    mesh: String,
    mesh_end: String,
    mesh16: String,
    mesh16_end: String,
    desc: String,
    desc_mesh16: String,
    desc_rest: String,
    desc_mask: String,
    desc_fp: String,
    desc_end: String,
    stats: String,
    fp: Vec<String>,
}

/// Most values a `…/stats` message carries ([`FramePacker::pack_stats`]); the packer checks at
/// set-up that a message this long fits a datagram.
pub const MAX_STATS_VALUES: usize = 24;

/// The mesh description a late-joining renderer needs to map mesh chunks to vertices.
#[derive(Debug, Clone, Copy)]
pub struct Description<'a> {
    /// Vertex count of the whole avatar mesh.
    pub vertex_count: u32,
    /// Mask vertex indices, in the order `…/mesh` chunks carry them.
    pub mask: &'a [u32],
}

/// Encodes frames and mesh descriptions into datagrams for one destination. Allocates at set-up
/// only (addresses, one batch buffer of [`BATCH_BYTES`], its datagram end offsets).
///
/// Every `…/mesh` chunk except a frame's first and last fills a datagram on its own, so all of
/// those datagrams have the same length ([`FramePacker::full_chunk_datagram`]); likewise the
/// `…/desc/mask` chunks. That is what lets the OSC sink send them as one UDP GSO run.
#[derive(Debug, Clone)]
pub struct FramePacker {
    config: PackerConfig,
    addr: Addresses,
    fp_names: Vec<String>,
    buf: Vec<u8>,
    ends: Vec<usize>,
    /// `mesh16`: rest positions and step ([`FramePacker::set_rest`]).
    quantizer: Option<Quantizer>,
    /// `mesh16`: the frame's offsets, 3 LE i16 per vertex, written before chunking.
    offsets: Vec<u8>,
    /// `mesh16`: coordinates clamped in the last frame.
    saturated: u32,
    /// [`chunk_prefix`] of `…/mesh` and `…/mesh16`.
    mesh_prefix: Vec<u8>,
    mesh16_prefix: Vec<u8>,
}

/// A [`Bundler`] over a packer's batch buffer, first restoring the capacity of `ends` (a clone
/// of the packer has an empty one).
fn batch_bundler<'b, 'o>(
    buf: &'b mut [u8],
    ends: &'b mut Vec<usize>,
    config: &PackerConfig,
    out: &'o mut dyn FnMut(Datagrams<'_>),
) -> Bundler<'b, 'o> {
    ends.reserve((buf.len() / MIN_DATAGRAM + 1).saturating_sub(ends.len()));
    Bundler::new(buf, ends, config.max_datagram, config.timetag, out)
}

/// Writes the mesh vertices from `at` into a chunk's blob ([`FramePacker::pack_frame_mesh_with`]).
type VertexFill<'a> = dyn FnMut(usize, &mut [u8]) -> usize + 'a;

/// The encoded address and type tags (`,iiib`) of a chunk message at `addr`: what
/// [`Bundler::push_chunk`] writes before the three ints and the blob.
pub fn chunk_prefix(addr: &str) -> Result<Vec<u8>, OscError> {
    let args = [Arg::Int(0), Arg::Int(0), Arg::Int(0), Arg::Blob(&[])];
    let mut m = vec![0u8; message_len(addr, &args)];
    let n = encode_message(&mut m, addr, &args)?;
    m.truncate(n - 16);
    Ok(m)
}

/// Writes `v` as consecutive little-endian `f32` x, y, z (12 bytes a point) into `out`, as many
/// as fit; returns how many points.
fn put_vec3s_le(out: &mut [u8], v: &[Vec3]) -> usize {
    let n = v.len().min(out.len() / 12);
    for (b, v) in out[..12 * n].chunks_exact_mut(12).zip(v) {
        b[0..4].copy_from_slice(&v.x.to_le_bytes());
        b[4..8].copy_from_slice(&v.y.to_le_bytes());
        b[8..12].copy_from_slice(&v.z.to_le_bytes());
    }
    n
}

/// Fixed part of a `…/mesh` chunk message (everything but the blob payload).
fn mesh_chunk_fixed(addr: &str) -> usize {
    message_len(
        addr,
        &[Arg::Int(0), Arg::Int(0), Arg::Int(0), Arg::Blob(&[])],
    )
}

impl FramePacker {
    /// Validates the configuration against the schema's largest fixed-size message and the
    /// feature-point blob, and builds the addresses.
    pub fn new(config: PackerConfig, feature_points: &[&str]) -> Result<Self, PackerError> {
        check_address(&config.prefix).map_err(PackerError::Prefix)?;
        if config.prefix.ends_with('/') {
            return Err(PackerError::Prefix(OscError::BadAddress {
                at: config.prefix.len() - 1,
            }));
        }
        let p = &config.prefix;
        let mut fp_names = Vec::with_capacity(feature_points.len());
        let mut fp = Vec::with_capacity(feature_points.len());
        for (index, name) in feature_points.iter().enumerate() {
            let clean = sanitize_name(name);
            if clean.is_empty() {
                return Err(PackerError::FeaturePointName { index });
            }
            fp.push(format!("{p}/fp/{clean}"));
            fp_names.push(clean);
        }
        let addr = Addresses {
            frame: format!("{p}/frame"),
            head: format!("{p}/head"),
            points: format!("{p}/points"),
            confidence: format!("{p}/confidence"),
            mesh: format!("{p}/mesh"),
            mesh_end: format!("{p}/mesh/end"),
            mesh16: format!("{p}/mesh16"),
            mesh16_end: format!("{p}/mesh16/end"),
            desc: format!("{p}/desc"),
            desc_mesh16: format!("{p}/desc/mesh16"),
            desc_rest: format!("{p}/desc/rest"),
            desc_mask: format!("{p}/desc/mask"),
            desc_fp: format!("{p}/desc/fp"),
            desc_end: format!("{p}/desc/end"),
            stats: format!("{p}/stats"),
            fp,
        };
        let points = vec![Vec3::ZERO; feature_points.len()];
        let mut largest = [
            message_len(&addr.frame, &frame_args(&dummy_frame(&points), 0)),
            message_len(&addr.head, &head_args(&dummy_frame(&points))),
            mesh_chunk_fixed(&addr.mesh) + 12 * 16,
            message_len(&addr.desc, &[Arg::Int(0); 3]),
            message_len(
                &addr.desc_mask,
                &[Arg::Int(0), Arg::Int(0), Arg::Blob(&[0; 64])],
            ),
            message_len(&addr.desc_end, &[Arg::Int(0); 2]),
            message_len(&addr.mesh_end, &[Arg::Int(0); 3]),
            message_len(&addr.stats, &[Arg::Long(0); MAX_STATS_VALUES]),
            mesh_chunk_fixed(&addr.mesh16) + 6 * 16,
            message_len(&addr.mesh16_end, &[Arg::Int(0); 4]),
            message_len(&addr.desc_mesh16, &[Arg::Int(0), Arg::Float(0.0)]),
            mesh_chunk_fixed(&addr.desc_rest) + 12 * 16,
            message_len(&addr.desc_end, &[Arg::Int(0); 3]),
        ]
        .into_iter()
        .max()
        .unwrap_or(0);
        match config.mode {
            OscMode::Points | OscMode::Mesh | OscMode::Mesh16 => {
                largest = largest.max(message_len(
                    &addr.points,
                    &[Arg::Int(0), Arg::Int(0), Arg::Vec3Blob(&points)],
                ));
                let confidence = vec![0.0; points.len()];
                largest = largest.max(message_len(
                    &addr.confidence,
                    &[Arg::Int(0), Arg::Int(0), Arg::F32Blob(&confidence)],
                ));
                for (i, name) in fp_names.iter().enumerate() {
                    let n = message_len(&addr.desc_fp, &[Arg::Int(i as i32), Arg::Str(name)]);
                    largest = largest.max(n);
                }
            }
            OscMode::FeaturePoints => {
                for a in &addr.fp {
                    largest = largest.max(message_len(a, &[Arg::Float(0.0); 4]));
                }
            }
        }
        let min = largest + BUNDLE_HEADER_LEN + ELEMENT_PREFIX_LEN;
        if config.max_datagram < min || config.max_datagram > MAX_UDP_PAYLOAD {
            return Err(PackerError::MaxDatagram {
                value: config.max_datagram,
                min,
            });
        }
        let buf = vec![0; BATCH_BYTES.max(config.max_datagram)];
        let ends = Vec::with_capacity(buf.len() / MIN_DATAGRAM + 1);
        Ok(FramePacker {
            config,
            fp_names,
            buf,
            ends,
            quantizer: None,
            offsets: Vec::new(),
            saturated: 0,
            mesh_prefix: chunk_prefix(&addr.mesh).map_err(PackerError::Prefix)?,
            mesh16_prefix: chunk_prefix(&addr.mesh16).map_err(PackerError::Prefix)?,
            addr,
        })
    }

    /// Sets up `mesh16` mode: the rest positions of the mask vertices (mask order) the offsets
    /// are taken from, and the quantisation step (`None`: [`Quantizer::auto_step`]). Allocates
    /// the offset buffer (6 bytes per vertex) once; frames must then carry `rest.len()`
    /// vertices. Harmless in the other modes (they ignore it).
    pub fn set_rest(&mut self, rest: &[Vec3], step: Option<f32>) -> Result<(), PackerError> {
        let step = step.unwrap_or_else(|| Quantizer::auto_step(rest));
        let q = Quantizer::new(rest.to_vec(), step).ok_or(PackerError::Step { value: step })?;
        self.offsets = vec![0; 6 * rest.len()];
        self.quantizer = Some(q);
        Ok(())
    }

    /// The `mesh16` quantiser set up by [`FramePacker::set_rest`].
    pub fn quantizer(&self) -> Option<&Quantizer> {
        self.quantizer.as_ref()
    }

    /// Coordinates the last `mesh16` frame had to clamp to ±32767 steps (or sent as 0 because
    /// they were not finite); also the last argument of its `…/mesh16/end`.
    pub fn last_saturated(&self) -> u32 {
        self.saturated
    }

    /// The configuration.
    pub fn config(&self) -> &PackerConfig {
        &self.config
    }

    /// Vertices a `…/mesh` chunk (in `mesh16` mode: a `…/mesh16` chunk) carries at most, in an
    /// otherwise empty datagram.
    pub fn max_chunk_vertices(&self) -> usize {
        let avail = |a: &str| {
            self.config.max_datagram - BUNDLE_HEADER_LEN - ELEMENT_PREFIX_LEN - mesh_chunk_fixed(a)
        };
        match self.config.mode {
            OscMode::Mesh16 => fit16(avail(&self.addr.mesh16), usize::MAX),
            _ => avail(&self.addr.mesh) / 12,
        }
    }

    /// Length of a datagram holding one full `…/mesh` (`mesh16`: `…/mesh16`) chunk and nothing
    /// else: the length of every mesh datagram of a frame but (possibly) the first and the last.
    pub fn full_chunk_datagram(&self) -> usize {
        let n = self.max_chunk_vertices();
        let (addr, bytes) = match self.config.mode {
            OscMode::Mesh16 => (&self.addr.mesh16, pad4(6 * n)),
            _ => (&self.addr.mesh, 12 * n),
        };
        BUNDLE_HEADER_LEN + ELEMENT_PREFIX_LEN + mesh_chunk_fixed(addr) + bytes
    }

    /// Encodes one frame into datagrams passed to `out` one by one; returns how many.
    pub fn pack_frame(
        &mut self,
        f: &FrameData<'_>,
        out: &mut dyn FnMut(&[u8]),
    ) -> Result<u32, OscError> {
        self.pack_frame_batches(f, &mut |d| d.iter().for_each(&mut *out))
    }

    /// Encodes one frame into datagrams written back to back and passed to `out` in batches
    /// (one batch per [`BATCH_BYTES`]); returns how many datagrams. The datagrams are exactly
    /// those [`FramePacker::pack_frame`] produces.
    pub fn pack_frame_batches(
        &mut self,
        f: &FrameData<'_>,
        out: &mut dyn FnMut(Datagrams<'_>),
    ) -> Result<u32, OscError> {
        if self.config.mode == OscMode::Mesh16 {
            let q = self.quantizer.as_ref().ok_or(OscError::RestMismatch {
                rest: 0,
                vertices: f.vertices.len(),
            })?;
            if q.rest.len() != f.vertices.len() {
                return Err(OscError::RestMismatch {
                    rest: q.rest.len(),
                    vertices: f.vertices.len(),
                });
            }
            self.saturated = q.quantize_into(f.vertices, &mut self.offsets);
        }
        self.pack_encoded(f, None, out)
    }

    /// `mesh16` mode: packs a frame whose offsets `fill` writes straight into the packer's
    /// offset buffer — `fill(buffer, 1 / step)` gets 6 bytes per rest vertex (LE i16 x, y, z,
    /// as [`Quantizer::quantize_into`] writes them) and returns how many coordinates it clamped
    /// — instead of quantising `f.vertices`, which is not read (the vertex count sent is the
    /// rest mesh's). The OSC sink computes the offsets from the feature points this way
    /// ([`crate::deform::MaskOffsets`]), so the solver need not deform for a `mesh16`
    /// destination. Not allowed in the other modes.
    pub fn pack_frame16_with(
        &mut self,
        f: &FrameData<'_>,
        fill: &mut dyn FnMut(&mut [u8], f32) -> u32,
        out: &mut dyn FnMut(Datagrams<'_>),
    ) -> Result<u32, OscError> {
        let q = match (&self.quantizer, self.config.mode) {
            (Some(q), OscMode::Mesh16) => q,
            _ => {
                return Err(OscError::RestMismatch {
                    rest: 0,
                    vertices: f.vertices.len(),
                })
            }
        };
        self.saturated = fill(&mut self.offsets, q.inv);
        self.pack_encoded(f, None, out)
    }

    /// `mesh` mode: packs a frame of `vertices` mask vertices whose bytes `fill` writes straight
    /// into the datagrams — `fill(at, blob)` writes vertices `at …` as little-endian `f32`
    /// x, y, z, 12 bytes each, as many as `blob` holds, and returns how many vertices it wrote
    /// (the rest of the blob is zeroed) — instead of copying `f.vertices`, which is not read. The OSC sink
    /// deforms each chunk there ([`crate::deform::MaskBlend::write_le`]), so a frame's vertices
    /// are written once, into the datagrams, instead of into the frame and then copied. The
    /// datagrams are those of
    /// [`FramePacker::pack_frame_batches`] with the vertices `fill` writes. Not allowed in the
    /// other modes.
    pub fn pack_frame_mesh_with(
        &mut self,
        f: &FrameData<'_>,
        vertices: usize,
        fill: &mut dyn FnMut(usize, &mut [u8]) -> usize,
        out: &mut dyn FnMut(Datagrams<'_>),
    ) -> Result<u32, OscError> {
        if self.config.mode != OscMode::Mesh {
            return Err(OscError::RestMismatch {
                rest: 0,
                vertices: f.vertices.len(),
            });
        }
        self.pack_encoded(f, Some((vertices, fill)), out)
    }

    /// The frame's datagrams, the `mesh16` offsets already in `self.offsets`; `mesh`: the
    /// vertices from `f.vertices`, or `fill`ed in place (`Some((count, fill))`).
    fn pack_encoded(
        &mut self,
        f: &FrameData<'_>,
        mut mesh_fill: Option<(usize, &mut VertexFill<'_>)>,
        out: &mut dyn FnMut(Datagrams<'_>),
    ) -> Result<u32, OscError> {
        let mode = self.config.mode;
        let addr = &self.addr;
        let offsets = &self.offsets;
        let saturated = self.saturated;
        let sent_vertices = match (mode, &mesh_fill) {
            (OscMode::Mesh, Some((n, _))) => *n,
            (OscMode::Mesh, None) => f.vertices.len(),
            (OscMode::Mesh16, _) => offsets.len() / 6,
            (OscMode::Points | OscMode::FeaturePoints, _) => 0,
        };
        // A clone of the packer has an empty `ends` without capacity: restore it once.
        self.ends
            .reserve((self.buf.len() / MIN_DATAGRAM + 1).saturating_sub(self.ends.len()));
        let mut b = Bundler::new(
            &mut self.buf,
            &mut self.ends,
            self.config.max_datagram,
            self.config.timetag,
            out,
        );
        b.push(&addr.frame, &frame_args(f, sent_vertices))?;
        b.push(&addr.head, &head_args(f))?;
        match mode {
            OscMode::Points | OscMode::Mesh | OscMode::Mesh16 => {
                b.push(
                    &addr.points,
                    &[
                        Arg::Int(f.frame as i32),
                        Arg::Int(f.points.len() as i32),
                        Arg::Vec3Blob(f.points),
                    ],
                )?;
                b.push(
                    &addr.confidence,
                    &[
                        Arg::Int(f.frame as i32),
                        Arg::Int(f.confidence.len() as i32),
                        Arg::F32Blob(f.confidence),
                    ],
                )?;
            }
            OscMode::FeaturePoints => {
                for (i, (a, p)) in addr.fp.iter().zip(f.points).enumerate() {
                    let c = f.confidence.get(i).copied().unwrap_or(1.0);
                    let args = [
                        Arg::Float(p.x),
                        Arg::Float(p.y),
                        Arg::Float(p.z),
                        Arg::Float(c),
                    ];
                    b.push(a, &args)?;
                }
            }
        }
        if mode == OscMode::Mesh {
            let fixed = mesh_chunk_fixed(&addr.mesh);
            let prefix = &self.mesh_prefix;
            let chunks = push_chunks(&mut b, fixed, sent_vertices, fit12, |b, at, n| {
                let ints = [f.frame as i32, at as i32, n as i32];
                match &mut mesh_fill {
                    None => b.push_chunk(prefix, ints, 12 * n, &mut |blob| {
                        12 * put_vec3s_le(blob, &f.vertices[at..at + n])
                    }),
                    Some((_, fill)) => {
                        b.push_chunk(prefix, ints, 12 * n, &mut |blob| 12 * fill(at, blob))
                    }
                }
            })?;
            b.push(
                &addr.mesh_end,
                &[
                    Arg::Int(f.frame as i32),
                    Arg::Int(sent_vertices as i32),
                    Arg::Int(chunks),
                ],
            )?;
        }
        if mode == OscMode::Mesh16 {
            let total = sent_vertices;
            let fixed = mesh_chunk_fixed(&addr.mesh16);
            let prefix = &self.mesh16_prefix;
            let chunks = push_chunks(&mut b, fixed, total, fit16, |b, at, n| {
                let ints = [f.frame as i32, at as i32, n as i32];
                let src = &offsets[6 * at..6 * (at + n)];
                b.push_chunk(prefix, ints, src.len(), &mut |blob| {
                    blob.copy_from_slice(src);
                    src.len()
                })
            })?;
            b.push(
                &addr.mesh16_end,
                &[
                    Arg::Int(f.frame as i32),
                    Arg::Int(total as i32),
                    Arg::Int(chunks),
                    Arg::Int(i32::try_from(saturated).unwrap_or(i32::MAX)),
                ],
            )?;
        }
        Ok(b.finish())
    }

    /// Encodes the statistics message `…/stats` (docs/osc.md: one int64 per value, in the order
    /// given; at most [`MAX_STATS_VALUES`], more are cut) into one datagram passed to `out`.
    pub fn pack_stats(
        &mut self,
        values: &[i64],
        out: &mut dyn FnMut(Datagrams<'_>),
    ) -> Result<u32, OscError> {
        let mut args = [Arg::Long(0); MAX_STATS_VALUES];
        let n = values.len().min(MAX_STATS_VALUES);
        for (a, &v) in args.iter_mut().zip(&values[..n]) {
            *a = Arg::Long(v);
        }
        let mut b = batch_bundler(&mut self.buf, &mut self.ends, &self.config, out);
        b.push(&self.addr.stats, &args[..n])?;
        Ok(b.finish())
    }

    /// Encodes the mesh description (mesh mode: vertex count, mask indices in chunks; points and
    /// mesh modes: the feature-point names) into datagrams passed to `out` one by one.
    pub fn pack_description(
        &mut self,
        d: &Description<'_>,
        out: &mut dyn FnMut(&[u8]),
    ) -> Result<u32, OscError> {
        self.pack_description_batches(d, &mut |b| b.iter().for_each(&mut *out))
    }

    /// [`FramePacker::pack_description`] in batches of back-to-back datagrams, like
    /// [`FramePacker::pack_frame_batches`].
    pub fn pack_description_batches(
        &mut self,
        d: &Description<'_>,
        out: &mut dyn FnMut(Datagrams<'_>),
    ) -> Result<u32, OscError> {
        let mode = self.config.mode;
        if mode == OscMode::FeaturePoints {
            return Ok(0);
        }
        let addr = &self.addr;
        let mask: &[u32] = if matches!(mode, OscMode::Mesh | OscMode::Mesh16) {
            d.mask
        } else {
            &[]
        };
        let quantizer = match (mode, &self.quantizer) {
            (OscMode::Mesh16, Some(q)) if q.rest.len() == mask.len() => Some(q),
            (OscMode::Mesh16, q) => {
                return Err(OscError::RestMismatch {
                    rest: q.as_ref().map_or(0, |q| q.rest.len()),
                    vertices: mask.len(),
                })
            }
            _ => None,
        };
        // A clone of the packer has an empty `ends` without capacity: restore it once.
        self.ends
            .reserve((self.buf.len() / MIN_DATAGRAM + 1).saturating_sub(self.ends.len()));
        let mut b = Bundler::new(
            &mut self.buf,
            &mut self.ends,
            self.config.max_datagram,
            self.config.timetag,
            out,
        );
        b.push(
            &addr.desc,
            &[
                Arg::Int(d.vertex_count as i32),
                Arg::Int(mask.len() as i32),
                Arg::Int(self.fp_names.len() as i32),
            ],
        )?;
        if let Some(q) = quantizer {
            b.push(
                &addr.desc_mesh16,
                &[Arg::Int(mask.len() as i32), Arg::Float(q.step)],
            )?;
        }
        for (i, name) in self.fp_names.iter().enumerate() {
            b.push(&addr.desc_fp, &[Arg::Int(i as i32), Arg::Str(name)])?;
        }
        let fixed = message_len(&addr.desc_mask, &[Arg::Int(0), Arg::Int(0), Arg::Blob(&[])]);
        let chunks = push_chunks(&mut b, fixed, mask.len(), fit4, |b, at, n| {
            b.push(
                &addr.desc_mask,
                &[
                    Arg::Int(at as i32),
                    Arg::Int(n as i32),
                    Arg::U32Blob(&mask[at..at + n]),
                ],
            )
        })?;
        let Some(q) = quantizer else {
            b.push(
                &addr.desc_end,
                &[Arg::Int(mask.len() as i32), Arg::Int(chunks)],
            )?;
            return Ok(b.finish());
        };
        let fixed = message_len(&addr.desc_rest, &[Arg::Int(0), Arg::Int(0), Arg::Blob(&[])]);
        let rest_chunks = push_chunks(&mut b, fixed, q.rest.len(), fit12, |b, at, n| {
            b.push(
                &addr.desc_rest,
                &[
                    Arg::Int(at as i32),
                    Arg::Int(n as i32),
                    Arg::Vec3Blob(&q.rest[at..at + n]),
                ],
            )
        })?;
        b.push(
            &addr.desc_end,
            &[
                Arg::Int(mask.len() as i32),
                Arg::Int(chunks),
                Arg::Int(rest_chunks),
            ],
        )?;
        Ok(b.finish())
    }
}

/// Writes `total` items as chunk messages through `push(bundler, offset, count)`, each as
/// large as the current datagram allows (`fit(payload bytes, items left)`, after the chunk
/// message's `fixed` bytes), and returns how many chunks. A chunk that would carry fewer than
/// 16 items (and not the last ones) is not split off: it starts a fresh datagram instead, so
/// every chunk but the first and the last fills a datagram and they all have one length.
fn push_chunks(
    b: &mut Bundler<'_, '_>,
    fixed: usize,
    total: usize,
    fit: fn(usize, usize) -> usize,
    mut push: impl FnMut(&mut Bundler<'_, '_>, usize, usize) -> Result<(), OscError>,
) -> Result<i32, OscError> {
    let full = fit(b.capacity().saturating_sub(fixed), usize::MAX);
    let (mut offset, mut chunks) = (0usize, 0i32);
    while offset < total {
        let left = total - offset;
        let mut n = fit(b.room().saturating_sub(fixed), left);
        if n < left.min(16) {
            b.flush();
            n = full.min(left);
        }
        push(b, offset, n)?;
        offset += n;
        chunks += 1;
    }
    Ok(chunks)
}

/// Items of 12 bytes (f32 x, y, z) that fit `avail` bytes, at most `left`.
fn fit12(avail: usize, left: usize) -> usize {
    (avail / 12).min(left)
}

/// Items of 4 bytes (u32) that fit `avail` bytes, at most `left`.
fn fit4(avail: usize, left: usize) -> usize {
    (avail / 4).min(left)
}

/// Vertices of a `…/mesh16` chunk that fit `avail` payload bytes when `left` remain: all of
/// them if their padded blob fits, else an even number (6 × even is a multiple of 4, so full
/// chunks carry no padding and all have the same length).
fn fit16(avail: usize, left: usize) -> usize {
    let n = avail / 6;
    if left <= n && pad4(6 * left) <= avail {
        left
    } else {
        (n & !1).min(left)
    }
}

/// Quantisation of the `mesh16` mode: each coordinate of a mask vertex is sent as a signed
/// 16-bit count of `step`s away from its rest position,
/// `q = clamp(round((v − rest) / step), −32767, 32767)`, and decoded as
/// `v' = rest + q · step` ([`dequantize`]).
///
/// **Error bound.** For a coordinate whose offset is within ±32767 steps,
/// `|v' − v| ≤ step / 2 + 2⁻²¹ · (|v| + |rest|)` (half a step, plus the f32 rounding of the
/// subtraction, scaling and addition: 0.1 µm for a face within 0.2 m of its origin). A
/// coordinate further away is clamped, and a non-finite one is sent as 0 (its rest position);
/// both are counted ([`FramePacker::last_saturated`], `…/mesh16/end`), never hidden. −32768 is
/// never sent.
///
/// The default step ([`Quantizer::auto_step`]) spans half the rest mask's largest extent in
/// either direction: ICT's face mask (0.29 m tall) gets a 4.4 µm step, a 2.2 µm bound.
#[derive(Debug, Clone, PartialEq)]
pub struct Quantizer {
    rest: Vec<Vec3>,
    step: f32,
    inv: f32,
}

/// Largest offset in steps `mesh16` sends (−32768 is never used).
pub const MESH16_MAX: i16 = i16::MAX;

impl Quantizer {
    /// A quantiser over `rest` (mask order) with `step` (rig units per count); `None` unless
    /// `step` is finite and positive.
    pub fn new(rest: Vec<Vec3>, step: f32) -> Option<Quantizer> {
        (step.is_finite() && step > 0.0 && (1.0 / step).is_finite()).then(|| Quantizer {
            rest,
            step,
            inv: 1.0 / step,
        })
    }

    /// Half the largest extent of `rest`'s bounding box divided by 32767, so offsets up to half
    /// the face's size in any direction fit; `1 / 32767` (±1 unit) for a degenerate rest.
    pub fn auto_step(rest: &[Vec3]) -> f32 {
        let (lo, hi) = rest
            .iter()
            .filter(|p| p.is_finite())
            .fold((Vec3::INFINITY, Vec3::NEG_INFINITY), |(lo, hi), &p| {
                (lo.min(p), hi.max(p))
            });
        let extent = (hi - lo).max_element();
        if extent.is_finite() && extent > 0.0 {
            0.5 * extent / f32::from(MESH16_MAX)
        } else {
            1.0 / f32::from(MESH16_MAX)
        }
    }

    /// The step (rig units per count).
    pub fn step(&self) -> f32 {
        self.step
    }

    /// The rest positions.
    pub fn rest(&self) -> &[Vec3] {
        &self.rest
    }

    /// The documented error bound for coordinate `v` of a vertex resting at `rest`.
    pub fn error_bound(&self, v: f32, rest: f32) -> f32 {
        0.5 * self.step + (v.abs() + rest.abs()) * (2.0f32).powi(-21)
    }

    /// Writes the offsets of `vertices` (same length as the rest) into `out` (6 bytes each: x, y,
    /// z as LE i16) and returns how many coordinates were clamped or not finite.
    ///
    /// Four vertices at a time as 12 independent coordinates (the offset is per coordinate, so
    /// the x/y/z layout does not matter), each [`quantize`]d without a branch or a libm call:
    /// `f32::round` is a call to `roundf` on the x86-64 baseline (no SSE4.1), and a
    /// saturating `as i32` is a compare-and-select per value; together they made this loop 6×
    /// the cost of encoding the same vertices as f32 (`cargo bench --bench osc -- mesh16`).
    pub fn quantize_into(&self, vertices: &[Vec3], out: &mut [u8]) -> u32 {
        let n = vertices.len().min(self.rest.len()).min(out.len() / 6);
        let (vertices, rest, out) = (&vertices[..n], &self.rest[..n], &mut out[..6 * n]);
        let mut saturated = 0u32;
        let blocks = vertices
            .chunks_exact(4)
            .zip(rest.chunks_exact(4))
            .zip(out.chunks_exact_mut(24));
        for ((v, r), o) in blocks {
            let mut d = [0f32; 12];
            for j in 0..4 {
                let (v, r) = (v[j].to_array(), r[j].to_array());
                for c in 0..3 {
                    d[3 * j + c] = v[c] - r[c];
                }
            }
            saturated += quantize_block(&d, self.inv, o);
        }
        let done = n - n % 4;
        for ((v, r), o) in vertices[done..]
            .iter()
            .zip(&rest[done..])
            .zip(out[6 * done..].chunks_exact_mut(6))
        {
            let d = (*v - *r) * self.inv;
            for (c, o) in d.to_array().into_iter().zip(o.chunks_exact_mut(2)) {
                let (q, s) = quantize(c);
                saturated += u32::from(s);
                o.copy_from_slice(&q.to_le_bytes());
            }
        }
        saturated
    }

    /// Decodes the blob of a `…/mesh16` chunk starting at vertex `offset` into `out`; returns
    /// how many vertices it held, or `None` when the chunk does not fit the rest mesh, `out`
    /// or its blob is not 6 bytes per vertex (as checked against `count`).
    pub fn decode_chunk(
        &self,
        offset: usize,
        count: usize,
        blob: &[u8],
        out: &mut [Vec3],
    ) -> Option<usize> {
        let end = offset.checked_add(count)?;
        let rest = self.rest.get(offset..end)?;
        let out = out.get_mut(offset..end)?;
        if blob.len() < 6 * count {
            return None;
        }
        for ((o, r), b) in out.iter_mut().zip(rest).zip(blob.chunks_exact(6)) {
            let q = [
                i16::from_le_bytes([b[0], b[1]]),
                i16::from_le_bytes([b[2], b[3]]),
                i16::from_le_bytes([b[4], b[5]]),
            ];
            *o = dequantize(*r, q, self.step);
        }
        Some(count)
    }
}

/// Quantises up to 12 offsets (rig units; four vertices' x, y, z) scaled by `inv` (1 / step)
/// into `out` as LE i16 — `out.len() / 2` of them, at most 12 — and returns how many were
/// clamped or not finite ([`quantize`] each, the same values). A fixed block of 12 independent
/// coordinates is what the compiler vectorises; the full block is narrowed to i16 through an
/// i32 clamp (a no-op: [`quantize`]'s range is ±32767), which it packs with saturation
/// (`packssdw`) instead of shuffling each lane's low half out.
#[inline(always)]
pub fn quantize_block(d: &[f32; 12], inv: f32, out: &mut [u8]) -> u32 {
    if out.len() >= 24 {
        let mut q = [0i32; 12];
        let mut s = [0u32; 12];
        for ((q, s), &c) in q.iter_mut().zip(&mut s).zip(d) {
            let (v, clamped) = quantize_i32(c * inv);
            (*q, *s) = (v, u32::from(clamped));
        }
        for (o, q) in out[..24].chunks_exact_mut(2).zip(q) {
            let q = q.clamp(i32::from(i16::MIN), i32::from(i16::MAX)) as i16;
            o.copy_from_slice(&q.to_le_bytes());
        }
        s.iter().sum()
    } else {
        let mut saturated = 0u32;
        for (&c, o) in d.iter().zip(out.chunks_exact_mut(2)) {
            let (q, s) = quantize(c * inv);
            saturated += u32::from(s);
            o.copy_from_slice(&q.to_le_bytes());
        }
        saturated
    }
}

/// One coordinate's offset in steps, `c`, as `mesh16` sends it, and whether it had to be
/// clamped or was not finite: `clamp(round(c), −32767, 32767)` with halves rounded away from
/// zero (as `f32::round`), NaN as 0 — without a branch, a libm call or a float → int
/// conversion, so the loop over a frame vectorises ([`quantize_i32`]).
#[inline(always)]
pub fn quantize(c: f32) -> (i16, bool) {
    let (q, s) = quantize_i32(c);
    (q as i16, s)
}

/// [`quantize`] before the narrowing to i16 (within ±32767). The magnitude `a = |c|` is
/// clamped first (NaN as 0), so `a ≤ 32767 < 2²²` and adding 1.5 · 2²³ rounds it to the nearest
/// integer (ties to even) in the float's low mantissa bits, exactly; the remainder `a − n`
/// (also exact) is +½ only on a tie that went down to the even integer, which is then moved up
/// (away from zero; a tie that went up already is); the sign is put back last. Rounding the magnitude is rounding `c` (both are symmetric about 0), and −0.0 is 0.
#[inline(always)]
fn quantize_i32(c: f32) -> (i32, bool) {
    const MAGIC: f32 = 12_582_912.0; // 1.5 · 2²³
    let max = f32::from(MESH16_MAX);
    let nan = c.is_nan();
    let a = c.abs();
    let saturated = nan | (a > max);
    let a = if nan { 0.0 } else { a.min(max) };
    let m = a + MAGIC;
    let n = m - MAGIC;
    let k = (m.to_bits() as i32 - MAGIC.to_bits() as i32) + i32::from(a - n == 0.5);
    let neg = -i32::from(c < 0.0);
    ((k ^ neg) - neg, saturated)
}

/// A `mesh16` coordinate triple decoded: `rest + q · step`.
pub fn dequantize(rest: Vec3, q: [i16; 3], step: f32) -> Vec3 {
    rest + Vec3::new(f32::from(q[0]), f32::from(q[1]), f32::from(q[2])) * step
}

fn dummy_frame(points: &[Vec3]) -> FrameData<'_> {
    FrameData::blank(points, &[])
}

impl<'a> FrameData<'a> {
    /// A frame of `points` and `vertices` with every number 0 and no valid head pose
    /// (identity): for sizing (e.g. the datagrams a mode needs) and as the base of test frames
    /// (`FrameData { frame: 7, ..FrameData::blank(p, v) }`).
    pub fn blank(points: &'a [Vec3], vertices: &'a [Vec3]) -> FrameData<'a> {
        FrameData {
            frame: 0,
            model_generation: 0,
            source_timestamp_s: 0.0,
            mid_exposure_ticks: 0,
            transmit_ticks: 0,
            tick_hz: 0,
            recv_ns: 0,
            parsed_ns: 0,
            solved_ns: 0,
            deformed_ns: 0,
            sent_ns: 0,
            sent_unix_ns: 0,
            head_valid: false,
            rotation: Quat::IDENTITY,
            translation: Vec3::ZERO,
            points,
            confidence: &[],
            vertices,
        }
    }
}

fn ns(v: u64) -> Arg<'static> {
    Arg::Long(i64::try_from(v).unwrap_or(i64::MAX))
}

/// `…/frame` arguments, in the order docs/osc.md lists them; the vertex count is the number of
/// mesh vertices that follow, so 0 unless `mesh` or `mesh16` (liblo's oscdump showed 9409 in fp mode).
fn frame_args(f: &FrameData<'_>, vertices: usize) -> [Arg<'static>; 13] {
    [
        Arg::Int(f.frame as i32),
        Arg::Int(f.model_generation as i32),
        Arg::Double(f.source_timestamp_s),
        ns(f.mid_exposure_ticks),
        ns(f.transmit_ticks),
        ns(f.tick_hz),
        ns(f.recv_ns),
        ns(f.parsed_ns),
        ns(f.solved_ns),
        ns(f.deformed_ns),
        ns(f.sent_ns),
        ns(f.sent_unix_ns),
        Arg::Int(vertices as i32),
    ]
}

/// `…/head` arguments.
fn head_args(f: &FrameData<'_>) -> [Arg<'static>; 9] {
    [
        Arg::Int(f.frame as i32),
        Arg::Int(i32::from(f.head_valid)),
        Arg::Float(f.translation.x),
        Arg::Float(f.translation.y),
        Arg::Float(f.translation.z),
        Arg::Float(f.rotation.x),
        Arg::Float(f.rotation.y),
        Arg::Float(f.rotation.z),
        Arg::Float(f.rotation.w),
    ]
}

#[cfg(test)]
mod tests {
    use super::*;

    /// [`Bundler::push_chunk`] writes the bytes [`Bundler::push`] writes for the same chunk
    /// message, blob padding included, and zeroes what `fill` leaves.
    #[test]
    fn push_chunk_writes_the_bytes_of_push() {
        let bundle = |f: &mut dyn FnMut(&mut Bundler<'_, '_>)| {
            let mut buf = vec![0xEEu8; 4096];
            let mut ends = Vec::with_capacity(64);
            let mut got = Vec::new();
            let mut out = |d: Datagrams<'_>| got.extend(d.iter().map(<[u8]>::to_vec));
            let mut b = Bundler::new(&mut buf, &mut ends, 1472, IMMEDIATELY, &mut out);
            f(&mut b);
            b.finish();
            got
        };
        for (addr, len) in [
            ("/facebridge/mesh", 120usize),
            ("/p/mesh16", 6 * 7),
            ("/x", 0),
        ] {
            let blob: Vec<u8> = (0..len).map(|i| (i * 7 + 1) as u8).collect();
            let ints = [-3, 17, 1 << 20];
            fn args(ints: [i32; 3], b: &[u8]) -> [Arg<'_>; 4] {
                [
                    Arg::Int(ints[0]),
                    Arg::Int(ints[1]),
                    Arg::Int(ints[2]),
                    Arg::Blob(b),
                ]
            }
            let want = bundle(&mut |b| {
                b.push("/a", &[Arg::Int(1)]).unwrap();
                b.push(addr, &args(ints, &blob)).unwrap();
            });
            let prefix = chunk_prefix(addr).unwrap();
            let got = bundle(&mut |b| {
                b.push("/a", &[Arg::Int(1)]).unwrap();
                b.push_chunk(&prefix, ints, len, &mut |o| {
                    o.copy_from_slice(&blob);
                    len
                })
                .unwrap();
            });
            assert_eq!(got, want, "{addr}");
            // What `fill` does not write is zero, as a blob of zeros there would be.
            let zeros = vec![0u8; len];
            let want = bundle(&mut |b| b.push(addr, &args(ints, &zeros)).unwrap());
            let got = bundle(&mut |b| b.push_chunk(&prefix, ints, len, &mut |_| 0).unwrap());
            assert_eq!(got, want, "{addr}, unfilled");
        }
        let prefix = chunk_prefix("/m").unwrap();
        let too_big = bundle(&mut |b| {
            let r = b.push_chunk(&prefix, [0; 3], 1472, &mut |_| 0);
            assert!(matches!(r, Err(OscError::MessageTooLarge { .. })), "{r:?}");
        });
        assert!(too_big.is_empty());
    }

    #[test]
    fn spec_example_bytes() {
        // OSC 1.0 spec example: "/oscillator/4/frequency" ,f 440.0
        let mut buf = [0u8; 64];
        let n = encode_message(&mut buf, "/oscillator/4/frequency", &[Arg::Float(440.0)]).unwrap();
        let want: &[u8] = b"/oscillator/4/frequency\0,f\0\0\x43\xdc\x00\x00";
        assert_eq!(&buf[..n], want);
    }

    #[test]
    fn errors_are_typed() {
        let mut buf = [0u8; 8];
        assert_eq!(
            encode_message(&mut buf, "/a", &[Arg::Int(1), Arg::Int(2)]),
            Err(OscError::BufferTooSmall { need: 16, have: 8 })
        );
        assert_eq!(
            encode_message(&mut [0u8; 64], "no-slash", &[]),
            Err(OscError::BadAddress { at: 0 })
        );
        assert_eq!(
            encode_message(&mut [0u8; 64], "/a b", &[]),
            Err(OscError::BadAddress { at: 2 })
        );
        assert_eq!(
            encode_message(&mut [0u8; 64], "/a", &[Arg::Str("x\0")]),
            Err(OscError::BadString { at: 1 })
        );
    }

    #[test]
    fn config_is_validated() {
        let bad = PackerConfig {
            prefix: "facebridge".into(),
            ..PackerConfig::default()
        };
        assert!(matches!(
            FramePacker::new(bad, &[]),
            Err(PackerError::Prefix(_))
        ));
        let small = PackerConfig {
            max_datagram: 64,
            ..PackerConfig::default()
        };
        let err = FramePacker::new(small, &["a"]).unwrap_err();
        assert!(err.to_string().contains("`max_datagram` is 64"), "{err}");
        assert_eq!(sanitize_name("lip upper/L"), "lip_upper_L");
    }

    /// The branch-free rounding is `clamp(f32::round(c))` for every input, halves, the edges of
    /// the range, infinities and NaN included.
    #[test]
    fn quantize_is_round_and_clamp() {
        let reference = |c: f32| -> (i16, bool) {
            let max = f32::from(MESH16_MAX);
            if c.is_nan() {
                (0, true)
            } else if c.abs() > max {
                (c.clamp(-max, max) as i16, true)
            } else {
                (c.round() as i16, false)
            }
        };
        let mut special = vec![
            0.0,
            -0.0,
            0.5,
            -0.5,
            0.49999997,
            -0.49999997,
            0.50000006,
            1.5,
            -1.5,
            2.5,
            -2.5,
            32766.5,
            -32766.5,
            32767.0,
            -32767.0,
            32767.5,
            -32767.5,
            32768.0,
            -32768.0,
            1e9,
            -1e9,
            f32::INFINITY,
            f32::NEG_INFINITY,
            f32::NAN,
            f32::MIN_POSITIVE,
            f32::MAX,
            f32::MIN,
        ];
        // Every half-integer and its two neighbouring floats over the whole range, plus a sweep.
        for k in -32769i32..=32769 {
            let h = k as f32 + 0.5;
            special.extend([
                h,
                f32::from_bits(h.to_bits() + 1),
                f32::from_bits(h.to_bits() - 1),
            ]);
        }
        let mut x = 0x1234_5678u32;
        for _ in 0..200_000 {
            x ^= x << 13;
            x ^= x >> 17;
            x ^= x << 5;
            special.push((x as f32 / u32::MAX as f32 - 0.5) * 70_000.0);
        }
        for &c in &special {
            assert_eq!(quantize(c), reference(c), "{c:e} ({:#x})", c.to_bits());
        }
        // quantize_block: each coordinate's `quantize`, the full block and a short one alike.
        for d in special.chunks_exact(12) {
            let d: &[f32; 12] = d.try_into().unwrap();
            for inv in [1.0f32, 0.37, 227_000.0] {
                for len in [24usize, 14] {
                    let mut out = [0u8; 24];
                    let n = quantize_block(d, inv, &mut out[..len]);
                    let mut want = [0u8; 24];
                    let mut m = 0;
                    for (&c, o) in d.iter().zip(want[..len].chunks_exact_mut(2)) {
                        let (q, s) = quantize(c * inv);
                        m += u32::from(s);
                        o.copy_from_slice(&q.to_le_bytes());
                    }
                    assert_eq!((out, n), (want, m), "{d:?} × {inv}, {len} bytes");
                }
            }
        }
    }
}
