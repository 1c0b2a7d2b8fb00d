//! `facebridge replay`: play a packet log (a `facebridge record` / `run --record` log, or a
//! tcpdump / Wireshark capture of Motive traffic) through the same bridge as `facebridge run` —
//! same rigs, solver, OSC destinations and file outputs — with the [`Replay`] source in place of
//! the live NatNet connection.
//!
//! * `--speed 1|N|max`, `--loop`, `--from S`, `--to S`: see [`crate::io::replay`].
//! * `--fixed-clock`: a deterministic re-run. The replay stamps `recv_ns` with log time, the
//!   pipeline runs lossless (back-pressure instead of latest-wins: every decoded frame is solved
//!   and sent, in order) with [`ClockMode::Fixed`] (every pipeline stamp is the frame's
//!   `recv_ns`; OSC `sent_unix_ns` is the log's start plus it) and no deadline, so two replays
//!   of one log write byte-identical OSC datagrams, JSON lines and OBJ files
//!   (`tests/logs_determinism.rs`). Live runs never use this mode.
//! * `--speed max` (without `--fixed-clock`): the log's own clock advances only as fast as the
//!   bridge takes its frames, so by the log's clock no frame is ever late and none is overtaken
//!   by a newer one: the pipeline runs lossless with no deadline (the process clock still stamps
//!   every step, so latencies are measured) and every decoded frame is solved and sent
//!   (`tests/logs_replay_speed.rs`). An explicit `--deadline-ms` keeps the live policy instead
//!   (latest wins, that deadline from receive times). At `--speed N` packets arrive at the log's
//!   spacing divided by N, so the `auto` deadline — one measured frame period — is the log's
//!   period divided by N.
//! * The decoder follows the log: NatNet when its packets are UDP datagrams, the serial decoder
//!   (with `--serial-ids` / `[serial] ids`, like `run --serial`) when they are serial frames on
//!   a `LINKTYPE_USER0` interface. A log holding both is refused (exit 2) with a message naming
//!   both interfaces, unless `--channel natnet|serial` picks one.
//! * A log cut short or damaged replays up to the damage; the command then says where it
//!   stopped and **exits 1** (after writing everything before it), so a script notices.
//! * A log with no face in it (its marker sets have no member the actor rig maps, like the
//!   bundled Motive session capture) replays to the end with every frame counted as refused by
//!   the decoder, and the summary says so; that is not an error of the replay (exit 0).
//!
//! A progress bar (indicatif) shows the position in the log on a terminal; it is hidden when
//! stderr is not a TTY, where a statistics line is printed about once a second instead.

use std::io::IsTerminal;
use std::path::PathBuf;
use std::sync::atomic::Ordering;
use std::sync::Arc;
use std::time::{Duration, Instant};

use clap::{Args, ValueEnum};

use super::run::{install_signal_handler, interrupted, stats_line, RunArgs};
use super::{CliError, Globals};
use crate::bridge::calibrating;
use crate::bridge::run::pipeline_config;
use crate::bridge::serial::DEFAULT_BAUD;
use crate::bridge::{Bridge, BridgeConfig, SerialSettings};
use crate::io::record::LogChannel;
use crate::io::replay::{
    LoadOptions, Replay, ReplayClock, ReplayLog, ReplayOptions, ReplayProgress, Speed,
};
use crate::pipeline::{ClockMode, Deadline, Event, Solver, Stats};

/// `--channel`: which of a log's two channels to replay.
#[derive(Debug, Clone, Copy, PartialEq, Eq, ValueEnum)]
pub enum ChannelArg {
    /// The NatNet UDP packets (IP interfaces).
    Natnet,
    /// The serial marker frames (link type 147 interface).
    Serial,
}

impl From<ChannelArg> for LogChannel {
    fn from(c: ChannelArg) -> LogChannel {
        match c {
            ChannelArg::Natnet => LogChannel::NatNet,
            ChannelArg::Serial => LogChannel::Serial,
        }
    }
}

