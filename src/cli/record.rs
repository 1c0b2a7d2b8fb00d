//! `facebridge record`: join a live NatNet server — or read a serial marker device
//! (`--serial`) — and write every packet it sends, with its receive time, to a pcapng packet
//! log (format: `docs/logs.md`, writer: [`crate::io::record`]).
//!
//! NatNet: it connects like `inspect --listen` (the same flags, one shared
//! [`NatNetConnectArgs`]). The log is created once the server has answered the connect, so its
//! section comment names the NatNet version, and its first packet is the server info
//! (re-emitted from the client's parsed copy, marked so in a record comment); model definitions
//! are written the same way whenever the client receives new ones, and every frame is written as
//! received.
//!
//! Serial: the device is opened like `run --serial` ([`crate::io::serial::SerialReader`]:
//! reconnects by itself) and every frame it yields is written on a `LINKTYPE_USER0` interface
//! described as `serial DEVICE BAUD` — the same log `run --serial --record` writes.
//!
//! `--duration` or Ctrl-C / SIGTERM stops, flushes and closes the file; a log cut short by a
//! crash still replays up to where it stops.

use std::net::{Ipv4Addr, SocketAddrV4};
use std::path::PathBuf;
use std::sync::atomic::{AtomicBool, Ordering};
use std::sync::Arc;
use std::time::{Duration, Instant};

use clap::Args;

use super::connect::NatNetConnectArgs;
use super::run::serial_description;
use super::{natnet_version_flag, CliError, Globals};
use crate::bridge::serial::DEFAULT_BAUD;
use crate::io::natnet::{DriverConfig, NatNetDriver};
use crate::io::record::{LogChannel, LogConfig, NatNetInterface, RecordStats, Recorder};
use crate::io::serial::{SerialConfig, SerialReader};
use crate::natnet_client::{Event, Transport};
use crate::pipeline::{clock, PacketKind, PacketSource, SourceError};
use crate::wire::natnet::Version;

/// Raw flags of `facebridge record`.
#[derive(Debug, Args)]
pub struct RecordArgs {
    /// The pcapng file to write (replaced if it exists).
    #[arg(long, value_name = "FILE")]
    pub out: PathBuf,

    /// Record this serial marker device (serial protocol v1, docs/serial-protocol.md) instead of
    /// a NatNet server: every frame, with its receive time, on a link type 147 interface named
    /// after the device and baud rate.
    #[arg(long, value_name = "PATH", conflicts_with_all = SERIAL_CONFLICTS)]
    pub serial: Option<String>,

    /// With --serial: the line rate (pseudo-terminals ignore it). [default: 921600]
    #[arg(long, value_name = "N", requires = "serial")]
    pub baud: Option<u32>,

    /// NatNet version (MAJOR.MINOR) to assume for a server that never answers the connect.
    #[arg(long, value_name = "X.Y")]
    pub natnet_version: Option<String>,

    /// Stop after this many seconds (default: until Ctrl-C).
    #[arg(long, value_name = "S")]
    pub duration: Option<f64>,

    /// Give up if the server has not answered the connect within this many seconds.
    #[arg(long, value_name = "S", default_value_t = 10.0)]
    pub connect_timeout: f64,

    /// How to join the NatNet server (the same flags as `inspect --listen`).
    #[command(flatten, next_help_heading = "NatNet server")]
    pub connect: NatNetConnectArgs,
}

/// The flags a serial recording cannot use (the NatNet connection and version). clap applies
/// conflicts to flags given on the command line only, so `--connect-timeout`'s default is not
/// one.
const SERIAL_CONFLICTS: [&str; 9] = {
    let ids = NatNetConnectArgs::IDS;
    let mut all = [""; 9];
    let mut i = 0;
    while i < ids.len() {
        all[i] = ids[i];
        i += 1;
    }
    all[7] = "natnet_version";
    all[8] = "connect_timeout";
    all
};

/// What `facebridge record` records.
#[derive(Debug, Clone, PartialEq)]
pub enum RecordPlan {
    /// A live NatNet server.
    NatNet(RecordConfig),
    /// A serial marker device (`--serial`).
    Serial(SerialRecordConfig),
}

/// Validated configuration of `facebridge record --serial`.
#[derive(Debug, Clone, PartialEq)]
pub struct SerialRecordConfig {
    pub out: PathBuf,
    /// The device, its baud rate and the reader's reconnect settings.
    pub serial: SerialConfig,
    pub duration: Option<Duration>,
}

