//! The bridge solver on the shipped ICT rig: identity retargeting reproduces the actor, rigid head
//! motion is removed and reported, gaps hold or are filled from the neighbours with a decaying
//! confidence and ease back to neutral once lost, and set-up errors name both rig files.

use std::path::{Path, PathBuf};

use facebridge::bridge::{BridgeSolver, SetupError, SolveError, SolverOptions};
use facebridge::pipeline::{Marker, MarkerFrame, SolvedFrame, Solver};
use facebridge::retarget::{GapOptions, RbfOptions};
use facebridge::rig::{Blendshapes, Rig};
use glam::{Quat, Vec3};

fn root() -> PathBuf {
    Path::new(env!("CARGO_MANIFEST_DIR")).to_path_buf()
}

fn ict() -> Rig {
    Rig::load(&root().join("configs/rigs/ict.toml")).unwrap()
}

fn frame_of(points: &[Vec3], skip: &[usize]) -> MarkerFrame {
    let mut f = MarkerFrame::default();
    for (i, p) in points.iter().enumerate() {
        f.push(Marker {
            slot: i as u16,
            position: p.to_array(),
            valid: !skip.contains(&i),
        })
        .unwrap();
    }
    f
}

fn close(a: Vec3, b: Vec3, tol: f32) -> bool {
    (a - b).length() <= tol
}

#[test]
fn rigid_motion_of_the_neutral_face_gives_the_neutral_avatar() {
    let rig = ict();
    let mut solver = BridgeSolver::new(&rig, &rig, SolverOptions::default()).unwrap();
    let mut out = SolvedFrame::new(solver.layout());
    let rot = Quat::from_euler(glam::EulerRot::YXZ, 0.3, -0.1, 0.05);
    let t = Vec3::new(0.2, 1.6, -0.4);
    let moved: Vec<Vec3> = rig.fp_positions().iter().map(|&p| rot * p + t).collect();
    solver.solve_into(&frame_of(&moved, &[]), &mut out).unwrap();
    assert!(out.head.valid);
    assert!(
        close(out.head.translation, t, 1e-5),
        "{}",
        out.head.translation
    );
    assert!(out.head.rotation.angle_between(rot) < 1e-5);
    for (p, q) in out.points.iter().zip(rig.fp_positions()) {
        assert!(close(*p, q, 2e-5), "{p} vs {q}");
    }
    let neutral = solver.avatar_neutral_mesh();
    for (v, &id) in out.vertices.iter().zip(solver.mask()) {
        assert!(close(*v, neutral[id as usize], 2e-5));
    }
    // The mask, the jaw's parts (ICT's lower teeth, gums and tongue), the mouth socket's 2046
    // vertices, the upper lashes' 2 x 342 and the eye sockets' 582 (20 mm of them), at rest too.
    let jaw = rig.jaw.as_ref().unwrap().vertices.len();
    assert_eq!(out.vertices.len(), rig.mask.len() + jaw + 2046 + 684 + 582);
}

