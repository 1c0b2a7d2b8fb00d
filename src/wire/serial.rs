//! The serial marker protocol (version 1): COBS-framed, CRC-32C-checked marker frames from custom
//! serial mocap hardware. The byte layout, limits and a worked example are in
//! `docs/serial-protocol.md`; this module is its sans-IO implementation.
//!
//! * [`FrameRepr::emit`] writes one frame COBS-encoded between two `0x00` delimiters into a
//!   caller buffer (the simulator and any firmware port use it).
//! * [`Accumulator::feed`] takes whatever bytes a `read` returned, keeps a partial frame in a
//!   fixed buffer, and on each delimiter yields a CRC-checked [`Packet`] or says why the bytes
//!   since the previous delimiter were rejected; it always hands back the input it did not use,
//!   so the caller loops until the read is consumed (the shape of postcard's
//!   `CobsAccumulator::feed`). Garbage, split reads and dropped bytes cost at most the frames they
//!   touch: the next delimiter resynchronises.
//! * [`Packet::new_checked`] validates an unstuffed frame (length, CRC, version, reserved bits);
//!   after it no accessor can fail or panic.
//!
//! Why COBS: it gives a delimiter (`0x00`) that never occurs inside a frame for a worst-case
//! overhead of one byte in 254, so a receiver that joins mid-stream or loses bytes finds the next
//! frame boundary without any length field it would have to trust. Why CRC-32C (Castagnoli,
//! `CRC_32_ISCSI`): a 32-bit CRC catches every burst error up to 32 bits — what a noisy UART line
//! produces — where a checksum does not, Castagnoli's polynomial has a better Hamming distance
//! than the Ethernet CRC-32 at frame lengths like these, and x86 (SSE 4.2) and ARMv8 compute it
//! in hardware.
//!
//! Real-time contract: nothing here allocates, locks, blocks or panics on any input; every
//! length is checked against the bytes present.

use core::fmt;

use crc::{Crc, CRC_32_ISCSI};

/// The protocol version this module speaks (byte 0 of every frame).
pub const VERSION: u8 = 1;
/// Bytes before the first marker record.
pub const HEADER_LEN: usize = 16;
/// Bytes per marker record.
pub const MARKER_LEN: usize = 16;
/// Bytes of the CRC-32C trailer.
pub const CRC_LEN: usize = 4;
/// Most markers one frame may carry. 128 covers a dense face rig (30–60 markers) with room to
/// spare, and keeps the largest frame small enough (2 068 bytes) for a fixed receive buffer and a
/// bounded latency on a 1–3 Mbaud line.
pub const MAX_MARKERS: usize = 128;
/// Smallest valid unstuffed frame (no markers).
pub const MIN_FRAME_LEN: usize = HEADER_LEN + CRC_LEN;
/// Largest valid unstuffed frame: header + 128 markers + CRC = 2 068 bytes.
pub const MAX_FRAME_LEN: usize = HEADER_LEN + MAX_MARKERS * MARKER_LEN + CRC_LEN;
/// Largest COBS encoding of a valid frame, without delimiters (one overhead byte per 254).
pub const MAX_ENCODED_LEN: usize = cobs_max(MAX_FRAME_LEN);
/// Largest frame on the wire including its leading and trailing delimiter (2 079 bytes).
pub const MAX_WIRE_LEN: usize = MAX_ENCODED_LEN + 2;
/// Flag bit 0 of a marker record: the marker is occluded, its position is not a measurement.
pub const FLAG_OCCLUDED: u8 = 0x01;

/// The CRC-32C (Castagnoli; reflected, init and xorout `0xFFFF_FFFF`; check value `0xE306_9283`).
pub const CRC32C: Crc<u32> = Crc::<u32>::new(&CRC_32_ISCSI);

const fn cobs_max(n: usize) -> usize {
    n + n / 254 + if n % 254 > 0 { 1 } else { 0 }
}

/// Field offsets inside an unstuffed frame (all multi-byte fields little-endian).
mod field {
    use core::ops::Range;
    pub const VERSION: usize = 0;
    pub const FLAGS: usize = 1;
    pub const COUNT: Range<usize> = 2..4;
    pub const SEQUENCE: Range<usize> = 4..8;
    pub const TIMESTAMP: Range<usize> = 8..16;
    // Inside a marker record.
    pub const M_ID: Range<usize> = 0..2;
    pub const M_FLAGS: usize = 2;
    pub const M_CONFIDENCE: usize = 3;
    pub const M_X: Range<usize> = 4..8;
    pub const M_Y: Range<usize> = 8..12;
    pub const M_Z: Range<usize> = 12..16;
}

