//! No folds, no seams, lips that part: the default deformation on every shipped avatar, driven by
//! the ICT-FaceKit expressions (the score's frames: every shape alone, the standard mixes and a
//! few held-out mixes), checked with `facebridge::deform::metrics`.
//!
//! On ICT the truth exists (the blended expression mesh): folds count only where the truth does
//! not fold (ICT's jaw opening creases its mouth corners), and a border edge may stretch as far as
//! the truth stretches the same edge. MediaPipe and Lee Perry-Smith have no truth: they get the
//! ICT performer retargeted through the RBF, and their border edges are bounded by the largest
//! strain ICT's *truth* puts on any zero-weight-border edge of ICT's own deformer in the same
//! expression, plus 10 % (the same expression on a similar face should not tear more).
//!
//! ICT's mouth socket follows the lip rims and the jaw by default (`deform::parts::socket`): no
//! triangle folds anywhere, the rim's own included, and the rim's edges stay within the truth's
//! strain + 0.26 (tests/geometry_jaw.rs, `the_mouth_socket_follows_the_rims_and_the_jaw`). Its
//! eye sockets follow the lid rims (`deform::with_eye_sockets`): the lid rims' edges and the eye
//! sockets' own border stretch no more than the truth's (`the_eye_sockets_follow_the_lid_rims`).
//! The face's outer outline is measured and printed but not bounded yet: see docs/quality.md.

use std::path::Path;

use facebridge::deform::metrics::{self, FrameCheck, FrameGeometry, LipRim};
use facebridge::deform::{ClusterOptions, ClusterWeights, Followers};
use facebridge::rig::{Blendshapes, Rig};
use facebridge::score::{standard_expressions, Expression};
use glam::Vec3;

/// The skirt depth the tests and pictures use (metres).
const SKIRT: f32 = 0.012;

fn root() -> &'static Path {
    Path::new(env!("CARGO_MANIFEST_DIR"))
}

fn rig(name: &str) -> Rig {
    Rig::load(&root().join(format!("configs/rigs/{name}.toml"))).unwrap()
}

/// The score's expressions plus held-out mixes that no default was chosen on.
fn expressions(shapes: &Blendshapes) -> Vec<Expression> {
    let mut out = standard_expressions(shapes);
    let mixes: [(&str, &[(&str, f32)]); 4] = [
        (
            "jaw_smile",
            &[
                ("jawOpen", 1.0),
                ("mouthSmile_L", 1.0),
                ("mouthSmile_R", 1.0),
            ],
        ),
        (
            "pucker_browdown",
            &[
                ("mouthPucker", 1.0),
                ("browDown_L", 1.0),
                ("browDown_R", 1.0),
            ],
        ),
        ("half_jaw_blink", &[("jawOpen", 0.5), ("eyeBlink_L", 1.0)]),
        (
            "smirk_brow",
            &[
                ("mouthSmile_L", 1.0),
                ("browInnerUp_R", 0.8),
                ("jawOpen", 0.3),
            ],
        ),
    ];
    for (name, parts) in mixes {
        let mut w = vec![0.0; shapes.len()];
        for (s, x) in parts {
            w[shapes.index_of(s).unwrap()] = *x;
        }
        out.push(Expression {
            name: name.to_string(),
            weights: w,
        });
    }
    out
}

/// One avatar driven by the ICT performer: per expression, the deformed full mesh.
struct Driven {
    rig: Rig,
    weights: ClusterWeights,
    frames: Vec<Vec<Vec3>>,
}

fn drive(
    ict: &Rig,
    shapes: &Blendshapes,
    ex: &[Expression],
    avatar: Rig,
    opts: ClusterOptions,
) -> Driven {
    let w: Vec<Vec<f32>> = ex.iter().map(|e| e.weights.clone()).collect();
    // As the bridge deforms by default: the mask and the rig's jaw parts.
    let d = metrics::drive_extended(ict, shapes, &w, &avatar, opts, Followers::DEFAULT).unwrap();
    Driven {
        rig: avatar,
        weights: d.weights,
        frames: d.frames,
    }
}

fn ict_truth(ict: &Rig, shapes: &Blendshapes, ex: &[Expression]) -> Vec<Vec<Vec3>> {
    ex.iter()
        .map(|e| {
            let mut m = vec![Vec3::ZERO; ict.mesh.positions.len()];
            shapes
                .blend_into(&e.weights, &ict.mesh.positions, &mut m)
                .unwrap();
            m
        })
        .collect()
}

fn load_ict() -> (Rig, Blendshapes) {
    let shapes = Blendshapes::load(&root().join("assets/ict_facekit/expressions.fbbs"))
        .unwrap()
        .to_metres();
    (rig("ict"), shapes)
}

fn checks(d: &Driven, truth: Option<&[Vec<Vec3>]>) -> Vec<FrameGeometry> {
    let check = FrameCheck::new(&d.rig.mesh, &d.weights);
    d.frames
        .iter()
        .enumerate()
        .map(|(i, f)| check.frame(&d.rig.mesh.positions, f, truth.map(|t| t[i].as_slice())))
        .collect()
}

