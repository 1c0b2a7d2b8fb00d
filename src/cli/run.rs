//! `facebridge run`: the live bridge — NatNet in, retargeted and deformed avatar out over OSC and
//! to files — from a config file with flags that override it. `--serial PATH` (or `[serial]`)
//! reads a serial marker device instead of NatNet, through the same pipeline and sinks.
//!
//! Flags are written over the file's raw values ([`RawConfig`]) and the result is validated
//! once ([`RawConfig::validate`]); errors name the file, the key (or the flag) and what was
//! expected, and exit with code 2. The bridge runs until `--duration`, Ctrl-C or SIGTERM, printing
//! a statistics line about once a second (a live line on a terminal, plain lines otherwise) and
//! the final statistics at the end. See `docs/bridge.md`.

use std::io::IsTerminal;
use std::path::PathBuf;
use std::sync::atomic::{AtomicBool, Ordering};
use std::sync::{Arc, OnceLock};
use std::time::{Duration, Instant};

use clap::Args;

use super::{CliError, Globals};
use crate::bridge::calibrating::{self, CalibrationEvent, CalibrationHandle, CalibrationSetup};
use crate::bridge::config::TransportChoice;
use crate::bridge::config::{parse_deadline, parse_osc, parse_output, RawDeadline};
use crate::bridge::run::{driver_config, pipeline_config};
use crate::bridge::serial::SerialSetupError;
use crate::bridge::{Bridge, BridgeConfig, BridgeSolver, NatNetSource, RawConfig, StartError};
use crate::calibrate::CalibrateOptions;
use crate::io::record::{
    LogChannel, LogConfig, NatNetInterface, RecordCounters, Recorder, Recording,
};
use crate::pipeline::{Event, Pipeline, Solver, Stats};

/// The NatNet source flags, which `--serial`, `--baud` and `--serial-ids` exclude.
const NATNET_FLAGS: [&str; 8] = [
    "server",
    "local",
    "multicast",
    "unicast",
    "group",
    "data_port",
    "natnet_version",
    "marker_set",
];

/// Raw flags of `facebridge run`. Every flag overrides the config file's value.
#[derive(Debug, Args, Default)]
pub struct RunArgs {
    /// Config file (TOML; docs/bridge.md, example configs/bridge.toml). Without it, built-in
    /// defaults apply: server 127.0.0.1:1510, multicast, ICT actor and avatar.
    #[arg(long, short = 'c', value_name = "FILE")]
    pub config: Option<PathBuf>,

    /// NatNet server command address, IPv4[:PORT] (port default 1510). [natnet.server]
    #[arg(long, value_name = "ADDR")]
    pub server: Option<String>,

    /// IPv4 address of the local interface facing the rig (multicast join, command socket).
    /// [natnet.local]
    #[arg(long, value_name = "IP")]
    pub local: Option<String>,

    /// Receive frames by multicast (Motive's default). [natnet.transport]
    #[arg(long, conflicts_with = "unicast")]
    pub multicast: bool,

    /// Receive frames by unicast (keep-alives are sent). [natnet.transport]
    #[arg(long)]
    pub unicast: bool,

    /// Multicast group (default 239.255.42.99). [natnet.group]
    #[arg(long, value_name = "IP")]
    pub group: Option<String>,

    /// Data port for multicast before the server announces its own (default 1511). [natnet.data_port]
    #[arg(long, value_name = "PORT")]
    pub data_port: Option<u16>,

    /// NatNet version to decode with before a server info arrives (e.g. 3.0). [natnet.version]
    #[arg(long, value_name = "X.Y")]
    pub natnet_version: Option<String>,

    /// Name of the face marker set (default: the one with the most labels the actor rig maps).
    /// [natnet.marker_set]
    #[arg(long, value_name = "NAME")]
    pub marker_set: Option<String>,

    /// Read markers from this serial device (serial protocol v1, docs/serial-protocol.md)
    /// instead of NatNet; the config file's [natnet] section is then ignored. [serial.device]
    #[arg(long, value_name = "PATH", conflicts_with_all = NATNET_FLAGS)]
    pub serial: Option<String>,

    /// Serial line rate (default 921600; pseudo-terminals ignore it). [serial.baud]
    #[arg(long, value_name = "N", conflicts_with_all = NATNET_FLAGS)]
    pub baud: Option<u32>,