/// Why bytes were not a valid serial frame, or a frame could not be written. Small and `Copy` so
/// it leaves a real-time thread without allocating; each variant says where it failed.
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
pub enum SerialError {
    /// The unstuffed frame has `len` bytes, fewer than header + CRC (20).
    Truncated {
        /// Bytes present.
        len: usize,
    },
    /// The CRC-32C in the trailer does not match the bytes before it.
    CrcMismatch {
        /// CRC carried by the frame.
        carried: u32,
        /// CRC computed over the frame.
        computed: u32,
    },
    /// Byte 0 is not a version this decoder speaks.
    UnsupportedVersion {
        /// The version byte received.
        version: u8,
    },
    /// A reserved bit is set (header flags at offset 1, or a marker's flag bits 1–7); version 1
    /// requires them zero, so a newer sender's meaning is never misread.
    ReservedBits {
        /// Byte offset of the offending byte inside the unstuffed frame.
        offset: usize,
    },
    /// The marker count exceeds [`MAX_MARKERS`].
    TooManyMarkers {
        /// The count field (or the number of markers given to the encoder).
        count: usize,
    },
    /// The frame length does not match its marker count.
    BadLength {
        /// The count field.
        count: usize,
        /// Unstuffed bytes present.
        len: usize,
        /// Bytes the count implies.
        expected: usize,
    },
    /// The bytes between two delimiters are not valid COBS (a run ran past the delimiter:
    /// typically bytes were dropped or garbage was injected).
    Cobs {
        /// Encoded bytes between the delimiters.
        len: usize,
    },
    /// More bytes arrived between two delimiters than the largest valid frame can have; they were
    /// discarded up to the next delimiter.
    Oversize {
        /// Encoded bytes between the delimiters.
        len: usize,
    },
    /// The output buffer is too small for the worst-case encoding of this frame.
    BufferTooSmall {
        /// Bytes needed.
        needed: usize,
        /// Bytes available.
        available: usize,
    },
}

impl fmt::Display for SerialError {
    fn fmt(&self, f: &mut fmt::Formatter<'_>) -> fmt::Result {
        match *self {
            SerialError::Truncated { len } => write!(
                f,
                "serial frame truncated: {len} bytes, at least {MIN_FRAME_LEN} expected"
            ),
            SerialError::CrcMismatch { carried, computed } => write!(
                f,
                "serial frame CRC-32C mismatch: carried {carried:#010x}, computed {computed:#010x}"
            ),
            SerialError::UnsupportedVersion { version } => write!(
                f,
                "serial frame version {version} unsupported (expected {VERSION})"
            ),
            SerialError::ReservedBits { offset } => {
                write!(f, "serial frame: reserved bits set in byte {offset}")
            }
            SerialError::TooManyMarkers { count } => write!(
                f,
                "serial frame: {count} markers, at most {MAX_MARKERS} allowed"
            ),
            SerialError::BadLength {
                count,
                len,
                expected,
            } => write!(
                f,
                "serial frame: {count} markers need {expected} bytes, {len} present"
            ),
            SerialError::Cobs { len } => {
                write!(f, "serial frame: invalid COBS encoding ({len} bytes)")
            }
            SerialError::Oversize { len } => write!(
                f,
                "serial frame: {len} bytes between delimiters, at most {MAX_ENCODED_LEN} allowed"
            ),
            SerialError::BufferTooSmall { needed, available } => write!(
                f,
                "serial encode: buffer of {available} bytes, {needed} needed"
            ),
        }
    }
}

impl std::error::Error for SerialError {}

/// One marker record as sent on the wire.
#[derive(Debug, Clone, Copy, PartialEq, Default)]
pub struct MarkerRecord {
    /// The device's marker id; the decoder maps it to a label slot.
    pub id: u16,
    /// The device could not see the marker this frame; `position` is not a measurement.
    pub occluded: bool,
    /// Tracking confidence, 0 (none) – 255 (full).
    pub confidence: u8,
    /// Position in metres, in the device's frame.
    pub position: [f32; 3],
}

