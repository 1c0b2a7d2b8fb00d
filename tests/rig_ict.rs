//! The ICT rig against the ICT blendshapes: stable points stay put, lip and lid tags follow the
//! openings, and each feature point moves in the expressions that should move it.

use std::path::Path;

use facebridge::rig::{Blendshapes, Rig, Tags};

fn load() -> (Rig, Blendshapes) {
    let root = Path::new(env!("CARGO_MANIFEST_DIR"));
    let rig = Rig::load(&root.join("configs/rigs/ict.toml")).unwrap();
    let bs = Blendshapes::load(&root.join("assets/ict_facekit/expressions.fbbs"))
        .unwrap()
        .to_metres();
    (rig, bs)
}

#[test]
fn stable_points_barely_move_in_any_expression() {
    let (rig, bs) = load();
    for s in bs.shapes() {
        for &i in &rig.stable {
            let fp = &rig.feature_points[i];
            let d = s.delta(fp.vertex).length();
            println!("{:<14} {:<11} {:.2} mm", s.name, fp.name, d * 1000.0);
            assert!(d < 0.002, "{} moves {} by {} m", s.name, fp.name, d);
        }
    }
}

#[test]
fn expressions_move_the_points_they_should() {
    let (rig, bs) = load();
    let moved = |shape: &str, fp: &str| {
        let s = &bs.shapes()[bs.index_of(shape).unwrap()];
        s.delta(rig.feature_points[rig.fp_index(fp).unwrap()].vertex)
            .length()
    };
    for (shape, fp, at_least) in [
        ("jawOpen", "Chin", 0.025),
        ("jawOpen", "LowerLipC", 0.02),
        ("eyeBlink_L", "UpperLidL", 0.005),
        ("eyeBlink_R", "UpperLidR", 0.005),
        ("browInnerUp_L", "BrowInnerL", 0.003),
        ("browDown_L", "BrowMidL", 0.002),
        ("mouthSmile_L", "MouthCornerL", 0.008),
        ("mouthSmile_R", "MouthCornerR", 0.008),
        ("mouthPucker", "UpperLipC", 0.003),
    ] {
        let d = moved(shape, fp);
        assert!(d >= at_least, "{shape} moves {fp} only {d} m");
    }
    // Left shapes leave the right side alone.
    assert!(moved("eyeBlink_L", "UpperLidR") < 1e-4);
    assert!(moved("jawOpen", "UpperLipC") < moved("jawOpen", "LowerLipC") / 4.0);
}

#[test]
fn no_mesh_edge_joins_opposite_lip_or_lid_tags() {
    let (rig, _) = load();
    // Eye corners (Multi-PIE lm 36, 39, 42, 45) and the mouth corner feature points.
    let mut corners = vec![1507usize, 1528, 3742, 3721];
    for name in ["MouthCornerL", "MouthCornerR"] {
        corners.push(rig.feature_points[rig.fp_index(name).unwrap()].vertex as usize);
    }
    let mut joins = 0;
    for t in &rig.mesh.triangles {
        for k in 0..3 {
            let (a, b) = (t[k] as usize, t[(k + 1) % 3] as usize);
            if !(rig.in_mask[a] && rig.in_mask[b]) {
                continue;
            }
            let (ta, tb) = (rig.vertex_tags[a], rig.vertex_tags[b]);
            for (x, y) in [
                (Tags::UPPER_LIP, Tags::LOWER_LIP),
                (Tags::UPPER_LID, Tags::LOWER_LID),
            ] {
                if (ta.contains(x) && tb.contains(y)) || (ta.contains(y) && tb.contains(x)) {
                    // Upper and lower cells may only meet where the lids or lips themselves
                    // meet: at the eye corners and the mouth corners.
                    let near_corner = corners
                        .iter()
                        .any(|&c| rig.mesh.positions[a].distance(rig.mesh.positions[c]) < 0.004);
                    if !near_corner {
                        println!("edge {a}-{b} joins {x:?} and {y:?} away from the corners");
                        joins += 1;
                    }
                }
            }
        }
    }
    assert_eq!(
        joins, 0,
        "mask edges between opposite lip/lid tags across an opening"
    );
    // Every feature point carries the tags its vertex got (where its tag is a lip/lid one).
    for fp in &rig.feature_points {
        let v = rig.vertex_tags[fp.vertex as usize];
        for t in [
            Tags::UPPER_LIP,
            Tags::LOWER_LIP,
            Tags::UPPER_LID,
            Tags::LOWER_LID,
        ] {
            if fp.tags.contains(t) {
                assert!(v.contains(t), "{} vertex lacks its tag", fp.name);
            }
        }
        assert!(
            !fp.tags.conflicts(v),
            "{} conflicts with its own vertex",
            fp.name
        );
    }
}
