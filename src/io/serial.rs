//! The serial marker source: a [`PacketSource`] over a serial device (UART, USB CDC-ACM,
//! pseudo-terminal) speaking the protocol of `docs/serial-protocol.md`, and the [`FrameDecoder`]
//! that turns its packets into [`MarkerFrame`]s.
//!
//! # What a packet is
//!
//! [`SerialReader::next_packet`] yields **one unstuffed, CRC-checked frame** per call (header,
//! marker records and CRC trailer, without COBS and delimiters). That is what a recorder wrapped
//! around the source logs, so a replayed log needs no COBS decoder and [`SerialDecoder`] sees the
//! same bytes live and replayed; it checks them again, because a log on disk can be damaged.
//! Rejected bytes never vanish: each rejected frame is counted in [`SerialStats`] and returned as
//! [`SourceError::Rejected`] (malformed, with the error and its [`MalformedReason`]: an oversize
//! run is *too large*, a CRC, COBS or content error *corrupt*), so the pipeline counts it in its
//! *malformed* bucket and reports it at its rate limit.
//!
//! # Reconnection
//!
//! When the device goes away — EOF, `EIO`, a hang-up (`POLLHUP`, a pty master closed), a USB
//! adapter unplugged — the reader closes it, returns one `SourceError::Io { retry: true }` and
//! from then on tries to open the same path again with doubling back-off
//! ([`SerialConfig::backoff_min`] → [`SerialConfig::backoff_max`], 50 ms → 2 s by default). While
//! it waits, `next_packet` sleeps at most [`SerialConfig::read_timeout`] and returns
//! [`SourceError::Timeout`], so the pipeline's reader still checks its stop flag. State changes
//! are logged (`tracing`), published in [`SerialStats::state`] and, if asked for, sent as
//! [`SerialEvent`]s over a bounded channel with `try_send` (never blocks).
//!
//! Bytes still in the tty's input buffer when the device hangs up are not read: serialport
//! reports `POLLHUP` before reading, and draining them first would not help either, because the
//! kernel's hang-up (`tty_vhangup`) flushes the line discipline — on Linux a `read` of a pty
//! slave whose master has closed returns 0 at once even with bytes written just before the close
//! (checked on 6.18). Frames cut off by a hang-up are lost whatever the reader does; the loss
//! shows as the counted disconnect (the sequence history restarts with the reconnect).
//!
//! # Real-time contract
//!
//! While connected, `next_packet` makes one `read` (poll + read, bounded by `read_timeout`) into a
//! buffer allocated at set-up, feeds the sans-IO [`Accumulator`] and copies the frame out: **no
//! allocation, no lock, no blocking call but the read** (`tests/serial_alloc.rs` counts). Opening
//! the device after a loss allocates (serialport builds a path string) — that happens only on a
//! reconnect, never per frame.

use std::io::{ErrorKind, Read};
use std::path::Path;
use std::sync::atomic::{AtomicU64, AtomicU8, Ordering};
use std::sync::Arc;
use std::time::{Duration, Instant};

use crossbeam_channel::Sender;
use serialport::TTYPort;

use crate::pipeline::{
    clock, Decoded, ErrorText, FrameDecoder, FrameFull, MalformedReason, Marker, MarkerFrame,
    PacketKind, PacketSource, Received, Rejected, SourceError,
};
use crate::wire::serial::{Accumulator, Counters, FeedResult, Packet, SerialError};

/// Bytes one `read` may return; a few frames' worth, so a burst after a stall drains quickly.
const READ_BUF_LEN: usize = 8192;

/// How to open and keep open a serial device.
#[derive(Debug, Clone, PartialEq, Eq)]
pub struct SerialConfig {
    /// Device path (`/dev/ttyUSB0`, `/dev/ttyACM0`, a pty slave, a symlink to one).
    pub path: String,
    /// Line rate in baud (ignored by pseudo-terminals).
    pub baud: u32,
    /// Longest a `read` waits, and so the longest `next_packet` blocks (default 100 ms).
    pub read_timeout: Duration,
    /// First reconnect delay after a loss (default 50 ms); doubled after each failed attempt.
    pub backoff_min: Duration,
    /// Cap of the reconnect delay (default 2 s).
    pub backoff_max: Duration,
    /// Open with `TIOCEXCL` + an exclusive `flock` so no second program reads the same device and
    /// steals half the bytes (default `true`).
    pub exclusive: bool,
}