impl MarkerRecord {
    fn write(&self, out: &mut [u8; MARKER_LEN]) {
        out[field::M_ID].copy_from_slice(&self.id.to_le_bytes());
        out[field::M_FLAGS] = if self.occluded { FLAG_OCCLUDED } else { 0 };
        out[field::M_CONFIDENCE] = self.confidence;
        out[field::M_X].copy_from_slice(&self.position[0].to_le_bytes());
        out[field::M_Y].copy_from_slice(&self.position[1].to_le_bytes());
        out[field::M_Z].copy_from_slice(&self.position[2].to_le_bytes());
    }
}

/// A frame to encode: everything but the version, count and CRC, which the encoder derives.
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct FrameRepr<'a> {
    /// Sequence number, incremented by one per frame sent (wrapping); gaps reveal lost frames.
    pub sequence: u32,
    /// Device timestamp of the sample, microseconds on the device's clock.
    pub timestamp_us: u64,
    /// The markers, at most [`MAX_MARKERS`].
    pub markers: &'a [MarkerRecord],
}

impl FrameRepr<'_> {
    /// Unstuffed length of this frame (header + markers + CRC).
    pub fn frame_len(&self) -> usize {
        HEADER_LEN + self.markers.len() * MARKER_LEN + CRC_LEN
    }

    /// Bytes [`FrameRepr::emit`] needs at most: the worst-case COBS length plus two delimiters.
    pub fn buffer_len(&self) -> usize {
        cobs_max(self.frame_len()) + 2
    }

    fn header(&self) -> Result<[u8; HEADER_LEN], SerialError> {
        let count = self.markers.len();
        if count > MAX_MARKERS {
            return Err(SerialError::TooManyMarkers { count });
        }
        let mut h = [0u8; HEADER_LEN];
        h[field::VERSION] = VERSION;
        h[field::FLAGS] = 0;
        // `count <= 128` was checked above, so the cast cannot truncate.
        h[field::COUNT].copy_from_slice(&(count as u16).to_le_bytes());
        h[field::SEQUENCE].copy_from_slice(&self.sequence.to_le_bytes());
        h[field::TIMESTAMP].copy_from_slice(&self.timestamp_us.to_le_bytes());
        Ok(h)
    }

    /// Writes the unstuffed frame (what [`Accumulator::feed`] yields and a packet log stores) into
    /// `out`; returns its length.
    pub fn emit_unstuffed(&self, out: &mut [u8]) -> Result<usize, SerialError> {
        let header = self.header()?;
        let len = self.frame_len();
        let available = out.len();
        let out = out.get_mut(..len).ok_or(SerialError::BufferTooSmall {
            needed: len,
            available,
        })?;
        out[..HEADER_LEN].copy_from_slice(&header);
        for (m, chunk) in self
            .markers
            .iter()
            .zip(out[HEADER_LEN..len - CRC_LEN].chunks_exact_mut(MARKER_LEN))
        {
            let mut rec = [0u8; MARKER_LEN];
            m.write(&mut rec);
            chunk.copy_from_slice(&rec);
        }
        let crc = CRC32C.checksum(&out[..len - CRC_LEN]);
        out[len - CRC_LEN..].copy_from_slice(&crc.to_le_bytes());
        Ok(len)
    }

    /// Writes the frame as it goes on the wire — `0x00`, the COBS encoding of the unstuffed frame,
    /// `0x00` — into `out` and returns the bytes written. The leading delimiter costs one byte and
    /// isolates the frame from any garbage the line picked up since the previous one.
    pub fn emit(&self, out: &mut [u8]) -> Result<usize, SerialError> {
        let header = self.header()?;
        let needed = self.buffer_len();
        let available = out.len();
        let out = out
            .get_mut(..needed)
            .ok_or(SerialError::BufferTooSmall { needed, available })?;
        out[0] = 0;
        let mut digest = CRC32C.digest();
        let n = {
            let mut enc = cobs::CobsEncoder::new(&mut out[1..needed - 1]);
            // The buffer holds the worst case, so the encoder cannot run out of room; map the
            // impossible error anyway rather than unwrap.
            let full = SerialError::BufferTooSmall { needed, available };
            digest.update(&header);
            enc.push(&header).map_err(|()| full)?;
            for m in self.markers {
                let mut rec = [0u8; MARKER_LEN];
                m.write(&mut rec);
                digest.update(&rec);
                enc.push(&rec).map_err(|()| full)?;
            }
            enc.push(&digest.finalize().to_le_bytes())
                .map_err(|()| full)?;
            enc.finalize().map_err(|()| full)?
        };
        out[1 + n] = 0;
        Ok(n + 2)
    }
}