    /// Serial marker-id table: one actor marker label per line, line n = device id n (default:
    /// id n = actor feature point n, as facebridge-sim serial streams). [serial.ids]
    #[arg(long, value_name = "FILE", conflicts_with_all = NATNET_FLAGS)]
    pub serial_ids: Option<PathBuf>,

    /// Actor rig: the performer's marker labels and neutral face — a shipped rig name (ict,
    /// mediapipe, lee_perry_smith) or a rig file (.toml, e.g. one `facebridge calibrate` wrote).
    /// [rigs.actor]
    #[arg(long, value_name = "RIG")]
    pub actor: Option<String>,

    /// Avatar rig: the face that is driven — a shipped rig name (ict, mediapipe,
    /// lee_perry_smith) or a rig file (.toml). [rigs.avatar]
    #[arg(long, value_name = "RIG")]
    pub avatar: Option<String>,

    /// Clustering variant: paper, geodesic or geodesic_regions. [solver.cluster]
    #[arg(long, value_name = "VARIANT")]
    pub cluster: Option<String>,

    /// RBF form: affine (default; exact for similar faces) or paper (plain multiquadric). [solver.rbf]
    #[arg(long, value_name = "FORM")]
    pub rbf: Option<String>,

    /// Tikhonov regularisation of the RBF (>= 0, normalised units). [solver.regularization]
    #[arg(long, value_name = "LAMBDA")]
    pub regularization: Option<f64>,

    /// Occluded markers: fill (estimated from the visible neighbours, default) or hold. [solver.gaps]
    #[arg(long, value_name = "POLICY")]
    pub gaps: Option<String>,

    /// Smooth the feature points with a One Euro filter (off by default). [solver.smoothing]
    #[arg(long)]
    pub smooth: bool,

    /// One Euro minimum cut-off in Hz (> 0, default 1); implies --smooth. [solver.min_cutoff_hz]
    #[arg(long, value_name = "HZ")]
    pub smooth_min_cutoff: Option<f32>,

    /// One Euro speed coefficient beta in Hz per m/s (>= 0, default 50); implies --smooth. [solver.beta]
    #[arg(long, value_name = "BETA")]
    pub smooth_beta: Option<f32>,

    /// One Euro cut-off of the speed estimate in Hz (> 0, default 1); implies --smooth. [solver.d_cutoff_hz]
    #[arg(long, value_name = "HZ")]
    pub smooth_d_cutoff: Option<f32>,

    /// OSC destination ADDR:PORT=MODE with MODE points, mesh or fp (default mesh); repeatable.
    /// Replaces the file's list. [osc.destinations]
    #[arg(long, value_name = "DEST")]
    pub osc: Vec<String>,

    /// UDP GSO for the OSC destinations: auto (one syscall per run of equal-sized datagrams
    /// where the kernel supports it; receivers see the same datagrams) or off. [osc.gso]
    #[arg(long, value_name = "auto|off")]
    pub osc_gso: Option<String>,

    /// File output obj:DIR (one OBJ per frame) or jsonl:FILE (one JSON line per frame);
    /// repeatable. Replaces the file's list. [output.files]
    #[arg(long, value_name = "KIND:PATH")]
    pub out: Vec<String>,

    /// Frame deadline after receive time in ms, `auto` (one frame period of the incoming
    /// stream, the default) or `none`. [run.deadline_ms]
    #[arg(long, value_name = "MS")]
    pub deadline_ms: Option<String>,

    /// Stop after this many seconds (default: until Ctrl-C / SIGTERM). [run.duration_s]
    #[arg(long, value_name = "SECONDS")]
    pub duration: Option<f64>,

    /// Calibrate the actor on the first S seconds of the stream (hold a neutral face), then
    /// bridge with it; frames of those seconds are not bridged (counted as withheld). --actor
    /// (or [rigs] actor) is then the template: its marker labels, feature points and stable set,
    /// and the head frame the neutral is aligned to. [run.calibrate_s]
    #[arg(long, value_name = "S")]
    pub calibrate: Option<f64>,

    /// Write each calibrated actor rig to FILE (TOML, docs/rigs.md), to use later with --actor.
    /// [run.calibrate_out]
    #[arg(long, value_name = "FILE")]
    pub calibrate_out: Option<PathBuf>,

