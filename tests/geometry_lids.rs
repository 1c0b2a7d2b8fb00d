//! The lids stop where the avatar's eye closes (`deform::LidStop`, `Followers::lid_stop`, on by
//! default; docs/method.md §3 "Lids that stop at the closed eye"). The ICT performer's blink,
//! retargeted through the RBF, moves MediaPipe's upper-lid point 9.3 mm where its eye is 6.7 mm
//! open between the lid margins: without the stop the upper margin passes the lower one and the
//! triangles that close the eye fold (10 per eye); Lee Perry-Smith's lid folds over its scan's
//! still eye surface (14 at eyeBlink_L). Counted over the triangles round the eyes. With the stop nothing folds at any blink, and on ICT
//! itself (the performer's own eye) the stop is never reached.

use std::path::Path;

use facebridge::bridge::solver::avatar_deformer;
use facebridge::deform::metrics;
use facebridge::deform::{ClusterOptions, Followers};
use facebridge::rig::{Blendshapes, Rig};
use facebridge::score::standard_expressions;

fn root() -> &'static Path {
    Path::new(env!("CARGO_MANIFEST_DIR"))
}

fn rig(name: &str) -> Rig {
    Rig::load(&root().join(format!("configs/rigs/{name}.toml"))).unwrap()
}

/// The ICT rig (the performer) and its expression shapes, in metres.
fn ict_and_shapes() -> (Rig, Blendshapes) {
    let path = root().join("assets/ict_facekit/expressions.fbbs");
    (rig("ict"), Blendshapes::load(&path).unwrap().to_metres())
}

/// The avatar's deformer in its own feature-point order with the default clustering.
fn deformer(avatar: &Rig, followers: Followers) -> facebridge::bridge::solver::AvatarDeformer {
    let order: Vec<usize> = (0..avatar.fp_count()).collect();
    avatar_deformer(avatar, &order, ClusterOptions::default(), followers).unwrap()
}

#[test]
fn no_blink_folds_on_any_avatar_and_ict_never_reaches_its_stop() {
    let (ict, shapes) = ict_and_shapes();
    let mut ex = standard_expressions(&shapes);
    // A held-out mix: half the jaw and a wink.
    let mut w = vec![0.0; shapes.len()];
    w[shapes.index_of("jawOpen").unwrap()] = 0.5;
    w[shapes.index_of("eyeBlink_L").unwrap()] = 1.0;
    ex.push(facebridge::score::Expression {
        name: "half_jaw_blink".into(),
        weights: w,
    });
    let blinks: Vec<usize> = ex
        .iter()
        .enumerate()
        .filter(|(_, e)| {
            e.name.starts_with("eyeBlink") || e.name == "blink_both" || e.name == "half_jaw_blink"
        })
        .map(|(i, _)| i)
        .collect();
    assert_eq!(blinks.len(), 4);
    let w: Vec<Vec<f32>> = ex.iter().map(|e| e.weights.clone()).collect();
    for name in ["mediapipe", "lee_perry_smith", "ict"] {
        let avatar = rig(name);
        let d = deformer(&avatar, Followers::DEFAULT);
        assert_eq!(d.lids.eyes().len(), 2, "{name}: a stop per eye");
        // The triangles round the eyes (within 25 mm of a lid point): Lee Perry-Smith's mouth
        // folds outside its mask at jaw-open (docs/quality.md, session 8), which is not the lids'.
        let lids: Vec<glam::Vec3> = avatar
            .feature_points
            .iter()
            .filter(|f| f.name.contains("Lid"))
            .map(|f| f.position)
            .collect();
        let eyes: Vec<[u32; 3]> = avatar
            .mesh
            .triangles
            .iter()
            .filter(|t| {
                t.iter().any(|&v| {
                    let p = avatar.mesh.positions[v as usize];
                    lids.iter().any(|l| l.distance(p) < 0.025)
                })
            })
            .copied()
            .collect();
        let run = |lid_stop| {
            let f = Followers {
                lid_stop,
                ..Followers::DEFAULT
            };
            let d =
                metrics::drive_extended(&ict, &shapes, &w, &avatar, ClusterOptions::default(), f)
                    .unwrap();
            let folds: Vec<usize> = blinks
                .iter()
                .map(|&i| {
                    metrics::flipped_triangles(&eyes, &avatar.mesh.positions, &d.frames[i]).len()
                })
                .collect();
            (d.frames, folds)
        };
        let (with, folds) = run(true);
        let (without, folds_without) = run(false);
        eprintln!(
            "{name}: closing travel {:?} mm, {} guarded triangles; folds at the blinks {folds:?}, without the stop {folds_without:?}",
            d.lids.eyes().iter().map(|e| e.closing * 1e3).collect::<Vec<_>>(),
            d.lids.guarded()
        );
        if name == "ict" {
            // The performer's own eye: the stop (12 mm) is past its blink (7.5 mm), so nothing
            // changes, bit for bit, in any frame.
            assert_eq!(with, without);
            continue;
        }
        assert!(folds.iter().all(|&f| f == 0), "{name}: {folds:?}");
        // Without the stop: MediaPipe 10 per blinking eye, Lee Perry-Smith 5-11 (its lid lines
        // follow the lids, `[sockets] harmonic`, and the upper lid passes the lower one).
        assert!(
            folds_without.iter().all(|&f| f >= 5),
            "{name}: {folds_without:?}"
        );
        // Elsewhere (no blink) the stop changes nothing.
        for i in (0..ex.len()).filter(|i| !blinks.contains(i) && !ex[*i].name.contains("squint")) {
            let moved = with[i]
                .iter()
                .zip(&without[i])
                .map(|(a, b)| a.distance(*b))
                .fold(0f32, f32::max);
            assert!(moved < 1e-6, "{name} {}: {moved}", ex[i].name);
        }
    }
}

