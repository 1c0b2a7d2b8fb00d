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
use std::time::Duration;

use facebridge::bridge::config::shipped_rig;
use facebridge::bridge::run::{pipeline_config, sink_deforms};
use facebridge::bridge::solver::{BridgeSolver, SolverOptions};
use facebridge::bridge::{Bridge, BridgeConfig, RawConfig};
use facebridge::io::osc::{AvatarLayout, OscMode, OscSink, OscSinkConfig, OscSinkError};
use facebridge::pipeline::{
    ClockMode, Deadline, FrameDecoder, MarkerFrame, PacketKind, Received, Role, Sink, SinkThread,
    SolvedFrame, Solver,
};
use facebridge::rig::{ActorRig, Rig};
use facebridge::sim::natnet::{ServerConfig, ServerCore};
use facebridge::sim::performance::{Performance, PerformanceConfig};

use common::alloc;
use common::session::SessionSource;

fn mark(_: Role) {
    alloc::opt_in();
}

const WARMUP: u64 = 100;
const FRAMES: u64 = 600;

fn window(frame: u64) {
    if frame == WARMUP {
        alloc::arm();
    }
    if frame == FRAMES {
        alloc::disarm();
    }
}

fn source() -> SessionSource {
    let perf = Performance::load_ict(PerformanceConfig::default()).unwrap();
    SessionSource::new(
        ServerCore::new(ServerConfig::default(), perf).unwrap(),
        0,
        FRAMES,
    )
}

fn config(rx: &std::net::UdpSocket) -> BridgeConfig {
    let mut raw = RawConfig::default();
    raw.rigs.actor = Some(shipped_rig("ict"));
    raw.rigs.avatar = Some(shipped_rig("ict"));
    raw.osc.destinations = Some(vec![format!("{}=mesh", rx.local_addr().unwrap())]);
    raw.validate().unwrap()
}

/// A lossless bridge (every frame counts) over the simulator's frames with `sinks` and `hook`:
/// its final statistics and its OSC sink's counters.
fn run(
    sinks: SinkThread,
    hook: Option<fn(Role)>,
    s: SessionSource,
) -> (facebridge::pipeline::Stats, facebridge::io::osc::OscStats) {
    let rx = std::net::UdpSocket::bind("127.0.0.1:0").unwrap();
    let cfg = config(&rx);
    let mut p = pipeline_config(&cfg);
    p.lossless = true;
    p.deadline = Deadline::None;
    p.sink_thread = sinks;
    p.thread_hook = hook;
    let bridge = Bridge::start_with(&cfg, p, s, |s| s).unwrap();
    let emitter = bridge.pipeline.has_emitter_thread();
    assert_eq!(emitter, sinks != SinkThread::Solver);
    assert_eq!(sink_deforms(&cfg, emitter), !emitter);
    let osc = bridge.counters.osc[0].clone();
    let stats = bridge.pipeline.wait().unwrap();
    assert_eq!(stats.emitted, FRAMES, "{stats}");
    let o = osc.snapshot();
    assert_eq!(o.frames, FRAMES);
    (stats, o)
}

