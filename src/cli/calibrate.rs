//! `facebridge calibrate`: measure the performer's neutral face and write an actor rig without a
//! mesh (docs/rigs.md, "Actor rigs"; method: [`crate::calibrate`]).
//!
//! * From a log: `facebridge calibrate LOG --seconds S --at T --out actor.toml` decodes the log
//!   (NatNet or serial, like `replay`) and calibrates on the frames from T to T + S seconds
//!   after its first packet. When that window is not a still neutral face, the whole log is
//!   searched for one and the error suggests its `--at`.
//! * Live: without LOG, from a NatNet server (the connection flags of `record`) or a serial
//!   device (`--serial DEV --baud N`). On a terminal it counts down ("hold a neutral face in
//!   3… 2… 1…") and shows the seconds left; elsewhere it starts at once.
//!
//! Clear errors, and no file written, for a moving face (the markers that moved, by how much,
//! against the threshold), missing markers, too few frames, and a log without a neutral. Exit
//! code 1 for those, 2 for bad flags.
//!
//! Also here: the re-calibration trigger of `run` / `replay` ([`recalibration_requests`]:
//! SIGUSR1, or `c` + Enter on a terminal's standard input).

use std::io::{IsTerminal, Write as _};
use std::path::PathBuf;
use std::sync::OnceLock;
use std::time::{Duration, Instant};

use clap::Args;
use crossbeam_channel::{bounded, Receiver, Sender};

use super::connect::NatNetConnectArgs;
use super::run::{install_signal_handler, interrupted};
use super::{natnet_version_flag, CliError, Globals};
use crate::bridge::calibrating::{self, CalibrationEvent, CalibrationSetup};
use crate::bridge::config::shipped_rig;
use crate::bridge::serial::{self as serial_src, BridgeDecoder, DEFAULT_BAUD};
use crate::bridge::{
    Bridge, BridgeConfig, DecoderConfig, NatNetDecoder, NatNetSource, RawConfig, SerialSettings,
};
use crate::calibrate::{self, CalibrateOptions, CalibrationError, LabelledFrame};
use crate::io::natnet::DriverConfig;
use crate::io::record::LogChannel;
use crate::io::replay::{LoadOptions, Replay, ReplayClock, ReplayLog, ReplayOptions, Speed};
use crate::pipeline::{self, Decoded, FrameDecoder, MarkerFrame, PacketSource, SourceError};
use crate::rig::ActorRig;

/// Raw flags of `facebridge calibrate`.
#[derive(Debug, Args)]
pub struct CalibrateArgs {
    /// Packet log (pcap/pcapng, as `record` writes) to calibrate from. Without it: a live
    /// NatNet server (the flags below) or a serial device (--serial).
    #[arg(value_name = "LOG")]
    pub log: Option<PathBuf>,

    /// The actor rig file to write (TOML, docs/rigs.md; replaced if it exists). Nothing is
    /// written when the calibration fails.
    #[arg(long, value_name = "FILE")]
    pub out: PathBuf,

    /// Seconds of neutral face to calibrate on.
    #[arg(long, value_name = "S", default_value_t = 2.0)]
    pub seconds: f64,

    /// From a log: start this many seconds after its first packet. [default: 0]
    #[arg(long, value_name = "T")]
    pub at: Option<f64>,

    /// Rig giving the marker labels, feature-point names and stable set of the actor, and the
    /// head frame its neutral is aligned to (a mesh rig or an actor rig).
    /// [default: configs/rigs/ict.toml]
    #[arg(long, value_name = "FILE")]
    pub template: Option<PathBuf>,

    /// Largest accepted marker spread around its neutral after removing head motion (95th
    /// percentile), millimetres: above it the face is "not still and neutral".
    #[arg(long, value_name = "MM", default_value_t = 1.5)]
    pub max_motion_mm: f32,

