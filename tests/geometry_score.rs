//! Ground truth on ICT-FaceKit: the shipped rig and its expression blendshapes.

use std::path::Path;

use facebridge::deform::{ClusterOptions, ClusterVariant, Falloff, Lbs, RegionReach};
use facebridge::retarget::{HeadPose, RbfOptions, StabilizeOptions, Stabilizer};
use facebridge::rig::{Blendshapes, Rig, Tags};
use facebridge::score::metrics::{FaceRegions, LipLidFrame, LipLidStats};
use facebridge::score::takes::{
    generalisation, product_calibration, reference_method, ActorNeutral, GeneralisationOptions,
    TakeKind, TakeSize,
};
use facebridge::score::{
    cluster_rig, default_method, score, score_rig, standard_expressions, Method, ScoreRig,
};
use glam::{Quat, Vec3};

fn ict() -> (Rig, Blendshapes) {
    let root = Path::new(env!("CARGO_MANIFEST_DIR"));
    let rig = Rig::load(&root.join("configs/rigs/ict.toml")).unwrap();
    let shapes = Blendshapes::load(&root.join("assets/ict_facekit/expressions.fbbs"))
        .unwrap()
        .to_metres();
    (rig, shapes)
}

fn method(variant: ClusterVariant, radius_scale: f32, rbf: RbfOptions) -> Method {
    Method {
        cluster: ClusterOptions {
            variant,
            k: 4,
            falloff: Falloff::Compact { radius_scale },
            reach: RegionReach::UNIFORM,
            shepard_power: 2.0,
            smoothing: 0.0,
            first_order: 0.0,
            stable_share: 1.0,
        },
        rbf,
        stabilize: None,
    }
}

