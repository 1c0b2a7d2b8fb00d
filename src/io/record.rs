//! Packet logs: recording every received packet (NatNet or serial) with its receive time to
//! pcapng, without ever slowing the source.
//!
//! # File layout
//! One pcapng section (written by the pcap-file crate) whose header names facebridge (and, when
//! known at start, the NatNet version in its comment), then one interface per source kind:
//!
//! * **NatNet**: link type `LINKTYPE_IPV4` (228, raw IPv4), so tshark and Wireshark dissect the
//!   records as IPv4/UDP. Each datagram is one unfragmented IPv4 packet (20-byte header with a
//!   correct header checksum, UDP header with a correct checksum): pcap allows records up to the
//!   65 535-byte IPv4 maximum, which covers every NatNet datagram ([`MAX_LOGGED_PAYLOAD`]).
//!   The UDP source port says which channel a packet came on, so a replay restores
//!   [`PacketKind`]: [`LOG_COMMAND_PORT`] (1510, Motive's command port: server info, model
//!   definitions, responses, unicast frames received on the command socket) or [`LOG_DATA_PORT`]
//!   (1511, the data port). The ports in the log are these canonical ones whatever ports the live
//!   connection used (a simulator on ephemeral ports); the true endpoints are in the interface
//!   description.
//! * **Serial**: link type `LINKTYPE_USER0` (147, "private use"), one record per frame as the
//!   serial source delivered it.
//!
//! Every interface has `if_tsresol` = 9 (nanosecond timestamps), `if_name` (`natnet` /
//! `serial`) and an `if_description` naming the source (e.g. `natnet 192.168.0.10:1510
//! multicast 239.255.42.99`, `serial /dev/ttyUSB0 921600`). Timestamps are the receive times
//! ([`Received::recv_ns`], on [`crate::pipeline::clock`]) mapped to Unix time once at start, so
//! the spacing between packets is exactly the monotonic spacing measured live.
//!
//! # Real-time contract
//! [`Recorder::record`] (and so [`Recording::next_packet`] on top of the wrapped source's own
//! work) performs **no allocation, no lock and no system call**: it takes a buffer from a
//! preallocated pool (an SPSC ring of recycled `Vec`s), copies the packet into its existing
//! capacity and pushes it onto a bounded SPSC ring read by the writer thread, which writes,
//! flushes and returns the buffer to the pool. When the pool is empty (the disk is slower than
//! the stream for longer than the pool covers) the packet is **not recorded and counted** in
//! [`RecordStats::dropped`]; the writer thread logs the count at most once a second while it
//! grows, and it is in the final statistics. Nothing is ever dropped silently and the source is
//! never made to wait.

use std::fs::File;
use std::io::{self, BufWriter, Write};
use std::net::Ipv4Addr;
use std::path::{Path, PathBuf};
use std::sync::atomic::{AtomicBool, AtomicU64, Ordering};
use std::sync::{Arc, Mutex};
use std::thread::{self, JoinHandle};
use std::time::{Duration, Instant, SystemTime, UNIX_EPOCH};

use pcap_file::pcapng::blocks::enhanced_packet::{EnhancedPacketBlock, EnhancedPacketOption};
use pcap_file::pcapng::blocks::interface_description::{
    InterfaceDescriptionBlock, InterfaceDescriptionOption,
};
use pcap_file::pcapng::blocks::section_header::{SectionHeaderBlock, SectionHeaderOption};
use pcap_file::pcapng::PcapNgWriter;
use pcap_file::{DataLink, Endianness};
use ringbuf::traits::{Consumer, Producer, Split};
use ringbuf::{HeapCons, HeapProd, HeapRb};

use crate::pipeline::clock;
use crate::pipeline::{PacketKind, PacketSource, Received, SourceError};
use crate::wire::ip::{emit_ipv4_header, IPPROTO_UDP};