    /// The actor's name in the rig file. [default: the output file's name without extension]
    #[arg(long, value_name = "NAME")]
    pub name: Option<String>,

    /// Name of the face marker set (NatNet; default: the one with the most labels the template
    /// maps).
    #[arg(long, value_name = "NAME")]
    pub marker_set: Option<String>,

    /// Read markers from this serial device (serial protocol v1) instead of NatNet.
    #[arg(long, value_name = "PATH", conflicts_with_all = NatNetConnectArgs::IDS)]
    pub serial: Option<String>,

    /// With --serial: the line rate (pseudo-terminals ignore it). [default: 921600]
    #[arg(long, value_name = "N", requires = "serial")]
    pub baud: Option<u32>,

    /// Serial marker-id table (one template marker label per line; default: id n = feature
    /// point n), for --serial or a serial log.
    #[arg(long, value_name = "FILE")]
    pub serial_ids: Option<PathBuf>,

    /// NatNet version (MAJOR.MINOR) to assume before a server info arrives.
    #[arg(long, value_name = "X.Y")]
    pub natnet_version: Option<String>,

    /// Live: give up when the calibration has not finished this many seconds after the
    /// window should have (no server, no frames, a face set that is not found).
    #[arg(long, value_name = "S", default_value_t = 10.0)]
    pub timeout: f64,

    /// How to join the NatNet server (the same flags as `record`).
    #[command(flatten, next_help_heading = "NatNet server")]
    pub connect: NatNetConnectArgs,
}

/// Where the frames come from.
#[derive(Debug, Clone)]
pub enum CalibrateSource {
    /// A packet log, from `at` seconds.
    Log { path: PathBuf, at: f64 },
    /// A live NatNet server.
    NatNet(Box<DriverConfig>),
    /// A serial device.
    Serial(SerialSettings),
}

/// Validated configuration of `facebridge calibrate`.
#[derive(Debug, Clone)]
pub struct CalibrateConfig {
    pub source: CalibrateSource,
    pub out: PathBuf,
    pub seconds: f64,
    pub template: PathBuf,
    pub options: CalibrateOptions,
    pub decoder: DecoderConfig,
    pub serial_ids: Option<PathBuf>,
    pub timeout: Duration,
}