#[test]
fn an_expression_is_reproduced_and_occluded_points_hold() {
    let rig = ict();
    let bs = Blendshapes::load(&root().join("assets/ict_facekit/expressions.fbbs"))
        .unwrap()
        .to_metres();
    let mut w = vec![0.0; bs.len()];
    w[bs.index_of("jawOpen").unwrap()] = 1.0;
    let mut expr = vec![Vec3::ZERO; rig.fp_count()];
    bs.sample_into(&w, &rig.fp_vertices(), &rig.mesh.positions, &mut expr)
        .unwrap();
    let chin = rig.fp_index("Chin").unwrap();
    assert!(expr[chin].y < rig.feature_points[chin].position.y - 0.005);

    // Without the shrinkage of small displacements (docs/method.md §2), which damps a motion
    // by up to half a millimetre: this test is about the identity and the held points.
    let hold = SolverOptions {
        gaps: GapOptions::HOLD_FOREVER,
        rbf: RbfOptions {
            shrink: 0.0,
            ..RbfOptions::default()
        },
        ..SolverOptions::default()
    };
    let mut solver = BridgeSolver::new(&rig, &rig, hold).unwrap();
    let counters = solver.counters();
    let mut out = SolvedFrame::new(solver.layout());
    solver.solve_into(&frame_of(&expr, &[]), &mut out).unwrap();
    // Affine RBF of a face onto itself is the identity; the stable points barely move in a jaw
    // opening, so the stabilised points are the expression's within a fraction of a millimetre.
    for (p, q) in out.points.iter().zip(&expr) {
        assert!(close(*p, *q, 5e-4), "{p} vs {q}");
    }
    // A feature point's own vertex follows it: with the default smoothing of the weights
    // (docs/method.md §3) by most of its motion, along it (without smoothing exactly: w = 1).
    let j = solver
        .mask()
        .iter()
        .position(|&v| v == rig.feature_points[chin].vertex)
        .unwrap();
    let rest = rig.feature_points[chin].position;
    let (dv, dp) = (out.vertices[j] - rest, out.points[chin] - rest);
    let along = dv.dot(dp) / dp.length_squared();
    eprintln!("chin vertex: {along:.3} of the chin's motion along it");
    assert!((0.7..=1.0001).contains(&along), "{along}");
    assert!(
        (dv - dp * along).length() < 0.1 * dp.length(),
        "{dv} vs {dp}"
    );
    let opened = out.points[chin];

    // Chin occluded on the next, neutral frame: it holds its last (open) value.
    solver
        .solve_into(&frame_of(&rig.fp_positions(), &[chin]), &mut out)
        .unwrap();
    assert!(close(out.points[chin], opened, 1e-6));
    assert_eq!(
        counters
            .held_points
            .load(std::sync::atomic::Ordering::Relaxed),
        1
    );
}

/// The jaw opens over frames while the chin is occluded: holding leaves the chin closed, filling
/// follows its neighbours down; the confidence decays, and past the limit the chin is lost and
/// eases back to neutral.
#[test]
fn an_occluded_chin_follows_the_opening_jaw_and_is_lost_later() {
    let rig = ict();
    let bs = Blendshapes::load(&root().join("assets/ict_facekit/expressions.fbbs"))
        .unwrap()
        .to_metres();
    let jaw = bs.index_of("jawOpen").unwrap();
    let chin = rig.fp_index("Chin").unwrap();
    let expr = |w: f32| {
        let mut weights = vec![0.0; bs.len()];
        weights[jaw] = w;
        let mut p = vec![Vec3::ZERO; rig.fp_count()];
        bs.sample_into(&weights, &rig.fp_vertices(), &rig.mesh.positions, &mut p)
            .unwrap();
        p
    };
    let at = |points: &[Vec3], n: u32, skip: &[usize]| {
        let mut f = frame_of(points, skip);
        f.frame = n;
        f.source_time.timestamp_s = f64::from(n) / 100.0;
        f
    };
    let run = |gaps: GapOptions| {
        let opts = SolverOptions {
            gaps,
            ..SolverOptions::default()
        };
        let mut solver = BridgeSolver::new(&rig, &rig, opts).unwrap();
        let mut out = SolvedFrame::new(solver.layout());
        solver
            .solve_into(&at(&expr(0.0), 0, &[]), &mut out)
            .unwrap();
        assert!(out.confidence.iter().all(|&c| c == 1.0));
        // 20 frames at 100 Hz: the jaw opens fully while the chin is not seen.
        let mut conf = Vec::new();
        for n in 1..=20 {
            let w = n as f32 / 20.0;
            solver
                .solve_into(&at(&expr(w), n, &[chin]), &mut out)
                .unwrap();
            conf.push(out.confidence[chin]);
        }
        (solver, out, conf)
    };
    let open = expr(1.0)[chin];
    let closed = rig.feature_points[chin].position;
    assert!((open - closed).length() > 0.01);
    let (_, held, _) = run(GapOptions::HOLD_FOREVER);
    assert!((held.points[chin] - closed).length() < 5e-4);
    let (mut solver, filled, conf) = run(GapOptions::DEFAULT);
    let err = (filled.points[chin] - open).length();
    assert!(
        err < 0.3 * (open - closed).length(),
        "filled chin {err} m from the truth"
    );
    // Confidence decays with the occlusion (0.2 s of the 0.5 s limit) and stays positive.
    assert!(conf.windows(2).all(|w| w[1] < w[0]), "{conf:?}");
    assert!(conf[19] > 0.0 && conf[19] < 0.7, "{conf:?}");
    assert_eq!(
        filled.confidence[rig.fp_index("ForeheadC").unwrap_or(0)],
        1.0
    );
    // Keep it occluded past the limit: lost (confidence 0), then eased back to neutral.
    let mut out = filled.clone();
    for n in 21..=90 {
        solver
            .solve_into(&at(&expr(1.0), n, &[chin]), &mut out)
            .unwrap();
    }
    assert_eq!(out.confidence[chin], 0.0);
    assert!(
        (out.points[chin] - closed).length() < 1e-4,
        "{}",
        out.points[chin]
    );
    assert!(
        solver
            .counters()
            .lost_points
            .load(std::sync::atomic::Ordering::Relaxed)
            > 0
    );
}

