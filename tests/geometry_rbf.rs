//! RBF space transform and the composite retargeter on a face-like set of 33 feature points.

use facebridge::retarget::{
    HeadPose, PoseStatus, Rbf, RbfError, RbfOptions, RetargetOutput, Retargeter,
};
use glam::{DVec3, Quat, Vec3};

/// 33 points scattered over a half ellipsoid about the size of a face (metres).
fn face_points() -> Vec<Vec3> {
    (0..33)
        .map(|i| {
            let t = i as f32 / 33.0;
            let a = t * std::f32::consts::PI * 7.3;
            let e = (t * 2.0 - 1.0) * 1.2;
            Vec3::new(
                0.07 * a.cos() * e.cos(),
                0.1 * e.sin(),
                0.05 * a.sin().abs() * e.cos(),
            )
        })
        .collect()
}

fn avatar_points() -> Vec<Vec3> {
    face_points()
        .iter()
        .map(|p| {
            Vec3::new(
                p.x * 1.3 + 0.01 * p.y.sin(),
                p.y * 0.9 + 0.2,
                p.z + 4.0 * p.x * p.x,
            )
        })
        .collect()
}

#[test]
fn interpolates_exactly_at_the_centres_in_both_forms() {
    let (s, t) = (face_points(), avatar_points());
    for opts in [RbfOptions::PAPER, RbfOptions::AFFINE] {
        let rbf = Rbf::fit(&s, &t, opts).unwrap();
        let mut out = vec![Vec3::ZERO; s.len()];
        rbf.map_into(&s, &mut out).unwrap();
        for (a, b) in out.iter().zip(&t) {
            assert!(a.distance(*b) < 2e-6, "{opts:?}: {a} vs {b}");
        }
    }
}

#[test]
fn identity_retarget_gives_zero_displacement_at_neutral() {
    let s = face_points();
    for opts in [RbfOptions::PAPER, RbfOptions::AFFINE] {
        let rbf = Rbf::fit(&s, &s, opts).unwrap();
        let mut d = vec![Vec3::ONE; s.len()];
        rbf.displacements_into(&s, &s, &mut d).unwrap();
        assert!(d.iter().all(|d| d.length() < 1e-6), "{opts:?}: {d:?}");
    }
}

#[test]
fn affine_term_reproduces_a_similarity_everywhere_and_the_paper_form_does_not() {
    let s = face_points();
    let rot = Quat::from_euler(glam::EulerRot::XYZ, 0.3, -0.5, 0.1);
    let sim = |p: Vec3| rot * p * 1.7 + Vec3::new(0.3, -1.0, 2.0);
    let t: Vec<Vec3> = s.iter().map(|&p| sim(p)).collect();
    let affine = Rbf::fit(&s, &t, RbfOptions::AFFINE).unwrap();
    let paper = Rbf::fit(&s, &t, RbfOptions::PAPER).unwrap();
    let probes: Vec<Vec3> = (0..50)
        .map(|i| {
            let f = i as f32;
            Vec3::new(
                (f * 0.37).sin() * 0.09,
                (f * 0.91).cos() * 0.12,
                (f * 0.13).sin() * 0.06,
            )
        })
        .collect();
    let mut out = vec![Vec3::ZERO; probes.len()];
    affine.map_into(&probes, &mut out).unwrap();
    let mut worst_paper = 0.0f32;
    for (p, o) in probes.iter().zip(&out) {
        assert!(o.distance(sim(*p)) < 1e-5, "{p}: {o} vs {}", sim(*p));
        worst_paper = worst_paper.max(paper.eval(p.as_dvec3()).as_vec3().distance(sim(*p)));
    }
    // The plain multiquadric cannot carry an affine map between its centres.
    assert!(worst_paper > 1e-4, "paper form error {worst_paper}");
}