impl CalibrateArgs {
    /// Checks the flags; every error names the flag and what was expected.
    pub fn into_config(self) -> Result<CalibrateConfig, CliError> {
        if !(self.seconds.is_finite() && self.seconds > 0.0 && self.seconds <= 600.0) {
            return Err(CliError::usage(format!(
                "--seconds {}: expected seconds of neutral face, greater than 0 (e.g. 2)",
                self.seconds
            )));
        }
        if !(self.max_motion_mm.is_finite() && self.max_motion_mm > 0.0) {
            return Err(CliError::usage(format!(
                "--max-motion-mm {}: expected millimetres greater than 0",
                self.max_motion_mm
            )));
        }
        if !(self.timeout.is_finite() && self.timeout > 0.0) {
            return Err(CliError::usage(format!(
                "--timeout {}: expected seconds greater than 0",
                self.timeout
            )));
        }
        let fallback_version = natnet_version_flag(self.natnet_version.as_deref())?;
        let source = match (&self.log, &self.serial) {
            (Some(log), _) => {
                if let Some(flag) = self.connect.given() {
                    return Err(CliError::usage(format!(
                        "{flag}: calibrating from the log {}; connection flags are for a live source (leave out LOG)",
                        log.display()
                    )));
                }
                if self.serial.is_some() {
                    return Err(CliError::usage(
                        "--serial: calibrating from a log; leave out LOG to read the device",
                    ));
                }
                let at = self.at.unwrap_or(0.0);
                if !(at.is_finite() && at >= 0.0) {
                    return Err(CliError::usage(format!(
                        "--at {at}: expected seconds (>= 0) after the log's first packet"
                    )));
                }
                CalibrateSource::Log {
                    path: log.clone(),
                    at,
                }
            }
            (None, Some(device)) => {
                if device.is_empty() {
                    return Err(CliError::usage("--serial: expected a device path"));
                }
                let baud = self.baud.unwrap_or(DEFAULT_BAUD);
                if baud == 0 {
                    return Err(CliError::usage(
                        "--baud: expected a line rate greater than 0",
                    ));
                }
                CalibrateSource::Serial(SerialSettings {
                    device: device.clone(),
                    baud,
                    ids: self.serial_ids.clone(),
                })
            }
            (None, None) => {
                CalibrateSource::NatNet(Box::new(self.connect.driver(fallback_version)?))
            }
        };
        if self.at.is_some() && !matches!(source, CalibrateSource::Log { .. }) {
            return Err(CliError::usage(
                "--at: only with a LOG (a live calibration starts now)",
            ));
        }
        let name = self.name.clone().unwrap_or_else(|| {
            self.out
                .file_stem()
                .map_or_else(|| "actor".into(), |s| s.to_string_lossy().into_owned())
        });
        let source_text = match &source {
            CalibrateSource::Log { path, .. } => format!("log {}", path.display()),
            CalibrateSource::NatNet(d) => format!("natnet {}", d.client.server),
            CalibrateSource::Serial(s) => format!("serial {} {}", s.device, s.baud),
        };
        Ok(CalibrateConfig {
            source,
            out: self.out,
            seconds: self.seconds,
            template: self.template.unwrap_or_else(|| shipped_rig("ict")),
            options: CalibrateOptions {
                max_motion: self.max_motion_mm * 1e-3,
                name,
                source: source_text,
                start_s: self.at.unwrap_or(0.0),
                ..CalibrateOptions::default()
            },
            decoder: DecoderConfig {
                marker_set: self.marker_set,
                fallback_version,
                ..DecoderConfig::default()
            },
            serial_ids: self.serial_ids,
            timeout: Duration::from_secs_f64(self.timeout),
        })
    }
}

/// Runs `facebridge calibrate`.
pub fn run(config: CalibrateConfig, globals: Globals) -> Result<(), CliError> {
    let template = ActorRig::load(&config.template).map_err(|e| CliError::usage(e.to_string()))?;
    let actor = match &config.source {
        CalibrateSource::Log { path, at } => from_log(&config, &template, path, *at)?,
        _ => live(&config, globals)?,
    };
    let c = actor.calibration.clone().unwrap_or_default();
    println!(
        "calibrated {} markers from {} frames ({:.2} s from {:.2} s, {}): head residual {:.3} mm RMS, largest marker spread {:.3} mm",
        actor.fp_count(),
        c.frames,
        c.seconds,
        c.start_s,
        c.source,
        c.head_rms * 1e3,
        c.spread_max * 1e3
    );
    println!("wrote {}", config.out.display());
    Ok(())
}