/// Raw IPv4 link type of the NatNet interface.
pub const LINKTYPE_IPV4: u32 = 228;
/// `LINKTYPE_USER0` / `DLT_USER0`: the serial interface.
pub const LINKTYPE_USER0: u32 = 147;
/// UDP source port of command-channel packets in a log.
pub const LOG_COMMAND_PORT: u16 = 1510;
/// UDP source (and destination) port of data-channel packets in a log.
pub const LOG_DATA_PORT: u16 = 1511;
/// The largest UDP payload one unfragmented IPv4 packet carries (65 535 − 20 − 8).
pub const MAX_LOGGED_PAYLOAD: usize = 65_507;
/// `if_tsresol` of every interface: 10^-9 s.
pub const TS_RESOLUTION: u8 = 9;

/// Which interface of the log a packet belongs to.
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
pub enum LogChannel {
    /// NatNet UDP datagrams (IPv4/UDP records).
    NatNet,
    /// Serial marker frames (`LINKTYPE_USER0` records).
    Serial,
}

/// The NatNet interface: addresses written into the IPv4/UDP headers and its description.
#[derive(Debug, Clone, PartialEq, Eq)]
pub struct NatNetInterface {
    /// Source address of every NatNet record (the server).
    pub server: Ipv4Addr,
    /// Destination of command-channel records (the client's interface).
    pub client: Ipv4Addr,
    /// Destination port of command-channel records (the client's command socket).
    pub client_port: u16,
    /// Destination of data-channel records (the multicast group, or the client in unicast).
    pub data_dst: Ipv4Addr,
    /// `if_description`, e.g. `natnet 192.168.0.10:1510 multicast 239.255.42.99`.
    pub description: String,
}

impl NatNetInterface {
    /// Loopback addresses and the given description (tests, the simulator).
    pub fn loopback(description: impl Into<String>) -> Self {
        NatNetInterface {
            server: Ipv4Addr::LOCALHOST,
            client: Ipv4Addr::LOCALHOST,
            client_port: 49_152,
            data_dst: Ipv4Addr::LOCALHOST,
            description: description.into(),
        }
    }
}

/// What to write and how much to buffer.
#[derive(Debug, Clone, PartialEq, Eq)]
pub struct LogConfig {
    /// Write a NatNet interface (needed to record [`LogChannel::NatNet`] packets).
    pub natnet: Option<NatNetInterface>,
    /// Write a serial interface with this `if_description` (e.g. `serial /dev/ttyUSB0 921600`).
    pub serial: Option<String>,
    /// Extra text for the section header comment (e.g. `NatNet 3.0 from Motive 2.1.0`).
    pub comment: Option<String>,
    /// Recycled buffers: how many packets may wait for the disk before new ones are dropped.
    pub pool: usize,
    /// Capacity of each buffer; larger packets are dropped and counted.
    pub max_packet: usize,
    /// How often the writer thread flushes to the file (a crash loses at most this much).
    pub flush_interval: Duration,
}

impl LogConfig {
    /// A log with a NatNet interface; 256 buffers of 64 KiB (16 MiB, over a second at 240 Hz).
    pub fn natnet(interface: NatNetInterface) -> Self {
        LogConfig {
            natnet: Some(interface),
            serial: None,
            comment: None,
            pool: 256,
            max_packet: MAX_LOGGED_PAYLOAD,
            flush_interval: Duration::from_millis(500),
        }
    }

    /// A log with a serial interface; serial frames are small, so 4 KiB buffers.
    pub fn serial(description: impl Into<String>) -> Self {
        LogConfig {
            natnet: None,
            serial: Some(description.into()),
            comment: None,
            pool: 1024,
            max_packet: 4096,
            flush_interval: Duration::from_millis(500),
        }
    }
}

/// Why a log could not be written.
#[derive(Debug)]
pub enum RecordError {
    /// Creating or writing the file failed.
    Io { path: PathBuf, source: io::Error },
    /// A configuration value is unusable.
    Config {
        field: &'static str,
        expected: &'static str,
    },
    /// A packet for a channel the log has no interface for.
    NoInterface(LogChannel),
}