/// Raw flags of `facebridge replay`: the log, how to play it, and `run`'s bridge options.
#[derive(Debug, Args)]
pub struct ReplayArgs {
    /// The pcap/pcapng file to replay.
    #[arg(value_name = "LOG")]
    pub log: PathBuf,

    /// Replay speed: 1 = as recorded, N = N times faster, `max` = back to back at the bridge's
    /// own pace, every frame solved and sent (with --deadline-ms: latest wins and that deadline
    /// instead).
    #[arg(long, value_name = "1|N|max", default_value = "1")]
    pub speed: String,

    /// Start again after the last packet, until Ctrl-C or --duration.
    #[arg(long = "loop")]
    pub looped: bool,

    /// Start this many seconds after the log's first packet (the handshake before it is still
    /// delivered first).
    #[arg(long, value_name = "S")]
    pub from: Option<f64>,

    /// Stop this many seconds after the log's first packet.
    #[arg(long, value_name = "S")]
    pub to: Option<f64>,

    /// Deterministic re-run: log-time clock, lossless pipeline, no deadline (byte-identical
    /// output across replays; latency figures are not measured).
    #[arg(long)]
    pub fixed_clock: bool,

    /// UDP command port of NatNet in the log (1510 in facebridge logs and Motive captures).
    #[arg(long, value_name = "PORT", default_value_t = crate::io::record::LOG_COMMAND_PORT)]
    pub log_command_port: u16,

    /// UDP data port of NatNet in the log.
    #[arg(long, value_name = "PORT", default_value_t = crate::io::record::LOG_DATA_PORT)]
    pub log_data_port: u16,

    /// Which packets to replay when the log holds both NatNet (UDP) and serial (link type 147)
    /// packets; without it such a log is refused. A log with one kind needs no flag: NatNet
    /// packets are decoded as NatNet, serial frames with the serial decoder (--serial-ids
    /// applies).
    #[arg(long, value_name = "CHANNEL")]
    pub channel: Option<ChannelArg>,

    #[command(flatten)]
    pub bridge: RunArgs,
}

/// Validated configuration of `facebridge replay`.
#[derive(Debug, Clone)]
pub struct ReplayConfig {
    pub log: PathBuf,
    pub load: LoadOptions,
    pub replay: ReplayOptions,
    /// The bridge; its `serial` is set from the log's channel when the replay starts.
    pub bridge: BridgeConfig,
    /// The serial marker-id table for a serial log (`--serial-ids`, `[serial] ids`).
    pub serial_ids: Option<PathBuf>,
    /// Back-pressure instead of latest-wins, no deadline (`--fixed-clock`, and `--speed max`
    /// without `--deadline-ms`): every decoded frame is solved and sent.
    pub lossless: bool,
}

fn seconds(flag: &str, s: f64) -> Result<Duration, CliError> {
    if s.is_finite() && s >= 0.0 {
        Ok(Duration::from_secs_f64(s))
    } else {
        Err(CliError::usage(format!(
            "{flag} {s}: expected seconds (>= 0) from the log's first packet"
        )))
    }
}