#[test]
fn default_deformation_folds_nothing_the_truth_does_not_on_ict() {
    let (ict, shapes) = load_ict();
    let ex = expressions(&shapes);
    let truth = ict_truth(&ict, &shapes, &ex);
    let d = drive(&ict, &shapes, &ex, rig("ict"), ClusterOptions::default());
    let old = drive(&ict, &shapes, &ex, rig("ict"), ClusterOptions::UNIFORM_2);
    let (new, before) = (checks(&d, Some(&truth)), checks(&old, Some(&truth)));
    for ((e, g), b) in ex.iter().zip(&new).zip(&before) {
        eprintln!("ict {:16} {g:?}\n     before {b:?}", e.name);
    }
    let inside = |g: &FrameGeometry| g.flips - g.flips_at_mask_border;
    // Before: a faceted band under the chin (hundreds of folded triangles at jaw-open).
    let jaw = ex.iter().position(|e| e.name == "jawOpen").unwrap();
    assert!(inside(&before[jaw]) > 100, "{:?}", before[jaw]);
    for (e, g) in ex.iter().zip(&new) {
        // No fold at all: with the mouth socket following, none at the mask border either
        // (72 at jaw-open and 110 at jaw + smile with the socket still).
        assert_eq!(g.flips, 0, "{}: {g:?}", e.name);
        // The zero-weight border (where the falloff ends) stretches no edge beyond what the
        // truth does to the same edge, with 2 % for the f32 blend.
        assert!(
            g.zero_border_strain <= g.zero_border_strain_truth + 0.02,
            "{}: {g:?}",
            e.name
        );
    }
}

#[test]
fn lips_part_at_jaw_open_as_far_as_the_truth() {
    let (ict, shapes) = load_ict();
    let ex = expressions(&shapes);
    let truth = ict_truth(&ict, &shapes, &ex);
    let upper = ict.feature_points[ict.fp_index("UpperLipC").unwrap()].vertex;
    let lower = ict.feature_points[ict.fp_index("LowerLipC").unwrap()].vertex;
    let rim = LipRim::new(&ict.mesh, &ict.in_mask, &ict.vertex_tags, upper, lower).unwrap();
    let rest = rim.gap(&ict.mesh.positions);
    let new = drive(&ict, &shapes, &ex, rig("ict"), ClusterOptions::default());
    let old = drive(&ict, &shapes, &ex, rig("ict"), ClusterOptions::UNIFORM_2);
    for name in ["jawOpen", "jaw_smile", "smile_open", "surprise"] {
        let i = ex.iter().position(|e| e.name == name).unwrap();
        let t = rim.gap(&truth[i]) - rest;
        let (n, o) = (
            rim.gap(&new.frames[i]) - rest,
            rim.gap(&old.frames[i]) - rest,
        );
        eprintln!(
            "{name}: lip opening truth {:.1} mm, default {:.1} mm, before {:.1} mm",
            t * 1e3,
            n * 1e3,
            o * 1e3
        );
        assert!(t > 0.01, "{name} opens the mouth by {t} m");
        // Before: the rims moved together (glued) or barely apart.
        assert!(o < 0.35 * t, "{name}: before {o}, truth {t}");
        // Now within 25 % of the truth's opening.
        assert!((n - t).abs() < 0.25 * t, "{name}: {n} vs truth {t}");
    }
}

/// The edges across the border of `rig`'s own mask (its lip and lid rims against the cuts and
/// sockets, its outline against the head), whatever follows the mask.
fn rig_border(ict: &Rig, shapes: &Blendshapes, w: &[Vec<f32>], rig: &Rig) -> Vec<[u32; 2]> {
    let d = metrics::drive(ict, shapes, &w[..1], rig, ClusterOptions::default()).unwrap();
    metrics::BorderEdges::new(&rig.mesh, &d.weights).mask
}