#[test]
fn scores_stay_under_the_measured_bounds() {
    let (rig, shapes) = ict();
    let ex = standard_expressions(&shapes);
    assert_eq!(ex.len(), 14);
    let unstabilised = Method {
        stabilize: None,
        ..default_method()
    };
    let paper = method(ClusterVariant::Paper, 1.5, RbfOptions::PAPER);
    let report = score_rig(&rig, &shapes, &ex, &[unstabilised, default_method(), paper]).unwrap();

    // Identity retarget: zero displacement at the neutral pose, both forms (to rounding).
    // The paper form's weights carry the whole map, so the f32 per-frame kernel (rbf.rs) leaves
    // ~3e-8 m; with the affine term they carry only the non-affine rest: exact to rounding.
    assert!(
        report.neutral_displacement[0] < 1e-7,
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

    // Robust head stabilisation on the rig's 8 stable points costs a little: measured 0.515 of
    // doing nothing (0.486 without), fp max 1.0 mm, every expression at most 0.78 — the brow
    // shapes included, which the plain least-squares fit on the old 6 points pushed to 1.67.
    let s = report.find(&default_method()).unwrap();
    assert!(s.vertex.mean / nothing.mean < 0.55, "{:?}", s.vertex);
    assert!(s.feature_points.max < 1.5e-3, "{:?}", s.feature_points);
    for (e, (v, b)) in report.expressions.iter().zip(
        s.per_expression_mean
            .iter()
            .zip(&report.do_nothing_per_expression),
    ) {
        assert!(v / b < 0.86, "{e}: {:.3} of doing nothing", v / b);
    }
}

/// The names of the stable set the rigs shipped before the robust fit, and alternatives.
const OLD_STABLE: [&str; 6] = [
    "ForeheadC",
    "ForeheadL",
    "ForeheadR",
    "TempleL",
    "TempleR",
    "NoseBridge",
];

#[test]
fn shipped_stable_set_and_fit_beat_the_alternatives() {
    let (rig, shapes) = ict();
    let ex = standard_expressions(&shapes);
    let fpv = rig.fp_vertices();
    let idx =
        |names: &[&str]| -> Vec<usize> { names.iter().map(|n| rig.fp_index(n).unwrap()).collect() };
    let run = |stable: &[usize], stabilize: StabilizeOptions| {
        let srig = ScoreRig {
            mesh: &rig.mesh,
            shapes: &shapes,
            fp_vertices: &fpv,
            stable,
            mask: &rig.mask,
            vertex_tags: &rig.vertex_tags,
            fp_tags: &rig.fp_tags,
        };
        let m = Method {
            stabilize: Some(stabilize),
            ..default_method()
        };
        let r = score(&srig, &ex, &[m]).unwrap();
        let worst = r.methods[0]
            .per_expression_mean
            .iter()
            .zip(&r.do_nothing_per_expression)
            .map(|(v, b)| v / b)
            .fold(0.0, f64::max);
        (r.methods[0].vertex.mean / r.do_nothing.mean, worst)
    };
    let robust = StabilizeOptions::default();
    let shipped = run(&rig.stable, robust);
    println!("shipped: {shipped:?}");
    let alternatives = [
        (
            "old 6, least squares",
            idx(&OLD_STABLE),
            StabilizeOptions::LEAST_SQUARES,
        ),
        ("old 6, robust", idx(&OLD_STABLE), robust),
        (
            "temples + bridge",
            idx(&["TempleL", "TempleR", "NoseBridge"]),
            robust,
        ),
        (
            "forehead C + temples + bridge",
            idx(&["ForeheadC", "TempleL", "TempleR", "NoseBridge"]),
            robust,
        ),
        (
            "shipped 8, least squares",
            rig.stable.clone(),
            StabilizeOptions::LEAST_SQUARES,
        ),
    ];
    for (name, set, fit) in alternatives {
        let alt = run(&set, fit);
        println!("{name}: {alt:?}");
        assert!(
            shipped.0 < alt.0,
            "{name} beats the shipped set: {alt:?} vs {shipped:?}"
        );
        // Equal when the worst expression is one the fit does not change (with the
        // shrinkage of small displacements both fits' residue there vanishes).
        assert!(
            shipped.1 <= alt.1,
            "{name} has a better worst expression: {alt:?}"
        );
    }
    // Measured on the old set with least squares: mean 0.550, worst (browDown) 1.67.
    assert!(
        shipped.1 < 1.0,
        "an expression is worse than doing nothing: {shipped:?}"
    );
}

/// ICT expressions on a moving head: the recovered pose stays close to the true one even when
/// the expression moves the forehead (brow shapes) — the case the robust fit is for.
#[test]
fn pose_under_brow_expressions_and_head_motion_stays_close() {
    let (rig, shapes) = ict();
    let ex = standard_expressions(&shapes);
    let fpv = rig.fp_vertices();
    let s0: Vec<Vec3> = fpv
        .iter()
        .map(|&v| rig.mesh.positions[v as usize])
        .collect();
    let mask: Vec<Vec3> = rig
        .mask
        .iter()
        .map(|&v| rig.mesh.positions[v as usize])
        .collect();
    let mut blended = vec![Vec3::ZERO; rig.mesh.vertex_count()];
    let head = HeadPose {
        rotation: Quat::from_euler(glam::EulerRot::YXZ, 0.35, -0.2, 0.1),
        translation: Vec3::new(0.12, 1.55, -0.3),
    };
    let mut out = vec![Vec3::ZERO; s0.len()];
    // (rotation error in degrees, largest mask-vertex displacement from the pose error in m)
    let mut pose_error = |opts: StabilizeOptions, name: &str| {
        let e = ex.iter().find(|e| e.name == name).unwrap();
        shapes
            .blend_into(&e.weights, &rig.mesh.positions, &mut blended)
            .unwrap();
        let moved: Vec<Vec3> = fpv
            .iter()
            .map(|&v| head.apply(blended[v as usize]))
            .collect();
        let mut st = Stabilizer::with_options(&s0, &rig.stable, opts).unwrap();
        st.stabilize_into(&moved, &mut out).unwrap();
        let pose = st.pose();
        let mask_err = mask
            .iter()
            .map(|v| pose.apply(*v).distance(head.apply(*v)))
            .fold(0.0f32, f32::max);
        (
            pose.rotation.angle_between(head.rotation).to_degrees(),
            mask_err,
        )
    };
    // The neutral face on a moving head: exact.
    let (rot, mask_err) = pose_error(StabilizeOptions::default(), "blink_both");
    assert!(rot < 0.01 && mask_err < 1e-4, "{rot} deg, {mask_err} m");
    for name in ["browDown_L", "browInnerUp_L", "surprise", "frown_pucker"] {
        let robust = pose_error(StabilizeOptions::default(), name);
        let ls = pose_error(StabilizeOptions::LEAST_SQUARES, name);
        println!("{name}: robust {robust:?}, least squares {ls:?}");
        // Bounds from the measurement (worst over all 14 expressions: 0.57 deg, 1.8 mm).
        assert!(robust.0 < 0.7, "{name}: rotation off by {} deg", robust.0);
        assert!(
            robust.1 < 2.2e-3,
            "{name}: a mask vertex off by {} m",
            robust.1
        );
    }
    let (_, brow_robust) = pose_error(StabilizeOptions::default(), "browDown_L");
    let (_, brow_ls) = pose_error(StabilizeOptions::LEAST_SQUARES, "browDown_L");
    assert!(brow_robust < brow_ls, "{brow_robust} vs {brow_ls}");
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
        reach: RegionReach::UNIFORM,
        shepard_power: 2.0,
        smoothing: 0.0,
        first_order: 0.0,
        stable_share: 1.0,
    });
    assert!(euclid > 1e-3, "Euclidean clusters glue the lips: {euclid}");
    // Under the paper's partition of unity too, geodesic + regions keep the lower lip still.
    let regions_partition = lower_motion(ClusterOptions {
        variant: ClusterVariant::GeodesicRegions,
        k: 4,
        falloff: Falloff::Partition,
        reach: RegionReach::UNIFORM,
        shepard_power: 2.0,
        smoothing: 0.0,
        first_order: 0.0,
        stable_share: 1.0,
    });
    assert_eq!(regions_partition, 0.0);
}

