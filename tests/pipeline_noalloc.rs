//! The per-frame path allocates nothing: a counting global allocator counts allocations made on
//! the pipeline's three threads (marked by `Config::thread_hook`) once the source has delivered
//! its warm-up frames, over thousands of frames.

mod common;
mod pipeline_support;

use std::sync::{Arc, Mutex};

use common::alloc;
use facebridge::io::osc::{AvatarLayout, OscMode, OscSink, OscSinkConfig};
use facebridge::pipeline::{
    clock, Config, Deadline, PacketKind, PacketSource, Pipeline, Received, Role, SolvedLayout,
    SourceError,
};
use pipeline_support::*;

fn mark(_: Role) {
    alloc::opt_in();
}

const WARMUP: u32 = 200;
const FRAMES: u32 = 5_000;

/// Frames 1..=FRAMES about every 50 µs (fast, but slow enough that most frames go all the way
/// through on a loaded machine), arming the counter after the warm-up and disarming before the
/// end.
struct BurstSource {
    next: u32,
}

impl PacketSource for BurstSource {
    fn next_packet(&mut self, buf: &mut [u8]) -> Result<Received, SourceError> {
        if self.next == WARMUP {
            alloc::arm();
        }
        if self.next > FRAMES {
            alloc::disarm();
            return Err(SourceError::End);
        }
        std::thread::sleep(std::time::Duration::from_micros(50));
        buf[..4].copy_from_slice(&packet(self.next));
        self.next += 1;
        Ok(Received {
            len: 4,
            recv_ns: clock::now_ns(),
            kind: PacketKind::Data,
        })
    }
}

#[test]
fn per_frame_path_does_not_allocate() {
    let layout = SolvedLayout {
        points: 33,
        vertices: 2_000,
    };
    // The test solver records solved frames in a Vec: reserve it so that is not an allocation.
    let mut solver = TestSolver::new(layout, Behaviour::Fast);
    solver.solved = Arc::new(Mutex::new(Vec::with_capacity(FRAMES as usize + 16)));
    let sink = Box::new(RecordSink {
        frames: Arc::new(Mutex::new(Vec::with_capacity(FRAMES as usize + 16))),
        delay: None,
    });
    // Real OSC sinks too: a mesh destination on a loopback socket nobody reads (its buffer fills
    // and the kernel drops), a points destination nobody listens on (refused sends), and one
    // in fp mode. The encoder and the error paths must not allocate either.
    let avatar = Arc::new(AvatarLayout {
        feature_points: (0..33).map(|i| format!("fp{i}")).collect(),
        vertex_count: 4_000,
        mask: (0..2_000).collect(),
        rest: (0..2_000)
            .map(|i| glam::Vec3::splat(i as f32 * 1e-4))
            .collect(),
        ..Default::default()
    });
    let quiet = std::net::UdpSocket::bind("127.0.0.1:0").unwrap();
    let dead = std::net::UdpSocket::bind("127.0.0.1:0")
        .unwrap()
        .local_addr()
        .unwrap();
    let mut mesh_cfg = OscSinkConfig::new(quiet.local_addr().unwrap(), OscMode::Mesh);
    // Repeat the description often so its path is exercised after warm-up as well.
    mesh_cfg.description_interval = std::time::Duration::from_millis(20);
    let mesh = OscSink::new(mesh_cfg, avatar.clone()).unwrap();
    let mesh_counters = mesh.counters();
    let mut mesh16_cfg = OscSinkConfig::new(quiet.local_addr().unwrap(), OscMode::Mesh16);
    mesh16_cfg.description_interval = std::time::Duration::from_millis(20);
    let mesh16 = OscSink::new(mesh16_cfg, avatar.clone()).unwrap();
    let mesh16_counters = mesh16.counters();
    let refused = OscSink::new(OscSinkConfig::new(dead, OscMode::Points), avatar.clone()).unwrap();
    let refused_counters = refused.counters();
    let fp = OscSink::new(
        OscSinkConfig::new(quiet.local_addr().unwrap(), OscMode::FeaturePoints),
        avatar,
    )
    .unwrap();
    let config = Config {
        deadline: Deadline::None,
        thread_hook: Some(mark),
        // Exercise the histogram hand-over to the control side too.
        stats_interval: std::time::Duration::from_millis(50),
        ..Config::default()
    };
    let p = Pipeline::spawn(
        config,
        BurstSource { next: 1 },
        TestDecoder { markers: 40 },
        solver,
        vec![
            sink,
            Box::new(mesh),
            Box::new(mesh16),
            Box::new(refused),
            Box::new(fp),
        ],
    )
    .unwrap();
    let s = p.wait().unwrap();
    let m = mesh_counters.snapshot();
    assert!(m.datagrams > 100 * 10 && m.descriptions > 3, "{m:?}");
    let m16 = mesh16_counters.snapshot();
    assert!(m16.datagrams > 100 * 5 && m16.descriptions > 3, "{m16:?}");
    assert!(
        refused_counters.snapshot().refused > 10,
        "{:?}",
        refused_counters.snapshot()
    );
    assert_eq!(s.received, u64::from(FRAMES));
    assert_eq!(s.accounted(), s.received, "{s}");
    assert!(
        s.emitted > 100,
        "too few frames went through to prove anything: {s}"
    );
    assert_eq!(
        alloc::opted_in(),
        0,
        "allocations on pipeline threads after warm-up ({s})"
    );
}
