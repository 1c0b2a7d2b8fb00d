//! `facebridge replay LOG --speed max --osc …`, as a user types it (no `--fixed-clock`), keeps
//! its frames: the log's clock runs at the bridge's pace, so no frame is late or superseded by
//! it. A simulator log replayed to a draining loopback receiver delivers (nearly) every frame
//! — asserted on counts, never on time. An explicit `--deadline-ms` keeps the live policy.
//!
//! Loopback only (127.0.0.1, ephemeral ports), bounded by the log's length.

mod common;

use std::path::Path;

use common::sim_log::{replay_max, sim_take};
use facebridge::bridge::receiver::OscReceiver;
use facebridge::cli::replay::{replay, ReplayConfig};
use facebridge::cli::run::RunArgs;

const FRAMES: u64 = 1_500;

fn args(log: &Path, osc: String, deadline_ms: Option<&str>) -> ReplayConfig {
    let bridge = RunArgs {
        osc: vec![osc],
        deadline_ms: deadline_ms.map(str::to_string),
        ..RunArgs::default()
    };
    replay_max(log, bridge).into_config().unwrap()
}

#[test]
fn speed_max_replays_every_frame_to_a_draining_receiver() {
    let dir = tempfile::tempdir().unwrap();
    let log = dir.path().join("take.pcapng");
    sim_take(&log, FRAMES);
    let rx =
        OscReceiver::spawn("127.0.0.1:0".parse().unwrap(), "/facebridge", false, false).unwrap();
    let config = args(&log, format!("{}=points", rx.local_addr()), None);
    assert!(config.lossless, "--speed max replays without a deadline");
    let s = replay(&config, true, &|| false).unwrap();
    std::thread::sleep(std::time::Duration::from_millis(200));
    let counters = rx.counters();
    let (_, order) = rx.stop();
    let st = &s.stats;
    assert_eq!(st.accounted(), st.received, "{st}");
    assert_eq!((st.late, st.superseded), (0, 0), "{st}");
    assert!(
        st.emitted * 100 >= FRAMES * 95,
        "emitted {} of {FRAMES}: {st}",
        st.emitted
    );
    let complete = counters.complete.load(std::sync::atomic::Ordering::Relaxed);
    assert!(
        complete * 100 >= FRAMES * 95,
        "the receiver got {complete} of {FRAMES} frames: {st}"
    );
    assert!(order.windows(2).all(|w| w[1] > w[0]), "frames out of order");
    // Latencies are still measured on the process clock (this is not a fixed-clock replay).
    assert!(!st.latency.is_empty(), "{st}");
}

/// Every OSC mode keeps its frames at `--speed max` (issue 12: ≥ 95 % emitted in points, mesh
/// and mesh16). The bridge's count is what is asserted: on loopback the kernel drops datagrams
/// a receiver has no room for (mesh frames are 41 or 82 datagrams), and the sink counts the
/// sends its socket refuses; the receiver here (the bench's, reading GSO runs whole) only has to
/// decode what it got and see whole frames arrive in order.
#[test]
fn speed_max_emits_every_frame_in_every_mode() {
    use facebridge::bench::receiver::{Receiver, ReceiverMode};
    const N: u64 = 400;
    let dir = tempfile::tempdir().unwrap();
    let log = dir.path().join("take.pcapng");
    sim_take(&log, N);
    for mode in ["points", "mesh16", "mesh"] {
        let rx = Receiver::spawn(
            ReceiverMode::Osc {
                prefix: "/facebridge".into(),
                mode: mode.into(),
            },
            0,
            N as usize + 16,
        )
        .unwrap();
        let config = args(&log, format!("{}={mode}", rx.addr()), None);
        assert!(config.lossless, "{mode}");
        let s = replay(&config, true, &|| false).unwrap();
        std::thread::sleep(std::time::Duration::from_millis(200));
        let (records, counts) = rx.stop();
        let st = &s.stats;
        assert_eq!(st.accounted(), st.received, "{mode}: {st}");
        assert_eq!((st.late, st.superseded), (0, 0), "{mode}: {st}");
        assert!(
            st.emitted * 100 >= N * 95,
            "{mode}: emitted {} of {N}: {st}",
            st.emitted
        );
        assert_eq!(counts.malformed, 0, "{mode}: {counts:?}");
        assert!(counts.frames > 0, "{mode}: nothing arrived: {counts:?}");
        assert!(counts.frames <= st.emitted, "{mode}: {counts:?} {st}");
        assert!(
            records.windows(2).all(|w| w[1].frame > w[0].frame),
            "{mode}: frames out of order"
        );
    }
}

#[test]
fn an_explicit_deadline_keeps_the_live_policy() {
    let dir = tempfile::tempdir().unwrap();
    let log = dir.path().join("take.pcapng");
    sim_take(&log, 10);
    let config = args(&log, "127.0.0.1:9=points".into(), Some("5"));
    assert!(!config.lossless);
    assert_eq!(
        config.bridge.deadline,
        facebridge::pipeline::Deadline::Fixed(5_000_000)
    );
}