    /// Also record every packet the bridge receives to this pcapng log (docs/logs.md): NatNet
    /// starting with the server info, or with --serial every frame (link type 147, the device
    /// and baud in the interface description); replay it with `facebridge replay`.
    #[arg(long, value_name = "FILE")]
    pub record: Option<PathBuf>,

    /// Run the pipeline threads (reader, solver; a lossless run's emitter) under SCHED_FIFO at
    /// PRIO (1-99, default 10) when the process may (root, CAP_SYS_NICE or RLIMIT_RTPRIO ≥
    /// PRIO); otherwise say so once and run on. [pipeline.realtime]
    #[arg(long, value_name = "PRIO", num_args = 0..=1, require_equals = true,
          default_missing_value = "10")]
    pub realtime: Option<u8>,

    /// Keep every CPU out of its idle state while bridging: one SCHED_IDLE spinner per CPU,
    /// which yields to every other thread, so a woken pipeline thread starts at once on a
    /// running CPU (on the 2-vCPU test VM: end-to-end p50 about 80 µs sooner in mesh mode). Costs
    /// power: every core shows busy. [pipeline.keep_awake]
    #[arg(long)]
    pub keep_awake: bool,
}

impl RunArgs {
    /// Loads the file, writes the flags over it, validates.
    pub fn into_config(self) -> Result<BridgeConfig, CliError> {
        let mut raw = match &self.config {
            Some(p) => RawConfig::load(p).map_err(|e| CliError::usage(e.to_string()))?,
            None => RawConfig::default(),
        };
        apply_flags(&mut raw, self)?;
        raw.validate().map_err(|e| CliError::usage(e.to_string()))
    }
}

/// Writes the flags over `raw`; flag values that are checked here are named by their flag.
fn apply_flags(raw: &mut RawConfig, a: RunArgs) -> Result<(), CliError> {
    // Choosing a source on the command line overrides the file's choice of source.
    let natnet_flag = a.server.is_some()
        || a.local.is_some()
        || a.multicast
        || a.unicast
        || a.group.is_some()
        || a.data_port.is_some()
        || a.natnet_version.is_some()
        || a.marker_set.is_some();
    if a.serial.is_some() {
        raw.natnet = Default::default();
    } else if natnet_flag {
        raw.serial = Default::default();
    }
    set(&mut raw.serial.device, a.serial);
    set(&mut raw.serial.baud, a.baud);
    set(&mut raw.serial.ids, a.serial_ids);
    let n = &mut raw.natnet;
    set(&mut n.server, a.server);
    set(&mut n.local, a.local);
    if a.multicast {
        n.transport = Some("multicast".into());
    }
    if a.unicast {
        n.transport = Some("unicast".into());
    }
    set(&mut n.group, a.group);
    set(&mut n.data_port, a.data_port);
    set(&mut n.version, a.natnet_version);
    set(&mut n.marker_set, a.marker_set);
    if let Some(r) = a.actor {
        raw.rigs.actor = Some(super::rig_flag("--actor", &r)?);
    }
    if let Some(r) = a.avatar {
        raw.rigs.avatar = Some(super::rig_flag("--avatar", &r)?);
    }
    set(&mut raw.solver.cluster, a.cluster);
    set(&mut raw.solver.rbf, a.rbf);
    set(&mut raw.solver.regularization, a.regularization);
    set(&mut raw.solver.gaps, a.gaps);
    if a.smooth {
        raw.solver.smoothing = Some("one_euro".into());
    }
    let any_param =
        a.smooth_min_cutoff.is_some() || a.smooth_beta.is_some() || a.smooth_d_cutoff.is_some();
    if any_param && raw.solver.smoothing.as_deref() == Some("off") {
        raw.solver.smoothing = Some("one_euro".into());
    }
    set(&mut raw.solver.min_cutoff_hz, a.smooth_min_cutoff);
    set(&mut raw.solver.beta, a.smooth_beta);
    set(&mut raw.solver.d_cutoff_hz, a.smooth_d_cutoff);
    if !a.osc.is_empty() {
        for d in &a.osc {
            parse_osc(d).map_err(|e| CliError::usage(format!("--osc: {e}")))?;
        }
        raw.osc.destinations = Some(a.osc);
    }
    if let Some(g) = a.osc_gso {
        g.parse::<crate::io::osc::GsoMode>()
            .map_err(|e| CliError::usage(format!("--osc-gso: expected {e}, got {g:?}")))?;
        raw.osc.gso = Some(g);
    }
    if !a.out.is_empty() {
        for o in &a.out {
            parse_output(o).map_err(|e| CliError::usage(format!("--out: {e}")))?;
        }
        raw.output.files = Some(a.out);
    }
    if let Some(d) = a.deadline_ms {
        parse_deadline(&d).map_err(|e| CliError::usage(format!("--deadline-ms: {e}")))?;
        raw.run.deadline_ms = Some(RawDeadline::Word(d));
    }
    if let Some(p) = a.realtime {
        if !(1..=99).contains(&p) {
            return Err(CliError::usage(format!(
                "--realtime: expected a SCHED_FIFO priority from 1 to 99, got {p}"
            )));
        }
        raw.pipeline.realtime = Some(crate::bridge::config::RawRealtime::Priority(i64::from(p)));
    }
    if a.keep_awake {
        raw.pipeline.keep_awake = Some(true);
    }
    if let Some(s) = a.calibrate {
        if !(s.is_finite() && s > 0.0 && s < 3600.0) {
            return Err(CliError::usage(format!(
                "--calibrate: expected seconds of neutral face (greater than 0, e.g. 2), got {s}"
            )));
        }
        raw.run.calibrate_s = Some(s);
    }
    set(&mut raw.run.calibrate_out, a.calibrate_out);
    if let Some(s) = a.duration {
        if !(s.is_finite() && s > 0.0) {
            return Err(CliError::usage(format!(
                "--duration: expected seconds greater than 0, got {s}"
            )));
        }
        raw.run.duration_s = Some(s);
    }
    Ok(())
}

