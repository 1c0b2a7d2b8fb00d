//! Replaying packet logs and captures as a live [`PacketSource`].
//!
//! [`ReplayLog::load`] reads a pcap/pcapng file with the capture reader
//! ([`crate::io::capture`]: link layers, IPv4 reassembly, damage detection) and keeps every
//! packet of interest in one contiguous buffer:
//!
//! * UDP datagrams **from** the NatNet command port (1510 by default) become
//!   [`PacketKind::Command`] (server info, model definitions, responses, unicast frames);
//! * datagrams from or to the data port (1511) become [`PacketKind::Data`];
//! * datagrams *to* the command port are the client's own requests (connect, keep-alive, model
//!   definition requests in a Wireshark capture) and are skipped and counted, as are datagrams on
//!   other ports;
//! * `LINKTYPE_USER0` records (serial frames in facebridge logs) become [`PacketKind::Data`].
//!
//! # Channels
//! A log's packets are NatNet (UDP, any IP link type) or serial (`LINKTYPE_USER0`), and they
//! need different decoders. [`ReplayLog::channel`] says which one a log holds — the serial
//! frames are whole, CRC-checked frames as the live [`crate::io::serial::SerialReader`] yielded
//! them (one record each), so the serial decoder sees the same bytes replayed as live, with no
//! framing state to carry across records. A log holding both is ambiguous and
//! [`ReplayLog::channel`] says so, naming both interfaces; [`LoadOptions::channel`] keeps only
//! one of them (the other is skipped at load and counted in [`LoadStats::other_channel`]).
//!
//! A truncated or damaged file loads up to the damage; [`ReplayLog::stopped`] says at which byte
//! and after which packet, and nothing before it is lost.
//!
//! [`Replay`] then hands the packets out in file order at the recorded spacing
//! ([`Speed::Realtime`] with a factor: 1 = as recorded, N = N times faster) or back to back
//! ([`Speed::Max`]), optionally within a window (`from`/`to`, seconds from the first packet) and
//! in a loop. Command packets before `from` (the server info and model definitions of the
//! handshake) are delivered first, at once, so the decoder knows the NatNet version and the
//! labels whatever the window.
//!
//! # Clocks
//! [`ReplayClock::Live`] stamps `recv_ns` with [`crate::pipeline::clock::now_ns`] when the packet
//! is handed out, like a live source. [`ReplayClock::Log`] ("fixed clock") stamps it with the
//! logged time (nanoseconds since the log's first packet, plus one window length per completed
//! loop pass), so two replays of one log present byte-identical `(bytes, recv_ns, kind)`
//! sequences to the pipeline whatever the machine's load.
//!
//! # Real-time contract
//! Loading allocates (set-up). [`Replay::next_packet`] copies from the preloaded buffer into the
//! caller's: no allocation, no lock; its only blocking call is a sleep bounded by
//! [`ReplayOptions::max_wait`] while the next packet is not yet due.

use std::net::SocketAddrV4;
use std::path::{Path, PathBuf};
use std::sync::atomic::{AtomicU64, Ordering};
use std::sync::Arc;
use std::time::{Duration, Instant};

use super::capture::{CaptureError, CaptureEvent, CaptureReader, InterfaceInfo};
use super::record::{LogChannel, LINKTYPE_USER0, LOG_COMMAND_PORT, LOG_DATA_PORT};
use crate::pipeline::clock;
use crate::pipeline::{PacketKind, PacketSource, Received, SourceError};
use crate::wire::natnet::{Header, MessageId, ServerInfo, Version};

/// Which UDP ports carry NatNet in the file.
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
pub struct LoadOptions {
    /// The server's command port (1510).
    pub command_port: u16,
    /// The data port (1511).
    pub data_port: u16,
    /// Keep only this channel's packets (`None`: keep both; see [`ReplayLog::channel`]).
    pub channel: Option<LogChannel>,
}

impl Default for LoadOptions {
    fn default() -> Self {
        LoadOptions {
            command_port: LOG_COMMAND_PORT,
            data_port: LOG_DATA_PORT,
            channel: None,
        }
    }
}

/// One packet of a loaded log.
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
pub struct LogPacket {
    /// Nanoseconds since the first kept packet.
    pub t_ns: u64,
    /// The channel it is replayed on.
    pub kind: PacketKind,
    /// Whether it was a serial record.
    pub serial: bool,
    /// Index of the file record that completed it.
    pub index: usize,
    start: usize,
    len: usize,
}

