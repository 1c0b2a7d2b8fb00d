//! `facebridge record`: join a live NatNet server and write every packet it sends, with its
//! receive time, to a pcapng packet log (format: `docs/logs.md`, writer: [`crate::io::record`]).
//!
//! It connects like `inspect --listen` (same flags). The log is created once the server has
//! answered the connect, so its section comment names the NatNet version, and its first packet
//! is the server info (re-emitted from the client's parsed copy, marked so in a record comment);
//! model definitions are written the same way whenever the client receives new ones, and every
//! frame is written as received. `--duration` or Ctrl-C / SIGTERM stops, flushes and closes the
//! file; a log cut short by a crash still replays up to where it stops.

use std::net::{Ipv4Addr, SocketAddrV4};
use std::path::PathBuf;
use std::sync::atomic::{AtomicBool, Ordering};
use std::sync::Arc;
use std::time::{Duration, Instant};

use clap::Args;

use super::{natnet_version_flag, CliError, Globals};
use crate::io::natnet::{DriverConfig, NatNetDriver};
use crate::io::record::{LogChannel, LogConfig, NatNetInterface, RecordStats, Recorder};
use crate::io::udp::{DEFAULT_COMMAND_PORT, DEFAULT_DATA_PORT, DEFAULT_MULTICAST_GROUP};
use crate::natnet_client::{ClientConfig, Event, Transport};
use crate::pipeline::{clock, PacketKind};
use crate::wire::natnet::Version;

/// Raw flags of `facebridge record`.
#[derive(Debug, Args)]
pub struct RecordArgs {
    /// The pcapng file to write (replaced if it exists).
    #[arg(long, value_name = "FILE")]
    pub out: PathBuf,

    /// The NatNet server's IPv4 address.
    #[arg(long, value_name = "IP", default_value = "127.0.0.1")]
    pub server: Ipv4Addr,

    /// IPv4 address of the local interface facing the server (multicast is joined there).
    /// Default: 127.0.0.1 when the server is on this machine, else required.
    #[arg(long, value_name = "IP")]
    pub local: Option<Ipv4Addr>,

    /// Receive frames by multicast (Motive's default).
    #[arg(long, conflicts_with = "unicast")]
    pub multicast: bool,

    /// Receive frames by unicast (keep-alives are sent every second).
    #[arg(long)]
    pub unicast: bool,

    /// Multicast group (a 3.0+ server's own announcement takes precedence).
    #[arg(long, value_name = "IP", default_value_t = DEFAULT_MULTICAST_GROUP)]
    pub group: Ipv4Addr,

    /// The server's command port.
    #[arg(long, value_name = "PORT", default_value_t = DEFAULT_COMMAND_PORT)]
    pub command_port: u16,

    /// The data port (a 3.0+ server's own announcement takes precedence).
    #[arg(long, value_name = "PORT", default_value_t = DEFAULT_DATA_PORT)]
    pub data_port: u16,

    /// NatNet version (MAJOR.MINOR) to assume for a server that never answers the connect.
    #[arg(long, value_name = "X.Y")]
    pub natnet_version: Option<String>,

    /// Stop after this many seconds (default: until Ctrl-C).
    #[arg(long, value_name = "S")]
    pub duration: Option<f64>,

    /// Give up if the server has not answered the connect within this many seconds.
    #[arg(long, value_name = "S", default_value_t = 10.0)]
    pub connect_timeout: f64,
}

/// Validated configuration of `facebridge record`.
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
    pub fn into_config(self) -> Result<RecordConfig, CliError> {
        let version = natnet_version_flag(self.natnet_version.as_deref())?;
        let local = match self.local {
            Some(l) => l,
            None if self.server.is_loopback() => Ipv4Addr::LOCALHOST,
            None => {
                return Err(CliError::usage(format!(
                    "--local: required when the server ({}) is not on this machine: give the IPv4 address of the interface facing it",
                    self.server
                )))
            }
        };
        if self.command_port == 0 || self.data_port == 0 {
            return Err(CliError::usage(
                "--command-port/--data-port: expected 1..=65535",
            ));
        }
        if !self.group.is_multicast() {
            return Err(CliError::usage(format!(
                "--group {}: expected a multicast address (224.0.0.0/4)",
                self.group
            )));
        }
        let duration = self
            .duration
            .map(|s| seconds("--duration", s))
            .transpose()?;
        let connect_timeout = seconds("--connect-timeout", self.connect_timeout)?;
        let transport = if self.unicast {
            Transport::Unicast
        } else {
            Transport::Multicast {
                group: self.group,
                data_port: self.data_port,
            }
        };
        let mut client =
            ClientConfig::new(SocketAddrV4::new(self.server, self.command_port), transport);
        client.fallback_version = version;
        Ok(RecordConfig {
            out: self.out,
            driver: DriverConfig::new(client, local),
            duration,
            connect_timeout,
        })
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
    let mut last_report = Instant::now();
    let mut reported_drops = 0;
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
        if last_report.elapsed() >= Duration::from_secs(1) {
            let s = recorder.counters().stats();
            if s.dropped > reported_drops {
                tracing::warn!(record_dropped = s.dropped, "packets not recorded so far");
                reported_drops = s.dropped;
            }
            last_report = Instant::now();
        }
    }
    let stats = recorder.finish().map_err(|e| {
        CliError::runtime(format!(
            "writing the packet log {}: {e}",
            config.out.display()
        ))
    })?;
    Ok(RecordSummary {
        frames,
        control,
        stats,
        version,
    })
}

/// Runs `facebridge record`.
pub fn run(config: RecordConfig, globals: Globals) -> Result<(), CliError> {
    let stop = Arc::new(AtomicBool::new(false));
    let flag = Arc::clone(&stop);
    if let Err(e) = ctrlc::set_handler(move || flag.store(true, Ordering::Relaxed)) {
        tracing::warn!("Ctrl-C handler not installed ({e}); stop with --duration");
    }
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
    if summary.stats.dropped > 0 {
        return Err(CliError::runtime(format!(
            "{} packets were not recorded (the disk could not keep up); the log is incomplete",
            summary.stats.dropped
        )));
    }
    Ok(())
}
