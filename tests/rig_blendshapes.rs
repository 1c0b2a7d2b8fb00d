//! The shipped ICT blendshape binary against values printed from the source expression OBJs
//! (`/work/shared/assets/ict_facekit/*.obj`, not in the repository).

use std::path::Path;

use facebridge::rig::{Blendshapes, Mesh};
use glam::Vec3;

fn ict() -> (Mesh, Blendshapes) {
    let root = Path::new(env!("CARGO_MANIFEST_DIR")).join("assets/ict_facekit");
    let mesh = Mesh::load(&root.join("generic_neutral_mesh.obj"), None).unwrap();
    let bs = Blendshapes::load(&root.join("expressions.fbbs")).unwrap();
    (mesh, bs)
}

/// Parses an OBJ `v` line's coordinates the way the mesh loader does.
fn v(line: &str) -> Vec3 {
    let c: Vec<f32> = line
        .split_whitespace()
        .skip(1)
        .map(|s| s.parse().unwrap())
        .collect();
    Vec3::new(c[0], c[1], c[2])
}

fn weights(bs: &Blendshapes, name: &str) -> Vec<f32> {
    let mut w = vec![0.0; bs.len()];
    w[bs.index_of(name).unwrap()] = 1.0;
    w
}

#[test]
fn ten_shapes_over_the_neutral_mesh() {
    let (mesh, bs) = ict();
    assert_eq!(mesh.vertex_count(), 26719);
    assert_eq!(bs.vertex_count(), 26719);
    assert_eq!(bs.metres_per_unit(), 0.01);
    let names: Vec<&str> = bs.names().collect();
    assert_eq!(
        names,
        [
            "browDown_L",
            "browDown_R",
            "browInnerUp_L",
            "browInnerUp_R",
            "eyeBlink_L",
            "eyeBlink_R",
            "jawOpen",
            "mouthPucker",
            "mouthSmile_L",
            "mouthSmile_R"
        ]
    );
    // 25836 quads + 548 triangles.
    assert_eq!(mesh.triangles.len(), 2 * 25836 + 548);
    // Neutral values as printed from generic_neutral_mesh.obj.
    assert_eq!(mesh.positions[964], v("v 0 -6.47097 11.0356"));
    assert_eq!(mesh.positions[25452], v("v 3.50692 4.12612 10.5741"));
}

#[test]
fn reproduces_the_expression_objs_at_known_vertices() {
    let (mesh, bs) = ict();
    let mut out = vec![Vec3::ZERO; mesh.vertex_count()];
    for (shape, vertex, line) in [
        ("jawOpen", 964, "v 2.27374e-12 -9.48676 8.11435"),
        ("eyeBlink_L", 25452, "v 3.37856 2.37915 10.2625"),
        ("mouthSmile_L", 6156, "v 3.15815 -2.42488 9.31287"),
        ("browInnerUp_R", 1995, "v -2.04364 5.94563 10.5559"),
    ] {
        let w = weights(&bs, shape);
        bs.blend_into(&w, &mesh.positions, &mut out).unwrap();
        assert_eq!(out[vertex], v(line), "{shape} vertex {vertex}");
        let mut one = [Vec3::ZERO];
        bs.sample_into(&w, &[vertex as u32], &mesh.positions, &mut one)
            .unwrap();
        assert_eq!(one[0], v(line), "{shape} vertex {vertex} sampled");
    }
}

#[test]
fn jaw_open_moves_4_20_cm_at_vertex_964() {
    let (_, bs) = ict();
    let jaw = &bs.shapes()[bs.index_of("jawOpen").unwrap()];
    let (v, d) = jaw
        .indices
        .iter()
        .zip(&jaw.deltas)
        .max_by(|a, b| a.1.length().total_cmp(&b.1.length()))
        .unwrap();
    assert_eq!(*v, 964);
    assert!((d.length() - 4.1987).abs() < 1e-4, "{}", d.length());
    // Bitwise-changed vertices, so more than the README's thresholded 18045.
    assert_eq!(jaw.indices.len(), 19206);
    // Left shapes move +X: eyeBlink_L's largest move is on the subject's left.
    let blink = &bs.shapes()[bs.index_of("eyeBlink_L").unwrap()];
    let (_, d) = blink
        .indices
        .iter()
        .zip(&blink.deltas)
        .max_by(|a, b| a.1.length().total_cmp(&b.1.length()))
        .unwrap();
    assert!((d.length() - 1.7792).abs() < 1e-4);
}

#[test]
fn sample_into_matches_blend_into_bitwise_under_mixed_weights() {
    let (mesh, bs) = ict();
    let w = [0.1, 0.0, 0.7, 0.2, 1.0, 0.35, 0.6, 0.25, 0.5, 0.9];
    let mut full = vec![Vec3::ZERO; mesh.vertex_count()];
    bs.blend_into(&w, &mesh.positions, &mut full).unwrap();
    let ids: Vec<u32> = (0..mesh.vertex_count() as u32).step_by(97).collect();
    let mut out = vec![Vec3::ZERO; ids.len()];
    bs.sample_into(&w, &ids, &mesh.positions, &mut out).unwrap();
    for (i, &v) in ids.iter().enumerate() {
        assert_eq!(out[i], full[v as usize], "vertex {v}");
    }
    // Zero weights give the neutral back exactly.
    bs.blend_into(&[0.0; 10], &mesh.positions, &mut full)
        .unwrap();
    assert_eq!(full, mesh.positions);
}

#[test]
fn metres_scaling_matches_a_scaled_neutral() {
    let (mesh, bs) = ict();
    let m = bs.to_metres();
    assert_eq!(m.metres_per_unit(), 1.0);
    let jaw = bs.index_of("jawOpen").unwrap();
    let d_cm = bs.shapes()[jaw].delta(964);
    let d_m = m.shapes()[jaw].delta(964);
    assert!((d_m * 100.0 - d_cm).length() < 1e-5);
    let still = (0..mesh.vertex_count() as u32)
        .find(|v| bs.shapes()[jaw].indices.binary_search(v).is_err())
        .unwrap();
    assert_eq!(bs.shapes()[jaw].delta(still), Vec3::ZERO);
}
