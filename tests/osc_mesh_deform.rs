//! A `mesh` destination that deforms the frames itself (issue 12, session 8): on the live path
//! (the sinks on the solver thread) the bridge's one `mesh` destination runs the LBS chunk by
//! chunk straight into its datagrams and the solver skips it; with an emitter thread (lossless
//! replays, the bench's throughput phase) the solver deforms as before. Both send the same
//! bytes, and neither allocates per frame.
//!
//! The source replays frames encoded by the simulator's sans-IO core, so the tests need no
//! timing; the OSC destination is a loopback socket nobody reads in the pipeline tests (a full
//! buffer only drops datagrams, which the sink counts).

mod common;

use std::sync::Arc;

use facebridge::bridge::config::shipped_rig;
use facebridge::bridge::run::sink_deforms;
use facebridge::bridge::solver::{BridgeSolver, SolverOptions};
use facebridge::bridge::RawConfig;
use facebridge::io::osc::{AvatarLayout, OscMode, OscSink, OscSinkConfig, OscSinkError, OscStats};
use facebridge::pipeline::{SinkThread, SolvedFrame, Solver, Stats};
use facebridge::rig::Rig;

use common::alloc;
use common::ict_frames::{datagrams_of, lossless_bridge, solver_layout, IctFrames, FRAMES};

/// A lossless mesh bridge over the simulator's frames (counted or not): its statistics and
/// sink counters; the sink deforms exactly when the sinks have no thread of their own.
fn run(sinks: SinkThread, counted: bool) -> (Stats, OscStats) {
    lossless_bridge("mesh", sinks, counted, |cfg, emitter| {
        assert_eq!(sink_deforms(cfg, emitter), !emitter);
    })
}

/// The sinks on the solver thread (the live layout; lossless here, so every frame counts): the
/// mesh sink deforms every frame, and nothing is allocated on the threads after the warm-up.
#[test]
fn on_the_solver_thread_the_sink_deforms_and_nothing_allocates() {
    let (stats, o) = run(SinkThread::Solver, true);
    assert_eq!(o.deformed, FRAMES, "{o:?}");
    assert!(o.emit_ns > 0 && o.send_ns <= o.emit_ns, "{o:?}");
    assert_eq!(
        alloc::opted_in(),
        0,
        "allocations on the frame path: {stats}"
    );
}

/// With an emitter thread the solver deforms, so the two threads share the work.
#[test]
fn with_an_emitter_thread_the_solver_deforms() {
    let (_, o) = run(SinkThread::Auto, false);
    assert_eq!(o.deformed, 0, "{o:?}");
}

/// Only one `mesh` destination, not retimed, and nothing else that reads the vertices lets the
/// sink deform.
#[test]
fn the_sink_deforms_only_where_nothing_else_reads_the_vertices() {
    let rx = std::net::UdpSocket::bind("127.0.0.1:0").unwrap();
    let a = rx.local_addr().unwrap();
    let with = |dests: Vec<String>, obj: bool| {
        let mut raw = RawConfig::default();
        raw.rigs.actor = Some(shipped_rig("ict"));
        raw.rigs.avatar = Some(shipped_rig("ict"));
        raw.osc.destinations = Some(dests);
        let mut c = raw.validate().unwrap();
        if obj {
            c.files.push(facebridge::bridge::config::FileOutput::Obj(
                std::env::temp_dir().join("unused"),
            ));
        }
        c
    };
    let mesh = format!("{a}=mesh");
    assert!(sink_deforms(&with(vec![mesh.clone()], false), false));
    assert!(!sink_deforms(&with(vec![mesh.clone()], false), true));
    assert!(sink_deforms(
        &with(vec![mesh.clone(), format!("{a}=mesh16")], false),
        false
    ));
    assert!(!sink_deforms(
        &with(vec![mesh.clone(), mesh.clone()], false),
        false
    ));
    assert!(!sink_deforms(
        &with(vec![format!("{mesh},retime=5")], false),
        false
    ));
    assert!(!sink_deforms(&with(vec![mesh.clone()], true), false));
    assert!(!sink_deforms(
        &with(vec![format!("{a}=points")], false),
        false
    ));
    let mut always = with(vec![mesh], false);
    always.always_deform = true;
    assert!(!sink_deforms(&always, false));
}

/// A sink that deforms `frame` itself, from a copy whose vertices are blanked, sends the
/// datagrams of a sink encoding the solver's vertices, byte for byte (`at`: the frame, for the
/// message). Returns how many datagrams.
fn assert_the_sink_sends_the_solvers_bytes(
    layout: &Arc<AvatarLayout>,
    frame: &SolvedFrame,
    at: u64,
) -> usize {
    let any: std::net::SocketAddr = "127.0.0.1:9".parse().unwrap();
    let plain = OscSinkConfig::new(any, OscMode::Mesh);
    let deforming = OscSinkConfig {
        deform: true,
        ..plain.clone()
    };
    let mut blank = frame.clone();
    blank.vertices.fill(glam::Vec3::ZERO);
    let (a, sa) = datagrams_of(plain, layout, frame);
    let (b, sb) = datagrams_of(deforming, layout, &blank);
    assert_eq!((sa.deformed, sb.deformed), (0, 2), "{sa:?} {sb:?}");
    assert_eq!(a, b, "frame at {at}: the same datagrams");
    a.len()
}

