//! The lower jaw's parts outside the mask (ICT's lower teeth, gums and tongue) turn with the jaw
//! through the bridge's solver, against the ICT truth; the other shipped avatars have none.

use std::path::{Path, PathBuf};

use facebridge::bridge::{BridgeSolver, Followers, SolverOptions};
use facebridge::pipeline::{Marker, MarkerFrame, SolvedFrame, Solver};
use facebridge::rig::{Blendshapes, Rig};
use glam::Vec3;

fn root() -> PathBuf {
    Path::new(env!("CARGO_MANIFEST_DIR")).to_path_buf()
}

fn rig(name: &str) -> Rig {
    Rig::load(&root().join(format!("configs/rigs/{name}.toml"))).unwrap()
}

fn frame_of(points: &[Vec3]) -> MarkerFrame {
    let mut f = MarkerFrame::default();
    for (i, p) in points.iter().enumerate() {
        f.push(Marker {
            slot: i as u16,
            position: p.to_array(),
            valid: true,
        })
        .unwrap();
    }
    f
}

/// Mean and largest distance (mm) over `vertices` between the solver's whole mesh and the truth,
/// for the ICT performer making `weights` (ICT onto itself).
fn jaw_error(
    solver: &mut BridgeSolver,
    ict: &Rig,
    shapes: &Blendshapes,
    weights: &[(&str, f32)],
    vertices: &[u32],
) -> (f64, f64) {
    let mut w = vec![0.0; shapes.len()];
    for (s, x) in weights {
        w[shapes.index_of(s).unwrap()] = *x;
    }
    let truth = shapes.blended_mesh(&w, &ict.mesh).unwrap();
    let points: Vec<Vec3> = ict
        .fp_vertices()
        .iter()
        .map(|&v| truth.positions[v as usize])
        .collect();
    let mut out = SolvedFrame::new(solver.layout());
    solver.reset();
    solver.solve_into(&frame_of(&points), &mut out).unwrap();
    let mut mesh = solver.avatar_neutral_mesh().to_vec();
    for (&v, &p) in solver.mask().iter().zip(&out.vertices) {
        mesh[v as usize] = p;
    }
    let e: Vec<f64> = vertices
        .iter()
        .map(|&v| f64::from(mesh[v as usize].distance(truth.positions[v as usize])) * 1e3)
        .collect();
    (
        e.iter().sum::<f64>() / e.len() as f64,
        e.iter().copied().fold(0.0, f64::max),
    )
}

#[test]
fn icts_lower_teeth_gums_and_tongue_turn_with_the_jaw() {
    let ict = rig("ict");
    let shapes = Blendshapes::load(&root().join("assets/ict_facekit/expressions.fbbs"))
        .unwrap()
        .to_metres();
    let jaw = ict.jaw.as_ref().expect("ict.toml has a [jaw]");
    // What the truth moves outside the mask at jaw-open, beside the mouth socket (14062 on: gums,
    // tongue, teeth, eyes) is exactly the jaw's parts; the upper teeth stay.
    let mut w = vec![0.0; shapes.len()];
    w[shapes.index_of("jawOpen").unwrap()] = 1.0;
    let open = shapes.blended_mesh(&w, &ict.mesh).unwrap();
    let moved: Vec<u32> = (14062..ict.mesh.positions.len() as u32)
        .filter(|&v| open.positions[v as usize].distance(ict.mesh.positions[v as usize]) > 1e-3)
        .collect();
    assert_eq!(moved, jaw.vertices);
    assert!(!jaw.vertices.contains(&17039) && jaw.vertices.contains(&19247));

    let mut solver = BridgeSolver::new(&ict, &ict, SolverOptions::default()).unwrap();
    assert!(solver.jaw().is_some());
    assert_eq!(solver.mask().len(), ict.mask.len() + jaw.vertices.len());
    let parts = &jaw.vertices;
    let lower_teeth: Vec<u32> = (19247..=21450).collect();
    let mut still = SolverOptions::default();
    still.followers.jaw = false;
    let mut without = BridgeSolver::new(&ict, &ict, still).unwrap();
    assert_eq!(without.mask(), ict.mask.as_slice());

    let jaw_open = [("jawOpen", 1.0)];
    let (teeth, teeth_max) = jaw_error(&mut solver, &ict, &shapes, &jaw_open, &lower_teeth);
    let (teeth_still, _) = jaw_error(&mut without, &ict, &shapes, &jaw_open, &lower_teeth);
    let (all, _) = jaw_error(&mut solver, &ict, &shapes, &jaw_open, parts);
    let (all_still, _) = jaw_error(&mut without, &ict, &shapes, &jaw_open, parts);
    println!("jawOpen lower teeth {teeth:.2} mm (max {teeth_max:.2}; still {teeth_still:.2}), all parts {all:.2} (still {all_still:.2})");
    assert!(teeth_still > 25.0, "{teeth_still}");
    assert!(teeth < 1.0 && teeth_max < 2.0, "{teeth} {teeth_max}");
    assert!(all < 1.0, "{all}");
    // Half open: the truth blends linearly (a chord), the jaw turns (an arc): within 3 mm.
    let (half, _) = jaw_error(&mut solver, &ict, &shapes, &[("jawOpen", 0.5)], parts);
    let (half_still, _) = jaw_error(&mut without, &ict, &shapes, &[("jawOpen", 0.5)], parts);
    println!("half jaw {half:.2} mm (still {half_still:.2})");
    assert!(half < 3.0 && half < 0.2 * half_still, "{half} {half_still}");
    let mix = [
        ("jawOpen", 1.0),
        ("mouthSmile_L", 1.0),
        ("mouthSmile_R", 1.0),
    ];
    let (smile, _) = jaw_error(&mut solver, &ict, &shapes, &mix, parts);
    println!("jaw + smile {smile:.2} mm");
    assert!(smile < 3.0, "{smile}");
    // Shapes that do not open the jaw leave its parts (nearly) still, as in the truth.
    for s in ["mouthSmile_L", "mouthPucker", "eyeBlink_L", "browDown_L"] {
        let (e, m) = jaw_error(&mut solver, &ict, &shapes, &[(s, 1.0)], parts);
        println!("{s}: {e:.2} mm (max {m:.2})");
        assert!(e < 1.5 && m < 2.5, "{s}: {e} {m}");
    }
}

