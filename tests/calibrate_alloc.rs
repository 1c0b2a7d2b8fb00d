//! Calibrating inside a running bridge allocates nothing on the pipeline threads: the start-up
//! calibration (frames withheld, forwarded to the calibrator thread by value), the swap of the
//! fitted stabiliser and RBF into the solver between two frames, and a re-calibration requested
//! while bridging — all while the counting allocator is armed on the reader, solver and emitter.
//! The calibrator thread (which does allocate: it runs `calibrate::fit`) is not opted in.

mod common;

use std::sync::atomic::Ordering;
use std::time::{Duration, Instant};

use facebridge::bridge::calibrating::{self, CalibrationEvent, CalibrationSetup};
use facebridge::bridge::config::shipped_rig;
use facebridge::bridge::run::pipeline_config;
use facebridge::bridge::{Bridge, RawConfig};
use facebridge::calibrate::CalibrateOptions;
use facebridge::pipeline::{Deadline, Role};
use facebridge::sim::natnet::{ServerConfig, ServerCore};
use facebridge::sim::performance::{Performance, PerformanceConfig};

use common::alloc;
use common::session::SessionSource;

fn mark(_: Role) {
    alloc::opt_in();
}

const WARMUP: u64 = 100;
const FRAMES: u64 = 6_000;

fn window(frame: u64) {
    if frame == WARMUP {
        alloc::arm();
    }
    if frame == FRAMES {
        alloc::disarm();
    }
}

#[test]
fn calibrating_and_swapping_the_fit_allocate_nothing_on_the_pipeline_threads() {
    let perf = Performance::load_ict(PerformanceConfig {
        head_motion: true,
        noise_mm: 0.2,
        // A neutral face for the whole run, so every window calibrates.
        neutral_s: 3600.0,
        ..PerformanceConfig::default()
    })
    .unwrap();
    let core = ServerCore::new(ServerConfig::default(), perf).unwrap();
    let dir = tempfile::tempdir().unwrap();
    let mut raw = RawConfig::default();
    raw.rigs.actor = Some(shipped_rig("ict"));
    raw.rigs.avatar = Some(shipped_rig("ict"));
    raw.output.files = Some(vec![format!(
        "jsonl:{}",
        dir.path().join("f.jsonl").display()
    )]);
    let cfg = raw.validate().unwrap();
    let mut p = pipeline_config(&cfg);
    p.thread_hook = Some(mark);
    p.deadline = Deadline::None;
    let mut source = SessionSource::new(core, 0, FRAMES);
    source.pace = Duration::from_micros(500);
    source.on_frame = window;
    let setup = CalibrationSetup {
        initial: Some(Duration::from_millis(300)),
        options: CalibrateOptions::default(),
        out: Some(dir.path().join("actor.toml")),
    };
    let mut handle = None;
    let bridge = Bridge::start_with(&cfg, p, source, |s| {
        let (c, h) = calibrating::calibrating(s, setup);
        handle = Some(h);
        c
    })
    .unwrap();
    let handle = handle.unwrap();
    let counters = handle.counters();
    let installed = || counters.installed.load(Ordering::Relaxed);
    let started = Instant::now();
    while installed() < 1 && started.elapsed() < Duration::from_secs(30) {
        std::thread::sleep(Duration::from_millis(5));
    }
    assert_eq!(installed(), 1, "the start-up calibration was not installed");
    assert!(handle.request(0.2));
    let stats = bridge.pipeline.wait().unwrap();
    let mut events = Vec::new();
    while let Ok(e) = handle.events().try_recv() {
        events.push(e);
    }
    let ready = events
        .iter()
        .filter(|e| matches!(e, CalibrationEvent::Ready { .. }))
        .count();
    assert_eq!(ready, 2, "{events:?}");
    assert_eq!(installed(), 2, "{events:?}");
    assert_eq!(stats.received, stats.accounted(), "{stats}");
    let withheld = counters.withheld.load(Ordering::Relaxed);
    assert!(withheld > 100, "{withheld}");
    assert_eq!(stats.withheld, withheld, "{stats}");
    assert_eq!(stats.failed, 0, "{stats}");
    assert!(stats.emitted > FRAMES / 3, "{stats}");
    assert!(dir.path().join("actor.toml").exists());
    assert_eq!(
        alloc::opted_in(),
        0,
        "allocations on the pipeline threads while calibrating and swapping fits"
    );
}
