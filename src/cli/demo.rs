//! `facebridge demo`: the whole bridge on one machine with nothing but loopback — the bundled
//! NatNet simulator (in-process, ephemeral ports on 127.0.0.1, unicast), the bridge (ICT actor →
//! the chosen avatar) and a local OSC receiver that decodes the bridge's output with rosc and
//! checks every frame is complete. Live statistics about once a second; a summary at the end.
//!
//! Exit code 0 when frames made it through end to end, 1 otherwise.

use std::net::SocketAddr;
use std::path::PathBuf;
use std::sync::atomic::Ordering;
use std::time::Duration;

use clap::Args;

use super::run::supervise;
use super::{CliError, Globals};
use crate::bridge::config::{shipped_rig, AUTO_DEADLINE};
use crate::bridge::receiver::OscReceiver;
use crate::bridge::{Bridge, RawConfig};
use crate::io::osc::OscMode;
use crate::sim::natnet::{SimConfig, SimServer, Transport};
use crate::wire::natnet::Version;

/// Raw flags of `facebridge demo`.
#[derive(Debug, Args)]
pub struct DemoArgs {
    /// How long to run, seconds (Ctrl-C stops earlier).
    #[arg(long, value_name = "SECONDS", default_value_t = 10.0)]
    pub duration: f64,

    /// Simulator frame rate, Hz.
    #[arg(long, value_name = "HZ", default_value_t = 240.0)]
    pub rate: f64,

    /// Avatar rig: a shipped rig name (ict, mediapipe, lee_perry_smith) or a rig file.
    #[arg(long, value_name = "RIG", default_value = "ict")]
    pub avatar: String,

    /// OSC mode of the local receiver: points, mesh or fp.
    #[arg(long, value_name = "MODE", default_value = "mesh")]
    pub mode: String,

    /// NatNet version the simulator speaks.
    #[arg(long, value_name = "X.Y", default_value = "3.0")]
    pub natnet_version: String,

    /// Make the simulated performer harder: head motion, 0.2 mm marker noise, 1 % occlusions.
    #[arg(long)]
    pub hard: bool,

    /// Also send the bridge's OSC to this address (e.g. a renderer on 127.0.0.1:9000=mesh).
    #[arg(long, value_name = "DEST")]
    pub osc: Vec<String>,
}

/// Validated `demo` settings.
#[derive(Debug, Clone)]
pub struct DemoConfig {
    pub duration: Duration,
    pub rate: f64,
    pub avatar: PathBuf,
    pub mode: OscMode,
    pub version: Version,
    pub hard: bool,
    pub extra_osc: Vec<String>,
}

impl DemoArgs {
    /// Checks the flags.
    pub fn into_config(self) -> Result<DemoConfig, CliError> {
        if !(self.duration.is_finite() && self.duration > 0.0) {
            return Err(CliError::usage(format!(
                "--duration: expected seconds greater than 0, got {}",
                self.duration
            )));
        }
        if !(self.rate.is_finite() && self.rate >= 1.0 && self.rate <= 2000.0) {
            return Err(CliError::usage(format!(
                "--rate: expected 1 to 2000 Hz, got {}",
                self.rate
            )));
        }
        let avatar = super::rig_flag("--avatar", &self.avatar)?;
        let mode = self
            .mode
            .parse::<OscMode>()
            .map_err(|e| CliError::usage(format!("--mode: expected {e}")))?;
        let version: Version = self
            .natnet_version
            .parse()
            .map_err(|e| CliError::usage(format!("--natnet-version: {e}")))?;
        if !version.is_supported() {
            return Err(CliError::usage(format!(
                "--natnet-version: NatNet {version} is not supported (2.5 to 4.x)"
            )));
        }
        for d in &self.osc {
            crate::bridge::config::parse_osc(d)
                .map_err(|e| CliError::usage(format!("--osc: {e}")))?;
        }
        Ok(DemoConfig {
            duration: Duration::from_secs_f64(self.duration),
            rate: self.rate,
            avatar,
            mode,
            version,
            hard: self.hard,
            extra_osc: self.osc,
        })
    }
}