impl ReplayArgs {
    /// Checks the flags; every error names the flag and what was expected.
    pub fn into_config(self) -> Result<ReplayConfig, CliError> {
        if self.bridge.record.is_some() {
            return Err(CliError::usage(
                "--record: only for `facebridge run` (a replay reads a log; copy the file instead)",
            ));
        }
        let speed: Speed = self
            .speed
            .parse()
            .map_err(|e| CliError::usage(format!("--speed: {e}")))?;
        let from = self.from.map(|s| seconds("--from", s)).transpose()?;
        let to = self.to.map(|s| seconds("--to", s)).transpose()?;
        if let (Some(f), Some(t)) = (from, to) {
            if t <= f {
                return Err(CliError::usage(format!(
                    "--to {}: expected a time after --from {}",
                    t.as_secs_f64(),
                    f.as_secs_f64()
                )));
            }
        }
        if self.log_command_port == 0
            || self.log_data_port == 0
            || self.log_command_port == self.log_data_port
        {
            return Err(CliError::usage(
                "--log-command-port/--log-data-port: expected two different ports 1..=65535",
            ));
        }
        if self.bridge.serial.is_some() || self.bridge.baud.is_some() {
            return Err(CliError::usage(
                "--serial/--baud: a replay reads its log, not a device; the decoder follows the log's channel (pick one with --channel, give an id table with --serial-ids)",
            ));
        }
        let explicit_deadline = self.bridge.deadline_ms.clone();
        let mut bridge_args = self.bridge;
        // The id table belongs to the serial decoder; the config layer accepts it only next to a
        // device, and a replay has none, so it is taken here.
        let ids_flag = bridge_args.serial_ids.take();
        let mut bridge = bridge_args.into_config()?;
        let serial_ids = ids_flag.or_else(|| bridge.serial.as_ref().and_then(|s| s.ids.clone()));
        bridge.serial = None;
        if self.fixed_clock {
            if let Some(d) = explicit_deadline.as_deref().filter(|d| *d != "none") {
                return Err(CliError::usage(format!(
                    "--deadline-ms {d}: a --fixed-clock replay has no deadline (frames are never dropped); leave it out or say `none`"
                )));
            }
            bridge.deadline = Deadline::None;
        }
        // At --speed max the log's clock is the bridge's pace: nothing is late by it.
        let lossless =
            self.fixed_clock || (matches!(speed, Speed::Max) && explicit_deadline.is_none());
        if lossless {
            bridge.deadline = Deadline::None;
        }
        Ok(ReplayConfig {
            log: self.log,
            load: LoadOptions {
                command_port: self.log_command_port,
                data_port: self.log_data_port,
                channel: self.channel.map(LogChannel::from),
            },
            replay: ReplayOptions {
                speed,
                looped: self.looped,
                from,
                to,
                clock: if self.fixed_clock {
                    ReplayClock::Log
                } else {
                    ReplayClock::Live
                },
                ..ReplayOptions::default()
            },
            bridge,
            serial_ids,
            lossless,
        })
    }
}

/// The bridge config for a log on `channel`: the NatNet decoder, or the serial decoder with the
/// id table (its "device" is the log's serial interface, for messages only — nothing is opened).
fn bridge_for(config: &ReplayConfig, log: &ReplayLog, channel: LogChannel) -> BridgeConfig {
    let mut bridge = config.bridge.clone();
    bridge.serial = match channel {
        LogChannel::NatNet => None,
        LogChannel::Serial => Some(SerialSettings {
            device: log
                .serial_description()
                .map_or_else(|| "packet log".to_string(), str::to_string),
            baud: DEFAULT_BAUD,
            ids: config.serial_ids.clone(),
        }),
    };
    bridge
}

/// How many distinct decoder refusals a summary keeps.
pub const MAX_REFUSALS: usize = 4;

/// What a replay did.
#[derive(Debug)]
pub struct ReplaySummary {
    /// Final pipeline statistics.
    pub stats: Stats,
    /// Packets handed to the pipeline.
    pub packets: u64,
    /// Completed loop passes.
    pub passes: u64,
    /// The decoder's distinct refusals (up to [`MAX_REFUSALS`], as reported by the pipeline's
    /// rate-limited events; frame numbers do not make a refusal distinct).
    pub refusals: Vec<String>,
    /// Where loading stopped at damage: a message naming the file and the offset.
    pub damaged: Option<String>,
    /// Counters of the solver and sinks, formatted.
    pub counters: String,
    /// `--calibrate`: what was calibrated on (frames not bridged), and the re-calibrations.
    pub calibration: String,

    /// The channel replayed (and so the decoder used).
    pub channel: LogChannel,
}

/// Replays until the log ends, `duration`, or `stop` returns true. Used by [`run`] (with Ctrl-C
/// as `stop`) and by tests.
pub fn replay(
    config: &ReplayConfig,
    quiet: bool,
    stop: &dyn Fn() -> bool,
) -> Result<ReplaySummary, CliError> {
    replay_with(config, quiet, stop, |s, _| s)
}