/// Validated configuration of `facebridge record` from NatNet.
#[derive(Debug, Clone, PartialEq)]
pub struct RecordConfig {
    pub out: PathBuf,
    pub driver: DriverConfig,
    pub duration: Option<Duration>,
    pub connect_timeout: Duration,
}

fn seconds(flag: &str, s: f64) -> Result<Duration, CliError> {
    if s.is_finite() && s > 0.0 {
        Ok(Duration::from_secs_f64(s))
    } else {
        Err(CliError::usage(format!(
            "{flag} {s}: expected a positive number of seconds"
        )))
    }
}

impl RecordArgs {
    /// Checks the flags; every error names the flag and what was expected.
    pub fn into_config(self) -> Result<RecordPlan, CliError> {
        let duration = self
            .duration
            .map(|s| seconds("--duration", s))
            .transpose()?;
        if let Some(device) = self.serial {
            if device.is_empty() {
                return Err(CliError::usage("--serial: expected a device path"));
            }
            let baud = self.baud.unwrap_or(DEFAULT_BAUD);
            if baud == 0 {
                return Err(CliError::usage(
                    "--baud: expected a line rate greater than 0",
                ));
            }
            return Ok(RecordPlan::Serial(SerialRecordConfig {
                out: self.out,
                serial: SerialConfig::new(device, baud),
                duration,
            }));
        }
        let version = natnet_version_flag(self.natnet_version.as_deref())?;
        let driver = self.connect.driver(version)?;
        let connect_timeout = seconds("--connect-timeout", self.connect_timeout)?;
        Ok(RecordPlan::NatNet(RecordConfig {
            out: self.out,
            driver,
            duration,
            connect_timeout,
        }))
    }
}

/// What a recording session did.
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
pub struct RecordSummary {
    /// Frames received from the server.
    pub frames: u64,
    /// Control packets written (server info, model definitions).
    pub control: u64,
    /// The recorder's counts (`dropped` = `record_dropped`).
    pub stats: RecordStats,
    /// The NatNet version the server announced.
    pub version: Version,
}

const REEMITTED_INFO: &str =
    "NAT_SERVERINFO re-emitted by facebridge from the client's parsed copy of the server's answer";
const REEMITTED_DEFS: &str =
    "NAT_MODELDEF re-emitted by facebridge from the client's parsed copy of the server's answer";

fn describe(driver: &DriverConfig, data_port: u16, group: Option<Ipv4Addr>) -> String {
    let server = driver.client.server;
    match (driver.client.transport, group) {
        (Transport::Multicast { .. }, Some(g)) => {
            format!("natnet {server} multicast {g}:{data_port}")
        }
        _ => format!("natnet {server} unicast data port {data_port}"),
    }
}

/// Warns once a second while packets could not be recorded (the recorder's queue was full).
struct DropReport {
    last: Instant,
    reported: u64,
}

impl DropReport {
    fn new() -> Self {
        DropReport {
            last: Instant::now(),
            reported: 0,
        }
    }

    fn tick(&mut self, recorder: &Recorder) {
        if self.last.elapsed() < Duration::from_secs(1) {
            return;
        }
        let dropped = recorder.counters().stats().dropped;
        if dropped > self.reported {
            tracing::warn!(record_dropped = dropped, "packets not recorded so far");
            self.reported = dropped;
        }
        self.last = Instant::now();
    }
}

/// Flushes and closes the log; an error names the file.
fn finish_log(recorder: Recorder, out: &std::path::Path) -> Result<RecordStats, CliError> {
    recorder
        .finish()
        .map_err(|e| CliError::runtime(format!("writing the packet log {}: {e}", out.display())))
}