/// A checked view of one unstuffed frame. Construct it with [`Packet::new_checked`]; afterwards
/// every accessor is infallible and cannot panic.
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
pub struct Packet<'a> {
    bytes: &'a [u8],
    count: usize,
}

impl<'a> Packet<'a> {
    /// Validates `bytes` as one unstuffed frame: length, then CRC (so a corrupted frame reports a
    /// CRC mismatch rather than whatever field the corruption hit), then version, reserved bits,
    /// marker count against length.
    pub fn new_checked(bytes: &'a [u8]) -> Result<Self, SerialError> {
        let len = bytes.len();
        if len < MIN_FRAME_LEN {
            return Err(SerialError::Truncated { len });
        }
        let (body, trailer) = bytes.split_at(len - CRC_LEN);
        let carried = u32::from_le_bytes([trailer[0], trailer[1], trailer[2], trailer[3]]);
        let computed = CRC32C.checksum(body);
        if carried != computed {
            return Err(SerialError::CrcMismatch { carried, computed });
        }
        let version = bytes[field::VERSION];
        if version != VERSION {
            return Err(SerialError::UnsupportedVersion { version });
        }
        if bytes[field::FLAGS] != 0 {
            return Err(SerialError::ReservedBits {
                offset: field::FLAGS,
            });
        }
        let count = usize::from(u16::from_le_bytes([bytes[2], bytes[3]]));
        if count > MAX_MARKERS {
            return Err(SerialError::TooManyMarkers { count });
        }
        let expected = HEADER_LEN + count * MARKER_LEN + CRC_LEN;
        if len != expected {
            return Err(SerialError::BadLength {
                count,
                len,
                expected,
            });
        }
        for i in 0..count {
            let offset = HEADER_LEN + i * MARKER_LEN + field::M_FLAGS;
            if bytes[offset] & !FLAG_OCCLUDED != 0 {
                return Err(SerialError::ReservedBits { offset });
            }
        }
        Ok(Packet { bytes, count })
    }

    /// The unstuffed frame bytes (including the CRC trailer).
    pub fn as_bytes(&self) -> &'a [u8] {
        self.bytes
    }

    /// Protocol version (always [`VERSION`] for a checked packet).
    pub fn version(&self) -> u8 {
        self.bytes[field::VERSION]
    }

    /// Sequence number.
    pub fn sequence(&self) -> u32 {
        u32::from_le_bytes(le4(&self.bytes[field::SEQUENCE]))
    }

    /// Device timestamp in microseconds.
    pub fn timestamp_us(&self) -> u64 {
        let b = &self.bytes[field::TIMESTAMP];
        u64::from_le_bytes([b[0], b[1], b[2], b[3], b[4], b[5], b[6], b[7]])
    }

    /// Number of marker records.
    pub fn marker_count(&self) -> usize {
        self.count
    }

    /// Marker record `i`, or `None` past the end.
    pub fn marker(&self, i: usize) -> Option<MarkerRecord> {
        if i >= self.count {
            return None;
        }
        let r = &self.bytes[HEADER_LEN + i * MARKER_LEN..HEADER_LEN + (i + 1) * MARKER_LEN];
        Some(MarkerRecord {
            id: u16::from_le_bytes([r[0], r[1]]),
            occluded: r[field::M_FLAGS] & FLAG_OCCLUDED != 0,
            confidence: r[field::M_CONFIDENCE],
            position: [
                f32::from_le_bytes(le4(&r[field::M_X])),
                f32::from_le_bytes(le4(&r[field::M_Y])),
                f32::from_le_bytes(le4(&r[field::M_Z])),
            ],
        })
    }

    /// The marker records in order.
    pub fn markers(&self) -> impl ExactSizeIterator<Item = MarkerRecord> + 'a {
        let p = *self;
        (0..self.count).map(move |i| p.marker(i).unwrap_or_default())
    }
}