/// An ICT frame (jaw, mouth socket, lashes and eye sockets following by default) solved at three
/// moments of the simulator's performance: a sink that deforms it itself, from a frame whose
/// vertices are blanked, sends the datagrams of a sink encoding the solver's vertices, byte
/// for byte.
#[test]
fn the_sinks_deformation_sends_the_solvers_bytes() {
    let ict = Rig::load(&shipped_rig("ict")).unwrap();
    let mut solver = BridgeSolver::new(&ict, &ict, SolverOptions::default()).unwrap();
    assert!(solver.deforms() && solver.jaw().is_some());
    let layout = Arc::new(AvatarLayout {
        lbs: Some(solver.deformer()),
        ..solver_layout(&solver)
    });
    let mut frames = IctFrames::new(&ict);
    let mut frame = SolvedFrame::new(solver.layout());
    for at in [200u64, 700, 1300] {
        solver.solve_into(frames.at(at), &mut frame).unwrap();
        frame.sent_ns = 7 + at;
        let moved = frame
            .vertices
            .iter()
            .zip(&layout.rest)
            .filter(|(v, r)| v != r)
            .count();
        assert!(moved > 10_000, "the face moved: {moved} vertices");
        let a = assert_the_sink_sends_the_solvers_bytes(&layout, &frame, at);
        assert!(a > 100, "{a} datagrams");
    }
}

/// A deforming destination needs the deformer over its mask and no retiming: refused at set-up
/// otherwise, never sending stale vertices.
#[test]
fn a_deforming_sink_without_a_deformer_is_refused() {
    let rx = std::net::UdpSocket::bind("127.0.0.1:0").unwrap();
    let layout = Arc::new(AvatarLayout {
        feature_points: (0..33).map(|i| format!("fp{i}")).collect(),
        vertex_count: 100,
        mask: (0..50).collect(),
        fp_neutral: vec![glam::Vec3::ZERO; 33],
        ..Default::default()
    });
    for mode in [OscMode::Mesh, OscMode::Points] {
        let mut cfg = OscSinkConfig::new(rx.local_addr().unwrap(), mode);
        cfg.deform = true;
        let e = OscSink::new(cfg, layout.clone()).err();
        assert!(matches!(e, Some(OscSinkError::Deform)), "{mode}: {e:?}");
    }
}

/// ICT's performer blinking onto MediaPipe, whose eye is smaller: the lids' stop takes the
/// retargeted lids back (`deform::LidStop`) on the frames of the blink, and a sink that deforms
/// those frames itself (from the stopped points, as it recomputes `points − T0`) still sends the
/// solver's bytes.
#[test]
fn the_sinks_deformation_sends_the_solvers_bytes_where_the_lids_stop() {
    let ict = Rig::load(&shipped_rig("ict")).unwrap();
    let mediapipe = Rig::load(&shipped_rig("mediapipe")).unwrap();
    let mut solver = BridgeSolver::new(&ict, &mediapipe, SolverOptions::default()).unwrap();
    let unstopped = SolverOptions {
        followers: facebridge::deform::Followers {
            lid_stop: false,
            ..facebridge::deform::Followers::DEFAULT
        },
        ..SolverOptions::default()
    };
    let mut free = BridgeSolver::new(&ict, &mediapipe, unstopped).unwrap();
    let layout = Arc::new(AvatarLayout {
        lbs: Some(solver.deformer()),
        ..solver_layout(&solver)
    });
    let mut frames = IctFrames::new(&ict);
    let mut frame = SolvedFrame::new(solver.layout());
    let mut other = SolvedFrame::new(free.layout());
    // The performance blinks once in each 4 s slot (240 Hz: 960 frames); look over the first
    // two slots for frames where the stop takes the lids back, and check every fourth of them.
    let mut stopped = 0;
    for at in 0..2_000u64 {
        let input = frames.at(at);
        free.solve_into(input, &mut other).unwrap();
        solver.solve_into(input, &mut frame).unwrap();
        if frame.points == other.points || stopped >= 3 || at % 4 != 0 {
            continue;
        }
        stopped += 1;
        frame.sent_ns = 7 + at;
        assert_the_sink_sends_the_solvers_bytes(&layout, &frame, at);
    }
    assert_eq!(
        stopped, 3,
        "the lids stopped on MediaPipe in the first blink"
    );
}
