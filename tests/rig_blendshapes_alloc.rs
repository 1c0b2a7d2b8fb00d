//! `Blendshapes::blend_into` and `sample_into` are per-frame paths: they must not allocate.
//! A counting global allocator (this test binary only) proves it.

mod common;

use std::path::Path;

use common::alloc;
use facebridge::rig::{Blendshapes, Mesh};
use glam::Vec3;

#[test]
fn blend_and_sample_allocate_nothing() {
    let root = Path::new(env!("CARGO_MANIFEST_DIR")).join("assets/ict_facekit");
    let mesh = Mesh::load(&root.join("generic_neutral_mesh.obj"), None).unwrap();
    let bs = Blendshapes::load(&root.join("expressions.fbbs")).unwrap();
    let mut out = vec![Vec3::ZERO; mesh.vertex_count()];
    let ids: Vec<u32> = (0..33).map(|i| i * 271).collect();
    let mut sampled = vec![Vec3::ZERO; ids.len()];
    let mut weights = vec![0.0f32; bs.len()];

    let ((), allocs) = alloc::on_all_threads(|| {
        for frame in 0..50 {
            for (i, w) in weights.iter_mut().enumerate() {
                *w = ((frame + i) % 7) as f32 / 6.0;
            }
            bs.blend_into(&weights, &mesh.positions, &mut out).unwrap();
            bs.sample_into(&weights, &ids, &mesh.positions, &mut sampled)
                .unwrap();
        }
    });
    assert_eq!(allocs, 0, "per-frame blending allocated");
    // The work was real: the last frame moved the sampled vertices off the neutral.
    assert!(ids
        .iter()
        .zip(&sampled)
        .any(|(&v, p)| *p != mesh.positions[v as usize]));
}