fn set<T>(slot: &mut Option<T>, v: Option<T>) {
    if v.is_some() {
        *slot = v;
    }
}

/// Set once by the process-wide Ctrl-C / SIGTERM handler.
static INTERRUPTED: AtomicBool = AtomicBool::new(false);

/// Installs the Ctrl-C / SIGTERM handler (once per process; `ctrlc` with `termination`).
pub(crate) fn install_signal_handler() {
    static ONCE: OnceLock<()> = OnceLock::new();
    ONCE.get_or_init(|| {
        if let Err(e) = ctrlc::set_handler(|| INTERRUPTED.store(true, Ordering::SeqCst)) {
            tracing::warn!("cannot install the Ctrl-C handler: {e}");
        }
    });
}

/// Whether Ctrl-C / SIGTERM arrived.
pub(crate) fn interrupted() -> bool {
    INTERRUPTED.load(Ordering::SeqCst)
}

/// One statistics line: rate since the previous line, latency, drops.
pub(crate) fn stats_line(s: &Stats, prev_emitted: u64, dt: f64) -> String {
    let fps = if dt > 0.0 {
        (s.emitted - prev_emitted) as f64 / dt
    } else {
        0.0
    };
    let q = |p: f64| {
        if s.latency.is_empty() {
            f64::NAN
        } else {
            s.latency.value_at_quantile(p) as f64 / 1e6
        }
    };
    // Every packet in exactly one bucket (they sum to `received`); the ones that are only
    // ever non-zero for some sources are shown when they are.
    let mut buckets = Vec::new();
    for (name, n) in s.buckets() {
        let always = matches!(
            name,
            "emitted" | "superseded" | "late" | "duplicate" | "stale" | "failed"
        );
        if name == "malformed" {
            buckets.push(s.malformed_text());
        } else if always || n > 0 {
            buckets.push(format!("{} {n}", name.replace('_', " ")));
        }
    }
    format!(
        "{fps:6.1} fps | latency p50 {:.2} ms p99 {:.2} ms | received {}: {} | sink errors {}",
        q(0.5),
        q(0.99),
        s.received,
        buckets.join(", "),
        s.sink_errors
    )
}

/// Logs pipeline events: the first of each kind as a warning, the rest at debug level (the
/// pipeline already rate-limits them and counts every one).
pub(crate) fn drain_events(p: &Pipeline, seen: &mut [bool; 5]) {
    while let Ok(ev) = p.events().try_recv() {
        let k = match ev {
            Event::Malformed { .. } => 0,
            Event::Source(_) => 1,
            Event::SolveFailed { .. } => 2,
            Event::SinkFailed { .. } => 3,
            Event::SourceEnded => 4,
        };
        if seen[k] {
            tracing::debug!("{ev}");
        } else {
            seen[k] = true;
            tracing::warn!("{ev} (further events of this kind at debug level)");
        }
    }
}