/// MediaPipe and Lee Perry-Smith have no truth. Every folded triangle counts, the mask border's
/// included, and the edges across the border of the rig's mask (the lip and lid rims against the
/// cuts the mask leaves, the outline) are bounded by the largest strain ICT's *truth* puts on the
/// edges across ICT's own mask border in the same expression, + 10 % (+ 0.02), as the zero-weight
/// border is. Both avatars' cuts follow their rims (`[sockets]`): MediaPipe's through its nearest
/// rim vertices (`deform::parts::rim_socket`), Lee Perry-Smith's pockets (its lip crease and the
/// bag behind its lips, its closed lid lines) filled harmonically (`with_harmonic_fill`). With
/// them still (before) the rims tear (MediaPipe 23x at jaw-open, Lee Perry-Smith 48x) and fold.
#[test]
fn other_avatars_fold_nothing_and_tear_no_more_than_ict_truth() {
    let (ict, shapes) = load_ict();
    let ex = expressions(&shapes);
    let truth = ict_truth(&ict, &shapes, &ex);
    let w: Vec<Vec<f32>> = ex.iter().map(|e| e.weights.clone()).collect();
    let own = checks(
        &drive(&ict, &shapes, &ex, rig("ict"), ClusterOptions::default()),
        Some(&truth),
    );
    let ict_rims = rig_border(&ict, &shapes, &w, &ict);
    let yard: Vec<f64> = truth
        .iter()
        .map(|t| metrics::max_strain(&ict_rims, &ict.mesh.positions, t))
        .collect();
    for name in ["mediapipe", "lee_perry_smith"] {
        let d = drive(&ict, &shapes, &ex, rig(name), ClusterOptions::default());
        let still = metrics::drive_extended(
            &ict,
            &shapes,
            &w,
            &d.rig,
            ClusterOptions::default(),
            Followers {
                socket: false,
                lid_stop: false,
                ..Followers::DEFAULT
            },
        )
        .unwrap();
        let rims = rig_border(&ict, &shapes, &w, &d.rig);
        let rest = &d.rig.mesh.positions;
        let still_check = FrameCheck::new(&d.rig.mesh, &still.weights);
        let r = &d.rig;
        // The rig mask's outline (its border edges whose outside end nothing moves) and the rims
        // of its cuts (whose outside end follows).
        let (outline, cut_rims): (Vec<[u32; 2]>, Vec<[u32; 2]>) = rims.iter().partition(|e| {
            e.iter()
                .all(|&v| r.in_mask[v as usize] || d.weights.of_vertex(v).is_none())
        });
        // The zero-weight border inside the rig's mask (where its falloff ends) and where a
        // filled cut meets the mask's still parts (Lee Perry-Smith's throat behind the bag, the
        // surface behind its lids: hidden).
        let (zero_skin, zero_fill): (Vec<[u32; 2]>, Vec<[u32; 2]>) =
            metrics::BorderEdges::new(&r.mesh, &d.weights)
                .zero_weight
                .into_iter()
                .partition(|e| e.iter().all(|&v| r.in_mask[v as usize]));
        // Inside the rig's own mask (what follows beside it, the cuts, is counted in `folds`).
        let tris: Vec<[u32; 3]> = r
            .mesh
            .triangles
            .iter()
            .filter(|t| t.iter().all(|&v| r.in_mask[v as usize]))
            .copied()
            .collect();
        let uniform = drive(&ict, &shapes, &ex, rig(name), ClusterOptions::UNIFORM_2);
        let (mut folds, mut folds_still, mut inside, mut inside_uniform) = (0, 0, 0, 0);
        for (i, (e, g)) in ex.iter().zip(checks(&d, None)).enumerate() {
            let s = still_check.frame(rest, &still.frames[i], None);
            let strain = metrics::max_strain(&rims, rest, &d.frames[i]);
            let strain_still = metrics::max_strain(&rims, rest, &still.frames[i]);
            let outline_strain = metrics::max_strain(&outline, rest, &d.frames[i]);
            let cut_strain = metrics::max_strain(&cut_rims, rest, &d.frames[i]);
            let skin = metrics::max_strain(&zero_skin, rest, &d.frames[i]);
            let fill = metrics::max_strain(&zero_fill, rest, &d.frames[i]);
            eprintln!(
                "{name} {:16} folded {} (cuts still {}), rim strain {strain:.3} (still {strain_still:.3}; ICT truth {:.3}): outline {outline_strain:.3}, cuts {cut_strain:.3}; zero border {skin:.3}, fill's {fill:.3} {g:?}",
                e.name, g.flips, s.flips, yard[i]
            );
            folds += g.flips;
            folds_still += s.flips;
            inside += metrics::flipped_triangles(&tris, rest, &d.frames[i]).len();
            inside_uniform += metrics::flipped_triangles(&tris, rest, &uniform.frames[i]).len();
            let bound = own[i].zero_border_strain_truth * 1.1 + 0.02;
            assert!(skin <= bound, "{name} {}: {g:?}, bound {bound}", e.name);
            let rim_bound = yard[i] * 1.1 + 0.02;
            if e.name.starts_with("jaw") {
                // Before: the lip rims tore from the still cut and folded.
                assert!(strain_still > 10.0 && s.flips > 10, "{}: {s:?}", e.name);
            }
            if name == "lee_perry_smith" {
                lee_perry_smith_frame(
                    &e.name,
                    g.flips,
                    rim_bound,
                    [outline_strain, cut_strain, fill],
                );
                continue;
            }
            // Every cut follows: nothing of MediaPipe stays still.
            assert_eq!(g.mask_border_strain, 0.0, "{}", e.name);
            assert!(outline.is_empty() && fill == 0.0, "{}", e.name);
            assert!(g.zero_border_strain <= bound, "{name} {}: {g:?}", e.name);
            // Its rims within ICT's truth + 10 %, but for the one-sided smiles (0.60 and 0.72
            // where the yardstick gives 0.51 and 0.58: the lip corners, as on ICT itself, whose
            // rims stretch 0.64 where its truth's stretch 0.45; 0.58 and 0.65 before the
            // first-order weights faded their dropped slot, session 10; docs/quality.md).
            let one_sided = matches!(
                e.name.as_str(),
                "mouthSmile_L" | "mouthSmile_R" | "smirk_brow"
            );
            let bound = yard[i] * 1.1 + if one_sided { 0.16 } else { 0.02 };
            assert!(
                strain <= bound,
                "{name} {}: rim strain {strain}, bound {bound}",
                e.name
            );
            // No fold, the blinks' included: the retargeted upper lid travels 9.3 mm where
            // MediaPipe's eye is 6.7 mm open, and stops where the eye closes (`deform::LidStop`;
            // without it 10 triangles per blinking eye fold, tests/geometry_lids.rs). Before:
            // 8 to 18 at every mouth frame and 10 per blinking eye.
            assert_eq!(g.flips, 0, "{name} {}: {g:?}", e.name);
        }
        eprintln!(
            "{name}: {folds} folded triangles over all frames ({inside} inside the rig's mask, {inside_uniform} with the session-2 weights), {folds_still} with the cuts still"
        );
        // Inside the rig's mask the weights are smoothed over 17 mm (ClusterOptions::SMOOTHING,
        // docs/method.md §3): MediaPipe folds nothing there (2 before the smoothing: its coarse
        // lower lip-chin strip, 8.5 mm tall, at jaw-open); nor does Lee Perry-Smith since the
        // geodesics took the unfolded diagonals (session 12, `deform::cluster`): before, 2 (one
        // triangle under the chin at jaw-open and jaw + smile, whose corner 1.9 mm off the
        // opposite edge lay 0.05 lower in the falloff's envelope than its neighbours — the edge
        // paths' error on its 5-12 mm triangles — while the chin drops 22-28 mm; 4 before its
        // lip and chin points sat where ICT's do, 167 before the smoothing).
        assert!(
            inside < inside_uniform,
            "{name}: {inside} vs {inside_uniform}"
        );
        if name == "mediapipe" {
            assert_eq!(inside, 0);
            assert!(folds == 0 && folds_still >= 140, "{folds} vs {folds_still}");
        } else {
            assert_eq!(inside, 0, "{name}: {inside} folded triangles inside");
            // 491 with the cuts still (568 with the mask ending 1 cm under the chin); 3 before
            // the unfolded diagonals (session 12: the triangle under the chin at jaw-open and
            // jaw + smile, a bag triangle at the right smile), 2 before the
            // chin was kept off the upper lip (the bag at the right corner, session 11), 23 before
            // the mouth pocket got a floor and its slivers moved as one (session 11), 25 before
            // the pockets' rows faded their dropped slot, 28 before the first-order weights did,
            // 60 before the lip and chin points sat where ICT's do, 88 before the lids' stop (28
            // of them at the blinks).
            assert!(
                folds == 0 && folds_still >= 400,
                "{name}: {folds} vs {folds_still}"
            );
        }
    }
}

