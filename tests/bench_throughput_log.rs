//! `facebridge bench --throughput-log`: the throughput phase on a recorded log through the real
//! replay source at maximum speed (a small simulator take written in the test), with
//! `--realtime` reported, and the flags' errors exit 2 before anything runs.

use std::path::Path;
use std::process::Command;
use std::time::Duration;

use facebridge::bench::run::{throughput, BenchConfig};
use facebridge::io::record::{LogChannel, LogConfig, LogWriter, NatNetInterface};
use facebridge::pipeline::{PacketKind, Realtime};
use facebridge::sim::natnet::{ServerConfig, ServerCore, SimConfig, TICKS_PER_SECOND};
use facebridge::wire::osc::OscMode;

const T0_NS: u64 = 1_765_000_000_000_000_000;
const RATE: u64 = 120;

/// Server info, model definitions and `frames` frames of the ICT performance at 120 Hz.
fn sim_take(path: &Path, frames: u64) {
    let performance = SimConfig {
        rate_hz: RATE as f64,
        ..SimConfig::default()
    }
    .load_performance()
    .unwrap();
    let mut core = ServerCore::new(ServerConfig::default(), performance).unwrap();
    let config = LogConfig::natnet(NatNetInterface::loopback("natnet 127.0.0.1:1510 multicast"));
    let mut w = LogWriter::create(path, &config).unwrap();
    let t = |ns: u64| Duration::from_nanos(T0_NS + ns);
    let (info, defs) = (
        core.server_info_bytes().to_vec(),
        core.model_def_bytes().to_vec(),
    );
    w.write_packet(LogChannel::NatNet, PacketKind::Command, t(0), &info, None)
        .unwrap();
    w.write_packet(
        LogChannel::NatNet,
        PacketKind::Command,
        t(1_000),
        &defs,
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

#[test]
fn throughput_phase_replays_a_log_at_max_speed() {
    let dir = tempfile::tempdir().unwrap();
    let log = dir.path().join("take.pcapng");
    sim_take(&log, 60);
    let config = BenchConfig {
        mode: OscMode::Points,
        throughput_log: Some(log.clone()),
        realtime: Some(Realtime::fifo(5)),
        ..BenchConfig::new()
    };
    let t = throughput(&config, Duration::from_secs(1)).expect("throughput phase runs");
    assert!(t.source.starts_with("log "), "{}", t.source);
    assert!(t.source.contains("take.pcapng"), "{}", t.source);
    assert!(t.source.contains("62 packets"), "{}", t.source);
    assert!(
        t.source.contains("replay source at max speed"),
        "{}",
        t.source
    );
    // A 60-frame take lasts 0.5 s at 120 Hz; looped at max speed, the pipeline gets through
    // far more than that in a second even in a debug build.
    assert!(t.frames_per_second > 120.0, "{t:?}");
    assert!(t.pipeline.emitted > 60, "{:?}", t.pipeline);
    // Lossless, no deadline: nothing superseded, late or refused.
    assert_eq!(t.pipeline.superseded, 0, "{:?}", t.pipeline);
    assert_eq!(t.pipeline.late, 0, "{:?}", t.pipeline);
    assert_eq!(t.pipeline.malformed, 0, "{:?}", t.pipeline);
    assert_eq!(t.pipeline.failed, 0, "{:?}", t.pipeline);
    assert!(t.pipeline.control >= 2, "{:?}", t.pipeline);
    // Every packet decoded was a frame sent on.
    assert!(
        (t.packets_per_second - t.frames_per_second).abs() <= 0.05 * t.frames_per_second,
        "{t:?}"
    );
    assert!(!t.scheduling.is_empty());
    assert_eq!(
        t.realtime,
        t.scheduling == "SCHED_FIFO 5",
        "{}",
        t.scheduling
    );
    let roles: Vec<&str> = t.threads.iter().map(|c| c.thread.as_str()).collect();
    for role in ["reader", "solver", "emitter"] {
        assert!(roles.contains(&role), "{roles:?}");
    }
}

#[test]
fn bad_throughput_log_and_realtime_flags_exit_2() {
    let bin = env!("CARGO_BIN_EXE_facebridge");
    let dir = tempfile::tempdir().unwrap();
    let not_a_log = dir.path().join("notes.pcapng");
    std::fs::write(&not_a_log, b"not a capture").unwrap();
    let missing = dir.path().join("missing.pcapng");
    let cases: [(Vec<String>, &str); 5] = [
        (
            vec!["--throughput-log".into(), missing.display().to_string()],
            "--throughput-log",
        ),
        (
            vec!["--throughput-log".into(), not_a_log.display().to_string()],
            "--throughput-log",
        ),
        (vec!["--realtime=0".into()], "--realtime"),
        (vec!["--realtime=100".into()], "--realtime"),
        (vec!["--realtime=high".into()], "--realtime"),
    ];
    for (args, flag) in cases {
        let out = Command::new(bin)
            .arg("bench")
            .args(&args)
            .args(["--duration", "2", "--throughput", "1"])
            .output()
            .unwrap();
        let err = String::from_utf8_lossy(&out.stderr);
        assert_eq!(out.status.code(), Some(2), "{args:?}: {err}");
        assert!(err.contains(flag), "{args:?}: {err}");
    }
}
