//! The per-frame path allocates nothing: a counting global allocator counts allocations made on
//! the pipeline's three threads (marked by `Config::thread_hook`) once the source has delivered
//! its warm-up frames, over thousands of frames.

mod pipeline_support;

use std::alloc::{GlobalAlloc, Layout, System};
use std::cell::Cell;
use std::sync::atomic::{AtomicBool, AtomicU64, Ordering};
use std::sync::{Arc, Mutex};

use facebridge::io::osc::{AvatarLayout, OscMode, OscSink, OscSinkConfig};
use facebridge::pipeline::{
    clock, Config, Deadline, PacketKind, PacketSource, Pipeline, Received, Role, SolvedLayout,
    SourceError,
};
use pipeline_support::*;

struct Counting;

static ARMED: AtomicBool = AtomicBool::new(false);
static ALLOCS: AtomicU64 = AtomicU64::new(0);

thread_local! {
    static PIPELINE_THREAD: Cell<bool> = const { Cell::new(false) };
}

fn note() {
    if ARMED.load(Ordering::Relaxed) && PIPELINE_THREAD.try_with(Cell::get).unwrap_or(false) {
        ALLOCS.fetch_add(1, Ordering::Relaxed);
    }
}

// SAFETY: every method forwards to `System` unchanged with the caller's layout and pointer, so
// `System`'s guarantees hold; the counting only touches atomics and a const-initialised
// thread-local `Cell<bool>` (no allocation, no destructor, `try_with` tolerates teardown).
unsafe impl GlobalAlloc for Counting {
    unsafe fn alloc(&self, layout: Layout) -> *mut u8 {
        note();
        // SAFETY: same layout contract as our caller's.
        unsafe { System.alloc(layout) }
    }
    unsafe fn alloc_zeroed(&self, layout: Layout) -> *mut u8 {
        note();
        // SAFETY: same layout contract as our caller's.
        unsafe { System.alloc_zeroed(layout) }
    }
    unsafe fn dealloc(&self, ptr: *mut u8, layout: Layout) {
        // SAFETY: `ptr` was allocated by `System` with `layout` (all our allocations are).
        unsafe { System.dealloc(ptr, layout) }
    }
    unsafe fn realloc(&self, ptr: *mut u8, layout: Layout, new_size: usize) -> *mut u8 {
        note();
        // SAFETY: forwarded unchanged; `ptr`/`layout` come from `System` as above.
        unsafe { System.realloc(ptr, layout, new_size) }
    }
}

#[global_allocator]
static GLOBAL: Counting = Counting;

fn mark(_: Role) {
    PIPELINE_THREAD.with(|c| c.set(true));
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
            ARMED.store(true, Ordering::SeqCst);
        }
        if self.next > FRAMES {
            ARMED.store(false, Ordering::SeqCst);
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
        vec![sink, Box::new(mesh), Box::new(refused), Box::new(fp)],
    )
    .unwrap();
    let s = p.wait().unwrap();
    let m = mesh_counters.snapshot();
    assert!(m.datagrams > 100 * 10 && m.descriptions > 3, "{m:?}");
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
        ALLOCS.load(Ordering::SeqCst),
        0,
        "allocations on pipeline threads after warm-up ({s})"
    );
}
