//! `facebridge bench`: latency of the whole bridge against the null relay of this machine, in
//! one run, plus throughput. See `docs/latency.md` and [`crate::bench`].

use std::net::{Ipv4Addr, SocketAddr, SocketAddrV4};
use std::path::{Path, PathBuf};
use std::time::Duration;

use clap::Args;

use super::{CliError, Globals};
use crate::bench::run::{run as run_bench, BenchConfig, BenchError};
use crate::bench::BenchReport;
use crate::wire::natnet::Version;
use crate::wire::osc::OscMode;

/// Flags of `facebridge bench`.
#[derive(Debug, Args)]
pub struct BenchArgs {
    /// Seconds of each latency phase (null relay, then bridge); the first --warmup seconds of
    /// each are not measured.
    #[arg(long, default_value_t = 10.0)]
    pub duration: f64,
    /// Seconds excluded from the start of each phase (connection, model definitions, caches).
    #[arg(long, default_value_t = 1.0)]
    pub warmup: f64,
    /// Frame rate of the bundled simulator, Hz.
    #[arg(long, default_value_t = 360.0)]
    pub rate: f64,
    /// Avatar rig: a shipped rig name (ict, mediapipe, lee_perry_smith) or a rig TOML file.
    #[arg(long, default_value = "ict")]
    pub rig: String,
    /// Actor rig (the simulator plays the ICT face on it): a shipped name or a TOML file.
    #[arg(long, default_value = "ict")]
    pub actor: String,
    /// OSC mode measured: mesh, mesh16 (16-bit offsets from rest), points or fp.
    #[arg(long, default_value = "mesh")]
    pub mode: String,
    /// Busy threads to run beside the bridge (a loaded machine).
    #[arg(long, default_value_t = 0)]
    pub load: usize,
    /// Seconds of the throughput phase (frames from memory, or --throughput-log, through the
    /// whole pipeline as fast as it goes); 0 skips it.
    #[arg(long, default_value_t = 5.0)]
    pub throughput: f64,
    /// Run the throughput phase on this recorded log (pcap/pcapng, e.g. from `facebridge
    /// record`) through the replay source at maximum speed, looped, instead of the simulator's
    /// frames from memory. --actor must be the rig the log's performer wears.
    #[arg(long, value_name = "FILE")]
    pub throughput_log: Option<PathBuf>,
    /// Put the pipeline's reader, solver and emitter threads under SCHED_FIFO at PRIO (1-99,
    /// default 10) in every phase, null relay included. Needs root, CAP_SYS_NICE or
    /// RLIMIT_RTPRIO ≥ PRIO; otherwise the report says so and the run goes on without.
    #[arg(long, value_name = "PRIO", num_args = 0..=1, require_equals = true,
          default_missing_value = "10")]
    pub realtime: Option<u8>,
    /// Which thread runs the bridge's sinks: `solver` (right after each solve, one hand-off a
    /// frame), `emitter` (a thread of their own: reader → solver → emitter), or `auto` (the
    /// solver in the live phases, an emitter thread in the lossless throughput phase).
    #[arg(long, value_name = "auto|solver|emitter", default_value = "auto")]
    pub sinks_on: String,
    /// Keep every CPU out of its idle state in every phase, null relay included: one
    /// SCHED_IDLE spinner per CPU, which yields to every other thread (a woken thread then
    /// starts at once on a running CPU; costs power, both cores show busy). See docs/latency.md.
    #[arg(long)]
    pub keep_awake: bool,
    /// NatNet bitstream version the simulator streams (3.0 or newer carries the transmit
    /// timestamp the end-to-end figures need).
    #[arg(long, default_value = "3.0")]
    pub natnet_version: String,
    /// Frame deadline: milliseconds, `auto` (one frame period of the stream) or `none`.
    #[arg(long, default_value = "auto")]
    pub deadline_ms: String,
    /// Measure against a real NatNet server (IP:PORT of its command port) instead of the
    /// bundled simulator; its send times are unknown, so end to end then starts at the bridge.
    #[arg(long)]
    pub server: Option<SocketAddrV4>,
    /// Multicast group of --server.
    #[arg(long, default_value = "239.255.42.99")]
    pub group: Ipv4Addr,
    /// Data port of --server.
    #[arg(long, default_value_t = 1511)]
    pub data_port: u16,
    /// Local interface address for NatNet.
    #[arg(long, default_value = "127.0.0.1")]
    pub local: Ipv4Addr,
    /// Also stream the bridge phase to a real renderer at this address (same mode).
    #[arg(long)]
    pub osc: Option<SocketAddr>,
    /// Write every figure, the machine and the configuration as JSON to FILE.
    #[arg(long, value_name = "FILE")]
    pub json: Option<PathBuf>,
    /// Draw the latency distribution per stage and over time to FILE (SVG).
    #[arg(long, value_name = "FILE.svg")]
    pub plot: Option<PathBuf>,
}

/// The validated command.
#[derive(Debug, Clone)]
pub struct Config {
    /// What to run.
    pub bench: BenchConfig,
    /// `--json`.
    pub json: Option<PathBuf>,
    /// `--plot`.
    pub plot: Option<PathBuf>,
}