/// Where and why loading stopped early.
#[derive(Debug, Clone, PartialEq, Eq)]
pub struct Stopped {
    /// Byte offset of the damage.
    pub offset: u64,
    /// File records read before it.
    pub records_read: usize,
    /// The reader's explanation.
    pub reason: String,
}

/// What loading skipped.
#[derive(Debug, Clone, Copy, Default, PartialEq, Eq)]
pub struct LoadStats {
    /// Datagrams sent to the command port (the client's own requests).
    pub client_requests: usize,
    /// Datagrams on other ports.
    pub other_ports: usize,
    /// Fragmented datagrams that could not be reassembled.
    pub incomplete: usize,
    /// Malformed IP/UDP packets.
    pub malformed: usize,
    /// Packets of the channel [`LoadOptions::channel`] left out.
    pub other_channel: usize,
}

/// Why a file cannot be replayed at all.
#[derive(Debug)]
pub enum ReplayError {
    /// Opening or reading the file failed, or it is not a capture.
    Capture(CaptureError),
    /// Nothing replayable in it (on the chosen channel, if one was chosen).
    Empty {
        path: PathBuf,
        stats: LoadStats,
        channel: Option<LogChannel>,
    },
}

/// A log holding both NatNet and serial packets, with no channel chosen
/// ([`ReplayLog::channel`]): which decoder was meant?
#[derive(Debug, Clone, PartialEq, Eq)]
pub struct MixedChannels {
    /// The log.
    pub path: PathBuf,
    /// NatNet packets in it.
    pub natnet_packets: usize,
    /// Serial packets in it.
    pub serial_packets: usize,
    /// Its NatNet (IP) interfaces.
    pub natnet_interfaces: Vec<InterfaceInfo>,
    /// Its serial (`LINKTYPE_USER0`) interfaces.
    pub serial_interfaces: Vec<InterfaceInfo>,
}

impl std::fmt::Display for MixedChannels {
    fn fmt(&self, f: &mut std::fmt::Formatter<'_>) -> std::fmt::Result {
        let list = |v: &[InterfaceInfo]| -> String {
            if v.is_empty() {
                "an unnamed interface".to_string()
            } else {
                v.iter()
                    .map(|i| i.to_string())
                    .collect::<Vec<_>>()
                    .join(", ")
            }
        };
        write!(
            f,
            "{}: the log holds NatNet packets ({} on {}) and serial packets ({} on {}); replay one channel at a time",
            self.path.display(),
            self.natnet_packets,
            list(&self.natnet_interfaces),
            self.serial_packets,
            list(&self.serial_interfaces)
        )
    }
}

impl std::error::Error for MixedChannels {}

impl std::fmt::Display for ReplayError {
    fn fmt(&self, f: &mut std::fmt::Formatter<'_>) -> std::fmt::Result {
        match self {
            ReplayError::Capture(e) => write!(f, "{e}"),
            ReplayError::Empty {
                path,
                stats,
                channel,
            } => write!(
                f,
                "{}: no {} packets to replay ({} client requests, {} on other ports, {} incomplete, {} malformed, {} on the other channel)",
                path.display(),
                match channel {
                    None => "NatNet or serial",
                    Some(LogChannel::NatNet) => "NatNet",
                    Some(LogChannel::Serial) => "serial",
                },
                stats.client_requests,
                stats.other_ports,
                stats.incomplete,
                stats.malformed,
                stats.other_channel
            ),
        }
    }
}

impl std::error::Error for ReplayError {}

/// A log loaded into memory.
#[derive(Debug)]
pub struct ReplayLog {
    path: PathBuf,
    data: Vec<u8>,
    packets: Vec<LogPacket>,
    stopped: Option<Stopped>,
    stats: LoadStats,
    version: Option<Version>,
    start_unix_ns: u64,
    interfaces: Vec<InterfaceInfo>,
}

