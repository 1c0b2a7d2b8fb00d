//! Every shipped rig loads, with 33 consistently named feature points inside its mask.

use std::path::{Path, PathBuf};

use facebridge::rig::{Rig, Tags};

fn rig_path(name: &str) -> PathBuf {
    Path::new(env!("CARGO_MANIFEST_DIR"))
        .join("configs/rigs")
        .join(name)
}

const RIGS: [&str; 1] = ["ict.toml"];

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
    assert_eq!(rig.stable.len(), 6);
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
    for (name, t) in Tags::NAMED {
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