impl std::fmt::Display for RecordError {
    fn fmt(&self, f: &mut std::fmt::Formatter<'_>) -> std::fmt::Result {
        match self {
            RecordError::Io { path, source } => write!(f, "{}: {source}", path.display()),
            RecordError::Config { field, expected } => {
                write!(f, "packet log: `{field}` must be {expected}")
            }
            RecordError::NoInterface(c) => {
                write!(f, "packet log has no {c:?} interface for this packet")
            }
        }
    }
}

impl std::error::Error for RecordError {
    fn source(&self) -> Option<&(dyn std::error::Error + 'static)> {
        match self {
            RecordError::Io { source, .. } => Some(source),
            _ => None,
        }
    }
}

fn pcap_err(path: &Path, e: pcap_file::PcapError) -> RecordError {
    let source = match e {
        pcap_file::PcapError::IoError(e) => e,
        other => io::Error::other(other.to_string()),
    };
    RecordError::Io {
        path: path.to_path_buf(),
        source,
    }
}

/// Converts pipeline receive times to Unix time: one offset, taken once.
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
pub struct TimeBase {
    /// Unix time of [`clock::epoch`].
    pub unix_at_epoch: Duration,
}

impl TimeBase {
    /// Pairs the wall clock with the monotonic clock now.
    pub fn now() -> Self {
        let unix = SystemTime::now()
            .duration_since(UNIX_EPOCH)
            .unwrap_or(Duration::ZERO);
        let mono = Duration::from_nanos(clock::now_ns());
        TimeBase {
            unix_at_epoch: unix.saturating_sub(mono),
        }
    }

    /// Unix time of a receive stamp.
    pub fn unix(&self, recv_ns: u64) -> Duration {
        self.unix_at_epoch + Duration::from_nanos(recv_ns)
    }
}

/// Synchronous pcapng log writer (used by the recorder's writer thread; usable directly in
/// set-up code and tests).
pub struct LogWriter<W: Write> {
    path: PathBuf,
    writer: PcapNgWriter<W>,
    natnet: Option<(u32, NatNetInterface)>,
    serial: Option<u32>,
    frame: Vec<u8>,
    ip_id: u16,
}

impl LogWriter<BufWriter<File>> {
    /// Creates (truncates) `path` and writes the section header and interfaces.
    pub fn create(path: &Path, config: &LogConfig) -> Result<Self, RecordError> {
        let file = File::create(path).map_err(|source| RecordError::Io {
            path: path.to_path_buf(),
            source,
        })?;
        LogWriter::new(path, BufWriter::with_capacity(1 << 20, file), config)
    }
}

impl<W: Write> LogWriter<W> {
    /// Writes the section header and interface blocks to `out`; `path` is for messages.
    pub fn new(path: &Path, out: W, config: &LogConfig) -> Result<Self, RecordError> {
        if config.natnet.is_none() && config.serial.is_none() {
            return Err(RecordError::Config {
                field: "interfaces",
                expected: "at least one of natnet or serial",
            });
        }
        let mut comment = format!("facebridge {} packet log", env!("CARGO_PKG_VERSION"));
        if let Some(c) = &config.comment {
            comment.push_str("; ");
            comment.push_str(c);
        }
        let shb = SectionHeaderBlock {
            endianness: Endianness::native(),
            major_version: 1,
            minor_version: 0,
            section_length: -1,
            options: vec![
                SectionHeaderOption::Comment(comment.into()),
                SectionHeaderOption::UserApplication(
                    format!("facebridge {}", env!("CARGO_PKG_VERSION")).into(),
                ),
            ],
        };
        let mut writer =
            PcapNgWriter::with_section_header(out, shb).map_err(|e| pcap_err(path, e))?;
        let mut next_id = 0u32;
        let mut idb = |writer: &mut PcapNgWriter<W>,
                       link: DataLink,
                       name: &str,
                       description: &str|
         -> Result<u32, RecordError> {
            let block = InterfaceDescriptionBlock {
                linktype: link,
                snaplen: 0,
                options: vec![
                    InterfaceDescriptionOption::IfName(name.to_string().into()),
                    InterfaceDescriptionOption::IfDescription(description.to_string().into()),
                    InterfaceDescriptionOption::IfTsResol(TS_RESOLUTION),
                ],
            };
            writer
                .write_pcapng_block(block)
                .map_err(|e| pcap_err(path, e))?;
            next_id += 1;
            Ok(next_id - 1)
        };
        let natnet = match &config.natnet {
            Some(n) => Some((
                idb(&mut writer, DataLink::IPV4, "natnet", &n.description)?,
                n.clone(),
            )),
            None => None,
        };
        let serial = match &config.serial {
            Some(d) => Some(idb(&mut writer, DataLink::USER0, "serial", d)?),
            None => None,
        };
        Ok(LogWriter {
            path: path.to_path_buf(),
            writer,
            natnet,
            serial,
            frame: Vec::with_capacity(MAX_LOGGED_PAYLOAD + 28),
            ip_id: 0,
        })
    }