/// The sinks on the solver thread (the live layout; lossless here, so every frame counts): the
/// mesh sink deforms every frame, and nothing is allocated on the threads after the warm-up.
#[test]
fn on_the_solver_thread_the_sink_deforms_and_nothing_allocates() {
    let mut s = source();
    s.on_frame = window;
    let (stats, o) = run(SinkThread::Solver, Some(mark), s);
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
    let (_, o) = run(SinkThread::Auto, None, source());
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

/// An ICT frame (jaw, mouth socket and lashes following by default) solved at three moments of
/// the simulator's performance: a sink that deforms it itself, from a frame whose vertices are
/// blanked, sends the datagrams of a sink encoding the solver's vertices, byte for byte.
#[test]
fn the_sinks_deformation_sends_the_solvers_bytes() {
    let ict = Rig::load(&shipped_rig("ict")).unwrap();
    let mut solver = BridgeSolver::new(&ict, &ict, SolverOptions::default()).unwrap();
    assert!(solver.deforms() && solver.jaw().is_some());
    let names = solver.fp_names().to_vec();
    let mask = solver.mask().to_vec();
    let neutral = solver.avatar_neutral_mesh();
    let layout = Arc::new(AvatarLayout {
        feature_points: names,
        vertex_count: neutral.len() as u32,
        rest: mask.iter().map(|&i| neutral[i as usize]).collect(),
        mask,
        fp_neutral: solver.avatar_neutral().to_vec(),
        jaw: solver.jaw(),
        lbs: Some(solver.deformer()),
        ..Default::default()
    });
    let perf = Performance::load_ict(PerformanceConfig::default()).unwrap();
    let mut core = ServerCore::new(ServerConfig::default(), perf).unwrap();
    let actor = ActorRig::from_rig(&ict);
    let mut dec = facebridge::bridge::decoder::NatNetDecoder::for_actor(&actor, Default::default());
    let mut input = MarkerFrame::default();
    for (i, b) in [
        core.server_info_bytes().to_vec(),
        core.model_def_bytes().to_vec(),
    ]
    .iter()
    .enumerate()
    {
        let rx = Received {
            len: b.len(),
            recv_ns: i as u64,
            kind: PacketKind::Command,
        };
        dec.decode(b, &rx, &mut input).unwrap();
    }
    let mut buf = vec![0u8; 65_536];
    let mut frame = SolvedFrame::new(solver.layout());
    for at in [200u64, 700, 1300] {
        core.prepare_frame(at, at, at);
        let n = core.emit_frame(at, &mut buf).unwrap();
        let rx = Received {
            len: n,
            recv_ns: at,
            kind: PacketKind::Data,
        };
        input.clear();
        dec.decode(&buf[..n], &rx, &mut input).unwrap();
        solver.solve_into(&input, &mut frame).unwrap();
        frame.sent_ns = 7 + at;
        let moved = frame
            .vertices
            .iter()
            .zip(&layout.rest)
            .filter(|(v, r)| v != r)
            .count();
        assert!(moved > 10_000, "the face moved: {moved} vertices");
        let mut blank = frame.clone();
        blank.vertices.fill(glam::Vec3::ZERO);
        let (a, sa) = sent(&frame, &layout, false);
        let (b, sb) = sent(&blank, &layout, true);
        assert_eq!((sa.deformed, sb.deformed), (0, 2), "{sa:?} {sb:?}");
        assert!(a.len() > 100, "{} datagrams", a.len());
        assert_eq!(a, b, "frame at {at}: the same datagrams");
    }
}

/// The datagrams of `f` (its second emission: the description goes with the first) from a sink
/// that deforms or not.
fn sent(
    f: &SolvedFrame,
    layout: &Arc<AvatarLayout>,
    deform: bool,
) -> (Vec<Vec<u8>>, facebridge::io::osc::OscStats) {
    let rx = std::net::UdpSocket::bind("127.0.0.1:0").unwrap();
    let _ = socket2::SockRef::from(&rx).set_recv_buffer_size(4 << 20);
    rx.set_read_timeout(Some(Duration::from_millis(100)))
        .unwrap();
    let mut cfg = OscSinkConfig::new(rx.local_addr().unwrap(), OscMode::Mesh);
    cfg.clock = ClockMode::Fixed { unix_at_zero_ns: 0 };
    cfg.description_interval = Duration::from_secs(3600);
    cfg.deform = deform;
    let mut sink = OscSink::new(cfg, layout.clone()).unwrap();
    let counters = sink.counters();
    sink.emit(f).unwrap();
    let mut d = vec![0u8; 65_536];
    while rx.recv(&mut d).is_ok() {}
    for _ in 0..20 {
        let before = counters.snapshot();
        sink.emit(f).unwrap();
        let mut got = Vec::new();
        while let Ok(n) = rx.recv(&mut d) {
            got.push(d[..n].to_vec());
        }
        let after = counters.snapshot();
        if after.would_block == before.would_block
            && got.len() as u64 == after.datagrams - before.datagrams
        {
            return (got, after);
        }
    }
    panic!("no frame arrived whole");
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