/// Lee Perry-Smith's bounds for one frame (`rim_bound`: ICT's truth's strain on its own mask
/// border + 10 %; `strains`: its outline, its cuts' rims, the filled cuts' far border). Not at
/// the yardstick everywhere yet (docs/quality.md, session 9): these bounds stop a regression.
fn lee_perry_smith_frame(name: &str, folded: usize, rim_bound: f64, strains: [f64; 3]) {
    let [outline, cuts, fill] = strains;
    // The outline never moves: every feature point's falloff ends inside the mask.
    assert!(
        outline <= rim_bound,
        "{name}: outline {outline} vs {rim_bound}"
    );
    // The frames whose cut rims stretch past the yardstick, and how far. The mouth: the
    // corners, where the mask's own edges stretch at jaw-open (the retargeted lower lip drops
    // 44 mm, the corners far less), so the rims beside them cannot do better. The lids: the lid
    // lines, where the lid moves over the still surface behind it (browDown's yardstick is
    // 0.09). Since the lip and chin points sit where ICT's do (session 10) the mouth frames'
    // rims stretch less (jaw-open 2.85 -> 2.21) but the one-sided smiles' corners more (0.71 ->
    // 0.89, 0.50 -> 0.65; docs/quality.md). Since the unfolded diagonals and the 17 mm smoothing
    // (session 12) about as before (jaw-open 2.20 -> 2.17, the left smile 0.77 -> 0.74), but the
    // right lid line at browDown 0.42 -> 0.43.
    let over = match name {
        "jawOpen" => 2.18,
        "jaw_smile" => 2.09,
        "surprise" => 1.50,
        "half_jaw_blink" => 1.04,
        "smile_open" => 1.0,
        "smirk_brow" => 0.90,
        "mouthSmile_L" => 0.75,
        "mouthSmile_R" => 0.65,
        // At a blink the lid line closes (`deform::LidStop`): its edges shorten to 0.24 of their
        // length (0.30 without the stop, where the upper lid passes the lower one and folds);
        // the largest stretch falls (1.26-1.33 -> 1.21-1.23).
        "eyeBlink_L" | "eyeBlink_R" | "blink_both" => 0.77,
        "browDown_L" | "browDown_R" => 0.44,
        _ => 0.0,
    };
    let cut_bound = rim_bound.max(over);
    assert!(
        cuts <= cut_bound,
        "{name}: cuts' rims {cuts} vs {cut_bound}"
    );
    // Where the lid lines' fill meets the still surface behind the lids (0.69 at a blink).
    // (0.69 at a blink without the lids' stop; 0.77 with it, the closed lid line's compression.)
    assert!(fill <= 0.77, "{name}: the fill's far border {fill}");
    // No fold, the blinks' included (the lid lines folded 6 and 5 before the lids' stop,
    // tests/geometry_lids.rs). Before the unfolded diagonals (session 12): 1 under the chin at
    // jaw-open and at jaw + smile and 1 in the bag at the right smile. Before the mouth pocket
    // got a floor and its slivers moved as one (session 11): 7 at jaw-open and 10 at jaw + smile
    // (27 and 23 before the lip and chin points sat where ICT's do), the inner face of the lower
    // lip where the bag behind it turns down and slivers 0.04 mm high in the bag at the left
    // mouth corner, and 1 or 2 in five other mouth frames.
    assert_eq!(folded, 0, "{name}: {folded} folded");
}

/// ICT driven by its own expressions twice: with the default deformation and with `followers`.
struct Followed {
    ict: Rig,
    shapes: Blendshapes,
    ex: Vec<Expression>,
    truth: Vec<Vec<Vec3>>,
    w: Vec<Vec<f32>>,
    plain: metrics::Driven,
    followed: metrics::Driven,
}