/// All frames of a log, decoded with `template`'s labels (log time, seconds after the first
/// packet).
pub fn log_frames(
    path: &std::path::Path,
    template: &ActorRig,
    decoder: &DecoderConfig,
    serial_ids: Option<&std::path::Path>,
) -> Result<Vec<LabelledFrame>, CliError> {
    let log = ReplayLog::load(path, LoadOptions::default())
        .map_err(|e| CliError::runtime(format!("cannot read the log: {e}")))?;
    if let Some(s) = log.stopped() {
        tracing::warn!(
            "{}: damaged at byte {} ({}); calibrating from what comes before it",
            path.display(),
            s.offset,
            s.reason
        );
    }
    let channel = log.channel().map_err(|e| CliError::usage(e.to_string()))?;
    let mut dec = match channel {
        LogChannel::NatNet => {
            BridgeDecoder::NatNet(NatNetDecoder::for_actor(template, decoder.clone()))
        }
        LogChannel::Serial => {
            let settings = SerialSettings {
                device: "log".into(),
                baud: DEFAULT_BAUD,
                ids: serial_ids.map(PathBuf::from),
            };
            BridgeDecoder::Serial(
                serial_src::decoder(template, &settings)
                    .map_err(|e| CliError::usage(e.to_string()))?,
            )
        }
    };
    let mut replay = Replay::new(
        std::sync::Arc::new(log),
        ReplayOptions {
            speed: Speed::Max,
            clock: ReplayClock::Log,
            ..ReplayOptions::default()
        },
    );
    let mut buf = vec![0u8; 1 << 16];
    let mut frame = Box::new(MarkerFrame::default());
    let mut out = Vec::new();
    loop {
        match replay.next_packet(&mut buf) {
            Ok(rx) => {
                frame.clear();
                frame.recv_ns = rx.recv_ns;
                if let Ok(Decoded::Frame) = dec.decode(&buf[..rx.len], &rx, &mut frame) {
                    out.push(calibrating::labelled(&frame, template.fp_count()));
                }
            }
            Err(SourceError::End) => break,
            Err(SourceError::Timeout | SourceError::TooLarge { .. } | SourceError::Rejected(_)) => {
            }
            Err(e @ SourceError::Io { .. }) => {
                return Err(CliError::runtime(format!("{}: {e}", path.display())))
            }
        }
    }
    Ok(out)
}

fn from_log(
    config: &CalibrateConfig,
    template: &ActorRig,
    path: &std::path::Path,
    at: f64,
) -> Result<ActorRig, CliError> {
    let frames = log_frames(
        path,
        template,
        &config.decoder,
        config.serial_ids.as_deref(),
    )?;
    let opts = CalibrateOptions {
        utc: calibrate::utc_now(),
        ..config.options.clone()
    };
    let actor = fit_log_window(
        template,
        &frames,
        (at, config.seconds),
        &opts,
        path,
        &config.out,
        "--at",
    )?;
    save(actor, &config.out)
}

/// Saves a calibrated actor rig (atomically), naming the file on failure.
pub(crate) fn save(mut actor: ActorRig, out: &std::path::Path) -> Result<ActorRig, CliError> {
    actor.file = out.to_path_buf();
    actor.save(out).map_err(|e| {
        CliError::runtime(format!("cannot write the actor rig {}: {e}", out.display()))
    })?;
    Ok(actor)
}

/// Calibrates on the frames of a log from `at` to `at + seconds` (log time). On failure the
/// error names the log, the window and what went wrong, says that nothing was written to
/// `out`, and — for a moving face or missing markers — where in the log a still, neutral face
/// is (as `at_flag T`), if anywhere.
pub(crate) fn fit_log_window(
    template: &ActorRig,
    frames: &[LabelledFrame],
    (at, seconds): (f64, f64),
    opts: &CalibrateOptions,
    path: &std::path::Path,
    out: &std::path::Path,
    at_flag: &str,
) -> Result<ActorRig, CliError> {
    let fail = |what: String| {
        CliError::runtime(format!(
            "{}: {what}; nothing written to {}",
            path.display(),
            out.display()
        ))
    };
    if frames.is_empty() {
        return Err(fail(format!(
            "no frame with markers the template {} labels (is it a face take? --marker-set, --template)",
            template.file.display()
        )));
    }
    let window = |start: f64| -> &[LabelledFrame] {
        let a = frames.partition_point(|f| f.time_s < start);
        let b = frames.partition_point(|f| f.time_s < start + seconds);
        &frames[a..b]
    };
    let first = frames[0].time_s;
    let last = frames[frames.len() - 1].time_s;
    let opts = CalibrateOptions {
        start_s: at,
        ..opts.clone()
    };
    match calibrate::fit(template, window(at), &opts) {
        Ok(actor) => Ok(actor),
        Err(e @ CalibrationError::TooFewFrames { .. }) => Err(fail(format!(
            "{e}: the window {at:.2}–{:.2} s holds {} frames; the log's frames span {first:.2}–{last:.2} s",
            at + seconds,
            window(at).len()
        ))),
        Err(e @ (CalibrationError::Moved { .. } | CalibrationError::Missing { .. })) => {
            // Is there a neutral anywhere else in the log?
            let step = 0.25;
            let mut t = 0.0;
            let mut found = None;
            while t + seconds <= last + 1e-9 && found.is_none() {
                if (t - at).abs() > 1e-9 && calibrate::fit(template, window(t), &opts).is_ok() {
                    found = Some(t);
                }
                t += step;
            }
            let hint = match (found, &e) {
                (Some(t), _) => format!(
                    "; a still, neutral face was found at {t:.2} s: try {at_flag} {t:.2}"
                ),
                (None, CalibrationError::Moved { .. }) => format!(
                    "; no {seconds:.2} s window of this take ({first:.2}–{last:.2} s) holds a still, neutral face: record one (hold a neutral face for a few seconds at the start), or try fewer --seconds"
                ),
                (None, _) => "; check that these markers are labelled in the take (--template, --marker-set, --serial-ids)".into(),
            };
            Err(fail(format!("{at:.2}–{:.2} s: {e}{hint}", at + seconds)))
        }
        Err(e) => Err(fail(e.to_string())),
    }
}

