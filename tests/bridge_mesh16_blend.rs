//! Where a bridge's `mesh16` offsets are blended (issue 12): with the sinks on an emitter thread
//! of their own (lossless replays, the bench's throughput phase) the **solver** blends them
//! into `SolvedFrame::offsets` and the OSC sink only quantises and sends them; with the sinks on
//! the solver thread (the live default) the sink blends them itself, fused with the
//! quantisation. Both send the same bytes, and neither allocates per frame.
//!
//! The source replays frames encoded by the simulator's sans-IO core, so the tests need no
//! timing; the OSC destination is a loopback socket nobody reads (a full buffer only drops
//! datagrams, which the sink counts).

mod common;

use std::sync::Arc;

use facebridge::bridge::config::shipped_rig;
use facebridge::bridge::solver::{BridgeSolver, SolverOptions};
use facebridge::io::osc::{AvatarLayout, OscMode, OscSinkConfig, OscStats};
use facebridge::pipeline::{SinkThread, SolvedFrame, Solver, Stats};
use facebridge::rig::Rig;

use common::alloc;
use common::ict_frames::{datagrams_of, lossless_bridge, solver_layout, IctFrames, FRAMES};

/// A lossless mesh16 bridge over the simulator's frames (counted or not): its statistics and
/// sink counters.
fn run(sinks: SinkThread, counted: bool) -> (Stats, OscStats) {
    lossless_bridge("mesh16", sinks, counted, |_, _| {})
}

/// Lossless with an emitter thread: every frame's offsets come from the solver, the sink blends
/// none, and nothing is allocated on the three threads after the warm-up.
#[test]
fn with_an_emitter_thread_the_solver_blends_and_nothing_allocates() {
    let (stats, o) = run(SinkThread::Auto, true);
    assert_eq!((o.preblended, o.blended), (FRAMES, 0), "{o:?}");
    assert_eq!(
        alloc::opted_in(),
        0,
        "allocations on the frame path: {stats}"
    );
}

/// The sinks on the solver thread (lossless here, so every frame counts): the sink blends (in
/// batches on the stack, `MaskOffsets::for_each_batch`), and nothing is allocated on the
/// threads after the warm-up.
#[test]
fn on_the_solver_thread_the_sink_blends_and_nothing_allocates() {
    let (stats, o) = run(SinkThread::Solver, true);
    assert_eq!((o.preblended, o.blended), (0, FRAMES), "{o:?}");
    assert_eq!(
        alloc::opted_in(),
        0,
        "allocations on the frame path: {stats}"
    );
}

/// One frame through two sinks: one given the solver's offsets, one blending them itself —
/// the same datagrams, byte for byte (a fixed clock, so the time stamps agree too).
#[test]
fn the_solvers_offsets_send_the_sinks_bytes() {
    let ict = Rig::load(&shipped_rig("ict")).unwrap();
    let mut solver = BridgeSolver::new(&ict, &ict, SolverOptions::default()).unwrap();
    let offsets = Arc::new(solver.moving_offsets());
    solver.set_deform(false);
    assert!(solver.set_offsets(Some(offsets.clone())));
    let layout = Arc::new(AvatarLayout {
        offsets: Some(offsets),
        ..solver_layout(&solver)
    });
    // An expression from the simulator, solved with the offsets blended by the solver.
    let mut frame = SolvedFrame::new(solver.layout());
    frame.offsets = vec![0.0; solver.offsets_len()];
    assert!(!frame.offsets.is_empty());
    let mut frames = IctFrames::new(&ict);
    solver.solve_into(frames.at(200), &mut frame).unwrap();
    assert!(frame.offsets.iter().any(|&c| c != 0.0), "the face moved");
    frame.sent_ns = 7;
    let mut without = frame.clone();
    without.offsets.clear();

    let any: std::net::SocketAddr = "127.0.0.1:9".parse().unwrap();
    let cfg = OscSinkConfig::new(any, OscMode::Mesh16);
    let (a, sa) = datagrams_of(cfg.clone(), &layout, &frame);
    let (b, sb) = datagrams_of(cfg, &layout, &without);
    assert_eq!((sa.preblended, sa.blended), (2, 0), "{sa:?}");
    assert_eq!((sb.preblended, sb.blended), (0, 2), "{sb:?}");
    assert!(a.len() > 30, "{} datagrams", a.len());
    assert_eq!(a, b, "the same datagrams");
}