fn followed(followers: Followers) -> Followed {
    let (ict, shapes) = load_ict();
    let ex = expressions(&shapes);
    let truth = ict_truth(&ict, &shapes, &ex);
    let w: Vec<Vec<f32>> = ex.iter().map(|e| e.weights.clone()).collect();
    let plain = metrics::drive(&ict, &shapes, &w, &ict, ClusterOptions::default()).unwrap();
    let followed = metrics::drive_extended(
        &ict,
        &shapes,
        &w,
        &ict,
        ClusterOptions::default(),
        followers,
    )
    .unwrap();
    Followed {
        ict,
        shapes,
        ex,
        truth,
        w,
        plain,
        followed,
    }
}

/// ICT's upper lashes (three strips of 114 vertices per eye, outside the mask) turn over with
/// the lid in the truth's blink, about the eyeball: the angle the upper-lid marker's
/// displacement subtends at the eyeball's centre (30.9° at eyeBlink) turns them rigidly by
/// default (`deform::parts::lid_turns`, `Followers::lid_turn`). Their mean error at a blink
/// falls from 9.6 mm left still to 2.3 mm (the session-5 followers, which translate them: 6.1);
/// a rigid turn folds nothing; the brow and mouth frames leave them still; MediaPipe and Lee
/// Perry-Smith have no eyeball pieces and no lashes.
#[test]
fn the_upper_lashes_turn_with_a_blink() {
    let Followed {
        ict,
        shapes,
        ex,
        truth,
        w,
        plain,
        followed,
    } = followed(Followers::DEFAULT);
    let order: Vec<usize> = (0..ict.feature_points.len()).collect();
    let turns = facebridge::deform::lid_turns(&ict, &plain.weights, &order);
    assert_eq!(turns.len(), 2);
    let lashes: Vec<u32> = turns.iter().flat_map(|t| t.vertices.clone()).collect();
    assert_eq!(lashes.len(), 2 * 3 * 114);
    assert!(lashes.iter().all(|&v| !ict.in_mask[v as usize]));
    for t in &turns {
        eprintln!(
            "eye centre {:?}: {} lash vertices",
            t.centre,
            t.vertices.len()
        );
    }
    let rest = &ict.mesh.positions;
    let err = |frame: &[Vec3], t: &[Vec3], side: f32| -> f64 {
        let vs: Vec<u32> = lashes
            .iter()
            .copied()
            .filter(|&v| side == 0.0 || rest[v as usize].x.signum() == side)
            .collect();
        vs.iter()
            .map(|&v| f64::from(frame[v as usize].distance(t[v as usize])))
            .sum::<f64>()
            / vs.len() as f64
    };
    let check = FrameCheck::new(&ict.mesh, &followed.weights);
    for (i, e) in ex.iter().enumerate() {
        let (still, turned) = (
            err(rest, &truth[i], 0.0),
            err(&followed.frames[i], &truth[i], 0.0),
        );
        let g = check.frame(rest, &followed.frames[i], Some(&truth[i]));
        eprintln!(
            "{:16} upper lashes: mean error {:.2} mm still, {:.2} mm turned; folded {}",
            e.name,
            still * 1e3,
            turned * 1e3,
            g.flips
        );
        assert_eq!(g.flips, 0, "{}: {g:?}", e.name);
        // Nothing but the lids moves them: at most 0.3 mm more than left still elsewhere.
        assert!(turned <= still + 3e-4, "{}: {turned} vs {still}", e.name);
        if e.name.starts_with("eyeBlink") {
            // The blinking eye's lashes (the other eye's stay still, as in the truth).
            let side = if e.name.ends_with("_L") { 1.0 } else { -1.0 };
            let side = side
                * rest[ict
                    .feature_points
                    .iter()
                    .find(|f| f.name == "UpperLidL")
                    .unwrap()
                    .vertex as usize]
                    .x
                    .signum();
            let (s, t) = (
                err(rest, &truth[i], side),
                err(&followed.frames[i], &truth[i], side),
            );
            eprintln!(
                "   blinking eye: {:.2} mm still, {:.2} mm turned",
                s * 1e3,
                t * 1e3
            );
            assert!(t < 0.3 * s, "{}: {t} vs {s}", e.name);
        }
    }
    for name in ["mediapipe", "lee_perry_smith"] {
        let r = rig(name);
        let d = metrics::drive(&ict, &shapes, &w[..1], &r, ClusterOptions::default()).unwrap();
        let order: Vec<usize> = (0..r.feature_points.len()).collect();
        assert!(
            facebridge::deform::lid_turns(&r, &d.weights, &order).is_empty(),
            "{name}"
        );
    }
}