/// Records until `stop` is set or the duration passes. Used by [`run`] (with Ctrl-C setting
/// `stop`) and by tests.
pub fn record(config: &RecordConfig, stop: &AtomicBool) -> Result<RecordSummary, CliError> {
    let started = Instant::now();
    let mut driver = NatNetDriver::connect(config.driver).map_err(|e| {
        CliError::runtime(format!(
            "connecting to NatNet server {}: {e}",
            config.driver.client.server
        ))
    })?;
    let deadline = config.duration.map(|d| started + d);
    let past = |t: Option<Instant>| t.is_some_and(|t| Instant::now() >= t);
    // 1. Wait for the server info: it names the version for the log's header.
    let connect_deadline = started + config.connect_timeout;
    let (info_at, version, data_port, group) = loop {
        if stop.load(Ordering::Relaxed) || past(deadline) {
            return Err(CliError::runtime(format!(
                "stopped before NatNet server {} answered the connect; nothing was recorded",
                config.driver.client.server
            )));
        }
        if Instant::now() >= connect_deadline {
            return Err(CliError::runtime(format!(
                "NatNet server {} did not answer the connect within {:.1} s (is Motive streaming, and --server/--local right?)",
                config.driver.client.server,
                config.connect_timeout.as_secs_f64()
            )));
        }
        driver
            .poll(Duration::from_millis(50))
            .map_err(|e| CliError::runtime(format!("NatNet: {e}")))?;
        let mut found = None;
        while let Some(ev) = driver.poll_event() {
            if let Event::ServerInfo {
                version,
                data_port,
                multicast_group,
                ..
            } = ev
            {
                found = Some((clock::now_ns(), version, data_port, multicast_group));
            }
        }
        if let Some(f) = found {
            break f;
        }
    };
    let info = driver
        .client()
        .server_info()
        .cloned()
        .ok_or_else(|| CliError::runtime("NatNet client lost the server info it announced"))?;
    let name = info.sender.name.to_lossy().into_owned();
    let app = info.sender.app_version;
    let command_local = match driver.command_addr() {
        std::net::SocketAddr::V4(a) => a,
        std::net::SocketAddr::V6(_) => SocketAddrV4::new(config.driver.local, 0),
    };
    let mut log = LogConfig::natnet(NatNetInterface {
        server: *config.driver.client.server.ip(),
        client: config.driver.local,
        client_port: command_local.port(),
        data_dst: group.unwrap_or(config.driver.local),
        description: describe(&config.driver, data_port, group),
    });
    log.comment = Some(format!(
        "NatNet {version} from {name} {}.{}.{}.{}",
        app[0], app[1], app[2], app[3]
    ));
    let mut recorder = Recorder::start(&config.out, &log)
        .map_err(|e| CliError::runtime(format!("cannot write the packet log: {e}")))?;
    let mut scratch = vec![0u8; 1 << 16];
    let mut control = 0u64;
    let mut emit_control = |recorder: &mut Recorder,
                            at: u64,
                            bytes: Result<usize, crate::wire::natnet::Error>,
                            buf: &[u8],
                            note: &'static str| {
        match bytes {
            Ok(n) => {
                recorder.record_with_comment(
                    LogChannel::NatNet,
                    PacketKind::Command,
                    at,
                    &buf[..n],
                    Some(note),
                );
                control += 1;
            }
            Err(e) => tracing::warn!("cannot re-emit a control packet for the log: {e}"),
        }
    };
    let n = info.emit(&mut scratch);
    emit_control(&mut recorder, info_at, n, &scratch, REEMITTED_INFO);
    tracing::info!(
        "recording NatNet {version} from {} to {}",
        config.driver.client.server,
        config.out.display()
    );
    // 2. Record until stopped.
    let mut frames = 0u64;
    let mut drops = DropReport::new();
    while !stop.load(Ordering::Relaxed) && !past(deadline) {
        let got = driver
            .poll(Duration::from_millis(50))
            .map_err(|e| CliError::runtime(format!("NatNet: {e}")))?;
        if let Some(f) = got {
            let at = clock::instant_ns(f.at);
            recorder.record(LogChannel::NatNet, PacketKind::Data, at, f.bytes);
            frames += 1;
        }
        while let Some(ev) = driver.poll_event() {
            let at = clock::now_ns();
            match ev {
                Event::ServerInfo { info, .. } => {
                    let n = info.emit(&mut scratch);
                    emit_control(&mut recorder, at, n, &scratch, REEMITTED_INFO);
                }
                Event::ModelDef { .. } => {
                    if let Some(defs) = driver.client().model_defs() {
                        if scratch.len() < defs.buffer_len() {
                            scratch.resize(defs.buffer_len(), 0);
                        }
                        let n = defs.emit(&mut scratch);
                        emit_control(&mut recorder, at, n, &scratch, REEMITTED_DEFS);
                    }
                }
                other => tracing::info!("NatNet: {other:?}"),
            }
        }
        drops.tick(&recorder);
    }
    let stats = finish_log(recorder, &config.out)?;
    Ok(RecordSummary {
        frames,
        control,
        stats,
        version,
    })
}

/// What a serial recording session did.
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
pub struct SerialRecordSummary {
    /// Frames the reader yielded (each handed to the recorder).
    pub frames: u64,
    /// The recorder's counts (`dropped` = `record_dropped`).
    pub stats: RecordStats,
    /// Frames rejected on the line (CRC, COBS, oversize, content) — not in the log.
    pub rejected: u64,
    /// Frames missing by sequence number.
    pub lost: u64,
    /// Times the device was lost and reopened.
    pub reconnects: u64,
}