/// [`replay`] with the bridge's solver wrapped by `wrap`, which also sees the loaded log
/// (`facebridge preview` captures frames with it).
pub fn replay_with<V, W>(
    config: &ReplayConfig,
    quiet: bool,
    stop: &dyn Fn() -> bool,
    wrap: W,
) -> Result<ReplaySummary, CliError>
where
    V: Solver + Send + 'static,
    W: FnOnce(calibrating::CalibratingSolver, &ReplayLog) -> V,
{
    let log = ReplayLog::load(&config.log, config.load)
        .map_err(|e| CliError::runtime(format!("cannot replay: {e}")))?;
    let damaged = log.stopped().map(|s| {
        format!(
            "{}: damaged at byte {} after {} records ({}); replayed everything before it",
            config.log.display(),
            s.offset,
            s.records_read,
            s.reason
        )
    });
    let channel = log.channel().map_err(|e| {
        CliError::usage(format!(
            "{e}: choose one with --channel natnet or --channel serial"
        ))
    })?;
    if channel == LogChannel::NatNet {
        if let Some(ids) = &config.serial_ids {
            tracing::warn!(
                "{}: a NatNet log; the serial id table {} is not used",
                config.log.display(),
                ids.display()
            );
        }
    }
    let mut bridge_config = bridge_for(config, &log, channel);
    if let Some(d) = &damaged {
        tracing::warn!("{d}");
    }
    let mut replay_options = config.replay;
    // `--calibrate S`: the actor is calibrated on the log's frames from --from to --from + S
    // (log time, whatever the speed), and the replay bridges from there on.
    let mut calibrated = String::new();
    let mut temp_actor = None;
    if let Some(window) = config.bridge.calibrate {
        let template = crate::rig::ActorRig::load(&config.bridge.actor)
            .map_err(|e| CliError::usage(e.to_string()))?;
        let from = config.replay.from.map_or(0.0, |d| d.as_secs_f64());
        let serial_ids = bridge_config.serial.as_ref().and_then(|s| s.ids.clone());
        let frames = super::calibrate::log_frames(
            &config.log,
            &template,
            &bridge_config.natnet.decoder,
            serial_ids.as_deref(),
        )?;
        let mut opts = super::run::calibration_setup(&config.bridge).options;
        opts.source = format!("log {}", config.log.display());
        opts.utc = crate::calibrate::utc_now();
        let out = match &config.bridge.calibrate_out {
            Some(p) => p.clone(),
            None => {
                static N: std::sync::atomic::AtomicU64 = std::sync::atomic::AtomicU64::new(0);
                let p = std::env::temp_dir().join(format!(
                    "facebridge-calibrated-{}-{}.toml",
                    std::process::id(),
                    N.fetch_add(1, Ordering::Relaxed)
                ));
                temp_actor = Some(p.clone());
                p
            }
        };
        let actor = super::calibrate::fit_log_window(
            &template,
            &frames,
            (from, window.as_secs_f64()),
            &opts,
            &config.log,
            &out,
            "--from",
        )?;
        let actor = super::calibrate::save(actor, &out)?;
        let c = actor.calibration.clone().unwrap_or_default();
        let end = from + window.as_secs_f64();
        calibrated = format!(
            "calibrated the actor on {} frames of the log ({from:.2}–{end:.2} s; not bridged): head residual {:.3} mm RMS, largest marker spread {:.3} mm{}",
            c.frames,
            c.head_rms * 1e3,
            c.spread_max * 1e3,
            if temp_actor.is_none() {
                format!("; actor rig written to {}", out.display())
            } else {
                String::new()
            }
        );
        if !quiet {
            eprintln!("facebridge: {calibrated}");
        }
        bridge_config.actor = out;
        replay_options.from = Some(Duration::from_secs_f64(end));
    }
    let log = Arc::new(log);
    let replay = Replay::new(log.clone(), replay_options);
    let progress = replay.progress();
    let per_pass = replay.packets_per_pass() as u64;
    let fixed = config.replay.clock == ReplayClock::Log;
    let mut pipeline = pipeline_config(&config.bridge);
    if config.lossless || fixed {
        pipeline.deadline = Deadline::None;
        pipeline.lossless = true;
    }
    if fixed {
        let from_ns = config
            .replay
            .from
            .map_or(0, |d| u64::try_from(d.as_nanos()).unwrap_or(u64::MAX));
        pipeline.clock = ClockMode::Fixed {
            unix_at_zero_ns: log.start_unix_ns().saturating_add(from_ns),
        };
    }
    let requests = super::calibrate::recalibration_requests();
    let mut setup = super::run::calibration_setup(&bridge_config);
    setup.initial = None;
    setup.options.source = format!("log {} (replayed)", config.log.display());
    let mut handle = None;
    let wrap = |s| {
        let (solver, h) = calibrating::calibrating(s, setup);
        handle = Some(h);
        wrap(solver, &log)
    };
    let started = Bridge::start_with(&bridge_config, pipeline, replay, wrap);
    if let Some(p) = &temp_actor {
        let _ = std::fs::remove_file(p);
    }
    let mut bridge = started.map_err(CliError::from)?;
    let handle = handle.ok_or_else(|| CliError::runtime("the calibrator did not start"))?;
    let mut watch = super::run::CalibrationWatch::default();
    let mut control = || watch.poll(&handle, &requests, &bridge_config, quiet);
    let what = match channel {
        LogChannel::NatNet => format!(
            "NatNet {}",
            log.natnet_version()
                .map_or_else(|| "version unknown".to_string(), |v| v.to_string())
        ),
        LogChannel::Serial => format!(
            "serial frames from {}",
            log.serial_description().unwrap_or("an unnamed interface")
        ),
    };
    tracing::info!(
        "replaying {} ({} packets per pass, {what}) → {} OSC destination(s), {} file output(s)",
        config.log.display(),
        per_pass,
        config.bridge.osc.len(),
        config.bridge.files.len()
    );
    let (stats, refusals) = supervise(
        &mut bridge,
        config,
        &progress,
        per_pass,
        quiet,
        stop,
        &mut control,
    );
    let mut calibration = super::run::calibration_summary(&handle);
    if !calibrated.is_empty() {
        calibration = format!("{calibrated}; {calibration}");
    }
    let Bridge {
        pipeline, counters, ..
    } = bridge;
    drop(stats);
    let stats = pipeline
        .wait()
        .map_err(|e| CliError::runtime(e.to_string()))?;
    Ok(ReplaySummary {
        stats,
        packets: progress.packets.load(Ordering::Relaxed),
        passes: progress.passes.load(Ordering::Relaxed),
        refusals,
        damaged,
        counters: counters.to_string(),
        channel,
        calibration,
    })
}