/// The mask border: ICT's lip and lid rims meet its mouth and eye sockets, which no mask vertex
/// drags along — at jaw-open the edges between them stretch 28× where the truth stretches them
/// 1.2×. With the skirt (`deform::with_skirt`, 12 mm) the sockets follow the rims: the edges
/// across the mask border, and those across the skirt's own border (where its falloff ends),
/// stretch at most 0.3 beyond what the truth stretches them, on every frame.
#[test]
fn a_skirt_keeps_the_sockets_on_the_rims() {
    let Followed {
        ict,
        ex,
        truth,
        plain,
        followed: skirted,
        ..
    } = followed(Followers {
        skirt: SKIRT,
        ..Followers::NONE
    });
    assert!(skirted.weights.mask().len() > plain.weights.mask().len() + 500);
    // The rig mask's border edges (lip / lid rim to socket), and the skirt's.
    let rim_edges = metrics::BorderEdges::new(&ict.mesh, &plain.weights).mask;
    let skirt_edges = metrics::BorderEdges::new(&ict.mesh, &skirted.weights).mask;
    let rest = &ict.mesh.positions;
    let mut worst_before = 0.0f64;
    let mut over = Vec::new();
    let mut worst_flips = 0;
    for (i, e) in ex.iter().enumerate() {
        let t = metrics::max_strain(&rim_edges, rest, &truth[i]);
        let before = metrics::max_strain(&rim_edges, rest, &plain.frames[i]);
        let after = metrics::max_strain(&rim_edges, rest, &skirted.frames[i]);
        let edge = metrics::max_strain(&skirt_edges, rest, &skirted.frames[i]);
        let edge_truth = metrics::max_strain(&skirt_edges, rest, &truth[i]);
        eprintln!(
            "{:16} mask-border strain: truth {t:.3}, no skirt {before:.3}, skirt {after:.3}; skirt border {edge:.3} (truth {edge_truth:.3})",
            e.name
        );
        worst_before = worst_before.max(before - t);
        over.push((e.name.clone(), after - t, edge - edge_truth));
        let fp = FrameCheck::new(&ict.mesh, &plain.weights).frame(
            rest,
            &plain.frames[i],
            Some(&truth[i]),
        );
        let fs = FrameCheck::new(&ict.mesh, &skirted.weights).frame(
            rest,
            &skirted.frames[i],
            Some(&truth[i]),
        );
        eprintln!(
            "   folded (not in the truth): no skirt {} (all at the mask border), skirt {}",
            fp.flips, fs.flips
        );
        worst_flips = worst_flips.max(fs.flips);
    }
    eprintln!("{over:?}");
    // Not yet at the truth everywhere (docs/quality.md): the smiles stretch a rim edge up to
    // 0.29 beyond the truth's strain and smirk + brow 0.36 (0.28 before the default smoothed its
    // weights), the brows an edge of the outer outline (which no skirt extends) by 0.1–0.2;
    // jaw-open is within the truth (0.78 vs 1.18). These bounds stop a regression.
    for (name, a, b) in &over {
        assert!(*a <= 0.37, "{name}: rim edges {a} over the truth");
        assert!(*b <= 0.3, "{name}: skirt border {b} over the truth");
    }
    // Not fixed: the skirt folds triangles inside the mouth socket where the part that follows
    // the upper lip meets the part that follows the lower lip (each socket vertex copies its
    // nearest rim vertex's weights): 400 at jaw-open, 528 at jaw-open + smile (without the skirt
    // 72 and 110, all on the torn rim). Invisible from the front, but counted; this bound stops
    // a regression (docs/quality.md).
    assert!(
        worst_flips <= 528,
        "{worst_flips} folded triangles with the skirt"
    );
    // Without the skirt the rims tear from the sockets.
    assert!(worst_before > 5.0, "{worst_before}");
}

/// A blink on ICT is drawn by loose pieces of the mesh on the lids — the eye-occlusion and
/// tear-line shells and the lashes, outside the mask — that no mask vertex moves: the lids close
/// in the numbers but the eye looks open. `deform::with_lid_followers` binds each such piece to
/// the lid margin it sits on. Their error against the truth in the blink frames falls to a
/// fraction of leaving them still, no triangle folds that did not without them, no eyeball
/// follows, and the avatars without such pieces are unchanged.
#[test]
fn the_lid_shells_and_lashes_follow_a_blink() {
    let Followed {
        ict,
        shapes,
        ex,
        truth,
        w,
        plain,
        followed: lids,
    } = followed(Followers {
        lid_followers: true,
        ..Followers::NONE
    });
    let added: Vec<u32> = lids
        .weights
        .mask()
        .iter()
        .copied()
        .filter(|&v| !ict.in_mask[v as usize])
        .collect();
    eprintln!("{} vertices follow the lids", added.len());
    // ICT's shells and lashes, both eyes (vertices 24591-26718); the eyeballs (21451-24590,
    // closed surfaces) do not follow.
    assert_eq!(added.len(), 2128);
    assert!(added.iter().all(|v| (24591..=26718).contains(v)));
    let rest = &ict.mesh.positions;
    let err = |frame: &[Vec3], t: &[Vec3]| -> f64 {
        added
            .iter()
            .map(|&v| f64::from(frame[v as usize].distance(t[v as usize])))
            .sum::<f64>()
            / added.len() as f64
    };
    let plain_check = FrameCheck::new(&ict.mesh, &plain.weights);
    let lids_check = FrameCheck::new(&ict.mesh, &lids.weights);
    let mut worst_extra = 0;
    for (i, e) in ex.iter().enumerate() {
        let (still, followed) = (err(rest, &truth[i]), err(&lids.frames[i], &truth[i]));
        let (a, b) = (
            plain_check.frame(rest, &plain.frames[i], Some(&truth[i])),
            lids_check.frame(rest, &lids.frames[i], Some(&truth[i])),
        );
        eprintln!(
            "{:16} shells and lashes: mean error {:.2} mm still, {:.2} mm following; folded {} / {}",
            e.name,
            still * 1e3,
            followed * 1e3,
            a.flips,
            b.flips
        );
        // Not zero yet: the occlusion shell spans both lids, and where its part that follows the
        // upper lid meets the part that follows the lower one, at the eye corners, up to 5
        // triangles fold per eye at a blink (docs/quality.md). This bound stops a regression.
        assert!(b.flips <= a.flips + 10, "{}: {b:?} vs {a:?}", e.name);
        worst_extra = worst_extra.max(b.flips - a.flips);
        if e.name.contains("link") {
            assert!(followed < 0.7 * still, "{}: {followed} vs {still}", e.name);
        }
    }
    eprintln!("at most {worst_extra} more folded triangles with the followers");
    for name in ["mediapipe", "lee_perry_smith"] {
        let r = rig(name);
        let d = metrics::drive(&ict, &shapes, &w[..1], &r, ClusterOptions::default()).unwrap();
        let f = facebridge::deform::with_lid_followers(&r.mesh, &d.weights, &r.vertex_tags);
        assert_eq!(f, d.weights, "{name}");
    }
}