#[test]
fn never_seen_points_start_neutral_and_no_pose_fails() {
    let rig = ict();
    let mut solver = BridgeSolver::new(&rig, &rig, SolverOptions::default()).unwrap();
    let mut out = SolvedFrame::new(solver.layout());
    let all: Vec<usize> = (0..rig.fp_count()).collect();
    assert_eq!(
        solver.solve_into(&frame_of(&rig.fp_positions(), &all), &mut out),
        Err(SolveError::NoHeadPose { visible_stable: 0 })
    );
    let chin = rig.fp_index("Chin").unwrap();
    let t = Vec3::new(0.0, 1.5, 0.0);
    let moved: Vec<Vec3> = rig.fp_positions().iter().map(|&p| p + t).collect();
    solver
        .solve_into(&frame_of(&moved, &[chin]), &mut out)
        .unwrap();
    assert!(close(
        out.points[chin],
        rig.feature_points[chin].position,
        1e-5
    ));
    // Pose held (too few stable points) after one was fitted: solved, flagged invalid.
    let stable = rig.stable.clone();
    solver
        .solve_into(&frame_of(&moved, &stable), &mut out)
        .unwrap();
    assert!(!out.head.valid);
    assert!(close(out.head.translation, t, 1e-5));
}

#[test]
fn different_feature_point_names_name_both_files() {
    let rig = ict();
    let dir = tempfile::tempdir().unwrap();
    let text = std::fs::read_to_string(root().join("configs/rigs/ict.toml"))
        .unwrap()
        .replace(
            "mesh = \"../../assets/ict_facekit/generic_neutral_mesh.obj\"",
            &format!(
                "mesh = {:?}",
                root().join("assets/ict_facekit/generic_neutral_mesh.obj")
            ),
        )
        .replace("\"Chin\"", "\"Chinny\"");
    let other = dir.path().join("other.toml");
    std::fs::write(&other, text).unwrap();
    let avatar = Rig::load(&other).unwrap();
    let e = BridgeSolver::new(&rig, &avatar, SolverOptions::default()).unwrap_err();
    assert!(matches!(e, SetupError::FeaturePointNames { .. }));
    let msg = e.to_string();
    assert!(
        msg.contains("ict.toml") && msg.contains("other.toml"),
        "{msg}"
    );
    assert!(msg.contains("missing on the avatar: Chin"), "{msg}");
    assert!(msg.contains("missing on the actor: Chinny"), "{msg}");
}