impl ReplayLog {
    /// Loads `path` (pcap or pcapng).
    pub fn load(path: &Path, options: LoadOptions) -> Result<ReplayLog, ReplayError> {
        let mut reader = CaptureReader::open(path)
            .map_err(ReplayError::Capture)?
            .pass_link_types(&[LINKTYPE_USER0]);
        let mut log = ReplayLog {
            path: path.to_path_buf(),
            data: Vec::new(),
            packets: Vec::new(),
            stopped: None,
            stats: LoadStats::default(),
            version: None,
            start_unix_ns: 0,
            interfaces: Vec::new(),
        };
        let mut first: Option<Duration> = None;
        while let Some(event) = reader.next_event() {
            let (ts, index, kind, serial, bytes) = match event {
                Ok(CaptureEvent::Datagram(d)) => {
                    let kind = match classify(d.src, d.dst, options) {
                        Some(k) => k,
                        None => {
                            if d.dst.port() == options.command_port {
                                log.stats.client_requests += 1;
                            } else {
                                log.stats.other_ports += 1;
                            }
                            continue;
                        }
                    };
                    (d.timestamp, d.index, kind, false, d.payload)
                }
                Ok(CaptureEvent::Link(l)) => (l.timestamp, l.index, PacketKind::Data, true, l.data),
                Ok(CaptureEvent::Incomplete(_)) => {
                    log.stats.incomplete += 1;
                    continue;
                }
                Ok(CaptureEvent::Malformed(_)) => {
                    log.stats.malformed += 1;
                    continue;
                }
                Err(CaptureError::Damaged {
                    offset,
                    packets_read,
                    reason,
                    ..
                }) => {
                    log.stopped = Some(Stopped {
                        offset,
                        records_read: packets_read,
                        reason,
                    });
                    break;
                }
                Err(e @ CaptureError::UnsupportedLinkType { .. }) if !log.packets.is_empty() => {
                    log.stopped = Some(Stopped {
                        offset: 0,
                        records_read: log.packets.len(),
                        reason: e.to_string(),
                    });
                    break;
                }
                Err(e) => return Err(ReplayError::Capture(e)),
            };
            let channel = if serial {
                LogChannel::Serial
            } else {
                LogChannel::NatNet
            };
            if options.channel.is_some_and(|c| c != channel) {
                log.stats.other_channel += 1;
                continue;
            }
            let t0 = *first.get_or_insert(ts);
            if log.version.is_none() && kind == PacketKind::Command && !serial {
                if let Ok((h, _)) = Header::parse(&bytes) {
                    if h.id == MessageId::ServerInfo.as_u16() {
                        log.version = ServerInfo::parse(&bytes)
                            .ok()
                            .map(|s| s.bitstream_version());
                    }
                }
            }
            log.packets.push(LogPacket {
                // Captures are in file order; a timestamp that goes back is replayed at once.
                t_ns: u64::try_from(ts.saturating_sub(t0).as_nanos()).unwrap_or(u64::MAX),
                kind,
                serial,
                index,
                start: log.data.len(),
                len: bytes.len(),
            });
            log.data.extend_from_slice(&bytes);
        }
        log.interfaces = reader.interfaces();
        if log.packets.is_empty() {
            if let Some(s) = &log.stopped {
                return Err(ReplayError::Capture(CaptureError::Damaged {
                    path: path.to_path_buf(),
                    offset: s.offset,
                    packets_read: s.records_read,
                    reason: s.reason.clone(),
                }));
            }
            return Err(ReplayError::Empty {
                path: path.to_path_buf(),
                stats: log.stats,
                channel: options.channel,
            });
        }
        log.start_unix_ns = first.map_or(0, |t| u64::try_from(t.as_nanos()).unwrap_or(u64::MAX));
        // Keep times monotonic so waiting never goes backwards.
        let mut last = 0;
        for p in &mut log.packets {
            p.t_ns = p.t_ns.max(last);
            last = p.t_ns;
        }
        Ok(log)
    }

    /// The file it came from.
    pub fn path(&self) -> &Path {
        &self.path
    }

    /// The packets, in file order.
    pub fn packets(&self) -> &[LogPacket] {
        &self.packets
    }

    /// The bytes of one packet.
    pub fn bytes(&self, p: &LogPacket) -> &[u8] {
        &self.data[p.start..p.start + p.len]
    }

    /// Where loading stopped at damage, if it did.
    pub fn stopped(&self) -> Option<&Stopped> {
        self.stopped.as_ref()
    }

    /// What was skipped.
    pub fn stats(&self) -> LoadStats {
        self.stats
    }

    /// The NatNet version of the first server info in the log.
    pub fn natnet_version(&self) -> Option<Version> {
        self.version
    }

    /// The pcapng interfaces of the file (empty for pcap).
    pub fn interfaces(&self) -> &[InterfaceInfo] {
        &self.interfaces
    }