impl SerialConfig {
    /// Defaults for `path` at `baud`.
    pub fn new(path: impl Into<String>, baud: u32) -> Self {
        SerialConfig {
            path: path.into(),
            baud,
            read_timeout: Duration::from_millis(100),
            backoff_min: Duration::from_millis(50),
            backoff_max: Duration::from_secs(2),
            exclusive: true,
        }
    }
}

/// Link state of a [`SerialReader`].
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
#[repr(u8)]
pub enum LinkState {
    /// The device is open and being read.
    Connected = 0,
    /// The device was lost or could not be opened; reopening with back-off.
    Reconnecting = 1,
}

/// A state change of a [`SerialReader`], for a control thread or the CLI.
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
pub enum SerialEvent {
    /// The device is open (after start-up or after a loss); `attempts` opens it took.
    Connected {
        /// Open attempts since the loss (1 = first try).
        attempts: u32,
    },
    /// The open device failed; the reader is reconnecting.
    Lost {
        /// What the read reported (`UnexpectedEof` for EOF, `BrokenPipe` for a hang-up).
        kind: ErrorKind,
    },
    /// An open attempt failed (reported for the first failure after a loss only, then silently
    /// retried; the attempt count is in [`SerialStats`]).
    OpenFailed {
        /// Why.
        kind: ErrorKind,
    },
}

/// Counters shared between the reader (on the pipeline's thread) and whoever watches it.
/// Atomics with relaxed ordering: each value is exact, a snapshot across fields is approximate.
#[derive(Debug, Default)]
pub struct SerialStats {
    state: AtomicU8,
    /// Bytes read from the device.
    pub bytes: AtomicU64,
    /// Valid frames yielded.
    pub frames: AtomicU64,
    /// Frames rejected for a CRC mismatch.
    pub crc_errors: AtomicU64,
    /// Byte runs that were not valid COBS.
    pub cobs_errors: AtomicU64,
    /// Byte runs longer than the largest frame.
    pub oversize: AtomicU64,
    /// CRC-valid frames with invalid content.
    pub malformed: AtomicU64,
    /// Frames missing by sequence number.
    pub lost_frames: AtomicU64,
    /// Sequence restarts (device reset, duplicate).
    pub sequence_restarts: AtomicU64,
    /// Bytes skipped while synchronising to the first delimiter.
    pub skipped_bytes: AtomicU64,
    /// Times the device was lost.
    pub disconnects: AtomicU64,
    /// Open attempts that failed.
    pub open_failures: AtomicU64,
}

impl SerialStats {
    /// The current link state.
    pub fn state(&self) -> LinkState {
        if self.state.load(Ordering::Relaxed) == LinkState::Connected as u8 {
            LinkState::Connected
        } else {
            LinkState::Reconnecting
        }
    }

    fn set_state(&self, s: LinkState) {
        self.state.store(s as u8, Ordering::Relaxed);
    }

    fn store(&self, c: &Counters) {
        let r = Ordering::Relaxed;
        self.bytes.store(c.bytes, r);
        self.frames.store(c.frames, r);
        self.crc_errors.store(c.crc_errors, r);
        self.cobs_errors.store(c.cobs_errors, r);
        self.oversize.store(c.oversize, r);
        self.malformed.store(c.malformed, r);
        self.lost_frames.store(c.lost_frames, r);
        self.sequence_restarts.store(c.sequence_restarts, r);
        self.skipped_bytes.store(c.skipped_bytes, r);
    }
}

/// The device could not be opened at set-up.
#[derive(Debug)]
pub struct SerialOpenError {
    /// The device path.
    pub path: String,
    /// The baud rate asked for.
    pub baud: u32,
    /// What serialport reported.
    pub source: serialport::Error,
}

impl std::fmt::Display for SerialOpenError {
    fn fmt(&self, f: &mut std::fmt::Formatter<'_>) -> std::fmt::Result {
        write!(
            f,
            "cannot open serial device {} at {} baud: {}",
            self.path, self.baud, self.source
        )
    }
}

impl std::error::Error for SerialOpenError {
    fn source(&self) -> Option<&(dyn std::error::Error + 'static)> {
        Some(&self.source)
    }
}