/// The eye border: ICT's lid rims (the mask's edge round each eye) run on into the eye sockets'
/// lining, outside the mask. Left still, the rims' edges into it stretched 1.92-1.96 at a blink
/// where the truth stretches them 0.54, and 0.75 at browDown (truth 0.06-0.10). With the sockets
/// following the rims over 20 mm (`deform::with_eye_sockets`, `Followers::eye_sockets`, on by
/// default) no edge of the lid rims, and none of the border where the sockets' motion ends,
/// stretches more than the truth stretches it (+ 0.02 for the f32 blend), on every frame; no
/// triangle folds. MediaPipe's eye openings have nothing behind them and Lee Perry-Smith's
/// (whatever is behind its lid rims follows them): neither folds.
#[test]
fn the_eye_sockets_follow_the_lid_rims() {
    let (ict, shapes) = load_ict();
    let ex = expressions(&shapes);
    let truth = ict_truth(&ict, &shapes, &ex);
    let w: Vec<Vec<f32>> = ex.iter().map(|e| e.weights.clone()).collect();
    let opts = ClusterOptions::default();
    let on = metrics::drive_extended(&ict, &shapes, &w, &ict, opts, Followers::DEFAULT).unwrap();
    let still = Followers {
        eye_sockets: 0.0,
        ..Followers::DEFAULT
    };
    let off = metrics::drive_extended(&ict, &shapes, &w, &ict, opts, still).unwrap();
    let plain = metrics::drive(&ict, &shapes, &w[..1], &ict, opts).unwrap();
    let rest = &ict.mesh.positions;
    let lids: Vec<Vec3> = ict
        .feature_points
        .iter()
        .filter(|f| f.name.starts_with("UpperLid"))
        .map(|f| f.position)
        .collect();
    let near_eye = |e: &[u32; 2]| {
        e.iter()
            .any(|&v| lids.iter().any(|l| l.distance(rest[v as usize]) < 0.025))
    };
    let eye_edges = |weights: &facebridge::deform::ClusterWeights| -> Vec<[u32; 2]> {
        metrics::BorderEdges::new(&ict.mesh, weights)
            .mask
            .into_iter()
            .filter(near_eye)
            .collect()
    };
    // The rig mask's lid rims into the sockets (168 edges), and the border of what moves.
    let rims = eye_edges(&plain.weights);
    let border = eye_edges(&on.weights);
    assert_eq!(rims.len(), 168);
    let added = on.weights.mask().len() - off.weights.mask().len();
    eprintln!(
        "{added} eye-socket vertices follow; {} border edges near the eyes",
        border.len()
    );
    assert!((500..=768).contains(&added), "{added}");
    let check = FrameCheck::new(&ict.mesh, &on.weights);
    let mut worst_before = 0f64;
    for (i, e) in ex.iter().enumerate() {
        let strain = |edges: &[[u32; 2]], f: &[Vec3]| metrics::max_strain(edges, rest, f);
        let (r, r_off, r_truth) = (
            strain(&rims, &on.frames[i]),
            strain(&rims, &off.frames[i]),
            strain(&rims, &truth[i]),
        );
        let (b, b_truth) = (strain(&border, &on.frames[i]), strain(&border, &truth[i]));
        let g = check.frame(rest, &on.frames[i], Some(&truth[i]));
        eprintln!(
            "{:16} lid-rim strain: still {r_off:.3}, following {r:.3} (truth {r_truth:.3}); socket border {b:.3} (truth {b_truth:.3}); folded {}",
            e.name, g.flips
        );
        worst_before = worst_before.max(r_off - r_truth);
        assert_eq!(g.flips, 0, "{}: {g:?}", e.name);
        assert!(
            r <= r_truth + 0.02,
            "{}: rims {r} vs truth {r_truth}",
            e.name
        );
        assert!(
            b <= b_truth + 0.02,
            "{}: border {b} vs truth {b_truth}",
            e.name
        );
    }
    // Left still, the rims tear at a blink.
    assert!(worst_before > 1.0, "{worst_before}");
    for name in ["mediapipe", "lee_perry_smith"] {
        let r = rig(name);
        let d = metrics::drive_extended(&ict, &shapes, &w, &r, opts, Followers::DEFAULT).unwrap();
        let s = metrics::drive_extended(&ict, &shapes, &w, &r, opts, still).unwrap();
        let check = FrameCheck::new(&r.mesh, &d.weights);
        let flips: usize = d
            .frames
            .iter()
            .map(|f| check.frame(&r.mesh.positions, f, None).flips)
            .sum();
        let before = FrameCheck::new(&r.mesh, &s.weights);
        let flips_before: usize = s
            .frames
            .iter()
            .map(|f| before.frame(&r.mesh.positions, f, None).flips)
            .sum();
        eprintln!(
            "{name}: {} eye-socket vertices follow; folded {flips} (still: {flips_before})",
            d.weights.mask().len() - s.weights.mask().len()
        );
        assert!(flips <= flips_before, "{name}: {flips} vs {flips_before}");
    }
}