    /// Which channel the loaded packets are on, so a replay picks the matching decoder: NatNet
    /// when every packet is a UDP datagram, serial when every packet is a `LINKTYPE_USER0`
    /// record, an error naming both interfaces when the log holds both (load with
    /// [`LoadOptions::channel`] to keep one).
    pub fn channel(&self) -> Result<LogChannel, MixedChannels> {
        let serial_packets = self.packets.iter().filter(|p| p.serial).count();
        let natnet_packets = self.packets.len() - serial_packets;
        match (natnet_packets, serial_packets) {
            (_, 0) => Ok(LogChannel::NatNet),
            (0, _) => Ok(LogChannel::Serial),
            _ => {
                let (serial_interfaces, natnet_interfaces) = self
                    .interfaces
                    .iter()
                    .cloned()
                    .partition(|i| i.link_type == LINKTYPE_USER0);
                Err(MixedChannels {
                    path: self.path.clone(),
                    natnet_packets,
                    serial_packets,
                    natnet_interfaces,
                    serial_interfaces,
                })
            }
        }
    }

    /// The `if_description` of the log's serial interface (e.g. `serial /dev/ttyUSB0 921600`),
    /// if it has one.
    pub fn serial_description(&self) -> Option<&str> {
        self.interfaces
            .iter()
            .find(|i| i.link_type == LINKTYPE_USER0)
            .and_then(|i| i.description.as_deref())
    }

    /// Unix time (ns) of the first packet: what a fixed clock's `recv_ns` = 0 stands for.
    pub fn start_unix_ns(&self) -> u64 {
        self.start_unix_ns
    }

    /// Time of the last packet (nanoseconds since the first).
    pub fn duration_ns(&self) -> u64 {
        self.packets.last().map_or(0, |p| p.t_ns)
    }
}

fn classify(src: SocketAddrV4, dst: SocketAddrV4, o: LoadOptions) -> Option<PacketKind> {
    if src.port() == o.command_port {
        Some(PacketKind::Command)
    } else if dst.port() == o.command_port {
        None
    } else if src.port() == o.data_port || dst.port() == o.data_port {
        Some(PacketKind::Data)
    } else {
        None
    }
}

/// How fast to replay.
#[derive(Debug, Clone, Copy, PartialEq)]
pub enum Speed {
    /// The recorded spacing divided by this factor (1.0 = as recorded).
    Realtime(f64),
    /// Back to back.
    Max,
}

impl std::str::FromStr for Speed {
    type Err = String;
    fn from_str(s: &str) -> Result<Self, Self::Err> {
        if s.eq_ignore_ascii_case("max") {
            return Ok(Speed::Max);
        }
        match s.parse::<f64>() {
            Ok(f) if f.is_finite() && f > 0.0 => Ok(Speed::Realtime(f)),
            _ => Err(format!(
                "expected a positive factor (1 = as recorded, 4 = four times faster) or `max`, got `{s}`"
            )),
        }
    }
}

/// Where `recv_ns` comes from.
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
pub enum ReplayClock {
    /// The pipeline clock at hand-out, like a live source.
    Live,
    /// The log's own times (fixed clock): deterministic re-runs.
    Log,
}

/// Replay settings.
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct ReplayOptions {
    pub speed: Speed,
    /// Start again after the last packet of the window (until stopped).
    pub looped: bool,
    /// Window start, from the first packet.
    pub from: Option<Duration>,
    /// Window end, from the first packet (exclusive).
    pub to: Option<Duration>,
    pub clock: ReplayClock,
    /// Longest single wait inside `next_packet` before it returns `Timeout`.
    pub max_wait: Duration,
}

impl Default for ReplayOptions {
    fn default() -> Self {
        ReplayOptions {
            speed: Speed::Realtime(1.0),
            looped: false,
            from: None,
            to: None,
            clock: ReplayClock::Live,
            max_wait: Duration::from_millis(100),
        }
    }
}

/// Progress counters, shared with a progress bar.
#[derive(Debug, Default)]
pub struct ReplayProgress {
    /// Packets handed out.
    pub packets: AtomicU64,
    /// Completed loop passes.
    pub passes: AtomicU64,
    /// Log time of the last packet handed out (ns since the first packet of the log).
    pub position_ns: AtomicU64,
}

/// The replaying [`PacketSource`].
pub struct Replay {
    log: Arc<ReplayLog>,
    options: ReplayOptions,
    /// Indices of command packets before the window, delivered first in every pass.
    preamble: Vec<usize>,
    window: std::ops::Range<usize>,
    from_ns: u64,
    span_ns: u64,
    /// Position in the pass: `0..preamble.len()` then the window.
    cursor: usize,
    pass: u64,
    pass_start: Option<Instant>,
    progress: Arc<ReplayProgress>,
}