/// Runs a started bridge until `duration`, a signal, `extra_stop` or the pipeline's end,
/// showing a statistics line every `interval` (`status` adds to it); returns the final stats.
pub(crate) fn supervise(
    bridge: &mut Bridge,
    duration: Option<Duration>,
    interval: Duration,
    quiet: bool,
    mut status: impl FnMut() -> String,
    mut control: impl FnMut() -> bool,
) -> Stats {
    install_signal_handler();
    let started = Instant::now();
    let tty = std::io::stderr().is_terminal();
    let bar = (tty && !quiet).then(|| {
        let b = indicatif::ProgressBar::new_spinner();
        b.enable_steady_tick(Duration::from_millis(250));
        b
    });
    let mut seen = [false; 5];
    let mut last = Instant::now();
    let mut prev_emitted = 0;
    loop {
        std::thread::sleep(Duration::from_millis(50));
        drain_events(&bridge.pipeline, &mut seen);
        if control()
            || interrupted()
            || bridge.pipeline.is_finished()
            || duration.is_some_and(|d| started.elapsed() >= d)
        {
            break;
        }
        if last.elapsed() >= interval {
            let dt = last.elapsed().as_secs_f64();
            last = Instant::now();
            let s = bridge.pipeline.stats();
            let line = format!("{}{}", stats_line(&s, prev_emitted, dt), status());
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
    let stopper = bridge.pipeline.stopper();
    stopper.stop();
    // Wait for the threads (bounded by the source's wait, ~50 ms).
    while !bridge.pipeline.is_finished() {
        std::thread::sleep(Duration::from_millis(10));
    }
    drain_events(&bridge.pipeline, &mut seen);
    bridge.pipeline.stats()
}

/// Runs `facebridge run`.
pub fn run(config: BridgeConfig, globals: Globals) -> Result<(), CliError> {
    run_with(config, None, globals)
}

/// Starts the bridge on a live NatNet source wrapped in a [`Recording`] to `path`.
fn start_recording<V: Solver + Send + 'static>(
    config: &BridgeConfig,
    path: &std::path::Path,
    wrap: impl FnOnce(BridgeSolver) -> V,
) -> Result<(Bridge, Arc<RecordCounters>), StartError> {
    let driver = driver_config(config);
    let source = NatNetSource::connect(driver).map_err(|e| StartError::Socket(e.to_string()))?;
    let client_port = source.driver().command_addr().port();
    let (data_dst, description) = match config.natnet.transport {
        TransportChoice::Multicast { group, data_port } => (
            group,
            format!(
                "natnet {} multicast {group}:{data_port}",
                config.natnet.server
            ),
        ),
        TransportChoice::Unicast => (
            config.natnet.local,
            format!("natnet {} unicast", config.natnet.server),
        ),
    };
    let mut log = LogConfig::natnet(NatNetInterface {
        server: *config.natnet.server.ip(),
        client: config.natnet.local,
        client_port,
        data_dst,
        description,
    });
    log.comment = Some(format!("facebridge run from {}", config.natnet.server));
    let recorder = Recorder::start(path, &log).map_err(|e| StartError::Log(e.to_string()))?;
    let record_counters = recorder.counters();
    let source_counters = source.counters();
    let recording = Recording::new(source, recorder, LogChannel::NatNet).server_info_first();
    let mut bridge = Bridge::start_with(config, pipeline_config(config), recording, wrap)?;
    bridge.counters.source = Some(source_counters);
    Ok((bridge, record_counters))
}

/// The `if_description` of a serial log's interface: `serial DEVICE BAUD` (docs/logs.md).
pub fn serial_description(device: &str, baud: u32) -> String {
    format!("serial {device} {baud}")
}

/// Starts the bridge on the configured serial device wrapped in a [`Recording`] to `path`:
/// every frame the reader yields (unstuffed and CRC-checked, see [`crate::io::serial`]) is
/// recorded under `LINKTYPE_USER0` with its receive stamp. The device is opened before the log
/// is created, so a wrong path leaves no empty log behind.
fn start_serial_recording<V: Solver + Send + 'static>(
    config: &BridgeConfig,
    path: &std::path::Path,
    wrap: impl FnOnce(BridgeSolver) -> V,
) -> Result<(Bridge, Arc<RecordCounters>), StartError> {
    let Some(serial) = &config.serial else {
        return Err(StartError::Serial(SerialSetupError::Ids(
            "no serial device configured (serial.device / --serial)".into(),
        )));
    };
    let mut log = LogConfig::serial(serial_description(&serial.device, serial.baud));
    log.comment = Some(format!(
        "facebridge run from serial {} at {} baud",
        serial.device, serial.baud
    ));
    let mut counters = None;
    let bridge = Bridge::start_serial_source_with(
        config,
        pipeline_config(config),
        |reader| {
            let recorder =
                Recorder::start(path, &log).map_err(|e| StartError::Log(e.to_string()))?;
            counters = Some(recorder.counters());
            Ok(Recording::new(reader, recorder, LogChannel::Serial))
        },
        wrap,
    )?;
    let counters = counters.ok_or_else(|| StartError::Log("the recorder did not start".into()))?;
    Ok((bridge, counters))
}