fn supervise(
    bridge: &mut Bridge,
    config: &ReplayConfig,
    progress: &ReplayProgress,
    per_pass: u64,
    quiet: bool,
    stop: &dyn Fn() -> bool,
    control: &mut dyn FnMut() -> bool,
) -> (Stats, Vec<String>) {
    let started = Instant::now();
    let tty = std::io::stderr().is_terminal();
    let bar = (tty && !quiet).then(|| {
        let b = if config.replay.looped {
            indicatif::ProgressBar::new_spinner()
        } else {
            indicatif::ProgressBar::new(per_pass)
        };
        b.set_style(
            indicatif::ProgressStyle::with_template(
                "{spinner} [{bar:30}] {pos}/{len} packets {elapsed} {msg}",
            )
            .unwrap_or_else(|_| indicatif::ProgressStyle::default_bar())
            .progress_chars("=> "),
        );
        b.enable_steady_tick(Duration::from_millis(250));
        b
    });
    let mut refusals = Vec::new();
    let mut warned = [false; 4];
    let mut last = Instant::now();
    let mut prev_emitted = 0;
    let interval = config.bridge.stats_interval;
    let mut ended = false;
    loop {
        // Woken by the pipeline's events, its source's end among them, rather than a fixed
        // 50 ms sleep: a replay stops within ~1 ms of its threads finishing instead of ~25 ms
        // later on average (a 20,000-frame `--speed max` replay takes about a second).
        let poll = Duration::from_millis(if ended { 1 } else { 50 });
        if let Ok(ev) = bridge.pipeline.events().recv_timeout(poll) {
            ended |= note(ev, &mut refusals, &mut warned);
        }
        ended |= drain(bridge, &mut refusals, &mut warned);
        if let Some(b) = &bar {
            let done = progress.packets.load(Ordering::Relaxed);
            let passes = progress.passes.load(Ordering::Relaxed);
            b.set_position(done.saturating_sub(passes * per_pass));
        }
        if control()
            || stop()
            || bridge.pipeline.is_finished()
            || config
                .bridge
                .duration
                .is_some_and(|d| started.elapsed() >= d)
        {
            break;
        }
        if last.elapsed() >= interval {
            let dt = last.elapsed().as_secs_f64();
            last = Instant::now();
            let s = bridge.pipeline.stats();
            let pos = progress.position_ns.load(Ordering::Relaxed) as f64 / 1e9;
            let line = format!("{} | log {pos:.2} s", stats_line(&s, prev_emitted, dt));
            prev_emitted = s.emitted;
            match &bar {
                Some(b) => b.set_message(line),
                None if !quiet => eprintln!("{line}"),
                None => {}
            }
        }
    }
    if let Some(b) = bar {
        b.finish_and_clear();
    }
    bridge.pipeline.stopper().stop();
    while !bridge.pipeline.is_finished() {
        std::thread::sleep(Duration::from_millis(10));
    }
    drain(bridge, &mut refusals, &mut warned);
    (bridge.pipeline.stats(), refusals)
}