#[test]
fn duplicate_centres_are_a_set_up_error_naming_them() {
    let mut s = face_points();
    s[20] = s[4];
    let t = avatar_points();
    for opts in [RbfOptions::PAPER, RbfOptions::AFFINE] {
        assert_eq!(
            Rbf::fit(&s, &t, opts).unwrap_err(),
            RbfError::DuplicateCentres { a: 4, b: 20 }
        );
    }
}

#[test]
fn f64_input_is_accepted() {
    let s: Vec<DVec3> = face_points().iter().map(|p| p.as_dvec3()).collect();
    let rbf = Rbf::fit(&s, &s, RbfOptions::AFFINE).unwrap();
    assert!(rbf.eval(s[3]).distance(s[3]) < 1e-12);
    assert!(rbf.rcond() > facebridge::retarget::rbf::MIN_RCOND);
}

#[test]
fn retargeter_removes_head_motion_and_reports_the_pose() {
    let s0 = face_points();
    let t0 = avatar_points();
    let stable = [0, 1, 2, 3, 4, 5];
    let mut r = Retargeter::new(&s0, &t0, &stable, RbfOptions::AFFINE).unwrap();
    let mut expr = s0.clone();
    for p in expr.iter_mut().skip(10) {
        p.y -= 0.003;
    }
    let pose = HeadPose {
        rotation: Quat::from_rotation_y(0.6) * Quat::from_rotation_x(0.2),
        translation: Vec3::new(0.5, 1.7, -0.2),
    };
    let moved: Vec<Vec3> = expr.iter().map(|&p| pose.apply(p)).collect();
    let mut a = RetargetOutput::new(s0.len());
    let mut b = RetargetOutput::new(s0.len());
    r.solve_into(&moved, &mut a).unwrap();
    r.solve_into(&expr, &mut b).unwrap();
    assert_eq!(a.pose_status, PoseStatus::Fitted { used: 6 });
    assert!(a.head_pose.rotation.angle_between(pose.rotation) < 1e-5);
    assert!(a.head_pose.translation.distance(pose.translation) < 1e-5);
    for (x, y) in a.displacements.iter().zip(&b.displacements) {
        assert!(x.distance(*y) < 1e-5);
    }
    assert!(b.displacements[20].length() > 1e-3);
}

/// The per-frame f32 kernel against the all-f64 reference ([`Rbf::eval`]), on a non-trivial
/// retarget at capture-volume coordinates (head 1.6 m up), at the centres and between them.
#[test]
fn f32_per_frame_path_stays_within_a_micrometre_of_f64() {
    let offset = Vec3::new(0.3, 1.6, -0.4);
    let s: Vec<Vec3> = face_points().iter().map(|p| *p + offset).collect();
    let t = avatar_points();
    let probes: Vec<Vec3> = s
        .iter()
        .enumerate()
        .flat_map(|(i, p)| {
            let d = Vec3::new(0.003 * (i as f32).sin(), -0.004, 0.002 * (i as f32).cos());
            [*p, *p + d]
        })
        .collect();
    let mut worst = [0.0f64; 2];
    for (slot, opts) in [RbfOptions::AFFINE, RbfOptions::PAPER]
        .into_iter()
        .enumerate()
    {
        let rbf = Rbf::fit(&s, &t, opts).unwrap();
        let mut out = vec![Vec3::ZERO; probes.len()];
        rbf.map_into(&probes, &mut out).unwrap();
        for (p, o) in probes.iter().zip(&out) {
            let reference = rbf.eval(p.as_dvec3());
            worst[slot] = worst[slot].max(o.as_dvec3().distance(reference));
        }
    }
    println!(
        "max |f32 - f64|: affine {:.3e} m, paper {:.3e} m",
        worst[0], worst[1]
    );
    // Output rounding to f32 alone is ~3e-8 m at these magnitudes.
    assert!(worst[0] < 1e-6, "affine: {:e}", worst[0]);
    assert!(worst[1] < 1e-6, "paper: {:e}", worst[1]);
}