fn live(config: &CalibrateConfig, globals: Globals) -> Result<ActorRig, CliError> {
    install_signal_handler();
    let mut raw = RawConfig::default();
    raw.rigs.actor = Some(config.template.clone());
    let mut bridge_config: BridgeConfig =
        raw.validate().map_err(|e| CliError::usage(e.to_string()))?;
    bridge_config.natnet.decoder = config.decoder.clone();
    let tty = std::io::stderr().is_terminal() && globals.verbosity >= 0;
    let setup = CalibrationSetup {
        // On a terminal the window starts after the countdown.
        initial: (!tty).then(|| Duration::from_secs_f64(config.seconds)),
        options: config.options.clone(),
        out: Some(config.out.clone()),
    };
    let mut handle = None;
    let wrap = |s| {
        let (solver, h) = calibrating::calibrating(s, setup.clone());
        handle = Some(h);
        solver
    };
    let pipeline = pipeline::Config {
        deadline: pipeline::Deadline::None,
        ..pipeline::Config::default()
    };
    let started = match &config.source {
        CalibrateSource::NatNet(driver) => {
            let source = NatNetSource::connect(**driver)
                .map_err(|e| CliError::runtime(format!("NatNet: {e}")))?;
            Bridge::start_with(&bridge_config, pipeline, source, wrap)
        }
        CalibrateSource::Serial(s) => {
            bridge_config.serial = Some(s.clone());
            Bridge::start_serial_with(&bridge_config, pipeline, wrap)
        }
        CalibrateSource::Log { .. } => unreachable!("a log is calibrated by from_log"),
    };
    let mut bridge = started.map_err(CliError::from)?;
    let handle = handle.ok_or_else(|| CliError::runtime("the calibrator did not start"))?;
    if tty {
        for n in (1..=3).rev() {
            eprint!("\rhold a neutral face and keep still: calibrating in {n}… ");
            let _ = std::io::stderr().flush();
            std::thread::sleep(Duration::from_secs(1));
            if interrupted() {
                break;
            }
        }
        eprintln!();
        handle.request(config.seconds);
    }
    let started = Instant::now();
    let deadline = Duration::from_secs_f64(config.seconds + 3.0) + config.timeout;
    let mut collecting_since = None;
    let result = loop {
        if interrupted() {
            break Err(CliError::runtime("interrupted; nothing written"));
        }
        if bridge.pipeline.is_finished() {
            break Err(CliError::runtime(format!(
                "the source stopped before the calibration finished; nothing written to {}",
                config.out.display()
            )));
        }
        if started.elapsed() > deadline {
            let s = bridge.pipeline.stats();
            break Err(CliError::runtime(format!(
                "no calibration within {:.0} s ({} frames collected, {} packets received{}); nothing written to {}",
                deadline.as_secs_f64(),
                handle.counters().collected.load(std::sync::atomic::Ordering::Relaxed),
                s.received,
                if s.received == 0 {
                    ": is the server/device streaming?"
                } else if s.malformed > 0 || s.unlabeled > 0 {
                    ": no labelled face frames (marker set? --marker-set, --template)"
                } else {
                    ""
                },
                config.out.display()
            )));
        }
        match handle.events().try_recv() {
            Ok(CalibrationEvent::Started { seconds }) => {
                collecting_since = Some((Instant::now(), seconds));
            }
            Ok(CalibrationEvent::Ready { actor, saved, .. }) => match saved {
                Some(Ok(_)) | None => break Ok(*actor),
                Some(Err(e)) => break Err(CliError::runtime(e)),
            },
            Ok(CalibrationEvent::Failed { error, .. }) => {
                break Err(CliError::runtime(format!(
                    "{error}; nothing written to {} (hold a still, neutral face and try again)",
                    config.out.display()
                )))
            }
            Err(_) => std::thread::sleep(Duration::from_millis(20)),
        }
        if let (true, Some((t, seconds))) = (tty, collecting_since) {
            let left = (seconds - t.elapsed().as_secs_f64()).max(0.0);
            eprint!("\rhold a neutral face: {left:4.1} s left ");
            let _ = std::io::stderr().flush();
        }
    };
    if tty && collecting_since.is_some() {
        eprintln!();
    }
    bridge.pipeline.stopper().stop();
    drop(handle);
    let _ = bridge.stop();
    result
}