/// Four bytes of a slice known to hold exactly four (the field ranges above).
fn le4(b: &[u8]) -> [u8; 4] {
    let mut a = [0u8; 4];
    for (d, s) in a.iter_mut().zip(b) {
        *d = *s;
    }
    a
}

/// What an [`Accumulator`] has counted since it was created.
#[derive(Debug, Clone, Copy, PartialEq, Eq, Default)]
pub struct Counters {
    /// Bytes fed.
    pub bytes: u64,
    /// Valid frames yielded.
    pub frames: u64,
    /// Frames rejected for a CRC mismatch.
    pub crc_errors: u64,
    /// Byte runs between delimiters that were not valid COBS.
    pub cobs_errors: u64,
    /// Byte runs longer than any valid frame.
    pub oversize: u64,
    /// CRC-valid frames rejected for their content (version, reserved bits, count, length).
    pub malformed: u64,
    /// Frames missing according to the sequence numbers (sum of forward gaps).
    pub lost_frames: u64,
    /// Sequence numbers that went backwards or repeated (a device restart or a duplicate).
    pub sequence_restarts: u64,
    /// Bytes skipped before the first delimiter after [`Accumulator::new`] / [`Accumulator::reset`]
    /// (the tail of a frame the receiver joined in the middle of).
    pub skipped_bytes: u64,
}

/// What one [`Accumulator::feed`] call produced. Every variant but `Consumed` hands back the input
/// bytes it did not look at yet; feed them again.
#[derive(Debug)]
pub enum FeedResult<'buf, 'input> {
    /// All input was consumed without completing a frame.
    Consumed,
    /// A delimiter closed a valid frame.
    Frame {
        /// The frame, borrowed from the accumulator's buffer until the next `feed`.
        packet: Packet<'buf>,
        /// Input after the delimiter.
        remaining: &'input [u8],
    },
    /// A delimiter closed bytes that are not a valid frame (already counted).
    Error {
        /// Why.
        error: SerialError,
        /// Input after the delimiter.
        remaining: &'input [u8],
    },
}

/// Feed-style receiver: a fixed buffer of [`MAX_FRAME_LEN`] bytes, COBS-decoded on the fly.
///
/// No allocation (the buffer is inline, ~2 KiB — box the accumulator if that is too much stack),
/// no panic on any input, constant work per byte.
#[derive(Debug)]
pub struct Accumulator {
    buf: [u8; MAX_FRAME_LEN],
    /// Decoded bytes in `buf`.
    len: usize,
    /// Encoded bytes since the last delimiter.
    raw: usize,
    state: cobs::DecoderState,
    /// The run since the last delimiter is longer than any frame; discard until the delimiter.
    overflow: bool,
    /// No delimiter seen since creation/reset: bytes are the tail of an unknown frame.
    syncing: bool,
    last_sequence: Option<u32>,
    counters: Counters,
}

impl Default for Accumulator {
    fn default() -> Self {
        Self::new()
    }
}

impl Accumulator {
    /// An empty accumulator waiting for its first delimiter.
    pub fn new() -> Self {
        Accumulator {
            buf: [0; MAX_FRAME_LEN],
            len: 0,
            raw: 0,
            state: cobs::DecoderState::Idle,
            overflow: false,
            syncing: true,
            last_sequence: None,
            counters: Counters::default(),
        }
    }

    /// Drops any partial frame and the sequence history (after reconnecting to a device, whose
    /// stream restarts somewhere unknown) and waits for the next delimiter. Counters are kept.
    pub fn reset(&mut self) {
        self.len = 0;
        self.raw = 0;
        self.state = cobs::DecoderState::Idle;
        self.overflow = false;
        self.syncing = true;
        self.last_sequence = None;
    }

    /// Totals so far.
    pub fn counters(&self) -> Counters {
        self.counters
    }