/// The lip rims and eyelids the lip-gap / glued / blink metrics look at are found on ICT, and
/// the truth behaves: lips together at the neutral, apart at jawOpen, lids moving in a blink.
#[test]
fn lip_and_lid_regions_measure_the_truth() {
    let (rig, shapes) = ict();
    let regions = FaceRegions::find(&rig.mesh, &rig.mask, &rig.vertex_tags);
    println!(
        "rims {} + {}, lids {}",
        regions.upper_rim.len(),
        regions.lower_rim.len(),
        regions.lids.len()
    );
    assert!(regions.upper_rim.len() >= 10 && regions.lower_rim.len() >= 10);
    assert!(regions.lids.len() > 50);
    let mask_of = |name: &str| -> Vec<Vec3> {
        let mut w = vec![0.0; shapes.len()];
        if let Some(i) = shapes.index_of(name) {
            w[i] = 1.0;
        }
        let mut out = vec![Vec3::ZERO; rig.mesh.vertex_count()];
        shapes
            .blend_into(&w, &rig.mesh.positions, &mut out)
            .unwrap();
        rig.mask.iter().map(|&v| out[v as usize]).collect()
    };
    let neutral = mask_of("none");
    // ICT's neutral inner rims are about 11 mm apart (the lips meet in front of them).
    let shut = regions.lip_gap(&neutral).unwrap();
    assert!((5e-3..0.02).contains(&shut), "{shut}");
    assert_eq!(regions.lip_opening(&neutral), Some(0.0));
    let open = regions.lip_opening(&mask_of("jawOpen")).unwrap();
    let smile = regions.lip_opening(&mask_of("mouthSmile_L")).unwrap();
    let brow = regions.lip_opening(&mask_of("browDown_L")).unwrap();
    println!("lip gap: neutral {shut} m; opening at jawOpen {open} m, smile {smile}, brow {brow}");
    assert!(open > 0.02, "{open}");
    assert!(brow.abs() < 1e-3, "{brow}");
    // The lips touch at the neutral (their clearance well under the 2 mm of "glued") along a
    // contact line in front of the inner rims, and part at jawOpen.
    assert!(regions.contact.len() >= 20, "{}", regions.contact.len());
    let touch = regions.clearance(&neutral).unwrap();
    let apart = regions.clearance(&mask_of("jawOpen")).unwrap();
    println!("clearance: neutral {touch} m, jawOpen {apart} m");
    assert!(touch < 1.5e-3, "{touch}");
    assert!(apart > 0.02, "{apart}");
    assert!(regions.front_opening(&mask_of("jawOpen")).unwrap() > 0.02);
    let blink = mask_of("eyeBlink_L");
    let f = LipLidFrame::measure(&regions, &neutral, &blink, &neutral);
    assert!(f.blink() && !f.jaw_open(), "{f:?}");
    // Not moving is exactly the do-nothing error: ratio 1.
    let s = LipLidStats::of(&[f]);
    assert!((s.blink_ratio - 1.0).abs() < 1e-12, "{s:?}");
    // Doing nothing at jawOpen glues the lips.
    let jaw = mask_of("jawOpen");
    let g = LipLidFrame::measure(&regions, &neutral, &jaw, &neutral);
    assert!(g.jaw_open() && g.glued(), "{g:?}");
}

