//! A deterministic simulator take written straight to a pcapng log (no sockets): the same bytes
//! on every run, for the replay and throughput tests.

#![allow(dead_code)] // each test binary uses the part it needs

use std::path::Path;
use std::time::Duration;

use facebridge::cli::replay::ReplayArgs;
use facebridge::cli::run::RunArgs;
use facebridge::io::record::{LogChannel, LogConfig, LogWriter, NatNetInterface};
use facebridge::pipeline::PacketKind;
use facebridge::sim::natnet::{ServerConfig, ServerCore, SimConfig, TICKS_PER_SECOND};

/// Receive time of the take's first packet, ns since the Unix epoch.
pub const T0_NS: u64 = 1_765_000_000_000_000_000;
pub const RATE: u64 = 120;

/// A simulator take written with `LogWriter`: server info, model definitions, `frames` frames
/// of the ICT face performance at 120 Hz (the simulator's sans-IO core, so the log is the same
/// on every run).
pub fn sim_take(path: &Path, frames: u64) {
    sim_take_with(path, frames, |_| {});
}

/// [`sim_take`] with the simulator's configuration adjusted by `tweak` first (e.g. a short
/// performance loop, so that a short take moves the face a lot).
pub fn sim_take_with(path: &Path, frames: u64, tweak: impl FnOnce(&mut SimConfig)) {
    let mut config = SimConfig {
        rate_hz: RATE as f64,
        ..SimConfig::default()
    };
    tweak(&mut config);
    let performance = config.load_performance().unwrap();
    let mut core = ServerCore::new(
        ServerConfig {
            multicast: false,
            ..ServerConfig::default()
        },
        performance,
    )
    .unwrap();
    let config = LogConfig::natnet(NatNetInterface::loopback("natnet 127.0.0.1:1510 unicast"));
    let mut w = LogWriter::create(path, &config).unwrap();
    let t = |ns: u64| Duration::from_nanos(T0_NS + ns);
    w.write_packet(
        LogChannel::NatNet,
        PacketKind::Command,
        t(0),
        core.server_info_bytes(),
        None,
    )
    .unwrap();
    w.write_packet(
        LogChannel::NatNet,
        PacketKind::Command,
        t(1_000_000),
        core.model_def_bytes(),
        None,
    )
    .unwrap();
    let mut buf = vec![0u8; 65_536];
    for i in 0..frames {
        let ns = 2_000_000 + i * 1_000_000_000 / RATE;
        let ticks = (T0_NS + ns) / (1_000_000_000 / TICKS_PER_SECOND);
        core.prepare_frame(i, ticks, ticks);
        let n = core.emit_frame(ticks, &mut buf).unwrap();
        w.write_packet(LogChannel::NatNet, PacketKind::Data, t(ns), &buf[..n], None)
            .unwrap();
    }
    w.into_inner().unwrap();
}

/// `facebridge replay LOG --speed max` with `bridge`'s flags, as a user types it (no
/// `--fixed-clock`, the log's default ports).
pub fn replay_max(log: &Path, bridge: RunArgs) -> ReplayArgs {
    ReplayArgs {
        log: log.to_path_buf(),
        speed: "max".into(),
        looped: false,
        from: None,
        to: None,
        fixed_clock: false,
        log_command_port: 1510,
        log_data_port: 1511,
        channel: None,
        bridge,
    }
}