/// A serial device as a [`PacketSource`] of unstuffed, CRC-checked frames that reconnects by
/// itself (see the module documentation).
pub struct SerialReader {
    config: SerialConfig,
    port: Option<TTYPort>,
    acc: Box<Accumulator>,
    rbuf: Box<[u8]>,
    /// Unconsumed bytes `rbuf[start..end]` of the last read, and when that read returned.
    start: usize,
    end: usize,
    read_ns: u64,
    backoff: Duration,
    next_attempt: Instant,
    attempts: u32,
    stats: Arc<SerialStats>,
    events: Option<Sender<SerialEvent>>,
    /// Device losses so far ([`PacketSource::epoch`]).
    epoch: u64,
}

impl std::fmt::Debug for SerialReader {
    fn fmt(&self, f: &mut std::fmt::Formatter<'_>) -> std::fmt::Result {
        f.debug_struct("SerialReader")
            .field("path", &self.config.path)
            .field("state", &self.stats.state())
            .finish_non_exhaustive()
    }
}

fn open_port(config: &SerialConfig) -> Result<TTYPort, serialport::Error> {
    let mut port = serialport::new(config.path.as_str(), config.baud)
        .timeout(config.read_timeout)
        .open_native()?;
    if !config.exclusive {
        port.set_exclusive(false)?;
    }
    Ok(port)
}

fn serial_kind(e: &serialport::Error) -> ErrorKind {
    match e.kind() {
        serialport::ErrorKind::NoDevice => ErrorKind::NotFound,
        serialport::ErrorKind::InvalidInput => ErrorKind::InvalidInput,
        serialport::ErrorKind::Io(k) => k,
        serialport::ErrorKind::Unknown => ErrorKind::Other,
    }
}

impl SerialReader {
    /// Opens the device now (a wrong path or a busy device is reported at set-up, naming the
    /// path); later losses are retried.
    pub fn open(config: SerialConfig) -> Result<Self, SerialOpenError> {
        let port = open_port(&config).map_err(|source| SerialOpenError {
            path: config.path.clone(),
            baud: config.baud,
            source,
        })?;
        let mut r = Self::new(config);
        r.connected(port);
        Ok(r)
    }

    /// A reader that opens the device on the first `next_packet` and keeps retrying until it
    /// appears (for hardware that is plugged in after the bridge starts).
    pub fn new(config: SerialConfig) -> Self {
        let backoff = config.backoff_min;
        let stats = Arc::new(SerialStats::default());
        stats.set_state(LinkState::Reconnecting);
        SerialReader {
            config,
            port: None,
            acc: Box::new(Accumulator::new()),
            rbuf: vec![0u8; READ_BUF_LEN].into_boxed_slice(),
            start: 0,
            end: 0,
            read_ns: 0,
            backoff,
            next_attempt: Instant::now(),
            attempts: 0,
            stats,
            events: None,
            epoch: 0,
        }
    }

    /// Sends state changes to `events` (with `try_send`: a full channel drops the event, the
    /// counters still have it).
    pub fn with_events(mut self, events: Sender<SerialEvent>) -> Self {
        self.events = Some(events);
        self
    }

    /// The shared counters and link state.
    pub fn stats(&self) -> Arc<SerialStats> {
        Arc::clone(&self.stats)
    }

    /// The configuration in use.
    pub fn config(&self) -> &SerialConfig {
        &self.config
    }

    fn event(&self, e: SerialEvent) {
        if let Some(tx) = &self.events {
            let _ = tx.try_send(e);
        }
    }

    fn connected(&mut self, port: TTYPort) {
        self.port = Some(port);
        // The stream restarts at an unknown point: drop any partial frame and the sequence
        // history, wait for the next delimiter.
        self.acc.reset();
        self.start = 0;
        self.end = 0;
        let attempts = self.attempts.max(1);
        self.attempts = 0;
        self.backoff = self.config.backoff_min;
        self.stats.set_state(LinkState::Connected);
        tracing::info!(path = %self.config.path, attempts, "serial device connected");
        self.event(SerialEvent::Connected { attempts });
    }

    fn lost(&mut self, kind: ErrorKind) -> SourceError {
        self.port = None;
        self.epoch += 1;
        self.start = 0;
        self.end = 0;
        self.stats.set_state(LinkState::Reconnecting);
        self.stats.disconnects.fetch_add(1, Ordering::Relaxed);
        self.backoff = self.config.backoff_min;
        self.next_attempt = Instant::now() + self.backoff;
        tracing::warn!(path = %self.config.path, ?kind, "serial device lost; reconnecting");
        self.event(SerialEvent::Lost { kind });
        SourceError::Io { kind, retry: true }
    }

