//! The bridge's per-frame path allocates nothing: the real NatNet decoder, the real solver on
//! the shipped ICT rig (stabilise, gap filling, One Euro smoothing, RBF, LBS over 9409 mask
//! vertices), a real OSC sink in mesh
//! mode sending to a loopback receiver socket, and a JSON-lines file sink's emit side, over
//! thousands of frames; then the same in points mode onto MediaPipe (`points_only`, the lids'
//! stop on: the ICT performer's blinks pass MediaPipe's closed eye). A counting global allocator counts allocations made on the pipeline's
//! three threads (marked by `Config::thread_hook`) once the warm-up is over.
//!
//! The source replays frames encoded by the simulator's sans-IO core (server info and model
//! definitions first), so the test needs no timing.

mod common;

use std::sync::atomic::Ordering;

use facebridge::bridge::config::shipped_rig;
use facebridge::bridge::run::pipeline_config;
use facebridge::bridge::{Bridge, RawConfig};
use facebridge::pipeline::{Deadline, Role};
use facebridge::sim::natnet::{ServerConfig, ServerCore};
use facebridge::sim::performance::{Performance, PerformanceConfig};

use common::alloc;
use common::session::SessionSource;

fn mark(_: Role) {
    alloc::opt_in();
}

const WARMUP: u64 = 300;
const FRAMES: u64 = 4_000;

/// Arms the counter after the warm-up and disarms it at the end.
fn window(frame: u64) {
    if frame == WARMUP {
        alloc::arm();
    }
    if frame == FRAMES {
        alloc::disarm();
    }
}

#[test]
fn real_solver_and_osc_sink_allocate_nothing_per_frame() {
    // One after the other: the armed window counts every opted-in thread.
    run("ict", "mesh");
    let stops = run("mediapipe", "points");
    assert!(stops > 0, "the lids' stop ran in points mode");
}

/// One bridge of the ICT performance onto `avatar` in `mode`; the frames with a lid stop.
fn run(avatar: &str, mode: &str) -> u64 {
    let perf = Performance::load_ict(PerformanceConfig {
        head_motion: true,
        noise_mm: 0.2,
        occlusion: 0.02,
        ..PerformanceConfig::default()
    })
    .unwrap();
    let core = ServerCore::new(ServerConfig::default(), perf).unwrap();
    let rx = std::net::UdpSocket::bind("127.0.0.1:0").unwrap();
    let dir = tempfile::tempdir().unwrap();
    let mut raw = RawConfig::default();
    raw.rigs.actor = Some(shipped_rig("ict"));
    raw.rigs.avatar = Some(shipped_rig(avatar));
    raw.osc.destinations = Some(vec![format!("{}={mode}", rx.local_addr().unwrap())]);
    // Gap filling (the default) and the One Euro filter run on the frame path too.
    raw.solver.smoothing = Some("one_euro".into());
    raw.output.files = Some(vec![format!(
        "jsonl:{}",
        dir.path().join("f.jsonl").display()
    )]);
    let cfg = raw.validate().unwrap();
    assert_eq!(cfg.needs_deformer(), mode != "points", "{mode}");
    let mut p = pipeline_config(&cfg);
    p.thread_hook = Some(mark);
    p.deadline = Deadline::None;
    let mut source = SessionSource::new(core, 0, FRAMES);
    // ~2 kHz: fast, but slow enough for the solver to keep up most of the time.
    source.pace = std::time::Duration::from_micros(500);
    source.on_frame = window;
    let bridge = Bridge::start_with(&cfg, p, source, |s| s).unwrap();
    let solver = bridge.counters.solver.clone();
    let stats = bridge.pipeline.wait().unwrap();
    assert_eq!(stats.received, FRAMES + 2, "{stats}");
    assert_eq!(stats.received, stats.accounted(), "{stats}");
    assert!(stats.emitted > FRAMES / 2, "{stats}");
    assert_eq!(stats.failed, 0, "{stats}");
    // Occlusions happened and were filled (the gap path ran while armed).
    assert!(solver.held_points.load(Ordering::Relaxed) > 0);
    assert_eq!(
        alloc::opted_in(),
        0,
        "{avatar} {mode}: allocations on the frame path: {stats}"
    );
    drop(rx);
    let stops = solver.lid_stops.load(Ordering::Relaxed);
    eprintln!("{avatar} {mode}: {stops} frames with a lid stop, {stats}");
    stops
}