/// The generalisation score on small takes: leave-one-shape-out, mixes, random combinations,
/// head motion + noise, the warped performer; the reference row; lips and blinks; the goals.
#[test]
fn generalisation_table_on_small_takes() {
    let (rig, shapes) = ict();
    let mut opts = GeneralisationOptions::standard(TakeSize::Small);
    // A few candidates (the CLI chooses among the whole grid): dev-profile clustering is slow.
    opts.candidates = vec![
        default_method(),
        reference_method(),
        Method {
            stabilize: Some(StabilizeOptions::default()),
            ..method(ClusterVariant::Geodesic, 1.5, RbfOptions::AFFINE)
        },
    ];
    let calibrate = product_calibration(&rig);
    let g = generalisation(&rig, &shapes, &opts, Some(&calibrate)).unwrap();
    let table = g.to_markdown();
    println!("{table}");
    // The reference is a row of its own on every take, at exactly 1× itself.
    let kinds = [
        TakeKind::Shapes,
        TakeKind::Mixes,
        TakeKind::Random,
        TakeKind::HeadNoise,
        TakeKind::Warped,
        TakeKind::Performance,
    ];
    for kind in kinds {
        let refs: Vec<_> = g.row(kind, "reference").collect();
        assert!(!refs.is_empty(), "{kind}: no reference row");
        for r in refs {
            assert!((r.vs_reference - 1.0).abs() < 1e-12, "{r:?}");
            assert!(r.stats.mean_ratio > 0.1, "{r:?}");
            if kind != TakeKind::Warped {
                assert!(r.stats.mean_ratio < 1.0, "{r:?}");
            }
        }
        assert!(g.row(kind, "default").count() > 0, "{kind}");
    }
    // Leave-one-shape-out covers every shape, and its row is judged.
    assert_eq!(g.left_out.len(), shapes.len());
    let loso: Vec<_> = g
        .row(TakeKind::Shapes, "chosen without the shape (left out)")
        .collect();
    assert_eq!(loso.len(), 1);
    assert!(loso[0].judged);
    assert_eq!(loso[0].stats.frames, shapes.len());
    // Lips: jawOpen and the random mixes open the mouth; blinks are seen.
    let d = g.row(TakeKind::Shapes, "default").next().unwrap();
    assert!(d.stats.lips_lids.jaw_open >= 1, "{:?}", d.stats.lips_lids);
    assert!(d.stats.lips_lids.blinks >= 2, "{:?}", d.stats.lips_lids);
    assert!(d.stats.lips_lids.gap_error.is_finite());
    // The reference is the reading of issue 10's words nearest its figures: one radius, 1.5×
    // the mean marker spacing (0.479 of doing nothing on the full shapes take, the issue 0.46),
    // lips never glued. The session-4 reading (each point's own spacing) scored 0.63 there and
    // its lips part by half the truth's opening or less: its lip supports stop short of the
    // lower lip's inner surface (it glued every jaw-open frame before the geodesics took the
    // unfolded diagonals, session 12).
    let r = g.row(TakeKind::Shapes, "reference").next().unwrap();
    println!("reference on the shapes: {:.3}", r.stats.mean_ratio);
    assert!(r.stats.mean_ratio < 0.55, "{r:?}");
    assert_eq!(r.stats.lips_lids.glued, 0, "{:?}", r.stats.lips_lids);
    let old = g
        .row(
            TakeKind::Shapes,
            "reference, per-point radius (session-4 reading)",
        )
        .next()
        .unwrap();
    assert!(old.stats.mean_ratio > r.stats.mean_ratio + 0.05, "{old:?}");
    assert!(
        old.stats.lips_lids.gap_error > 4.0 * r.stats.lips_lids.gap_error,
        "{old:?} vs {r:?}"
    );
    // On the simulator's own performance the default's lips part whenever the truth's do.
    let perf = g.row(TakeKind::Performance, "default").next().unwrap();
    assert!(
        perf.stats.lips_lids.jaw_open >= 2,
        "{:?}",
        perf.stats.lips_lids
    );
    assert_eq!(perf.stats.lips_lids.glued, 0, "{:?}", perf.stats.lips_lids);
    // The warped performer with the rig as its actor (no calibration) is what a new user met:
    // worse than the same method on the rig's own face by a wide margin.
    let warped_rig = g
        .rows
        .iter()
        .find(|r| {
            r.kind == TakeKind::Warped && r.setting == "default" && r.take.contains("rig as actor")
        })
        .unwrap();
    let own = g.row(TakeKind::HeadNoise, "default").next().unwrap();
    println!(
        "warped, rig as actor: {:?}; own face: {:?}",
        warped_rig.stats.mean_ratio, own.stats.mean_ratio
    );
    assert!(warped_rig.stats.mean_ratio > 1.5 * own.stats.mean_ratio);
    // Calibrated from its own neutral (the product's calibrate::fit), the warped performer is
    // scored, judged, and far better than with the rig as its actor.
    let warped_cal = g
        .rows
        .iter()
        .find(|r| {
            r.kind == TakeKind::Warped && r.setting == "default" && r.take.contains("calibrated")
        })
        .expect("the calibrated warped take is scored");
    println!("warped, calibrated: {:?}", warped_cal.stats.mean_ratio);
    assert!(warped_cal.judged);
    assert!(warped_cal.stats.mean_ratio < 0.5 * warped_rig.stats.mean_ratio);
    // Issue 10's goals hold on every judged row (shapes left out, the calibrated warped
    // performer): mean ≤ 0.75× the reference, no glued jaw-open frame, blinks ≤ 0.8× not
    // moving. On these small takes the default is at 0.71× on both; without the shrinkage of
    // small displacements (docs/method.md §2; main at 6ea2bb4) the warped row was 0.74× here
    // and the left-out one 0.73×: this guards the goals, it does not tell the two apart.
    let judged: Vec<_> = g.judged().collect();
    assert_eq!(judged.len(), 2, "{judged:?}");
    for r in judged {
        assert!(r.meets_goals(), "{} / {}: {r:?}", r.take, r.setting);
    }
    assert!(table.contains("| reference |"));
    // Without a calibration function the calibrated take says so instead of guessing.
    opts.extra.clear();
    opts.candidates = vec![default_method(), reference_method()];
    let g = generalisation(&rig, &shapes, &opts, None).unwrap();
    assert!(g
        .takes
        .iter()
        .any(|t| t.take.actor == ActorNeutral::Calibrated && t.skipped.is_some()));
    assert!(g.to_markdown().contains("not scored"));
}