    /// Writes one packet with its Unix receive time. `comment` becomes the record's
    /// `opt_comment` (used to mark re-emitted control packets).
    pub fn write_packet(
        &mut self,
        channel: LogChannel,
        kind: PacketKind,
        unix_time: Duration,
        bytes: &[u8],
        comment: Option<&str>,
    ) -> Result<(), RecordError> {
        let (interface_id, data): (u32, &[u8]) = match channel {
            LogChannel::Serial => {
                let id = self.serial.ok_or(RecordError::NoInterface(channel))?;
                (id, bytes)
            }
            LogChannel::NatNet => {
                let (id, n) = self
                    .natnet
                    .as_ref()
                    .ok_or(RecordError::NoInterface(channel))?;
                if bytes.len() > MAX_LOGGED_PAYLOAD {
                    return Err(RecordError::Config {
                        field: "packet length",
                        expected: "at most 65507 bytes (one unfragmented IPv4/UDP packet)",
                    });
                }
                let (dst, dst_port, src_port) = match kind {
                    PacketKind::Command => (n.client, n.client_port, LOG_COMMAND_PORT),
                    PacketKind::Data => (n.data_dst, LOG_DATA_PORT, LOG_DATA_PORT),
                };
                let id = *id;
                let (server, ip_id) = (n.server, self.ip_id);
                self.ip_id = self.ip_id.wrapping_add(1);
                build_udp_frame(
                    &mut self.frame,
                    server,
                    dst,
                    src_port,
                    dst_port,
                    ip_id,
                    bytes,
                );
                (id, &self.frame)
            }
        };
        let options = match comment {
            Some(c) => vec![EnhancedPacketOption::Comment(c.to_string().into())],
            None => Vec::new(),
        };
        let block = EnhancedPacketBlock {
            interface_id,
            // pcap-file writes `as_nanos()` as the raw tick count; with if_tsresol = 9 a tick is
            // one nanosecond, so the Duration is the true time.
            timestamp: unix_time,
            original_len: data.len() as u32,
            data: std::borrow::Cow::Borrowed(data),
            options,
        };
        self.writer
            .write_pcapng_block(block)
            .map(|_| ())
            .map_err(|e| pcap_err(&self.path, e))
    }

    /// Flushes buffered blocks to the underlying writer.
    pub fn flush(&mut self) -> Result<(), RecordError> {
        self.writer
            .get_mut()
            .flush()
            .map_err(|source| RecordError::Io {
                path: self.path.clone(),
                source,
            })
    }

    /// Flushes and returns the underlying writer.
    pub fn into_inner(mut self) -> Result<W, RecordError> {
        self.flush()?;
        Ok(self.writer.into_inner())
    }
}