impl Replay {
    /// A replay of `log` (set-up: computes the window).
    pub fn new(log: Arc<ReplayLog>, options: ReplayOptions) -> Replay {
        let ns = |d: Option<Duration>| d.map(|d| u64::try_from(d.as_nanos()).unwrap_or(u64::MAX));
        let from_ns = ns(options.from).unwrap_or(0);
        let to_ns = ns(options.to).unwrap_or(u64::MAX);
        let packets = log.packets();
        let start = packets.partition_point(|p| p.t_ns < from_ns);
        let end = packets.partition_point(|p| p.t_ns < to_ns).max(start);
        let preamble = (0..start)
            .filter(|&i| packets[i].kind == PacketKind::Command && !packets[i].serial)
            .collect();
        let last = if end > start {
            packets[end - 1].t_ns
        } else {
            from_ns
        };
        // One pass lasts up to its last packet plus the mean packet spacing, so the first packet
        // of the next pass does not land on the same instant as the last of this one.
        let n = (end - start).max(1) as u64;
        let spacing = (last.saturating_sub(from_ns) / n).max(1);
        let span_ns = last.saturating_sub(from_ns) + spacing;
        Replay {
            log,
            options,
            preamble,
            window: start..end,
            from_ns,
            span_ns,
            cursor: 0,
            pass: 0,
            pass_start: None,
            progress: Arc::new(ReplayProgress::default()),
        }
    }

    /// Counters for a progress display.
    pub fn progress(&self) -> Arc<ReplayProgress> {
        Arc::clone(&self.progress)
    }

    /// The log.
    pub fn log(&self) -> &Arc<ReplayLog> {
        &self.log
    }

    /// Packets in one pass (preamble + window).
    pub fn packets_per_pass(&self) -> usize {
        self.preamble.len() + self.window.len()
    }

    /// Length of one pass of the window in log time.
    pub fn pass_ns(&self) -> u64 {
        self.span_ns
    }

    /// The packet at the cursor and its time within the pass.
    fn current(&self) -> Option<(usize, u64)> {
        if self.cursor < self.preamble.len() {
            return Some((self.preamble[self.cursor], 0));
        }
        let i = self.window.start + (self.cursor - self.preamble.len());
        if i < self.window.end {
            let t = self.log.packets()[i].t_ns.saturating_sub(self.from_ns);
            Some((i, t))
        } else {
            None
        }
    }
}

impl PacketSource for Replay {
    fn next_packet(&mut self, buf: &mut [u8]) -> Result<Received, SourceError> {
        let (index, rel_ns) = match self.current() {
            Some(c) => c,
            None => {
                if !self.options.looped || self.window.is_empty() {
                    return Err(SourceError::End);
                }
                self.pass += 1;
                self.progress.passes.store(self.pass, Ordering::Relaxed);
                self.cursor = 0;
                self.pass_start = self
                    .pass_start
                    .map(|s| s + scaled(self.span_ns, self.options.speed));
                match self.current() {
                    Some(c) => c,
                    None => return Err(SourceError::End),
                }
            }
        };
        if let Speed::Realtime(_) = self.options.speed {
            let start = *self.pass_start.get_or_insert_with(Instant::now);
            let due = start + scaled(rel_ns, self.options.speed);
            let now = Instant::now();
            if due > now {
                let wait = due - now;
                if wait > self.options.max_wait {
                    std::thread::sleep(self.options.max_wait);
                    return Err(SourceError::Timeout);
                }
                std::thread::sleep(wait);
            }
        }
        let p = self.log.packets()[index];
        let bytes = self.log.bytes(&p);
        if bytes.len() > buf.len() {
            self.cursor += 1;
            return Err(SourceError::TooLarge { len: bytes.len() });
        }
        buf[..bytes.len()].copy_from_slice(bytes);
        self.cursor += 1;
        let recv_ns = match self.options.clock {
            ReplayClock::Live => clock::now_ns(),
            ReplayClock::Log => self
                .pass
                .saturating_mul(self.span_ns)
                .saturating_add(rel_ns),
        };
        self.progress.packets.fetch_add(1, Ordering::Relaxed);
        self.progress.position_ns.store(p.t_ns, Ordering::Relaxed);
        Ok(Received {
            len: bytes.len(),
            recv_ns,
            kind: p.kind,
        })
    }

    /// Each loop pass starts the log's frame numbers again: a new epoch.
    fn epoch(&self) -> u64 {
        self.pass
    }
}

fn scaled(ns: u64, speed: Speed) -> Duration {
    match speed {
        Speed::Realtime(f) => Duration::from_secs_f64(ns as f64 / 1e9 / f),
        Speed::Max => Duration::ZERO,
    }
}