/// Weights built outside `cluster` (experiments: the readings of the reference in
/// docs/quality.md) are scored by the same live path as the methods themselves.
#[test]
fn a_take_scored_with_given_weights_matches_the_method() {
    use facebridge::score::takes::{standard_takes, Scorer};
    let (rig, shapes) = ict();
    let take = standard_takes(&rig, &shapes, TakeSize::Small)
        .unwrap()
        .into_iter()
        .find(|t| t.kind == TakeKind::Shapes)
        .unwrap();
    let m = default_method();
    let mut scorer = Scorer::new(&rig, &shapes).unwrap();
    let by_method = scorer.score_take(&take, &[m], None).unwrap();
    let lbs = scorer.lbs(m.cluster).unwrap().clone();
    let (nothing, given) = scorer.score_take_with(&take, &[(m, &lbs)], None).unwrap();
    assert_eq!(nothing, by_method.nothing);
    assert_eq!(given[0], by_method.frames(&m).unwrap());
    // A calibrated take needs the calibration function.
    let warped = standard_takes(&rig, &shapes, TakeSize::Small)
        .unwrap()
        .into_iter()
        .find(|t| t.actor == ActorNeutral::Calibrated)
        .unwrap();
    assert!(scorer.score_take_with(&warped, &[(m, &lbs)], None).is_err());
}