/// Runs `facebridge run`, recording the received packets to `record` if given.
pub fn run_with(
    config: BridgeConfig,
    record: Option<PathBuf>,
    globals: Globals,
) -> Result<(), CliError> {
    let requests = super::calibrate::recalibration_requests();
    install_signal_handler();
    let setup = calibration_setup(&config);
    let mut handle = None;
    let wrap = |s| {
        let (solver, h) = calibrating::calibrating(s, setup);
        handle = Some(h);
        solver
    };
    let started = match &record {
        Some(path) if config.serial.is_some() => {
            start_serial_recording(&config, path, wrap).map(|(b, c)| (b, Some(c)))
        }
        Some(path) => start_recording(&config, path, wrap).map(|(b, c)| (b, Some(c))),
        None if config.serial.is_some() => {
            Bridge::start_serial_with(&config, pipeline_config(&config), wrap).map(|b| (b, None))
        }
        None => {
            Bridge::start_natnet_with(&config, pipeline_config(&config), wrap).map(|b| (b, None))
        }
    };
    let (mut bridge, record_counters) = started.map_err(CliError::from)?;
    let from = match &config.serial {
        Some(s) => format!("serial {} at {} baud", s.device, s.baud),
        None => format!("NatNet {}", config.natnet.server),
    };
    let rc = record_counters.clone();
    let record_status = move || match &rc {
        Some(c) => format!(" | record_dropped {}", c.stats().dropped),
        None => String::new(),
    };
    eprintln!(
        "facebridge: bridging {from} → {} OSC destination(s), {} file output(s); Ctrl-C stops",
        config.osc.len(),
        config.files.len()
    );
    if config.realtime.is_some() {
        eprintln!("facebridge: {}", bridge.pipeline.realtime());
    }
    // Held until the bridge has stopped (dropped at the end of this function).
    let awake = config.keep_awake.then(crate::pipeline::KeepAwake::start);
    if let Some(a) = &awake {
        eprintln!("facebridge: {a}");
    }
    let handle = handle.ok_or_else(|| CliError::runtime("the calibrator did not start"))?;
    let quiet = globals.verbosity < 0;
    announce_calibration(&config, quiet);
    let serial = bridge.counters.serial.clone();
    let mut calibration = CalibrationWatch::default();
    let stats = supervise(
        &mut bridge,
        config.duration,
        config.stats_interval,
        quiet,
        || {
            let mut s = serial.as_ref().map(|s| s.short()).unwrap_or_default();
            s.push_str(&record_status());
            s
        },
        || calibration.poll(&handle, &requests, &config, quiet),
    );
    let calibration_failed = calibration.failed_initial.take();
    let Bridge {
        pipeline, counters, ..
    } = bridge;
    drop(stats);
    let final_stats = pipeline
        .stop()
        .map_err(|e| CliError::runtime(e.to_string()))?;
    println!("final: {final_stats}");
    println!("final: {counters}");
    println!("final: {}", calibration_summary(&handle));
    if let (Some(c), Some(path)) = (record_counters, &record) {
        let r = c.stats();
        let before = if config.serial.is_some() {
            String::new()
        } else {
            format!(", {} before the server info not recorded", r.before_start)
        };
        println!(
            "final: record {}: {} packets written, record_dropped {}{before}",
            path.display(),
            r.written,
            r.dropped,
        );
        if let Some(e) = c.error() {
            return Err(CliError::runtime(format!(
                "packet log {}: {e}",
                path.display()
            )));
        }
    }
    match calibration_failed {
        Some(e) => Err(CliError::runtime(e)),
        None => Ok(()),
    }
}