    /// Waits (bounded) for the next open attempt and makes it. `Ok(())` when connected.
    fn reconnect(&mut self) -> Result<(), SourceError> {
        let now = Instant::now();
        if now < self.next_attempt {
            std::thread::sleep((self.next_attempt - now).min(self.config.read_timeout));
            if Instant::now() < self.next_attempt {
                return Err(SourceError::Timeout);
            }
        }
        self.attempts += 1;
        match open_port(&self.config) {
            Ok(port) => {
                self.connected(port);
                Ok(())
            }
            Err(e) => {
                let kind = serial_kind(&e);
                self.stats.open_failures.fetch_add(1, Ordering::Relaxed);
                if self.attempts == 1 {
                    tracing::warn!(path = %self.config.path, error = %e, "serial device open failed; retrying");
                    self.event(SerialEvent::OpenFailed { kind });
                }
                self.next_attempt = Instant::now() + self.backoff;
                self.backoff = (self.backoff * 2).min(self.config.backoff_max);
                Err(SourceError::Timeout)
            }
        }
    }
}

impl PacketSource for SerialReader {
    fn next_packet(&mut self, buf: &mut [u8]) -> Result<Received, SourceError> {
        if self.port.is_none() {
            self.reconnect()?;
        }
        let deadline = Instant::now() + self.config.read_timeout;
        loop {
            // Drain what the last read returned before reading again.
            while self.start < self.end {
                let input = &self.rbuf[self.start..self.end];
                let outcome = match self.acc.feed(input) {
                    FeedResult::Consumed => {
                        self.start = self.end;
                        None
                    }
                    FeedResult::Frame { packet, remaining } => {
                        self.start = self.end - remaining.len();
                        let bytes = packet.as_bytes();
                        Some(match buf.get_mut(..bytes.len()) {
                            Some(dst) => {
                                dst.copy_from_slice(bytes);
                                Ok(Received {
                                    len: bytes.len(),
                                    recv_ns: self.read_ns,
                                    kind: PacketKind::Data,
                                })
                            }
                            None => Err(SourceError::TooLarge { len: bytes.len() }),
                        })
                    }
                    FeedResult::Error { error, remaining } => {
                        self.start = self.end - remaining.len();
                        Some(Err(SourceError::Rejected(Rejected::Malformed {
                            reason: serial_reason(&error),
                            error: ErrorText::of(&format_args!("serial frame: {error}")),
                        })))
                    }
                };
                self.stats.store(&self.acc.counters());
                if let Some(result) = outcome {
                    return result;
                }
            }
            if Instant::now() >= deadline {
                return Err(SourceError::Timeout);
            }
            let Some(port) = self.port.as_mut() else {
                return Err(SourceError::Timeout);
            };
            match port.read(&mut self.rbuf) {
                Ok(0) => return Err(self.lost(ErrorKind::UnexpectedEof)),
                Ok(n) => {
                    self.read_ns = clock::now_ns();
                    self.start = 0;
                    self.end = n;
                }
                Err(e) if e.kind() == ErrorKind::TimedOut => return Err(SourceError::Timeout),
                Err(e) if e.kind() == ErrorKind::Interrupted => {}
                Err(e) => return Err(self.lost(e.kind())),
            }
        }
    }

    /// Device losses so far: a re-opened device's sequence numbers start a new epoch.
    fn epoch(&self) -> u64 {
        self.epoch
    }
}

/// Why a serial packet could not become a [`MarkerFrame`].
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
pub enum SerialDecodeError {
    /// The packet is not a valid serial frame.
    Wire(SerialError),
    /// More mapped markers than a [`MarkerFrame`] holds (cannot happen with protocol v1's 128).
    Full(FrameFull),
}

impl std::fmt::Display for SerialDecodeError {
    fn fmt(&self, f: &mut std::fmt::Formatter<'_>) -> std::fmt::Result {
        match self {
            SerialDecodeError::Wire(e) => e.fmt(f),
            SerialDecodeError::Full(e) => e.fmt(f),
        }
    }
}

impl std::error::Error for SerialDecodeError {}

/// The *malformed* breakdown of a serial framing or content error.
pub fn serial_reason(error: &SerialError) -> MalformedReason {
    match error {
        SerialError::Truncated { .. } => MalformedReason::Truncated,
        SerialError::Oversize { .. } => MalformedReason::TooLarge,
        SerialError::UnsupportedVersion { .. } => MalformedReason::Unsupported,
        SerialError::CrcMismatch { .. }
        | SerialError::ReservedBits { .. }
        | SerialError::TooManyMarkers { .. }
        | SerialError::BadLength { .. }
        | SerialError::Cobs { .. } => MalformedReason::Corrupt,
        SerialError::BufferTooSmall { .. } => MalformedReason::Other,
    }
}