#[test]
fn avatars_without_jaw_parts_deform_their_mask_only() {
    let ict = rig("ict");
    for name in ["mediapipe", "lee_perry_smith"] {
        let avatar = rig(name);
        assert!(avatar.jaw.is_none(), "{name}");
        let solver = BridgeSolver::new(&ict, &avatar, SolverOptions::default()).unwrap();
        assert!(solver.jaw().is_none());
        assert_eq!(solver.mask(), avatar.mask.as_slice(), "{name}");
    }
    assert_eq!(SolverOptions::default().followers, Followers::DEFAULT);
}

/// ICT's `[jaw] socket` (0 in the shipped rig): the mouth socket behind the lower lip turns with
/// the jaw in part (`deform::parts::socket_shares`). At 6 cm its error at jaw-open falls from
/// 11.08 to 4.44 mm and the lip rims tear less from it (largest strain 27.3 → 9.7, the truth
/// 1.18), and the open mouth reads as the truth's (docs/img/parts-ict-mouth-socket.png); but
/// where the shares of the upper and lower rims meet at the mouth corners it folds triangles
/// (342 over the score's frames, 106 at smile_open), so it is not shipped on. These bounds stop
/// a regression of the trial.
#[test]
fn a_socket_that_turns_with_the_jaw_in_part() {
    use facebridge::deform::metrics::{self, FrameCheck};
    use facebridge::deform::ClusterOptions;
    let mut ict = rig("ict");
    assert_eq!(ict.jaw.as_ref().unwrap().socket, 0.0);
    ict.jaw.as_mut().unwrap().socket = 0.06;
    let shapes = Blendshapes::load(&root().join("assets/ict_facekit/expressions.fbbs"))
        .unwrap()
        .to_metres();
    let ex = facebridge::score::standard_expressions(&shapes);
    let w: Vec<Vec<f32>> = ex.iter().map(|e| e.weights.clone()).collect();
    let d = metrics::drive_extended(
        &ict,
        &shapes,
        &w,
        &ict,
        ClusterOptions::default(),
        Followers::DEFAULT,
    )
    .unwrap();
    let socket: Vec<u32> = d
        .weights
        .mask()
        .iter()
        .copied()
        .filter(|v| (11248..=13293).contains(v))
        .collect();
    assert!(socket.len() > 1000, "{}", socket.len());
    let check = FrameCheck::new(&ict.mesh, &d.weights);
    let jaw = ex.iter().position(|e| e.name == "jawOpen").unwrap();
    let mut folds = 0;
    for (i, e) in ex.iter().enumerate() {
        let mut truth = vec![Vec3::ZERO; ict.mesh.positions.len()];
        shapes
            .blend_into(&e.weights, &ict.mesh.positions, &mut truth)
            .unwrap();
        let g = check.frame(&ict.mesh.positions, &d.frames[i], Some(&truth));
        folds += g.flips - g.flips_at_mask_border;
        if i == jaw {
            let err = |m: &[Vec3]| {
                (11248..=13293usize)
                    .map(|v| f64::from(m[v].distance(truth[v])))
                    .sum::<f64>()
                    / 2046.0
            };
            let (turned, still) = (err(&d.frames[i]), err(&ict.mesh.positions));
            eprintln!(
                "socket at jawOpen: {:.2} mm, still {:.2} mm",
                turned * 1e3,
                still * 1e3
            );
            assert!(turned < 0.5 * still, "{turned} vs {still}");
        }
    }
    eprintln!("{folds} folded triangles over the score's frames");
    assert!(folds <= 350, "{folds}");
}