/// The calibration set-up a config implies (`--calibrate`, `--calibrate-out`).
pub(crate) fn calibration_setup(config: &BridgeConfig) -> CalibrationSetup {
    CalibrationSetup {
        initial: config.calibrate,
        options: CalibrateOptions {
            name: config
                .calibrate_out
                .as_ref()
                .and_then(|p| p.file_stem())
                .map_or_else(|| "actor".into(), |s| s.to_string_lossy().into_owned()),
            source: match &config.serial {
                Some(s) => format!("serial {} {}", s.device, s.baud),
                None => format!("natnet {}", config.natnet.server),
            },
            ..CalibrateOptions::default()
        },
        out: config.calibrate_out.clone(),
    }
}

/// Tells the user to hold a neutral face (`--calibrate`) and how to re-calibrate.
pub(crate) fn announce_calibration(config: &BridgeConfig, quiet: bool) {
    if quiet {
        return;
    }
    if let Some(d) = config.calibrate {
        eprintln!(
            "facebridge: hold a neutral face and keep still: calibrating the actor on the first {:.1} s (nothing is bridged until then)",
            d.as_secs_f64()
        );
    }
    let key = if std::io::stdin().is_terminal() {
        "type c + Enter or "
    } else {
        ""
    };
    eprintln!(
        "facebridge: to re-calibrate ({:.1} s of neutral face): {key}kill -USR1 {}",
        config.recalibrate.as_secs_f64(),
        std::process::id()
    );
}

/// The control side of calibration in a running bridge: forwards triggers, reports events.
#[derive(Default)]
pub(crate) struct CalibrationWatch {
    /// The start-up calibration failed (the message); the bridge stops.
    pub failed_initial: Option<String>,
    /// When the current window ends (for the countdown on a terminal).
    collecting_until: Option<Instant>,
}

impl CalibrationWatch {
    /// Called every ~50 ms by [`supervise`]; returns `true` to stop the bridge.
    pub fn poll(
        &mut self,
        handle: &CalibrationHandle,
        requests: &crossbeam_channel::Receiver<()>,
        config: &BridgeConfig,
        quiet: bool,
    ) -> bool {
        while requests.try_recv().is_ok() {
            if !handle.request(config.recalibrate.as_secs_f64()) {
                tracing::warn!("re-calibration already requested");
            }
        }
        while let Ok(ev) = handle.events().try_recv() {
            match &ev {
                CalibrationEvent::Started { seconds } => {
                    self.collecting_until =
                        Some(Instant::now() + Duration::from_secs_f64(*seconds));
                }
                CalibrationEvent::Ready { .. } => self.collecting_until = None,
                CalibrationEvent::Failed { error, initial } => {
                    self.collecting_until = None;
                    if *initial {
                        self.failed_initial = Some(format!(
                            "calibration failed: {error}; nothing was bridged (hold a still, neutral face for the first seconds, or use --actor)"
                        ));
                        eprintln!("facebridge: calibration failed: {error}");
                        return true;
                    }
                }
            }
            if !quiet {
                eprintln!("facebridge: {ev}");
            }
        }
        if let (Some(until), false) = (self.collecting_until, quiet) {
            if std::io::stderr().is_terminal() {
                let left = until.saturating_duration_since(Instant::now());
                eprint!("\rhold a neutral face: {:4.1} s left ", left.as_secs_f64());
            }
        }
        false
    }
}

/// The final line about calibration.
pub(crate) fn calibration_summary(handle: &CalibrationHandle) -> String {
    let c = handle.counters();
    let g = |a: &std::sync::atomic::AtomicU64| a.load(Ordering::Relaxed);
    format!(
        "calibration: {} requested, {} installed, {} failed; {} frames collected, {} not queued, {} withheld (not bridged)",
        g(&c.requested),
        g(&c.installed),
        g(&c.failed),
        g(&c.collected),
        g(&c.dropped),
        g(&c.withheld)
    )
}