/// No slot for this marker id.
const UNMAPPED: u16 = u16::MAX;

/// Serial packets → [`MarkerFrame`]s: frame number = sequence, source time = device timestamp,
/// marker id → label slot through a table.
///
/// The default table is the identity: id *n* → slot *n*, the *n*-th marker label of the actor
/// rig's label map in the order the NatNet simulator streams them, so the serial simulator and a
/// NatNet stream label the same markers alike. Markers whose id has no slot are skipped and
/// counted ([`SerialDecoder::unmapped`]).
#[derive(Debug, Clone)]
pub struct SerialDecoder {
    /// `slots[id]`; ids past the end map to themselves when `identity`, else are unmapped.
    slots: Box<[u16]>,
    identity: bool,
    min_confidence: u8,
    unmapped: Arc<AtomicU64>,
}

impl Default for SerialDecoder {
    fn default() -> Self {
        Self::new()
    }
}

impl SerialDecoder {
    /// Identity id → slot mapping, every non-occluded finite marker valid.
    pub fn new() -> Self {
        SerialDecoder {
            slots: Box::new([]),
            identity: true,
            min_confidence: 0,
            unmapped: Arc::new(AtomicU64::new(0)),
        }
    }

    /// An explicit table: `slots[id]` is the label slot of marker `id`, `None` to ignore the id
    /// (ids past the table are ignored too).
    pub fn with_table(slots: &[Option<u16>]) -> Self {
        SerialDecoder {
            slots: slots.iter().map(|s| s.unwrap_or(UNMAPPED)).collect(),
            identity: false,
            ..Self::new()
        }
    }

    /// A marker with a lower confidence is marked invalid (`0`, the default, accepts all).
    pub fn min_confidence(mut self, min: u8) -> Self {
        self.min_confidence = min;
        self
    }

    /// Count of markers skipped because their id has no slot (shared; readable from any thread).
    pub fn unmapped(&self) -> Arc<AtomicU64> {
        Arc::clone(&self.unmapped)
    }

    fn slot(&self, id: u16) -> Option<u16> {
        match self.slots.get(usize::from(id)) {
            Some(&UNMAPPED) => None,
            Some(&s) => Some(s),
            None if self.identity && id != UNMAPPED => Some(id),
            None => None,
        }
    }
}

/// Reads a marker-id table file for [`SerialDecoder::with_table`]: one marker label per line, the
/// line's index (0-based, counting only non-empty, non-`#` lines) is the serial marker id;
/// `label_slot` resolves a label to its slot (`None`: unknown label, an error naming line and
/// label). Set-up only.
pub fn read_id_table(
    path: &Path,
    mut label_slot: impl FnMut(&str) -> Option<u16>,
) -> Result<Vec<Option<u16>>, String> {
    let text = std::fs::read_to_string(path)
        .map_err(|e| format!("{}: cannot read marker id table: {e}", path.display()))?;
    let mut table = Vec::new();
    for (n, line) in text.lines().enumerate() {
        let label = line.trim();
        if label.is_empty() || label.starts_with('#') {
            continue;
        }
        match label_slot(label) {
            Some(s) => table.push(Some(s)),
            None => {
                return Err(format!(
                    "{}: line {}: marker label {label:?} is not in the rig's label map",
                    path.display(),
                    n + 1
                ))
            }
        }
    }
    Ok(table)
}

impl FrameDecoder for SerialDecoder {
    type Error = SerialDecodeError;

    fn decode(
        &mut self,
        packet: &[u8],
        _rx: &Received,
        out: &mut MarkerFrame,
    ) -> Result<Decoded, Self::Error> {
        let p = Packet::new_checked(packet).map_err(SerialDecodeError::Wire)?;
        out.frame = p.sequence();
        let us = p.timestamp_us();
        // u64 µs → f64 s is exact up to 2^53 µs (285 years of device uptime).
        out.source_time.timestamp_s = us as f64 * 1e-6;
        out.source_time.mid_exposure_ticks = us;
        out.source_time.tick_hz = 1_000_000;
        for m in p.markers() {
            let Some(slot) = self.slot(m.id) else {
                self.unmapped.fetch_add(1, Ordering::Relaxed);
                continue;
            };
            let valid = !m.occluded
                && m.confidence >= self.min_confidence
                && m.position.iter().all(|c| c.is_finite());
            out.push(Marker {
                slot,
                position: m.position,
                valid,
            })
            .map_err(SerialDecodeError::Full)?;
        }
        Ok(Decoded::Frame)
    }

