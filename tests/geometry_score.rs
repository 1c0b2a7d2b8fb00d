//! Ground truth on ICT-FaceKit: the shipped rig and its expression blendshapes.

use std::path::Path;

use facebridge::deform::{ClusterOptions, ClusterVariant, Falloff, Lbs};
use facebridge::retarget::RbfOptions;
use facebridge::rig::{Blendshapes, Rig, Tags};
use facebridge::score::{
    cluster_rig, default_method, score_rig, standard_expressions, Method, ScoreRig,
};
use glam::Vec3;

fn ict() -> (Rig, Blendshapes) {
    let root = Path::new(env!("CARGO_MANIFEST_DIR"));
    let rig = Rig::load(&root.join("configs/rigs/ict.toml")).unwrap();
    let shapes = Blendshapes::load(&root.join("assets/ict_facekit/expressions.fbbs"))
        .unwrap()
        .to_metres();
    (rig, shapes)
}

fn method(variant: ClusterVariant, radius_scale: f32, rbf: RbfOptions, stabilize: bool) -> Method {
    Method {
        cluster: ClusterOptions {
            variant,
            k: 4,
            falloff: Falloff::Compact { radius_scale },
        },
        rbf,
        stabilize,
    }
}

#[test]
fn scores_stay_under_the_measured_bounds() {
    let (rig, shapes) = ict();
    let ex = standard_expressions(&shapes);
    assert_eq!(ex.len(), 14);
    let unstabilised = Method {
        stabilize: false,
        ..default_method()
    };
    let paper = method(ClusterVariant::Paper, 1.5, RbfOptions::PAPER, false);
    let report = score_rig(&rig, &shapes, &ex, &[unstabilised, default_method(), paper]).unwrap();

    // Identity retarget: zero displacement at the neutral pose, both forms (to rounding).
    assert!(
        report.neutral_displacement[0] < 1e-9,
        "{:?}",
        report.neutral_displacement
    );
    assert!(
        report.neutral_displacement[1] < 1e-9,
        "{:?}",
        report.neutral_displacement
    );

    let nothing = report.do_nothing;
    assert!(
        nothing.mean > 1e-3,
        "the expressions must move the face: {nothing:?}"
    );

    // Regression gate: measured 0.486 / 0.334 of doing nothing (docs/quality.md), ~10 % slack.
    let d = report.find(&unstabilised).unwrap();
    assert!(d.vertex.mean / nothing.mean < 0.54, "{:?}", d.vertex);
    assert!(d.vertex.p95 / nothing.p95 < 0.37, "{:?}", d.vertex);
    // With the affine term the identity is exact at every feature point, moved or not.
    assert!(d.feature_points.max < 1e-6, "{:?}", d.feature_points);

    // The paper's plain multiquadric misplaces moved feature points (measured 12.7 mm max).
    let p = report.find(&paper).unwrap();
    assert!(p.feature_points.max > 5e-3, "{:?}", p.feature_points);

    // Head stabilisation on the rig's stable points costs a little (their brows move the
    // forehead): measured 0.556 of doing nothing, fp max 0.93 mm.
    let s = report.find(&default_method()).unwrap();
    assert!(s.vertex.mean / nothing.mean < 0.62, "{:?}", s.vertex);
    assert!(s.feature_points.max < 1.5e-3, "{:?}", s.feature_points);
}

#[test]
fn geodesic_regions_keep_the_lower_lip_still_under_the_upper_lip_markers() {
    let (rig, shapes) = ict();
    let fpv = rig.fp_vertices();
    let srig = ScoreRig {
        mesh: &rig.mesh,
        shapes: &shapes,
        fp_vertices: &fpv,
        stable: &rig.stable,
        mask: &rig.mask,
        vertex_tags: &rig.vertex_tags,
        fp_tags: &rig.fp_tags,
    };
    let upper: Vec<usize> = ["UpperLipC", "UpperLipL", "UpperLipR"]
        .iter()
        .map(|n| rig.fp_index(n).unwrap())
        .collect();
    let lower_lip: Vec<usize> = (0..rig.mesh.vertex_count())
        .filter(|&v| rig.vertex_tags[v].contains(Tags::LOWER_LIP))
        .collect();
    assert!(lower_lip.len() > 50);
    let mut d = vec![Vec3::ZERO; rig.fp_count()];
    for &i in &upper {
        d[i] = Vec3::new(0.0, 0.006, 0.002);
    }
    let lower_motion = |opts: ClusterOptions| {
        let w = cluster_rig(&srig, opts).unwrap();
        let lbs = Lbs::new(&rig.mesh.positions, &w).unwrap();
        let mut out = vec![Vec3::ZERO; rig.mesh.vertex_count()];
        lbs.deform_into(&d, &mut out).unwrap();
        let upper_moved = upper
            .iter()
            .map(|&i| (out[fpv[i] as usize] - rig.mesh.positions[fpv[i] as usize]).length())
            .fold(f32::INFINITY, f32::min);
        assert!(upper_moved > 5e-3, "the upper lip must follow its markers");
        lower_lip
            .iter()
            .map(|&v| (out[v] - rig.mesh.positions[v]).length())
            .fold(0.0, f32::max)
    };
    assert_eq!(lower_motion(ClusterOptions::default()), 0.0);
    // The paper's Euclidean nearest-k clusters (Σw = 1) glue the lips.
    let euclid = lower_motion(ClusterOptions {
        variant: ClusterVariant::Paper,
        k: 4,
        falloff: Falloff::Partition,
    });
    assert!(euclid > 1e-3, "Euclidean clusters glue the lips: {euclid}");
    // Under the paper's partition of unity too, geodesic + regions keep the lower lip still.
    let regions_partition = lower_motion(ClusterOptions {
        variant: ClusterVariant::GeodesicRegions,
        k: 4,
        falloff: Falloff::Partition,
    });
    assert_eq!(regions_partition, 0.0);
}