/// Records the serial device until `stop` is set or the duration passes: every frame the
/// [`SerialReader`] yields — unstuffed and CRC-checked, exactly what `run --serial --record`
/// logs — on the log's serial interface, with its receive stamp. Line errors and device losses
/// are counted by the reader (which reconnects by itself) and reported in the summary.
pub fn record_serial(
    config: &SerialRecordConfig,
    stop: &AtomicBool,
) -> Result<SerialRecordSummary, CliError> {
    let started = Instant::now();
    let s = &config.serial;
    // Open the device before creating the log: a wrong path leaves no empty log behind.
    let mut reader = SerialReader::open(s.clone()).map_err(|e| CliError::runtime(e.to_string()))?;
    let link = reader.stats();
    let mut log = LogConfig::serial(serial_description(&s.path, s.baud));
    log.comment = Some(format!(
        "facebridge record from serial {} at {} baud",
        s.path, s.baud
    ));
    let mut recorder = Recorder::start(&config.out, &log)
        .map_err(|e| CliError::runtime(format!("cannot write the packet log: {e}")))?;
    tracing::info!(
        "recording serial {} at {} baud to {}",
        s.path,
        s.baud,
        config.out.display()
    );
    let mut buf = vec![0u8; crate::wire::serial::MAX_FRAME_LEN];
    let mut frames = 0u64;
    let deadline = config.duration.map(|d| started + d);
    let mut drops = DropReport::new();
    while !stop.load(Ordering::Relaxed) && deadline.is_none_or(|t| Instant::now() < t) {
        match reader.next_packet(&mut buf) {
            Ok(rx) => {
                let n = rx.len.min(buf.len());
                recorder.record(LogChannel::Serial, PacketKind::Data, rx.recv_ns, &buf[..n]);
                frames += 1;
            }
            // Timeouts, rejected frames and device losses: the reader counts them and
            // reconnects by itself.
            Err(SourceError::Timeout | SourceError::TooLarge { .. } | SourceError::Rejected(_)) => {
            }
            Err(SourceError::Io { retry: true, .. }) => {}
            Err(e) => return Err(CliError::runtime(format!("serial device {}: {e}", s.path))),
        }
        drops.tick(&recorder);
    }
    let stats = finish_log(recorder, &config.out)?;
    let g = |a: &std::sync::atomic::AtomicU64| a.load(Ordering::Relaxed);
    Ok(SerialRecordSummary {
        frames,
        stats,
        rejected: g(&link.crc_errors)
            + g(&link.cobs_errors)
            + g(&link.oversize)
            + g(&link.malformed),
        lost: g(&link.lost_frames),
        reconnects: g(&link.disconnects),
    })
}

/// Installs Ctrl-C / SIGTERM as a stop flag.
fn stop_flag() -> Arc<AtomicBool> {
    let stop = Arc::new(AtomicBool::new(false));
    let flag = Arc::clone(&stop);
    if let Err(e) = ctrlc::set_handler(move || flag.store(true, Ordering::Relaxed)) {
        tracing::warn!("Ctrl-C handler not installed ({e}); stop with --duration");
    }
    stop
}

fn incomplete(dropped: u64) -> Result<(), CliError> {
    if dropped > 0 {
        return Err(CliError::runtime(format!(
            "{dropped} packets were not recorded (the disk could not keep up); the log is incomplete"
        )));
    }
    Ok(())
}

/// Runs `facebridge record`.
pub fn run(plan: RecordPlan, globals: Globals) -> Result<(), CliError> {
    let stop = stop_flag();
    match plan {
        RecordPlan::NatNet(config) => {
            let summary = record(&config, &stop)?;
            if globals.verbosity >= -1 {
                eprintln!(
                    "recorded {} packets ({} frames, {} control) of NatNet {} to {}; record_dropped = {}",
                    summary.stats.written,
                    summary.frames,
                    summary.control,
                    summary.version,
                    config.out.display(),
                    summary.stats.dropped
                );
            }
            incomplete(summary.stats.dropped)
        }
        RecordPlan::Serial(config) => {
            let summary = record_serial(&config, &stop)?;
            if globals.verbosity >= -1 {
                eprintln!(
                    "recorded {} frames from serial {} at {} baud to {}; record_dropped = {}; on the line: {} frames rejected, {} lost in gaps, {} reconnects",
                    summary.stats.written,
                    config.serial.path,
                    config.serial.baud,
                    config.out.display(),
                    summary.stats.dropped,
                    summary.rejected,
                    summary.lost,
                    summary.reconnects
                );
            }
            incomplete(summary.stats.dropped)
        }
    }
}
