//! ICT frames for the OSC sink tests: a lossless bridge over the simulator's session, a
//! simulator frame decoded as the bridge's decoder does it, and the datagrams a sink sends for
//! one frame. No timing but bounded socket reads.
#![allow(dead_code)] // each test binary uses the part it needs

use std::sync::Arc;
use std::time::Duration;

use facebridge::bridge::config::shipped_rig;
use facebridge::bridge::decoder::NatNetDecoder;
use facebridge::bridge::run::pipeline_config;
use facebridge::bridge::solver::BridgeSolver;
use facebridge::bridge::{Bridge, RawConfig};
use facebridge::io::osc::{AvatarLayout, OscSink, OscSinkConfig, OscStats};
use facebridge::pipeline::{
    ClockMode, Deadline, FrameDecoder, MarkerFrame, PacketKind, Received, Role, Sink, SinkThread,
    SolvedFrame, Stats,
};
use facebridge::rig::{ActorRig, Rig};
use facebridge::sim::natnet::{ServerConfig, ServerCore};
use facebridge::sim::performance::{Performance, PerformanceConfig};

use super::alloc;
use super::session::SessionSource;

/// The simulator's ICT session: `frames` frames, the model definitions first.
pub fn ict_session(frames: u64) -> SessionSource {
    let perf = Performance::load_ict(PerformanceConfig::default()).unwrap();
    SessionSource::new(
        ServerCore::new(ServerConfig::default(), perf).unwrap(),
        0,
        frames,
    )
}

/// Frames in a [`lossless_bridge`] run.
pub const FRAMES: u64 = 600;
/// Frames before a counted run's allocation window opens (it closes at [`FRAMES`]).
pub const WARMUP: u64 = 100;

fn opt_in(_: Role) {
    alloc::opt_in();
}

fn window(frame: u64) {
    if frame == WARMUP {
        alloc::arm();
    }
    if frame == FRAMES {
        alloc::disarm();
    }
}

/// A lossless ICT → ICT bridge (every frame counts) over [`FRAMES`] of the simulator's session,
/// with one OSC destination in `mode` on a loopback socket nobody reads and the sinks on
/// `sinks`: its final statistics and its OSC sink's counters. `counted`: the pipeline threads
/// opt in to the allocation count, armed from [`WARMUP`] to [`FRAMES`] (read it with
/// `alloc::opted_in()`). `check` sees the bridge's configuration and whether it got an emitter
/// thread.
pub fn lossless_bridge(
    mode: &str,
    sinks: SinkThread,
    counted: bool,
    check: impl FnOnce(&facebridge::bridge::BridgeConfig, bool),
) -> (Stats, OscStats) {
    let mut s = ict_session(FRAMES);
    if counted {
        s.on_frame = window;
    }
    let rx = std::net::UdpSocket::bind("127.0.0.1:0").unwrap();
    let mut raw = RawConfig::default();
    raw.rigs.actor = Some(shipped_rig("ict"));
    raw.rigs.avatar = Some(shipped_rig("ict"));
    raw.osc.destinations = Some(vec![format!("{}={mode}", rx.local_addr().unwrap())]);
    let cfg = raw.validate().unwrap();
    let mut p = pipeline_config(&cfg);
    p.lossless = true;
    p.deadline = Deadline::None;
    p.sink_thread = sinks;
    p.thread_hook = counted.then_some(opt_in as fn(Role));
    let bridge = Bridge::start_with(&cfg, p, s, |s| s).unwrap();
    let emitter = bridge.pipeline.has_emitter_thread();
    assert_eq!(emitter, sinks != SinkThread::Solver);
    check(&cfg, emitter);
    let osc = bridge.counters.osc[0].clone();
    let stats = bridge.pipeline.wait().unwrap();
    assert_eq!(stats.emitted, FRAMES, "{stats}");
    let o = osc.snapshot();
    assert_eq!(o.frames, FRAMES);
    (stats, o)
}

/// A sink's layout of `solver`'s avatar (its feature points, mask, rest positions, neutral
/// points and jaw), without offsets or deformer: a test sets the ones its sink uses.
pub fn solver_layout(solver: &BridgeSolver) -> AvatarLayout {
    let mask = solver.mask().to_vec();
    let neutral = solver.avatar_neutral_mesh();
    AvatarLayout {
        feature_points: solver.fp_names().to_vec(),
        vertex_count: neutral.len() as u32,
        rest: mask.iter().map(|&i| neutral[i as usize]).collect(),
        mask,
        fp_neutral: solver.avatar_neutral().to_vec(),
        jaw: solver.jaw(),
        offsets: None,
        lbs: None,
    }
}

/// The simulator's ICT performance decoded by the bridge's NatNet decoder, frame by frame.
pub struct IctFrames {
    core: ServerCore,
    dec: NatNetDecoder,
    input: MarkerFrame,
    buf: Vec<u8>,
}

impl IctFrames {
    /// The decoder set up from the simulator's server info and model definitions.
    pub fn new(ict: &Rig) -> IctFrames {
        let perf = Performance::load_ict(PerformanceConfig::default()).unwrap();
        let core = ServerCore::new(ServerConfig::default(), perf).unwrap();
        let actor = ActorRig::from_rig(ict);
        let mut dec = NatNetDecoder::for_actor(&actor, Default::default());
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
        IctFrames {
            core,
            dec,
            input,
            buf: vec![0u8; 65_536],
        }
    }

    /// Frame `at` of the performance, decoded (received at `at` ns).
    pub fn at(&mut self, at: u64) -> &MarkerFrame {
        self.core.prepare_frame(at, at, at);
        let n = self.core.emit_frame(at, &mut self.buf).unwrap();
        let rx = Received {
            len: n,
            recv_ns: at,
            kind: PacketKind::Data,
        };
        self.input.clear();
        self.dec
            .decode(&self.buf[..n], &rx, &mut self.input)
            .unwrap();
        &self.input
    }
}

/// The datagrams of `f` from a sink set up with `cfg` (a fixed clock, so the time stamps agree
/// between sinks) on `layout`, at its second emission (the description goes with the first),
/// and the sink's counters then; retried while the loopback socket dropped any.
pub fn datagrams_of(
    mut cfg: OscSinkConfig,
    layout: &Arc<AvatarLayout>,
    f: &SolvedFrame,
) -> (Vec<Vec<u8>>, OscStats) {
    let rx = std::net::UdpSocket::bind("127.0.0.1:0").unwrap();
    let _ = socket2::SockRef::from(&rx).set_recv_buffer_size(4 << 20);
    rx.set_read_timeout(Some(Duration::from_millis(100)))
        .unwrap();
    cfg.destination = rx.local_addr().unwrap();
    cfg.clock = ClockMode::Fixed { unix_at_zero_ns: 0 };
    cfg.description_interval = Duration::from_secs(3600);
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