/// Builds an IPv4/UDP packet around `payload` in `out` (cleared first).
fn build_udp_frame(
    out: &mut Vec<u8>,
    src: Ipv4Addr,
    dst: Ipv4Addr,
    src_port: u16,
    dst_port: u16,
    ip_id: u16,
    payload: &[u8],
) {
    let udp_len = 8 + payload.len();
    out.clear();
    out.resize(28, 0);
    // Length was checked by the caller, so the header always fits.
    let _ = emit_ipv4_header(out, src, dst, IPPROTO_UDP, ip_id, false, 0, udp_len);
    out[20..22].copy_from_slice(&src_port.to_be_bytes());
    out[22..24].copy_from_slice(&dst_port.to_be_bytes());
    out[24..26].copy_from_slice(&(udp_len as u16).to_be_bytes());
    out.extend_from_slice(payload);
    // RFC 768 checksum over the pseudo-header, the UDP header and the payload.
    let mut sum: u64 = 0;
    for a in [src.octets(), dst.octets()] {
        sum += u64::from(u16::from_be_bytes([a[0], a[1]]));
        sum += u64::from(u16::from_be_bytes([a[2], a[3]]));
    }
    sum += u64::from(IPPROTO_UDP) + udp_len as u64;
    let mut chunks = out[20..].chunks_exact(2);
    for c in &mut chunks {
        sum += u64::from(u16::from_be_bytes([c[0], c[1]]));
    }
    if let [last] = chunks.remainder() {
        sum += u64::from(u16::from_be_bytes([*last, 0]));
    }
    while sum > 0xffff {
        sum = (sum & 0xffff) + (sum >> 16);
    }
    let mut checksum = !(sum as u16);
    if checksum == 0 {
        // 0 means "no checksum" in IPv4 UDP; the computed zero is sent as all ones.
        checksum = 0xffff;
    }
    out[26..28].copy_from_slice(&checksum.to_be_bytes());
}

/// Counters of a recorder, shared with its writer thread and whoever reports them.
#[derive(Debug, Default)]
pub struct RecordCounters {
    recorded: AtomicU64,
    dropped: AtomicU64,
    too_large: AtomicU64,
    written: AtomicU64,
    bytes: AtomicU64,
    write_failed: AtomicU64,
    before_start: AtomicU64,
    finished: AtomicBool,
    first_error: Mutex<Option<String>>,
}

/// A snapshot of [`RecordCounters`].
#[derive(Debug, Clone, Copy, Default, PartialEq, Eq)]
pub struct RecordStats {
    /// Packets handed to the writer.
    pub recorded: u64,
    /// Packets not recorded because no buffer was free (the writer fell behind): `record_dropped`.
    pub dropped: u64,
    /// Packets not recorded because they exceeded the buffer size (also in `dropped`).
    pub too_large: u64,
    /// Packets written to the file.
    pub written: u64,
    /// Payload bytes written.
    pub bytes: u64,
    /// Packets lost to a write error (after the first failure nothing more is written).
    pub write_failed: u64,
    /// Packets forwarded but deliberately not recorded because they came before the first
    /// command-channel packet (see [`Recording::server_info_first`]).
    pub before_start: u64,
}

impl RecordCounters {
    /// The current counts.
    pub fn stats(&self) -> RecordStats {
        RecordStats {
            recorded: self.recorded.load(Ordering::Relaxed),
            dropped: self.dropped.load(Ordering::Relaxed),
            too_large: self.too_large.load(Ordering::Relaxed),
            written: self.written.load(Ordering::Relaxed),
            bytes: self.bytes.load(Ordering::Relaxed),
            write_failed: self.write_failed.load(Ordering::Relaxed),
            before_start: self.before_start.load(Ordering::Relaxed),
        }
    }

    /// The first write error, if any.
    pub fn error(&self) -> Option<String> {
        self.first_error.lock().ok().and_then(|e| e.clone())
    }

    /// The writer thread has written and flushed everything and ended.
    pub fn is_finished(&self) -> bool {
        self.finished.load(Ordering::Acquire)
    }
}

/// One packet on its way to the writer.
struct Slot {
    buf: Vec<u8>,
    recv_ns: u64,
    kind: PacketKind,
    channel: LogChannel,
    comment: Option<&'static str>,
}

/// The per-packet handle: copies packets into recycled buffers for the writer thread.
///
/// Dropping it stops the writer thread after it has written everything queued and flushed the
/// file (so a pipeline that drops its source at the end still finalises the log).
pub struct Recorder {
    free: HeapCons<Vec<u8>>,
    filled: HeapProd<Slot>,
    counters: Arc<RecordCounters>,
    stop: Arc<AtomicBool>,
    thread: Option<JoinHandle<()>>,
    max_packet: usize,
}

