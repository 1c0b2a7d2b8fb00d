//! The per-frame geometry paths allocate nothing: RBF `map_into`, head stabilisation, the
//! composite retargeter and LBS `deform_into` run many frames under a counting allocator.

mod common;

use common::alloc;
use facebridge::deform::{cluster, ClusterInput, ClusterOptions, Lbs};
use facebridge::retarget::{Rbf, RbfOptions, RetargetOutput, Retargeter, Stabilizer};
use facebridge::rig::Mesh;
use glam::{Quat, Vec3};

fn grid(n: usize) -> Mesh {
    let mut positions = Vec::new();
    for r in 0..n {
        for c in 0..n {
            let (x, y) = (c as f32 * 0.002, r as f32 * 0.002);
            positions.push(Vec3::new(x, y, 0.01 * (x * 40.0).sin() * (y * 30.0).cos()));
        }
    }
    let mut triangles = Vec::new();
    for r in 0..n - 1 {
        for c in 0..n - 1 {
            let v = (r * n + c) as u32;
            let n = n as u32;
            triangles.push([v, v + 1, v + n + 1]);
            triangles.push([v, v + n + 1, v + n]);
        }
    }
    Mesh {
        positions,
        triangles,
    }
}

#[test]
fn per_frame_paths_do_not_allocate() {
    let n = 40;
    let mesh = grid(n);
    let fp_vertices: Vec<u32> = (0..33)
        .map(|i| ((i % 6) * 6 + 3 + ((i / 6) * 6 + 3) * n) as u32)
        .collect();
    let s0: Vec<Vec3> = fp_vertices
        .iter()
        .map(|&v| mesh.positions[v as usize])
        .collect();
    let t0: Vec<Vec3> = s0.iter().map(|p| *p * 1.2 + Vec3::Y).collect();
    let mask: Vec<u32> = (0..mesh.positions.len() as u32).collect();
    let weights = cluster(
        ClusterInput {
            mesh: &mesh,
            fp_vertices: &fp_vertices,
            mask: &mask,
            vertex_tags: &[],
            fp_tags: &[],
            stable: &[],
        },
        ClusterOptions::default(),
    )
    .unwrap();
    let lbs = Lbs::new(&mesh.positions, &weights).unwrap();
    let rbf = Rbf::fit(&s0, &t0, RbfOptions::AFFINE).unwrap();
    let stable = [0, 5, 30, 35 - 3];
    let mut stabilizer = Stabilizer::new(&s0, &stable).unwrap();
    let mut retargeter = Retargeter::new(&s0, &t0, &stable, RbfOptions::PAPER).unwrap();

    let mut frame = s0.clone();
    let mut mapped = vec![Vec3::ZERO; s0.len()];
    let mut disp = vec![Vec3::ZERO; s0.len()];
    let mut stab = vec![Vec3::ZERO; s0.len()];
    let mut out = RetargetOutput::new(s0.len());
    let mut full = vec![Vec3::ZERO; mesh.positions.len()];
    let mut masked = vec![Vec3::ZERO; lbs.mask().len()];

    let before = alloc::this_thread();
    for f in 0..500 {
        let t = f as f32 * 0.01;
        let pose = Quat::from_rotation_y(t.sin() * 0.3);
        for (i, p) in frame.iter_mut().enumerate() {
            *p = pose * (s0[i] + Vec3::new(0.0, -0.002 * (t + i as f32).sin(), 0.0)) + Vec3::X * t;
        }
        if f % 7 == 0 {
            frame[3] = Vec3::NAN; // an occluded marker now and then
        }
        rbf.map_into(&frame, &mut mapped).unwrap();
        rbf.displacements_into(&frame, &t0, &mut disp).unwrap();
        stabilizer.stabilize_into(&frame, &mut stab).unwrap();
        retargeter.solve_into(&frame, &mut out).unwrap();
        for d in out.displacements.iter_mut() {
            if !d.is_finite() {
                *d = Vec3::ZERO;
            }
        }
        lbs.deform_into(&out.displacements, &mut full).unwrap();
        lbs.deform_mask_into(&out.displacements, &mut masked)
            .unwrap();
    }
    let during = alloc::this_thread() - before;
    assert_eq!(during, 0, "per-frame paths allocated {during} times");
    // And the work was real: the mesh moved.
    assert!(full
        .iter()
        .zip(&mesh.positions)
        .any(|(a, b)| a.distance(*b) > 1e-4));
    // The counter does count (so the zero above means something).
    let probe = alloc::this_thread();
    let v: Vec<u64> = Vec::with_capacity(std::hint::black_box(16));
    drop(v);
    assert!(alloc::this_thread() > probe);
}
