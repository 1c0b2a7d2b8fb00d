//! Every shipped rig loads, with 33 consistently named feature points inside its mask.

use std::path::{Path, PathBuf};

use std::cmp::Reverse;
use std::collections::BinaryHeap;

use facebridge::rig::{Rig, Tags};

fn rig_path(name: &str) -> PathBuf {
    Path::new(env!("CARGO_MANIFEST_DIR"))
        .join("configs/rigs")
        .join(name)
}

const RIGS: [&str; 3] = ["ict.toml", "mediapipe.toml", "lee_perry_smith.toml"];

fn load(name: &str) -> Rig {
    Rig::load(&rig_path(name)).unwrap_or_else(|e| panic!("{e}"))
}

#[test]
fn ict_loads_in_metres_y_up() {
    let rig = load("ict.toml");
    assert_eq!(rig.name, "ict");
    assert_eq!(rig.mesh.vertex_count(), 26719);
    assert_eq!(rig.metres_per_unit, 0.01);
    // Nose tip vertex 4841 at (0, 0.09, 13.09) cm.
    let tip = rig.mesh.positions[4841];
    assert!(
        (tip.z - 0.130882).abs() < 1e-6 && tip.x.abs() < 1e-9,
        "{tip}"
    );
    assert_eq!(rig.mask.len(), 9409);
    assert_eq!(rig.stable.len(), 8);
    for (i, fp) in rig.feature_points.iter().enumerate() {
        println!(
            "{:<13} v{:<6} {:?} tags {:#x} stable {}",
            fp.name, fp.vertex, fp.position, fp.tags.0, fp.stable
        );
        assert_eq!(
            rig.fp_for_label(format!("Face_{}", fp.name).as_bytes()),
            Some(i)
        );
    }
    let count = |t: Tags| rig.vertex_tags.iter().filter(|x| x.contains(t)).count();
    // `chin` marks a feature point only (its reach, docs/method.md §3), no vertex region.
    for (name, t) in Tags::NAMED.into_iter().filter(|&(_, t)| t != Tags::CHIN) {
        println!("{name}: {} vertices", count(t));
        assert!(count(t) > 0, "{name}");
    }
}

#[test]
fn every_rig_has_33_consistent_feature_points_inside_its_mask() {
    let reference = load("ict.toml");
    for name in RIGS {
        let rig = load(name);
        assert_eq!(rig.fp_count(), 33, "{name}");
        assert_eq!(rig.fp_names(), reference.fp_names(), "{name}");
        assert_eq!(rig.fp_tags, reference.fp_tags, "{name}");
        assert_eq!(rig.stable, reference.stable, "{name}");
        assert!(
            rig.mask.windows(2).all(|w| w[0] < w[1]),
            "{name}: mask sorted"
        );
        for fp in &rig.feature_points {
            assert!(
                rig.in_mask[fp.vertex as usize],
                "{name}: {} outside mask",
                fp.name
            );
            assert_eq!(rig.mesh.positions[fp.vertex as usize], fp.position);
        }
        for s in [
            "ForeheadC",
            "ForeheadL",
            "ForeheadR",
            "TempleL",
            "TempleR",
            "NoseBridge",
        ] {
            let i = rig.fp_index(s).unwrap();
            assert!(rig.stable.contains(&i), "{name}: {s} stable");
        }
        // Left points on +X, right on -X, midline near 0.
        for fp in &rig.feature_points {
            if fp.tags.contains(Tags::LEFT) {
                assert!(fp.position.x > 0.0, "{name}: {} left", fp.name);
            } else if fp.tags.contains(Tags::RIGHT) {
                assert!(fp.position.x < 0.0, "{name}: {} right", fp.name);
            }
        }
        assert_eq!(rig.label_to_fp.len(), 33, "{name}");
    }
}

/// Edge-path distance over the mask from vertex `a` to every vertex.
fn mask_distances(rig: &Rig, a: u32) -> Vec<f32> {
    let n = rig.mesh.vertex_count();
    let mut adj: Vec<Vec<u32>> = vec![Vec::new(); n];
    for t in &rig.mesh.triangles {
        for k in 0..3 {
            let (x, y) = (t[k], t[(k + 1) % 3]);
            if x != y && rig.in_mask[x as usize] && rig.in_mask[y as usize] {
                adj[x as usize].push(y);
                adj[y as usize].push(x);
            }
        }
    }
    let mut dist = vec![f32::INFINITY; n];
    let mut heap = BinaryHeap::new();
    dist[a as usize] = 0.0;
    heap.push(Reverse((0u64, a)));
    while let Some(Reverse((d, v))) = heap.pop() {
        let d = f32::from_bits(d as u32);
        if d > dist[v as usize] {
            continue;
        }
        for &w in &adj[v as usize] {
            let nd = d + rig.mesh.positions[v as usize].distance(rig.mesh.positions[w as usize]);
            if nd < dist[w as usize] {
                dist[w as usize] = nd;
                // Non-negative f32 bit patterns order like the values.
                heap.push(Reverse((u64::from(nd.to_bits()), w)));
            }
        }
    }
    dist
}

#[test]
fn mask_geodesics_go_around_the_mouth_and_the_eyes() {
    for name in RIGS {
        let rig = load(name);
        for (a, b) in [
            ("UpperLipC", "LowerLipC"),
            ("UpperLidL", "LowerLidL"),
            ("UpperLidR", "LowerLidR"),
        ] {
            let va = rig.feature_points[rig.fp_index(a).unwrap()].vertex;
            let vb = rig.feature_points[rig.fp_index(b).unwrap()].vertex;
            let geo = mask_distances(&rig, va)[vb as usize];
            let straight =
                rig.mesh.positions[va as usize].distance(rig.mesh.positions[vb as usize]);
            println!(
                "{name}: {a}-{b} straight {:.1} mm, over the mask {:.1} mm",
                straight * 1e3,
                geo * 1e3
            );
            assert!(geo.is_finite(), "{name}: {b} unreachable from {a}");
            assert!(
                geo > 1.8 * straight,
                "{name}: {a}-{b} geodesic cuts across the opening"
            );
        }
        // The whole mask is one connected surface (seams stitched).
        let d = mask_distances(&rig, rig.feature_points[0].vertex);
        let unreachable = rig
            .mask
            .iter()
            .filter(|&&v| !d[v as usize].is_finite())
            .count();
        println!(
            "{name}: {unreachable} of {} mask vertices unreachable",
            rig.mask.len()
        );
        assert!(
            unreachable * 100 < rig.mask.len(),
            "{name}: mask falls apart"
        );
    }
}

#[test]
fn lip_and_lid_tags_are_on_every_rig() {
    for name in RIGS {
        let rig = load(name);
        for (tag_name, t) in Tags::NAMED.into_iter().filter(|&(_, t)| t != Tags::CHIN) {
            let n = rig.vertex_tags.iter().filter(|x| x.contains(t)).count();
            println!("{name}: {tag_name} {n}");
            assert!(n > 0, "{name}: no {tag_name} vertex");
        }
        for fp in &rig.feature_points {
            assert!(
                !fp.tags.conflicts(rig.vertex_tags[fp.vertex as usize]),
                "{name}: {} conflicts with its own vertex",
                fp.name
            );
        }
    }
}
