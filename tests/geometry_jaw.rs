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
    // The mask, the jaw's parts, the mouth socket's 2046 vertices (11248-13293), the upper
    // lashes' 2 x 342 (deform::lid_turns) and 582 of the eye sockets (deform::with_eye_sockets).
    assert_eq!(
        solver.mask().len(),
        ict.mask.len() + jaw.vertices.len() + 2046 + 684 + 582
    );
    let parts = &jaw.vertices;
    let lower_teeth: Vec<u32> = (19247..=21450).collect();
    let mut still = SolverOptions::default();
    still.followers.jaw = false;
    still.followers.lid_turn = false;
    still.followers.eye_sockets = 0.0;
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

/// MediaPipe and Lee Perry-Smith have no `[jaw]`: nothing turns, and what moves beside the mask
/// is the cuts their `[sockets]` let follow the rims (MediaPipe: every vertex outside its mask,
/// the inner lip contour and the two eye contours; Lee Perry-Smith: its mouth pocket and lid
/// lines; no virtual feature point).
#[test]
fn avatars_without_jaw_parts_turn_nothing() {
    let ict = rig("ict");
    for name in ["mediapipe", "lee_perry_smith"] {
        let avatar = rig(name);
        assert!(avatar.jaw.is_none(), "{name}");
        let solver = BridgeSolver::new(&ict, &avatar, SolverOptions::default()).unwrap();
        assert!(solver.jaw().is_none());
        assert!(avatar
            .mask
            .iter()
            .all(|v| solver.mask().binary_search(v).is_ok()));
        if name == "mediapipe" {
            assert_eq!(solver.mask(), (0..468).collect::<Vec<u32>>().as_slice());
        } else {
            // Lee Perry-Smith: its lip crease and the bag behind its lips (857 vertices) and its
            // two closed lid lines (222 and 183), filled harmonically (`with_harmonic_fill`).
            let added: Vec<u32> = solver
                .mask()
                .iter()
                .copied()
                .filter(|&v| !avatar.in_mask[v as usize])
                .collect();
            assert_eq!(added.len(), 857 + 222 + 183, "{name}");
        }
        let still = SolverOptions {
            followers: Followers {
                socket: false,
                ..Followers::DEFAULT
            },
            ..SolverOptions::default()
        };
        let solver = BridgeSolver::new(&ict, &avatar, still).unwrap();
        assert_eq!(solver.mask(), avatar.mask.as_slice(), "{name}");
    }
    assert_eq!(SolverOptions::default().followers, Followers::DEFAULT);
}

/// ICT's mouth socket (`[jaw] socket = 4` cm, `deform::parts::socket`; on by default) follows the
/// lip rims and, deeper, its lower half turns with the jaw: over the score's frames and a jaw +
/// smile mix it folds no triangle (the old share of the jaw's turn, `[jaw] socket` 6 cm in
/// session 6, folded 342 at the mouth corners), its error at jaw-open falls from 11.08 mm (still)
/// to 6.79, and the lip rims no longer tear from it (largest strain of a rim edge at jaw-open
/// 27.3 still, 1.27 following; the truth 1.18). `[solver] socket = false` leaves it still.
#[test]
fn the_mouth_socket_follows_the_rims_and_the_jaw() {
    use facebridge::deform::metrics::{self, FrameCheck};
    use facebridge::deform::ClusterOptions;
    let ict = rig("ict");
    assert!((ict.jaw.as_ref().unwrap().socket - 0.04).abs() < 1e-6);
    let shapes = Blendshapes::load(&root().join("assets/ict_facekit/expressions.fbbs"))
        .unwrap()
        .to_metres();
    let mut ex = facebridge::score::standard_expressions(&shapes);
    let mut mix = vec![0.0; shapes.len()];
    for s in ["jawOpen", "mouthSmile_L", "mouthSmile_R"] {
        mix[shapes.index_of(s).unwrap()] = 1.0;
    }
    ex.push(facebridge::score::Expression {
        name: "jaw_smile".into(),
        weights: mix,
    });
    let w: Vec<Vec<f32>> = ex.iter().map(|e| e.weights.clone()).collect();
    let drive = |followers| {
        metrics::drive_extended(
            &ict,
            &shapes,
            &w,
            &ict,
            ClusterOptions::default(),
            followers,
        )
        .unwrap()
    };
    let on = drive(Followers::DEFAULT);
    let off = drive(Followers {
        socket: false,
        ..Followers::DEFAULT
    });
    let socket = 11248..=13293u32;
    let added = on.weights.mask().len() - off.weights.mask().len();
    assert_eq!(added, 2046, "every socket vertex moves");
    assert!(
        on.weights
            .mask()
            .iter()
            .filter(|v| socket.contains(v))
            .count()
            == 2046
    );
    // The rig mask's mouth rim: its edges into the socket.
    let plain = metrics::drive(&ict, &shapes, &w[..1], &ict, ClusterOptions::default()).unwrap();
    let rim: Vec<[u32; 2]> = metrics::BorderEdges::new(&ict.mesh, &plain.weights)
        .mask
        .into_iter()
        .filter(|e| e.iter().any(|v| socket.contains(v)))
        .collect();
    assert!(rim.len() > 100, "{}", rim.len());
    let (check_on, check_off) = (
        FrameCheck::new(&ict.mesh, &on.weights),
        FrameCheck::new(&ict.mesh, &off.weights),
    );
    let rest = &ict.mesh.positions;
    let mut folds_off = 0;
    for (i, e) in ex.iter().enumerate() {
        let mut truth = vec![Vec3::ZERO; rest.len()];
        shapes.blend_into(&e.weights, rest, &mut truth).unwrap();
        let g = check_on.frame(rest, &on.frames[i], Some(&truth));
        folds_off += check_off.frame(rest, &off.frames[i], Some(&truth)).flips;
        let strain = |m: &[Vec3]| metrics::max_strain(&rim, rest, m);
        let (t, s, still) = (
            strain(&truth),
            strain(&on.frames[i]),
            strain(&off.frames[i]),
        );
        let err = |m: &[Vec3]| {
            socket
                .clone()
                .map(|v| f64::from(m[v as usize].distance(truth[v as usize])))
                .sum::<f64>()
                / 2046.0
                * 1e3
        };
        let (followed, left) = (err(&on.frames[i]), err(rest));
        eprintln!(
            "{:14} folds {} | rim strain {s:.3} (truth {t:.3}, still {still:.3}) | socket error {followed:.2} mm (still {left:.2})",
            e.name, g.flips
        );
        // Not one folded triangle, the rim's own included (it folded against the still socket).
        assert_eq!(g.flips, 0, "{}: {g:?}", e.name);
        // The rim's edges within the truth's strain + 0.26 (measured: +0.25 at smirk + brow
        // and the smiles, where the lip corners differ from the truth's; +0.09 at jaw-open,
        // +0.101 with the shrinkage of small displacements, docs/method.md §2).
        assert!(s <= t + 0.26, "{}: rim strain {s} vs truth {t}", e.name);
        if e.name == "jawOpen" {
            assert!(s <= t + 0.11, "{s} vs {t}");
            assert!(still > 20.0, "{still}");
            assert!(followed < 0.65 * left, "{followed} vs {left}");
        }
        if e.name.contains("mouth") || e.name.contains("jaw") || e.name.contains("smile") {
            assert!(followed <= left + 0.05, "{}: {followed} vs {left}", e.name);
        }
    }
    // Still, the socket folds the rim's triangles against the moving lips.
    assert!(folds_off > 100, "{folds_off}");
}