impl Recorder {
    /// Creates the log file, writes its headers (errors surface here, at set-up), preallocates
    /// the buffer pool and starts the writer thread.
    pub fn start(path: &Path, config: &LogConfig) -> Result<Recorder, RecordError> {
        Recorder::start_with(LogWriter::create(path, config)?, config, TimeBase::now())
    }

    /// As [`Recorder::start`] over any writer and time base (tests use a stalling writer).
    pub fn start_with<W: Write + Send + 'static>(
        log: LogWriter<W>,
        config: &LogConfig,
        time: TimeBase,
    ) -> Result<Recorder, RecordError> {
        if config.pool == 0 {
            return Err(RecordError::Config {
                field: "pool",
                expected: "at least 1 buffer",
            });
        }
        let (mut free_prod, free_cons) = HeapRb::<Vec<u8>>::new(config.pool).split();
        for _ in 0..config.pool {
            let _ = free_prod.try_push(Vec::with_capacity(config.max_packet));
        }
        let (filled_prod, filled_cons) = HeapRb::<Slot>::new(config.pool).split();
        let counters = Arc::new(RecordCounters::default());
        let stop = Arc::new(AtomicBool::new(false));
        let ctx = WriterCtx {
            log,
            filled: filled_cons,
            free: free_prod,
            counters: Arc::clone(&counters),
            stop: Arc::clone(&stop),
            time,
            flush_interval: config.flush_interval,
            failed: false,
        };
        let thread = thread::Builder::new()
            .name("facebridge-record".into())
            .spawn(move || ctx.run())
            .map_err(|source| RecordError::Io {
                path: PathBuf::from("<record writer thread>"),
                source,
            })?;
        Ok(Recorder {
            free: free_cons,
            filled: filled_prod,
            counters,
            stop,
            thread: Some(thread),
            max_packet: config.max_packet,
        })
    }

    /// Hands a copy of `bytes` to the writer. Never blocks, never allocates; returns `false`
    /// (and counts the packet in `dropped`) when no buffer is free or it is too large.
    pub fn record(
        &mut self,
        channel: LogChannel,
        kind: PacketKind,
        recv_ns: u64,
        bytes: &[u8],
    ) -> bool {
        self.record_with_comment(channel, kind, recv_ns, bytes, None)
    }

    /// As [`Recorder::record`], with a record comment (e.g. "re-emitted server info").
    pub fn record_with_comment(
        &mut self,
        channel: LogChannel,
        kind: PacketKind,
        recv_ns: u64,
        bytes: &[u8],
        comment: Option<&'static str>,
    ) -> bool {
        if bytes.len() > self.max_packet {
            self.counters.too_large.fetch_add(1, Ordering::Relaxed);
            self.counters.dropped.fetch_add(1, Ordering::Relaxed);
            return false;
        }
        let Some(mut buf) = self.free.try_pop() else {
            self.counters.dropped.fetch_add(1, Ordering::Relaxed);
            return false;
        };
        buf.clear();
        buf.extend_from_slice(bytes);
        let slot = Slot {
            buf,
            recv_ns,
            kind,
            channel,
            comment,
        };
        match self.filled.try_push(slot) {
            Ok(()) => {
                self.counters.recorded.fetch_add(1, Ordering::Relaxed);
                true
            }
            Err(_) => {
                // Unreachable (the queue holds as many slots as the pool has buffers); counted,
                // and the buffer is lost from the pool, if it ever happens.
                self.counters.dropped.fetch_add(1, Ordering::Relaxed);
                false
            }
        }
    }

    /// The shared counters (keep a clone to report after the recorder moved into a pipeline).
    pub fn counters(&self) -> Arc<RecordCounters> {
        Arc::clone(&self.counters)
    }

    /// Writes everything queued, flushes, ends the writer thread and returns the final counts
    /// (or the first write error).
    pub fn finish(mut self) -> Result<RecordStats, String> {
        self.shutdown();
        match self.counters.error() {
            Some(e) => Err(e),
            None => Ok(self.counters.stats()),
        }
    }

    fn shutdown(&mut self) {
        self.stop.store(true, Ordering::Release);
        if let Some(t) = self.thread.take() {
            t.thread().unpark();
            if t.join().is_err() {
                if let Ok(mut e) = self.counters.first_error.lock() {
                    e.get_or_insert_with(|| "the record writer thread panicked".to_string());
                }
            }
        }
    }
}