    fn reason(&self, error: &SerialDecodeError) -> MalformedReason {
        match error {
            SerialDecodeError::Wire(e) => serial_reason(e),
            SerialDecodeError::Full(_) => MalformedReason::Unusable,
        }
    }
}

#[cfg(test)]
mod tests {
    use super::*;
    use crate::wire::serial::{FrameRepr, MarkerRecord};

    fn packet(markers: &[MarkerRecord]) -> Vec<u8> {
        let f = FrameRepr {
            sequence: 42,
            timestamp_us: 2_500_000,
            markers,
        };
        let mut raw = vec![0u8; f.frame_len()];
        f.emit_unstuffed(&mut raw).unwrap();
        raw
    }

    const RX: Received = Received {
        len: 0,
        recv_ns: 0,
        kind: PacketKind::Data,
    };

    fn rec(id: u16, occluded: bool, confidence: u8, x: f32) -> MarkerRecord {
        MarkerRecord {
            id,
            occluded,
            confidence,
            position: [x, 1.6, 0.1],
        }
    }

    #[test]
    fn decoder_fills_a_marker_frame() {
        let raw = packet(&[
            rec(0, false, 200, 0.5),
            rec(1, true, 0, 0.0),
            rec(2, false, 10, f32::NAN),
            rec(3, false, 5, 0.25),
        ]);
        let mut d = SerialDecoder::new().min_confidence(8);
        let mut f = MarkerFrame::default();
        assert_eq!(d.decode(&raw, &RX, &mut f), Ok(Decoded::Frame));
        assert_eq!(f.frame, 42);
        assert_eq!(f.source_time.timestamp_s, 2.5);
        assert_eq!(f.source_time.tick_hz, 1_000_000);
        let valid: Vec<(u16, bool)> = f.markers().iter().map(|m| (m.slot, m.valid)).collect();
        assert_eq!(valid, [(0, true), (1, false), (2, false), (3, false)]);
        assert_eq!(f.markers()[0].position, [0.5, 1.6, 0.1]);
    }

    #[test]
    fn table_maps_and_counts_unmapped() {
        let raw = packet(&[
            rec(0, false, 1, 0.0),
            rec(1, false, 1, 0.0),
            rec(7, false, 1, 0.0),
        ]);
        let mut d = SerialDecoder::with_table(&[Some(5), None]);
        let mut f = MarkerFrame::default();
        d.decode(&raw, &RX, &mut f).unwrap();
        let slots: Vec<u16> = f.markers().iter().map(|m| m.slot).collect();
        assert_eq!(slots, [5]);
        assert_eq!(d.unmapped().load(Ordering::Relaxed), 2);
    }

    #[test]
    fn decoder_rejects_damaged_packets() {
        let mut raw = packet(&[rec(0, false, 1, 0.0)]);
        raw[20] ^= 1;
        let mut f = MarkerFrame::default();
        let e = SerialDecoder::new().decode(&raw, &RX, &mut f).unwrap_err();
        assert!(matches!(
            e,
            SerialDecodeError::Wire(SerialError::CrcMismatch { .. })
        ));
        assert!(e.to_string().contains("CRC-32C"));
    }

    #[test]
    fn id_table_file_names_line_and_label() {
        let dir = tempfile::tempdir().unwrap();
        let p = dir.path().join("ids.txt");
        std::fs::write(&p, "# serial ids\nJaw\n\nLipTop\nNope\n").unwrap();
        let slot = |l: &str| match l {
            "Jaw" => Some(3),
            "LipTop" => Some(9),
            _ => None,
        };
        let e = read_id_table(&p, slot).unwrap_err();
        assert!(e.contains("line 5") && e.contains("\"Nope\""), "{e}");
        std::fs::write(&p, "Jaw\nLipTop\n").unwrap();
        assert_eq!(read_id_table(&p, slot).unwrap(), [Some(3), Some(9)]);
    }

    #[test]
    fn open_error_names_the_path() {
        let e = SerialReader::open(SerialConfig::new("/nonexistent/tty-facebridge", 115_200))
            .unwrap_err();
        let s = e.to_string();
        assert!(
            s.contains("/nonexistent/tty-facebridge") && s.contains("115200"),
            "{s}"
        );
    }
}
