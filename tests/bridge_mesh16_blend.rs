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
use std::time::Duration;

use facebridge::bridge::config::shipped_rig;
use facebridge::bridge::run::pipeline_config;
use facebridge::bridge::solver::{BridgeSolver, SolverOptions};
use facebridge::bridge::{Bridge, BridgeConfig, RawConfig};
use facebridge::io::osc::{AvatarLayout, OscMode, OscSink, OscSinkConfig};
use facebridge::pipeline::{ClockMode, Deadline, Role, Sink, SinkThread, SolvedFrame, Solver};
use facebridge::rig::Rig;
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
    raw.osc.destinations = Some(vec![format!("{}=mesh16", rx.local_addr().unwrap())]);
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
    assert_eq!(
        bridge.pipeline.has_emitter_thread(),
        sinks != SinkThread::Solver
    );
    let osc = bridge.counters.osc[0].clone();
    let stats = bridge.pipeline.wait().unwrap();
    assert_eq!(stats.emitted, FRAMES, "{stats}");
    let o = osc.snapshot();
    assert_eq!(o.frames, FRAMES);
    (stats, o)
}

/// Lossless with an emitter thread: every frame's offsets come from the solver, the sink blends
/// none, and nothing is allocated on the three threads after the warm-up.
#[test]
fn with_an_emitter_thread_the_solver_blends_and_nothing_allocates() {
    let mut s = source();
    s.on_frame = window;
    let (stats, o) = run(SinkThread::Auto, Some(mark), s);
    assert_eq!((o.preblended, o.blended), (FRAMES, 0), "{o:?}");
    assert_eq!(
        alloc::opted_in(),
        0,
        "allocations on the frame path: {stats}"
    );
}

/// The sinks on the solver thread (lossless here, so every frame counts): the sink blends.
#[test]
fn on_the_solver_thread_the_sink_blends() {
    let (_, o) = run(SinkThread::Solver, None, source());
    assert_eq!((o.preblended, o.blended), (0, FRAMES), "{o:?}");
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
    let names = solver.fp_names().to_vec();
    let mask = solver.mask().to_vec();
    let neutral = solver.avatar_neutral_mesh();
    let layout = Arc::new(AvatarLayout {
        feature_points: names,
        vertex_count: neutral.len() as u32,
        rest: mask.iter().map(|&i| neutral[i as usize]).collect(),
        mask,
        fp_neutral: solver.avatar_neutral().to_vec(),
        offsets: Some(offsets),
        jaw: solver.jaw(),
        lbs: None,
    });
    // An expression from the simulator, solved with the offsets blended by the solver.
    let perf = Performance::load_ict(PerformanceConfig::default()).unwrap();
    let mut core = ServerCore::new(ServerConfig::default(), perf).unwrap();
    let mut frame = SolvedFrame::new(solver.layout());
    frame.offsets = vec![0.0; solver.offsets_len()];
    assert!(!frame.offsets.is_empty());
    let mut input = facebridge::pipeline::MarkerFrame::default();
    let actor = facebridge::rig::ActorRig::from_rig(&ict);
    let mut dec = facebridge::bridge::decoder::NatNetDecoder::for_actor(&actor, Default::default());
    let mut buf = vec![0u8; 65_536];
    for (i, b) in [
        core.server_info_bytes().to_vec(),
        core.model_def_bytes().to_vec(),
    ]
    .iter()
    .enumerate()
    {
        let rx = facebridge::pipeline::Received {
            len: b.len(),
            recv_ns: i as u64,
            kind: facebridge::pipeline::PacketKind::Command,
        };
        use facebridge::pipeline::FrameDecoder;
        dec.decode(b, &rx, &mut input).unwrap();
    }
    core.prepare_frame(200, 200, 200);
    let n = core.emit_frame(200, &mut buf).unwrap();
    let rxi = facebridge::pipeline::Received {
        len: n,
        recv_ns: 5,
        kind: facebridge::pipeline::PacketKind::Data,
    };
    use facebridge::pipeline::FrameDecoder;
    input.clear();
    dec.decode(&buf[..n], &rxi, &mut input).unwrap();
    solver.solve_into(&input, &mut frame).unwrap();
    assert!(frame.offsets.iter().any(|&c| c != 0.0), "the face moved");
    frame.sent_ns = 7;
    let mut without = frame.clone();
    without.offsets.clear();

    let sent = |f: &SolvedFrame| {
        let rx = std::net::UdpSocket::bind("127.0.0.1:0").unwrap();
        let _ = socket2::SockRef::from(&rx).set_recv_buffer_size(4 << 20);
        rx.set_read_timeout(Some(Duration::from_millis(100)))
            .unwrap();
        let mut cfg = OscSinkConfig::new(rx.local_addr().unwrap(), OscMode::Mesh16);
        cfg.clock = ClockMode::Fixed { unix_at_zero_ns: 0 };
        cfg.description_interval = Duration::from_secs(3600);
        let mut sink = OscSink::new(cfg, layout.clone()).unwrap();
        let counters = sink.counters();
        // The description goes with the first frame; the second frame alone is compared.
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
    };
    let (a, sa) = sent(&frame);
    let (b, sb) = sent(&without);
    assert_eq!((sa.preblended, sa.blended), (2, 0), "{sa:?}");
    assert_eq!((sb.preblended, sb.blended), (0, 2), "{sb:?}");
    assert!(a.len() > 30, "{} datagrams", a.len());
    assert_eq!(a, b, "the same datagrams");
}