impl Drop for Recorder {
    fn drop(&mut self) {
        self.shutdown();
    }
}

struct WriterCtx<W: Write> {
    log: LogWriter<W>,
    filled: HeapCons<Slot>,
    free: HeapProd<Vec<u8>>,
    counters: Arc<RecordCounters>,
    stop: Arc<AtomicBool>,
    time: TimeBase,
    flush_interval: Duration,
    failed: bool,
}

impl<W: Write> WriterCtx<W> {
    fn fail(&mut self, e: RecordError) {
        self.failed = true;
        tracing::error!("packet log: {e}; nothing more is written to it");
        if let Ok(mut first) = self.counters.first_error.lock() {
            first.get_or_insert_with(|| e.to_string());
        }
    }

    fn run(mut self) {
        let mut last_flush = Instant::now();
        let mut last_report = Instant::now();
        let mut reported_drops = 0u64;
        loop {
            // Read the flag before draining: everything pushed before `stop` is then written.
            let stopping = self.stop.load(Ordering::Acquire);
            let mut wrote = false;
            while let Some(slot) = self.filled.try_pop() {
                wrote = true;
                if self.failed {
                    self.counters.write_failed.fetch_add(1, Ordering::Relaxed);
                } else {
                    let t = self.time.unix(slot.recv_ns);
                    match self
                        .log
                        .write_packet(slot.channel, slot.kind, t, &slot.buf, slot.comment)
                    {
                        Ok(()) => {
                            self.counters.written.fetch_add(1, Ordering::Relaxed);
                            self.counters
                                .bytes
                                .fetch_add(slot.buf.len() as u64, Ordering::Relaxed);
                        }
                        Err(e) => {
                            self.counters.write_failed.fetch_add(1, Ordering::Relaxed);
                            self.fail(e);
                        }
                    }
                }
                let _ = self.free.try_push(slot.buf);
            }
            let now = Instant::now();
            if !self.failed && (wrote || stopping) && now - last_flush >= self.flush_interval {
                if let Err(e) = self.log.flush() {
                    self.fail(e);
                }
                last_flush = now;
            }
            if now - last_report >= Duration::from_secs(1) {
                let dropped = self.counters.dropped.load(Ordering::Relaxed);
                if dropped > reported_drops {
                    tracing::warn!(
                        record_dropped = dropped,
                        "packet log is behind: {} packets not recorded so far",
                        dropped
                    );
                    reported_drops = dropped;
                }
                last_report = now;
            }
            if stopping {
                break;
            }
            if !wrote {
                thread::park_timeout(Duration::from_millis(1));
            }
        }
        if !self.failed {
            if let Err(e) = self.log.flush() {
                self.fail(e);
            }
        }
        let dropped = self.counters.dropped.load(Ordering::Relaxed);
        if dropped > 0 {
            tracing::warn!(
                record_dropped = dropped,
                "packet log: {dropped} packets were not recorded (the writer fell behind)"
            );
        }
        self.counters.finished.store(true, Ordering::Release);
    }
}

/// A [`PacketSource`] wrapper that records every packet the inner source delivers.
///
/// It forwards packets unchanged and untimed; recording costs one copy into a pooled buffer
/// (see the module's real-time contract). Errors and timeouts of the inner source pass through.
pub struct Recording<S> {
    inner: S,
    recorder: Recorder,
    channel: LogChannel,
    waiting_for_command: bool,
}

impl<S: PacketSource> Recording<S> {
    /// Wraps `inner`, recording its packets on `channel`'s interface.
    pub fn new(inner: S, recorder: Recorder, channel: LogChannel) -> Self {
        Recording {
            inner,
            recorder,
            channel,
            waiting_for_command: false,
        }
    }