fn seconds(flag: &str, v: f64, allow_zero: bool) -> Result<Duration, CliError> {
    if v.is_finite() && (v > 0.0 || (allow_zero && v == 0.0)) && v < 86_400.0 {
        Ok(Duration::from_secs_f64(v))
    } else {
        Err(CliError::usage(format!(
            "--{flag}: expected seconds{}, got {v}",
            if allow_zero { " (≥ 0)" } else { " (> 0)" }
        )))
    }
}

impl BenchArgs {
    /// Flags → validated configuration.
    pub fn into_config(self) -> Result<Config, CliError> {
        let duration = seconds("duration", self.duration, false)?;
        let warmup = seconds("warmup", self.warmup, true)?;
        if warmup >= duration {
            return Err(CliError::usage(format!(
                "--warmup: expected less than --duration ({} s), got {} s",
                self.duration, self.warmup
            )));
        }
        if !(self.rate.is_finite() && self.rate > 0.0 && self.rate <= 10_000.0) {
            return Err(CliError::usage(format!(
                "--rate: expected a frame rate in (0, 10000] Hz, got {}",
                self.rate
            )));
        }
        let mode: OscMode = self
            .mode
            .parse()
            .map_err(|e| CliError::usage(format!("--mode: expected {e}, got {:?}", self.mode)))?;
        let throughput = seconds("throughput", self.throughput, true)?;
        let natnet_version = parse_version(&self.natnet_version)?;
        let deadline = crate::bridge::config::parse_deadline(&self.deadline_ms)
            .map_err(|e| CliError::usage(format!("--deadline-ms: {e}")))?;
        let realtime = self.realtime.map(crate::pipeline::Realtime::fifo);
        if let Some(Err(e)) = realtime.map(|r| r.validate()) {
            return Err(CliError::usage(format!(
                "--realtime: expected {e}, got {}",
                self.realtime.unwrap_or(0)
            )));
        }
        if let Some(p) = &self.throughput_log {
            if !p.is_file() {
                return Err(CliError::usage(format!(
                    "--throughput-log: expected a pcap/pcapng log file, {} does not exist",
                    p.display()
                )));
            }
        }
        let sink_thread = crate::pipeline::SinkThread::parse(&self.sinks_on)
            .map_err(|e| CliError::usage(format!("--sinks-on: {e}")))?;
        if self.load > 64 {
            return Err(CliError::usage(format!(
                "--load: expected at most 64 busy threads, got {}",
                self.load
            )));
        }
        Ok(Config {
            bench: BenchConfig {
                duration,
                warmup,
                rate_hz: self.rate,
                actor: super::rig_flag("--actor", &self.actor)?,
                avatar: super::rig_flag("--rig", &self.rig)?,
                mode,
                load: self.load,
                throughput: (!throughput.is_zero()).then_some(throughput),
                natnet_version,
                deadline,
                server: self.server,
                group: self.group,
                data_port: self.data_port,
                local: self.local,
                renderer: self.osc,
                realtime,
                throughput_log: self.throughput_log,
                sink_thread,
                keep_awake: self.keep_awake,
            },
            json: self.json,
            plot: self.plot,
        })
    }
}

fn parse_version(s: &str) -> Result<Version, CliError> {
    let bad = || {
        CliError::usage(format!(
            "--natnet-version: expected MAJOR.MINOR between 3.0 and 4.x, got {s:?}"
        ))
    };
    let (a, b) = s.split_once('.').ok_or_else(bad)?;
    let v = Version::new(a.parse().map_err(|_| bad())?, b.parse().map_err(|_| bad())?);
    if v < Version::new(3, 0) || v.major > 4 || v.check_supported().is_err() {
        return Err(bad());
    }
    Ok(v)
}

/// Writes the report's JSON and SVG files; errors name the file.
pub fn write_outputs(
    report: &BenchReport,
    json: Option<&Path>,
    plot: Option<&Path>,
) -> Result<(), CliError> {
    if let Some(path) = json {
        let text = serde_json::to_string_pretty(report)
            .map_err(|e| CliError::runtime(format!("--json: cannot encode the report: {e}")))?;
        std::fs::write(path, text + "\n").map_err(|e| {
            CliError::runtime(format!("--json: cannot write {}: {e}", path.display()))
        })?;
    }
    if let Some(path) = plot {
        let svg = crate::bench::plot::render(&report.plot_data());
        std::fs::write(path, svg).map_err(|e| {
            CliError::runtime(format!("--plot: cannot write {}: {e}", path.display()))
        })?;
    }
    Ok(())
}

/// Runs the bench and prints the report.
pub fn run(config: Config, globals: Globals) -> Result<(), CliError> {
    let quiet = globals.verbosity < 0;
    let mut progress = |line: &str| {
        if !quiet {
            eprintln!("bench: {line}");
        }
    };
    let report = run_bench(&config.bench, &mut progress).map_err(|e| match e {
        BenchError::Config(m) => CliError::usage(m),
        BenchError::Runtime(m) => CliError::runtime(m),
    })?;
    print!("{}", report.text());
    write_outputs(&report, config.json.as_deref(), config.plot.as_deref())
}