/// Without the LBS (`set_deform(false)`: a bridge whose outputs are points only) the solve gives
/// the same feature points and head pose and leaves the vertices untouched; the bridge turns it
/// off exactly when no output reads the vertices. Without the deformer at all
/// (`BridgeSolver::points_only`: no clustering, when no output reads vertices or weights) the
/// points, confidences and head pose are the same bits too.
#[test]
fn points_only_outputs_skip_the_lbs_and_keep_the_points() {
    let rig = ict();
    let mut full = BridgeSolver::new(&rig, &rig, SolverOptions::default()).unwrap();
    let mut lean = BridgeSolver::new(&rig, &rig, SolverOptions::default()).unwrap();
    assert!(full.deforms());
    lean.set_deform(false);
    assert!(!lean.deforms());
    let (mut a, mut b) = (
        SolvedFrame::new(full.layout()),
        SolvedFrame::new(lean.layout()),
    );
    b.vertices.fill(Vec3::splat(7.0));
    let rot = Quat::from_rotation_y(0.2);
    let t = Vec3::new(0.0, 1.6, 0.1);
    // An expression: the neutral face with the feature points moved a few millimetres.
    let moved: Vec<Vec3> = rig
        .fp_positions()
        .iter()
        .enumerate()
        .map(|(i, &p)| rot * (p + Vec3::new(0.0, 0.001 * (i % 5) as f32, 0.0)) + t)
        .collect();
    full.solve_into(&frame_of(&moved, &[]), &mut a).unwrap();
    lean.solve_into(&frame_of(&moved, &[]), &mut b).unwrap();
    // No deformer at all (no clustering): no mask, no vertices, the same points.
    let actor = facebridge::rig::ActorRig::from_rig(&rig);
    let mut bare = BridgeSolver::points_only(&actor, &rig, SolverOptions::default()).unwrap();
    bare.set_deform(true);
    assert!(!bare.deforms(), "nothing to deform");
    assert!(bare.mask().is_empty() && bare.moving_offsets().is_empty());
    assert!(bare.jaw().is_none());
    assert_eq!(bare.layout().vertices, 0);
    assert_eq!(bare.fp_names(), full.fp_names());
    assert_eq!(bare.avatar_neutral_mesh(), full.avatar_neutral_mesh());
    let mut c = SolvedFrame::new(bare.layout());
    bare.solve_into(&frame_of(&moved, &[]), &mut c).unwrap();
    assert_eq!(a.points, c.points);
    assert_eq!(a.confidence, c.confidence);
    assert_eq!(
        (a.head.translation, a.head.rotation, a.head.valid),
        (c.head.translation, c.head.rotation, c.head.valid)
    );
    assert_eq!(a.points, b.points);
    assert_eq!(a.confidence, b.confidence);
    assert_eq!(
        (a.head.translation, a.head.rotation),
        (b.head.translation, b.head.rotation)
    );
    assert!(b.vertices.iter().all(|&v| v == Vec3::splat(7.0)));
    let neutral = full.avatar_neutral_mesh();
    let moved_vertices = a
        .vertices
        .iter()
        .zip(full.mask())
        .filter(|(v, &id)| !close(**v, neutral[id as usize], 1e-5))
        .count();
    assert!(
        moved_vertices > 100,
        "the full solve deforms: {moved_vertices}"
    );

    use facebridge::bridge::config::parse_osc;
    use facebridge::bridge::{FileOutput, RawConfig};
    let mut c = RawConfig::default().validate().unwrap();
    c.osc = vec![parse_osc("127.0.0.1:9000=points").unwrap()];
    assert!(!c.needs_vertices(), "points mode: the renderer skins");
    c.osc.push(parse_osc("127.0.0.1:9001=fp").unwrap());
    c.files = vec![FileOutput::Jsonl("f.jsonl".into())];
    assert!(!c.needs_vertices(), "fp and JSON lines carry no vertices");
    assert!(
        !c.needs_deformer(),
        "nor weights: points_only, no clustering"
    );
    let mut m = c.clone();
    m.osc.push(parse_osc("127.0.0.1:9002=mesh").unwrap());
    assert!(m.needs_vertices(), "mesh");
    let mut m16 = c.clone();
    m16.osc.push(parse_osc("127.0.0.1:9002=mesh16").unwrap());
    assert!(
        !m16.needs_vertices(),
        "mesh16 blends its offsets from the feature points"
    );
    assert!(m16.needs_deformer(), "mesh16 blends with the weights");
    assert!(m.needs_deformer());
    let mut o = c.clone();
    o.files.push(FileOutput::Obj("objs".into()));
    assert!(o.needs_vertices(), "OBJ files");
    assert!(o.needs_deformer());
    c.always_deform = true;
    assert!(c.needs_vertices(), "preview's capture");
    assert!(c.needs_deformer());
}