/// Logs the pipeline events waiting (the first of each kind as a warning) and keeps the
/// distinct decoder refusals for the summary; `true` when the source's end was among them.
fn drain(bridge: &Bridge, refusals: &mut Vec<String>, warned: &mut [bool; 4]) -> bool {
    let mut ended = false;
    while let Ok(ev) = bridge.pipeline.events().try_recv() {
        ended |= note(ev, refusals, warned);
    }
    ended
}

/// One event for [`drain`]; `true` for the source's end (which is not logged).
fn note(ev: Event, refusals: &mut Vec<String>, warned: &mut [bool; 4]) -> bool {
    let key = |s: &str| -> String { s.chars().filter(|c| !c.is_ascii_digit()).collect() };
    let k = match ev {
        Event::Malformed { .. } => {
            let text = ev.to_string();
            let k = key(&text);
            if refusals.len() < MAX_REFUSALS && !refusals.iter().any(|r| key(r) == k) {
                refusals.push(text);
            }
            0
        }
        Event::Source(_) => 1,
        Event::SolveFailed { .. } => 2,
        Event::SinkFailed { .. } => 3,
        Event::SourceEnded => return true,
    };
    if warned[k] {
        tracing::debug!("{ev}");
    } else {
        warned[k] = true;
        tracing::warn!("{ev} (further events of this kind at debug level)");
    }
    false
}

/// Runs `facebridge replay`.
pub fn run(config: ReplayConfig, globals: Globals) -> Result<(), CliError> {
    install_signal_handler();
    let s = replay(&config, globals.verbosity < 0, &interrupted)?;
    let channel = match s.channel {
        LogChannel::NatNet => "NatNet",
        LogChannel::Serial => "serial",
    };
    println!(
        "replayed {} {channel} packets ({} complete loop passes) from {}",
        s.packets,
        s.passes,
        config.log.display()
    );
    println!("final: {}", s.stats);
    println!("final: {}", s.counters);
    println!("final: {}", s.calibration);
    if s.stats.emitted == 0 && s.stats.malformed > 0 {
        println!(
            "no frame reached the outputs: the decoder refused {} packet(s) of the log:",
            s.stats.malformed
        );
        for r in &s.refusals {
            println!("  {r}");
        }
    }
    if s.stats.emitted == 0 && s.stats.unlabeled > 0 {
        println!(
            "no frame reached the outputs: {} frame(s) came before any model definitions (marker labels unknown)",
            s.stats.unlabeled
        );
    }
    match s.damaged {
        Some(d) => Err(CliError::runtime(d)),
        None => Ok(()),
    }
}