/// Re-calibration requests of `run` / `replay`: one message per SIGUSR1 sent to the process,
/// and per line starting with `c` typed on a terminal's standard input. Set up once per
/// process; SIGUSR1 is blocked in the calling thread (and so in the threads it spawns later)
/// and read from a signalfd by a thread of its own. Call it before spawning other threads.
pub fn recalibration_requests() -> Receiver<()> {
    static CHANNEL: OnceLock<(Sender<()>, Receiver<()>)> = OnceLock::new();
    let (tx, rx) = CHANNEL.get_or_init(|| {
        let (tx, rx) = bounded(4);
        #[cfg(target_os = "linux")]
        sigusr1_thread(tx.clone());
        if std::io::stdin().is_terminal() {
            let tx = tx.clone();
            let _ = std::thread::Builder::new()
                .name("recalibrate-key".into())
                .spawn(move || {
                    let mut line = String::new();
                    while std::io::stdin().read_line(&mut line).is_ok_and(|n| n > 0) {
                        if line.trim_start().starts_with('c') {
                            let _ = tx.try_send(());
                        }
                        line.clear();
                    }
                });
        }
        (tx, rx)
    });
    let _ = tx;
    rx.clone()
}

#[cfg(target_os = "linux")]
fn sigusr1_thread(tx: Sender<()>) {
    use nix::sys::signal::{SigSet, Signal};
    use nix::sys::signalfd::SignalFd;
    let mut mask = SigSet::empty();
    mask.add(Signal::SIGUSR1);
    if let Err(e) = mask.thread_block() {
        tracing::warn!("SIGUSR1 re-calibration unavailable: {e}");
        return;
    }
    let fd = match SignalFd::new(&mask) {
        Ok(fd) => fd,
        Err(e) => {
            tracing::warn!("SIGUSR1 re-calibration unavailable: {e}");
            return;
        }
    };
    let _ = std::thread::Builder::new()
        .name("recalibrate-signal".into())
        .spawn(move || {
            while let Ok(Some(_)) = fd.read_signal() {
                let _ = tx.try_send(());
            }
        });
}
