//! `Blendshapes::blend_into` and `sample_into` are per-frame paths: they must not allocate.
//! A counting global allocator (this test binary only) proves it.

use std::alloc::{GlobalAlloc, Layout, System};
use std::path::Path;
use std::sync::atomic::{AtomicUsize, Ordering};

use facebridge::rig::{Blendshapes, Mesh};
use glam::Vec3;

struct Counting;

static ALLOCS: AtomicUsize = AtomicUsize::new(0);

// SAFETY: forwards every call unchanged to the system allocator, which upholds the GlobalAlloc
// contract; the only addition is an atomic counter increment, which cannot fail or allocate.
unsafe impl GlobalAlloc for Counting {
    unsafe fn alloc(&self, layout: Layout) -> *mut u8 {
        ALLOCS.fetch_add(1, Ordering::Relaxed);
        // SAFETY: same layout the caller gave us, passed through.
        unsafe { System.alloc(layout) }
    }
    unsafe fn dealloc(&self, ptr: *mut u8, layout: Layout) {
        // SAFETY: `ptr` came from `System.alloc` with this layout (via `alloc` above).
        unsafe { System.dealloc(ptr, layout) }
    }
    unsafe fn realloc(&self, ptr: *mut u8, layout: Layout, new_size: usize) -> *mut u8 {
        ALLOCS.fetch_add(1, Ordering::Relaxed);
        // SAFETY: forwarded unchanged; `ptr`/`layout` satisfy System's contract as they did ours.
        unsafe { System.realloc(ptr, layout, new_size) }
    }
}

#[global_allocator]
static GLOBAL: Counting = Counting;

#[test]
fn blend_and_sample_allocate_nothing() {
    let root = Path::new(env!("CARGO_MANIFEST_DIR")).join("assets/ict_facekit");
    let mesh = Mesh::load(&root.join("generic_neutral_mesh.obj"), None).unwrap();
    let bs = Blendshapes::load(&root.join("expressions.fbbs")).unwrap();
    let mut out = vec![Vec3::ZERO; mesh.vertex_count()];
    let ids: Vec<u32> = (0..33).map(|i| i * 271).collect();
    let mut sampled = vec![Vec3::ZERO; ids.len()];
    let mut weights = vec![0.0f32; bs.len()];

    let before = ALLOCS.load(Ordering::Relaxed);
    for frame in 0..50 {
        for (i, w) in weights.iter_mut().enumerate() {
            *w = ((frame + i) % 7) as f32 / 6.0;
        }
        bs.blend_into(&weights, &mesh.positions, &mut out).unwrap();
        bs.sample_into(&weights, &ids, &mesh.positions, &mut sampled)
            .unwrap();
    }
    let after = ALLOCS.load(Ordering::Relaxed);
    assert_eq!(after - before, 0, "per-frame blending allocated");
    // The work was real: the last frame moved the sampled vertices off the neutral.
    assert!(ids
        .iter()
        .zip(&sampled)
        .any(|(&v, p)| *p != mesh.positions[v as usize]));
}