    /// Starts the log at the first command-channel packet — the server info a live NatNet
    /// source re-emits after the handshake — so a replay knows the version from the first
    /// packet on, as with `facebridge record`. Packets before it (frames decoded with a
    /// configured fallback version) are still forwarded, and counted in
    /// [`RecordStats::before_start`] rather than recorded.
    pub fn server_info_first(mut self) -> Self {
        self.waiting_for_command = true;
        self
    }

    /// The recorder (for its counters or to inject a packet).
    pub fn recorder_mut(&mut self) -> &mut Recorder {
        &mut self.recorder
    }

    /// The wrapped source.
    pub fn inner(&self) -> &S {
        &self.inner
    }

    /// Finishes the log and returns the inner source with the final counts.
    pub fn finish(self) -> (S, Result<RecordStats, String>) {
        let Recording {
            inner, recorder, ..
        } = self;
        (inner, recorder.finish())
    }
}

impl<S: PacketSource> Recording<S> {
    /// Records a packet the inner source gave.
    fn note(&mut self, buf: &[u8], rx: Received) -> Received {
        if self.waiting_for_command {
            if rx.kind != PacketKind::Command {
                let c = &self.recorder.counters;
                c.before_start.fetch_add(1, Ordering::Relaxed);
                return rx;
            }
            self.waiting_for_command = false;
        }
        let len = rx.len.min(buf.len());
        self.recorder
            .record(self.channel, rx.kind, rx.recv_ns, &buf[..len]);
        rx
    }
}

impl<S: PacketSource> PacketSource for Recording<S> {
    fn next_packet(&mut self, buf: &mut [u8]) -> Result<Received, SourceError> {
        let rx = self.inner.next_packet(buf)?;
        Ok(self.note(buf, rx))
    }

    fn epoch(&self) -> u64 {
        self.inner.epoch()
    }

    fn poll_packet(
        &mut self,
        buf: &mut [u8],
        wait: std::time::Duration,
    ) -> Result<Received, SourceError> {
        let rx = self.inner.poll_packet(buf, wait)?;
        Ok(self.note(buf, rx))
    }

    fn can_poll(&self) -> bool {
        self.inner.can_poll()
    }
}

#[cfg(test)]
mod tests {
    use super::*;
    use crate::wire::ip::{Ipv4Packet, UdpDatagram};

    #[test]
    fn udp_frame_has_valid_checksums() {
        let mut out = Vec::new();
        let payload = [1u8, 2, 3, 4, 5];
        build_udp_frame(
            &mut out,
            Ipv4Addr::new(192, 168, 0, 10),
            Ipv4Addr::new(239, 255, 42, 99),
            1511,
            1511,
            7,
            &payload,
        );
        let ip = Ipv4Packet::parse(&out).unwrap();
        let udp = UdpDatagram::parse(ip.payload).unwrap();
        assert_eq!(udp.payload, &payload);
        // A correct one's-complement checksum sums to 0xffff over the covered words.
        let fold = |words: &mut dyn Iterator<Item = u16>| {
            let mut s: u64 = words.map(u64::from).sum();
            while s > 0xffff {
                s = (s & 0xffff) + (s >> 16);
            }
            s
        };
        let hdr = &out[..20];
        assert_eq!(
            fold(&mut hdr.chunks(2).map(|c| u16::from_be_bytes([c[0], c[1]]))),
            0xffff
        );
        let mut pseudo = Vec::new();
        pseudo.extend_from_slice(&out[12..20]);
        pseudo.extend_from_slice(&[0, IPPROTO_UDP]);
        pseudo.extend_from_slice(&((out.len() - 20) as u16).to_be_bytes());
        pseudo.extend_from_slice(&out[20..]);
        pseudo.push(0);
        assert_eq!(
            fold(
                &mut pseudo
                    .chunks_exact(2)
                    .map(|c| u16::from_be_bytes([c[0], c[1]]))
            ),
            0xffff
        );
    }
}