    /// Consumes `input` up to and including the next delimiter that completes a frame or an
    /// error, and returns the outcome with the rest of the input.
    pub fn feed<'buf, 'input>(&'buf mut self, input: &'input [u8]) -> FeedResult<'buf, 'input> {
        for (i, &byte) in input.iter().enumerate() {
            self.counters.bytes += 1;
            if byte != 0 {
                self.push_byte(byte);
                continue;
            }
            let remaining = &input[i + 1..];
            match self.close() {
                Closed::Empty => continue,
                Closed::Error(error) => return FeedResult::Error { error, remaining },
                Closed::Frame(len) => {
                    return match Packet::new_checked(&self.buf[..len]) {
                        Ok(packet) => {
                            self.counters.frames += 1;
                            let seq = packet.sequence();
                            if let Some(last) = self.last_sequence {
                                let d = seq.wrapping_sub(last);
                                if d == 0 || d >= 1 << 31 {
                                    self.counters.sequence_restarts += 1;
                                } else {
                                    self.counters.lost_frames += u64::from(d - 1);
                                }
                            }
                            self.last_sequence = Some(seq);
                            FeedResult::Frame { packet, remaining }
                        }
                        Err(error) => {
                            match error {
                                SerialError::CrcMismatch { .. } => self.counters.crc_errors += 1,
                                _ => self.counters.malformed += 1,
                            }
                            FeedResult::Error { error, remaining }
                        }
                    };
                }
            }
        }
        FeedResult::Consumed
    }

    fn push_byte(&mut self, byte: u8) {
        if self.syncing {
            self.counters.skipped_bytes += 1;
            return;
        }
        self.raw += 1;
        if self.overflow {
            return;
        }
        // `NoData` (an overhead byte) stores nothing; `DataComplete` and `Err` need a zero byte,
        // which never reaches this function.
        if let Ok(cobs::DecodeResult::DataContinue(b)) = self.state.feed(byte) {
            if let Some(slot) = self.buf.get_mut(self.len) {
                *slot = b;
                self.len += 1;
            } else {
                self.overflow = true;
            }
        }
        if self.raw > MAX_ENCODED_LEN {
            self.overflow = true;
        }
    }

    /// A delimiter arrived: classify the run before it and start a new one.
    fn close(&mut self) -> Closed {
        let raw = self.raw;
        let overflow = self.overflow;
        let was_syncing = self.syncing;
        let result = if was_syncing || raw == 0 {
            Closed::Empty
        } else if overflow {
            self.counters.oversize += 1;
            Closed::Error(SerialError::Oversize { len: raw })
        } else {
            match self.state.feed(0) {
                Ok(cobs::DecodeResult::DataComplete) => Closed::Frame(self.len),
                _ => {
                    self.counters.cobs_errors += 1;
                    Closed::Error(SerialError::Cobs { len: raw })
                }
            }
        };
        // A completed frame's bytes stay in `buf[..len]` for the caller's `Packet` (borrowed until
        // the next `feed`); the next byte fed starts a new frame at offset 0.
        self.len = 0;
        self.raw = 0;
        self.state = cobs::DecoderState::Idle;
        self.overflow = false;
        self.syncing = false;
        result
    }
}

enum Closed {
    Empty,
    /// A COBS-valid run of this many decoded bytes.
    Frame(usize),
    Error(SerialError),
}

#[cfg(test)]
mod tests {
    use super::*;

    /// The worked example of `docs/serial-protocol.md` ("Worked example"), byte for byte.
    const EXAMPLE_MARKERS: [MarkerRecord; 2] = [
        MarkerRecord {
            id: 0,
            occluded: false,
            confidence: 255,
            position: [0.0, 1.5, -0.25],
        },
        MarkerRecord {
            id: 1,
            occluded: true,
            confidence: 0,
            position: [0.0, 0.0, 0.0],
        },
    ];
    const EXAMPLE_UNSTUFFED: [u8; 52] = [
        0x01, 0x00, 0x02, 0x00, 0x07, 0x00, 0x00, 0x00, 0x40, 0x42, 0x0f, 0x00, 0x00, 0x00, 0x00,
        0x00, // header
        0x00, 0x00, 0x00, 0xff, 0x00, 0x00, 0x00, 0x00, 0x00, 0x00, 0xc0, 0x3f, 0x00, 0x00, 0x80,
        0xbe, // marker 0
        0x01, 0x00, 0x01, 0x00, 0x00, 0x00, 0x00, 0x00, 0x00, 0x00, 0x00, 0x00, 0x00, 0x00, 0x00,
        0x00, // marker 1
        0x09, 0x50, 0xb9, 0xd7, // CRC-32C 0xd7b95009
    ];
    const EXAMPLE_WIRE: [u8; 55] = [
        0x00, 0x02, 0x01, 0x02, 0x02, 0x02, 0x07, 0x01, 0x01, 0x04, 0x40, 0x42, 0x0f, 0x01, 0x01,
        0x01, 0x01, 0x01, 0x01, 0x01, 0x02, 0xff, 0x01, 0x01, 0x01, 0x01, 0x01, 0x03, 0xc0, 0x3f,
        0x01, 0x04, 0x80, 0xbe, 0x01, 0x02, 0x01, 0x01, 0x01, 0x01, 0x01, 0x01, 0x01, 0x01, 0x01,
        0x01, 0x01, 0x01, 0x01, 0x05, 0x09, 0x50, 0xb9, 0xd7, 0x00,
    ];