/// The ICT performer's blink (both eyes) with `warp:SEED`'s other proportions: the warped
/// neutral as the actor and the warped closed face's feature points as one marker frame.
fn warped_blink(
    ict: &Rig,
    shapes: &Blendshapes,
    seed: u64,
) -> (facebridge::rig::ActorRig, facebridge::pipeline::MarkerFrame) {
    use facebridge::pipeline::{Marker, MarkerFrame};
    use facebridge::rig::ActorRig;
    use facebridge::sim::performer::Warp;

    let mut blink = vec![0.0; shapes.len()];
    blink[shapes.index_of("eyeBlink_L").unwrap()] = 1.0;
    blink[shapes.index_of("eyeBlink_R").unwrap()] = 1.0;
    let mut closed = vec![glam::Vec3::ZERO; ict.mesh.positions.len()];
    shapes
        .blend_into(&blink, &ict.mesh.positions, &mut closed)
        .unwrap();
    let warp = Warp::new(seed, &ict.fp_positions());
    let mut actor = ActorRig::from_rig(ict);
    for p in &mut actor.feature_points {
        p.position = warp.apply(p.position);
    }
    let mut frame = MarkerFrame::default();
    for (i, &v) in ict.fp_vertices().iter().enumerate() {
        frame
            .push(Marker {
                slot: i as u16,
                position: warp.apply(closed[v as usize]).to_array(),
                valid: true,
            })
            .unwrap();
    }
    (actor, frame)
}

/// Another person's face (the simulator's `warp:SEED` performers: the ICT face with ±15 % other
/// proportions and local bumps, its eye openings other than ICT's), its own neutral as the actor,
/// through the bridge's solver onto MediaPipe and Lee Perry-Smith: the stop is the avatar's, so
/// whatever the performer's lids travel, no blink folds. Points mode
/// (`BridgeSolver::points_only`: the renderer skins `facebridge export`'s glTF with the feature
/// points the bridge sends) stops the lids too: its points are the mesh-mode solver's, bit for
/// bit, and the export's weights skinned with `points − T0` fold nothing (without the stop they
/// do).
#[test]
fn warped_performers_blink_without_folds_through_the_bridge_and_points_mode() {
    use facebridge::bridge::{BridgeSolver, SolverOptions};
    use facebridge::pipeline::{SolvedFrame, Solver};
    use std::sync::atomic::Ordering;

    let (ict, shapes) = ict_and_shapes();
    for name in ["mediapipe", "lee_perry_smith"] {
        let avatar = rig(name);
        let export = deformer(&avatar, facebridge::cli::export::FOLLOWERS);
        assert_eq!(
            export.lbs.fp_count(),
            avatar.fp_count(),
            "no jaw in the glTF"
        );
        for seed in 1..=3u64 {
            let (actor, frame) = warped_blink(&ict, &shapes, seed);
            // (mesh mode, the export's skin of points mode), with the stop and without.
            let mut folds = Vec::new();
            for lid_stop in [true, false] {
                let mut opts = SolverOptions::default();
                opts.followers.lid_stop = lid_stop;
                let mut solver = BridgeSolver::with_actor(&actor, &avatar, opts).unwrap();
                let mut out = SolvedFrame::new(solver.layout());
                solver.solve_into(&frame, &mut out).unwrap();
                let mut mesh = avatar.mesh.positions.clone();
                for (&v, p) in solver.mask().iter().zip(&out.vertices) {
                    mesh[v as usize] = *p;
                }
                let t = std::time::Instant::now();
                let mut points = BridgeSolver::points_only(&actor, &avatar, opts).unwrap();
                let setup = t.elapsed();
                let mut p = SolvedFrame::new(points.layout());
                assert_eq!(p.vertices.len(), 0, "points mode deforms nothing");
                points.solve_into(&frame, &mut p).unwrap();
                assert_eq!(
                    p.points, out.points,
                    "{name} warp:{seed} lid_stop {lid_stop}"
                );
                assert_eq!(
                    points.counters().lid_stops.load(Ordering::Relaxed),
                    u64::from(lid_stop),
                    "{name} warp:{seed}: the stop ran in points mode"
                );
                // What the renderer does: the export's skin driven by `points − T0`.
                let mut d = vec![glam::Vec3::ZERO; avatar.fp_count()];
                for (point, fp) in p.points.iter().zip(points.fp_names()) {
                    let i = avatar.fp_index(fp).unwrap();
                    d[i] = *point - avatar.feature_points[i].position;
                }
                let mut skinned = avatar.mesh.positions.clone();
                export.lbs.deform_into(&d, &mut skinned).unwrap();
                let count = |m: &[glam::Vec3]| {
                    metrics::flipped_triangles(&avatar.mesh.triangles, &avatar.mesh.positions, m)
                        .len()
                };
                folds.push((count(&mesh), count(&skinned)));
                eprintln!(
                    "{name} warp:{seed} lid_stop {lid_stop}: folds at the blink {:?} (mesh mode, \
                     points mode by the export's weights); points_only set-up {:.1} ms",
                    folds.last().unwrap(),
                    setup.as_secs_f64() * 1e3
                );
            }
            assert_eq!(folds[0], (0, 0), "{name} warp:{seed}");
            assert!(
                folds[1].0 > 0 && folds[1].1 > 0,
                "{name} warp:{seed}: the stop is needed"
            );
        }
    }
}