/// Runs the demo.
pub fn run(config: DemoConfig, globals: Globals) -> Result<(), CliError> {
    super::run::install_signal_handler();

    let mut sim_cfg = SimConfig {
        natnet_version: config.version,
        rate_hz: config.rate,
        transport: Transport::Unicast,
        ..SimConfig::default()
    };
    if config.hard {
        sim_cfg.performance.head_motion = true;
        sim_cfg.performance.noise_mm = 0.2;
        sim_cfg.performance.occlusion = 0.01;
    }
    let sim = SimServer::spawn(sim_cfg)
        .map_err(|e| CliError::runtime(format!("starting the simulator: {e}")))?;

    let prefix = "/facebridge";
    let loopback: SocketAddr = ([127, 0, 0, 1], 0).into();
    let receiver = OscReceiver::spawn(loopback, prefix, config.mode == OscMode::Mesh, false)
        .map_err(|e| CliError::runtime(format!("starting the OSC receiver: {e}")))?;

    let mut raw = RawConfig::default();
    raw.natnet.server = Some(sim.command_addr().to_string());
    raw.natnet.local = Some("127.0.0.1".into());
    raw.natnet.transport = Some("unicast".into());
    raw.rigs.actor = Some(shipped_rig("ict"));
    raw.rigs.avatar = Some(config.avatar.clone());
    let mut dests = vec![format!("{}={}", receiver.local_addr(), config.mode)];
    dests.extend(config.extra_osc.iter().cloned());
    raw.osc.destinations = Some(dests);
    let bridge_cfg = raw.validate().map_err(|e| CliError::usage(e.to_string()))?;
    debug_assert_eq!(bridge_cfg.deadline, AUTO_DEADLINE);

    eprintln!(
        "facebridge demo: simulator NatNet {} at {} Hz on {} → bridge (ICT actor → {}) → OSC {} mode on {} for {:.0} s; Ctrl-C stops",
        config.version,
        config.rate,
        sim.command_addr(),
        config.avatar.file_stem().map(|s| s.to_string_lossy()).unwrap_or_default(),
        config.mode,
        receiver.local_addr(),
        config.duration.as_secs_f64()
    );
    let mut bridge = Bridge::start(&bridge_cfg).map_err(CliError::from)?;
    let rc = receiver.counters();
    let status = || {
        format!(
            " | osc: {} complete, {} incomplete",
            rc.complete.load(Ordering::Relaxed),
            rc.incomplete.load(Ordering::Relaxed)
        )
    };
    let _ = supervise(
        &mut bridge,
        Some(config.duration),
        Duration::from_secs(1),
        globals.verbosity < 0,
        status,
        || false,
    );
    let sent_by_sim = sim.frames_sent();
    let Bridge {
        pipeline, counters, ..
    } = bridge;
    let stats = pipeline
        .stop()
        .map_err(|e| CliError::runtime(e.to_string()))?;
    let sim_stats = sim
        .stop()
        .map_err(|e| CliError::runtime(format!("simulator: {e}")))?;
    // Let the last datagrams land.
    std::thread::sleep(Duration::from_millis(100));
    let complete = rc.complete.load(Ordering::Relaxed);
    let incomplete = rc.incomplete.load(Ordering::Relaxed);
    let out_of_order = rc.out_of_order.load(Ordering::Relaxed);
    let bad = rc.bad.load(Ordering::Relaxed);
    drop(receiver);
    println!(
        "simulator: {} frames sent ({} at the bridge's stop)",
        sim_stats.frames_sent, sent_by_sim
    );
    println!("bridge: {stats}");
    println!("bridge: {counters}");
    println!(
        "receiver: {complete} complete frames, {incomplete} incomplete, {out_of_order} out of order, {bad} undecodable"
    );
    if complete == 0 {
        return Err(CliError::runtime(
            "no complete frame reached the OSC receiver",
        ));
    }
    Ok(())
}