/// Folds over the score's own takes through the bridge (not only the clean frames above): the
/// random combinations on a moving head with 0.2 mm marker noise (the rig as the actor) and the
/// three warped performers calibrated from their own 0.5 s neutral (`facebridge score`'s takes,
/// frame for frame), solved by `BridgeSolver` onto every shipped avatar with the defaults and
/// counted over the whole mesh; on ICT a triangle the truth turns over too does not count.
/// ICT and MediaPipe fold nothing. Before the first-order weights faded the slot they drop
/// (session 10, `deform::cluster`'s `FirstOrder`) ICT folded 11 / 2 / 15 / 15 triangles here:
/// its upper-lip rim beside the lips' contact and its mouth corners (0.5 mm² triangles whose
/// neighbours 1 mm apart kept different fourth feature points: 0.05-0.09 of the Chin, a
/// lower-lip or a nostril point) and, at warp:3's jaw-open, the mouth socket behind the upper
/// lip. Lee Perry-Smith does not meet the zero yet (docs/quality.md: the crease and bag
/// at its left mouth corner; its triangle under the chin no longer folds since the unfolded
/// diagonals, session 12); its bounds stop a regression.
#[test]
fn folds_over_the_score_takes_through_the_bridge() {
    use facebridge::bridge::{BridgeSolver, SolverOptions};
    use facebridge::pipeline::{Marker, MarkerFrame, SolvedFrame, Solver};
    use facebridge::rig::ActorRig;
    use facebridge::score::takes::{
        product_calibration, standard_takes, ActorNeutral, Scorer, TakeKind, TakeSize,
    };

    let (ict, shapes) = load_ict();
    let scorer = Scorer::new(&ict, &shapes).unwrap();
    let takes: Vec<_> = standard_takes(&ict, &shapes, TakeSize::Full)
        .unwrap()
        .into_iter()
        .filter(|t| {
            t.kind == TakeKind::HeadNoise
                || (t.kind == TakeKind::Warped && t.actor == ActorNeutral::Calibrated)
        })
        .collect();
    assert_eq!(takes.len(), 4);
    let calibrate = product_calibration(&ict);
    let avatars = [rig("ict"), rig("mediapipe"), rig("lee_perry_smith")];
    // Today's counts per take (HeadNoise, warp:1, warp:2, warp:3), per avatar.
    // Lee Perry-Smith: 79 / 19 / 37 / 56 before its mouth pocket got a floor and its slivers
    // moved as one (session 11, `deform::parts::with_harmonic_fill`), then 10 / 2 / 8 / 5 before
    // the chin was kept off the upper lip (session 11, `deform::cluster`: its bag at the right
    // mouth corner at the right smiles), 11 / 2 / 8 / 10 before the geodesics took the unfolded
    // diagonals (session 12: the triangle under the chin, 12 of them, and the bag); left, the
    // crease and bag at its left mouth corner in five random combinations.
    let most: [[usize; 4]; 3] = [[0; 4], [0; 4], [3, 0, 5, 3]];
    let mut truth = ict.mesh.positions.clone();
    for (ti, take) in takes.iter().enumerate() {
        let frames = scorer.frames(take).unwrap();
        let mut actor = ActorRig::from_rig(&ict);
        if take.actor == ActorNeutral::Calibrated {
            let s0 = calibrate(&frames.neutral).unwrap();
            for (p, s) in actor.feature_points.iter_mut().zip(s0) {
                p.position = s;
            }
        }
        for (ai, avatar) in avatars.iter().enumerate() {
            let mut solver =
                BridgeSolver::with_actor(&actor, avatar, SolverOptions::default()).unwrap();
            let mut out = SolvedFrame::new(solver.layout());
            let mut mesh = avatar.mesh.positions.clone();
            let (mut folds, mut frames_folding) = (0, Vec::new());
            for (e, markers) in take.expressions.iter().zip(&frames.markers) {
                let mut frame = MarkerFrame::default();
                for (slot, p) in markers.iter().enumerate() {
                    frame
                        .push(Marker {
                            slot: slot as u16,
                            position: p.to_array(),
                            valid: true,
                        })
                        .unwrap();
                }
                solver.solve_into(&frame, &mut out).unwrap();
                for (&v, p) in solver.mask().iter().zip(&out.vertices) {
                    mesh[v as usize] = *p;
                }
                let rest = &avatar.mesh.positions;
                let mut f = metrics::flipped_triangles(&avatar.mesh.triangles, rest, &mesh);
                if ai == 0 {
                    shapes.blend_into(&e.weights, rest, &mut truth).unwrap();
                    let t = metrics::flipped_triangles(&avatar.mesh.triangles, rest, &truth);
                    f.retain(|x| !t.contains(x));
                }
                if !f.is_empty() {
                    frames_folding.push(format!("{} {}", e.name, f.len()));
                }
                folds += f.len();
            }
            eprintln!(
                "{}, {}: {folds} folded over {} frames ({})",
                take.name,
                avatar.name,
                take.expressions.len(),
                frames_folding.join(", ")
            );
            assert!(
                folds <= most[ai][ti],
                "{} {}: {folds} folded, at most {}",
                take.name,
                avatar.name,
                most[ai][ti]
            );
        }
    }
}