    fn example() -> FrameRepr<'static> {
        FrameRepr {
            sequence: 7,
            timestamp_us: 1_000_000,
            markers: &EXAMPLE_MARKERS,
        }
    }

    #[test]
    fn crc_is_castagnoli() {
        assert_eq!(CRC32C.checksum(b"123456789"), 0xe306_9283);
        assert_eq!(CRC32C.checksum(&EXAMPLE_UNSTUFFED[..48]), 0xd7b9_5009);
    }

    #[test]
    fn limits_match_the_document() {
        assert_eq!(MAX_FRAME_LEN, 2068);
        assert_eq!(MAX_ENCODED_LEN, 2077);
        assert_eq!(MAX_WIRE_LEN, 2079);
    }

    #[test]
    fn worked_example_encodes_byte_for_byte() {
        let mut raw = [0u8; 64];
        let n = example().emit_unstuffed(&mut raw).unwrap();
        assert_eq!(&raw[..n], &EXAMPLE_UNSTUFFED[..]);
        let mut wire = [0xaa_u8; 80];
        let n = example().emit(&mut wire).unwrap();
        assert_eq!(&wire[..n], &EXAMPLE_WIRE[..]);
    }

    #[test]
    fn worked_example_decodes() {
        let mut acc = Accumulator::new();
        let FeedResult::Frame { packet, remaining } = acc.feed(&EXAMPLE_WIRE) else {
            panic!("no frame");
        };
        assert_eq!(remaining, &[] as &[u8]);
        assert_eq!(packet.as_bytes(), &EXAMPLE_UNSTUFFED[..]);
        assert_eq!(packet.version(), 1);
        assert_eq!(packet.sequence(), 7);
        assert_eq!(packet.timestamp_us(), 1_000_000);
        let got: Vec<MarkerRecord> = packet.markers().collect();
        assert_eq!(got, EXAMPLE_MARKERS);
        assert_eq!(packet.marker(2), None);
        assert_eq!(acc.counters().frames, 1);
    }

    #[test]
    fn emit_checks_buffer_and_count() {
        let mut small = [0u8; 54];
        assert_eq!(
            example().emit(&mut small),
            Err(SerialError::BufferTooSmall {
                needed: example().buffer_len(),
                available: 54
            })
        );
        let many = [MarkerRecord::default(); MAX_MARKERS + 1];
        let f = FrameRepr {
            sequence: 0,
            timestamp_us: 0,
            markers: &many,
        };
        let mut big = [0u8; 4096];
        assert_eq!(
            f.emit(&mut big),
            Err(SerialError::TooManyMarkers { count: 129 })
        );
        // The largest frame fits MAX_WIRE_LEN exactly in the worst case.
        let max = [MarkerRecord {
            id: 0x0101,
            occluded: true,
            confidence: 1,
            position: [1.0; 3],
        }; MAX_MARKERS];
        let f = FrameRepr {
            sequence: u32::MAX,
            timestamp_us: u64::MAX,
            markers: &max,
        };
        assert_eq!(f.buffer_len(), MAX_WIRE_LEN);
        let n = f.emit(&mut big).unwrap();
        assert!(n <= MAX_WIRE_LEN);
        let mut acc = Accumulator::new();
        let FeedResult::Frame { packet, .. } = acc.feed(&big[..n]) else {
            panic!("largest frame rejected");
        };
        assert_eq!(packet.marker_count(), MAX_MARKERS);
    }

    /// Re-encodes a tampered unstuffed frame with a fresh CRC (so only the field check can fail).
    fn with_crc(mut raw: Vec<u8>) -> Vec<u8> {
        let n = raw.len();
        let crc = CRC32C.checksum(&raw[..n - CRC_LEN]);
        raw[n - CRC_LEN..].copy_from_slice(&crc.to_le_bytes());
        raw
    }

    #[test]
    fn checked_packet_names_each_fault() {
        let good = EXAMPLE_UNSTUFFED.to_vec();
        assert_eq!(
            Packet::new_checked(&good[..19]),
            Err(SerialError::Truncated { len: 19 })
        );
        let mut bad = good.clone();
        bad[20] ^= 0x40;
        assert!(matches!(
            Packet::new_checked(&bad),
            Err(SerialError::CrcMismatch {
                carried: 0xd7b9_5009,
                ..
            })
        ));
        let mut v = good.clone();
        v[0] = 2;
        assert_eq!(
            Packet::new_checked(&with_crc(v)),
            Err(SerialError::UnsupportedVersion { version: 2 })
        );
        let mut v = good.clone();
        v[1] = 0x80;
        assert_eq!(
            Packet::new_checked(&with_crc(v)),
            Err(SerialError::ReservedBits { offset: 1 })
        );
        let mut v = good.clone();
        v[32 + 2] = 0x03;
        assert_eq!(
            Packet::new_checked(&with_crc(v)),
            Err(SerialError::ReservedBits { offset: 34 })
        );
        let mut v = good.clone();
        v[2] = 3;
        assert_eq!(
            Packet::new_checked(&with_crc(v)),
            Err(SerialError::BadLength {
                count: 3,
                len: 52,
                expected: 68
            })
        );
        let mut v = good.clone();
        v[2] = 200;
        assert_eq!(
            Packet::new_checked(&with_crc(v)),
            Err(SerialError::TooManyMarkers { count: 200 })
        );
    }

    #[test]
    fn accumulator_counts_and_resyncs() {
        let mut acc = Accumulator::new();
        // Tail of a frame joined mid-stream: skipped, not an error.
        assert!(matches!(acc.feed(&[5, 6, 7]), FeedResult::Consumed));
        // A run with a COBS code pointing past the delimiter, then a good frame.
        let mut stream = vec![0x00, 0x09, 0x01];
        stream.extend_from_slice(&EXAMPLE_WIRE);
        let FeedResult::Error { error, remaining } = acc.feed(&stream) else {
            panic!("expected a COBS error");
        };
        assert_eq!(error, SerialError::Cobs { len: 2 });
        let FeedResult::Frame { packet, remaining } = acc.feed(remaining) else {
            panic!("frame lost after garbage");
        };
        assert_eq!(packet.sequence(), 7);
        assert!(remaining.is_empty());
        // Oversize run.
        let long = vec![0x01; MAX_ENCODED_LEN + 10];
        assert!(matches!(acc.feed(&long), FeedResult::Consumed));
        let FeedResult::Error { error, .. } = acc.feed(&[0]) else {
            panic!("expected oversize");
        };
        assert_eq!(
            error,
            SerialError::Oversize {
                len: MAX_ENCODED_LEN + 10
            }
        );
        // A sequence gap of 3 and a restart.
        for seq in [11u32, 3] {
            let f = FrameRepr {
                sequence: seq,
                ..example()
            };
            let mut w = [0u8; 80];
            let n = f.emit(&mut w).unwrap();
            assert!(matches!(acc.feed(&w[..n]), FeedResult::Frame { .. }));
        }
        let c = acc.counters();
        assert_eq!(c.frames, 3);
        assert_eq!(c.cobs_errors, 1);
        assert_eq!(c.oversize, 1);
        assert_eq!(c.lost_frames, 3);
        assert_eq!(c.sequence_restarts, 1);
        assert_eq!(c.skipped_bytes, 3);
        // A corrupted byte inside a frame is a CRC error (or COBS error if it hit a code byte).
        let mut w = EXAMPLE_WIRE;
        w[12] ^= 0x10;
        let FeedResult::Error { error, .. } = acc.feed(&w) else {
            panic!("corruption not detected");
        };
        assert!(matches!(error, SerialError::CrcMismatch { .. }));
        assert_eq!(acc.counters().crc_errors, 1);
    }
}
