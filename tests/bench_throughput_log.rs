//! `facebridge bench --throughput-log`: the throughput phase on a recorded log through the real
//! replay source at maximum speed (a small simulator take written in the test), with
//! `--realtime` reported, and the flags' errors exit 2 before anything runs.

mod common;

use std::process::Command;
use std::time::Duration;

use facebridge::bench::run::{throughput, BenchConfig};
use facebridge::pipeline::Realtime;
use facebridge::wire::osc::OscMode;

use common::sim_log::sim_take;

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
    // Lossless: the sinks have an emitter thread of their own (SinkThread::Auto).
    assert!(t.emitter_thread);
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
