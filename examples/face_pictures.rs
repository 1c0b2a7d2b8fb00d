//! Truth beside result, as a person sees it: front orthographic, flat-shaded, z-buffered pictures
//! of the shipped avatars driven by the ICT-FaceKit performer (its blendshapes), for the
//! deformation before and after session 3's per-region reach (docs/method.md §3). Writes into the
//! given folder:
//!
//! * `deform-ict.png` — rows: truth (the blended ICT mesh), before (`ClusterOptions::UNIFORM_2`),
//!   after (the default); columns: the expressions below.
//! * `deform-ict-mouth.png` — the mouth and chin at jaw-open, truth / before / after.
//! * (`reference` only) `reference-ict-blink.png` — the left eye at the blink, truth / reference /
//!   default / default with the skirt and the lid followers.
//! * `deform-mediapipe.png`, `deform-lee_perry_smith.png` — rows: before, after (no truth).
//! * (`border` only) `border-mediapipe.png`, `border-lee_perry_smith.png` — the cuts the mask
//!   leaves between the lips and the lids, still beside following; `border-ict-mouth.png`.
//!
//! Drawn with the project's rasteriser (`facebridge::render`, what `facebridge preview` uses): front
//! orthographic, flat-shaded grey on white; back faces (a triangle folded over, or the inside of
//! the mouth seen through it) are drawn dark grey (`RenderOptions::back_face`).
//!
//! With a second argument `reference`, the "before" rows are the score's reference setting
//! (`facebridge::score::takes::reference_method`, issue 10's simple reference), a last row adds
//! the default with a 12 mm skirt (`deform::with_skirt`: the mouth and eye sockets follow the
//! rims) and the lid shells and lashes following the lids (`deform::with_lid_followers`), and
//! the files are named `reference-*.png`. With `first-order`, the "before" rows are the default
//! without its first-order weights (`first_order: 0`, the session-5 default) and the files are
//! named `first-order-*.png`. With `stable`, the "before" rows are the default with the stable
//! points passing all their motion (`stable_share: 1`, the session-6 default), files
//! `stable-*.png`.
//!
//! `parts` and `lids` draw what follows the mask on ICT (see [`parts`]); `eyes` draws ICT's left
//! eye at a blink, a half blink, a narrowed eye and browDown (see [`eyes`]); `stop` draws every
//! avatar's left eye without and with the lids' stop at the closed eye (see [`stop`]);
//! `placement` draws Lee Perry-Smith's mouth with its session-9 lip and chin points beside
//! today's (see [`placement`]).
//!
//! ```text
//! cargo run --release --example face_pictures -- docs/img [reference | first-order | stable | parts | lids | eyes | border | stop | placement]
//! ```

use std::path::{Path, PathBuf};
use std::process::ExitCode;

use facebridge::deform::metrics;
use facebridge::deform::{ClusterOptions, Followers};
use facebridge::render::{
    png, Camera, Image, Projection, RenderOptions, Renderer, Rgb, Shading, View as CameraView,
};

/// Everything that could follow the mask in session 6: the jaw, the lid pieces and a 12 mm skirt
/// (the mouth socket then follows the skirt, not [`Followers::socket`]).
const ALL: Followers = Followers {
    jaw: true,
    socket: false,
    lid_turn: false,
    lid_followers: true,
    skirt: 0.012,
    eye_sockets: 0.0,
    lid_stop: false,
};
use facebridge::rig::{Blendshapes, Rig};
use glam::Vec3;

/// The expressions drawn, as blend weights by ICT shape name: the review's four, then held-out
/// mixes no default was chosen on.
const EXPRESSIONS: [(&str, &[(&str, f32)]); 6] = [
    ("jawOpen", &[("jawOpen", 1.0)]),
    (
        "jawOpen + smile",
        &[
            ("jawOpen", 1.0),
            ("mouthSmile_L", 1.0),
            ("mouthSmile_R", 1.0),
        ],
    ),
    (
        "pucker + browDown",
        &[
            ("mouthPucker", 1.0),
            ("browDown_L", 1.0),
            ("browDown_R", 1.0),
        ],
    ),
    ("blink", &[("eyeBlink_L", 1.0), ("eyeBlink_R", 1.0)]),
    (
        "smirk + brow",
        &[
            ("mouthSmile_L", 1.0),
            ("browInnerUp_R", 0.8),
            ("jawOpen", 0.3),
        ],
    ),
    ("half jaw + wink", &[("jawOpen", 0.5), ("eyeBlink_L", 1.0)]),
];

fn main() -> ExitCode {
    let args: Vec<String> = std::env::args().collect();
    let before = match args.get(2).map(String::as_str) {
        None => ("deform", ClusterOptions::UNIFORM_2),
        Some("parts") => ("parts", ClusterOptions::default()),
        Some("lids") => ("lids", ClusterOptions::default()),
        Some("eyes") => ("eyes", ClusterOptions::default()),
        Some("border") => ("border", ClusterOptions::default()),
        Some("stop") => ("stop", ClusterOptions::default()),
        Some("placement") => ("placement", ClusterOptions::default()),
        Some("reference") => (
            "reference",
            facebridge::score::takes::reference_method().cluster,
        ),
        Some("first-order") => (
            "first-order",
            ClusterOptions {
                first_order: 0.0,
                stable_share: 1.0,
                ..ClusterOptions::default()
            },
        ),
        Some("stable") => (
            "stable",
            ClusterOptions {
                stable_share: 1.0,
                ..ClusterOptions::default()
            },
        ),
        Some(_) => {
            eprintln!(
                "usage: face_pictures <output folder> [reference | first-order | stable | parts | lids | eyes | border | stop | placement]"
            );
            return ExitCode::from(2);
        }
    };
    if args.len() < 2 || args.len() > 3 {
        eprintln!(
            "usage: face_pictures <output folder> [reference | first-order | stable | parts | lids | eyes | border | stop | placement]"
        );
        return ExitCode::from(2);
    }
    let out = Path::new(&args[1]);
    let done = match before.0 {
        "stop" => stop(out),
        "border" => border(out),
        "placement" => placement(out),
        "eyes" => eyes(out),
        "parts" | "lids" => parts(out, before.0 == "lids"),
        _ => run(out, before),
    };
    match done {
        Ok(()) => ExitCode::SUCCESS,
        Err(e) => {
            eprintln!("error: {e}");
            ExitCode::FAILURE
        }
    }
}

/// One weight vector over `shapes` per expression (its shapes by name, each with its weight).
fn shape_weights<'a>(
    shapes: &Blendshapes,
    expressions: impl IntoIterator<Item = &'a [(&'a str, f32)]>,
) -> Result<Vec<Vec<f32>>, String> {
    let mut weights = Vec::new();
    for parts in expressions {
        let mut w = vec![0.0; shapes.len()];
        for (s, x) in parts {
            w[shapes.index_of(s).ok_or(format!("no shape {s}"))?] = *x;
        }
        weights.push(w);
    }
    Ok(weights)
}

fn run(out: &Path, (prefix, before_opts): (&str, ClusterOptions)) -> Result<(), String> {
    let root = PathBuf::from(env!("CARGO_MANIFEST_DIR"));
    let load = |name: &str| {
        Rig::load(&root.join(format!("configs/rigs/{name}.toml"))).map_err(|e| e.to_string())
    };
    let ict = load("ict")?;
    let shapes = Blendshapes::load(&root.join("assets/ict_facekit/expressions.fbbs"))
        .map_err(|e| e.to_string())?
        .to_metres();
    let weights = shape_weights(&shapes, EXPRESSIONS.iter().map(|e| e.1))?;
    for name in ["ict", "mediapipe", "lee_perry_smith"] {
        let avatar = load(name)?;
        // Both rows with what follows the mask by default (the jaw), so they differ in the mask.
        let before = metrics::drive_extended(
            &ict,
            &shapes,
            &weights,
            &avatar,
            before_opts,
            Followers::DEFAULT,
        )
        .map_err(|e| e.to_string())?;
        // The bridge's default: the mask and the jaw's parts.
        let after = metrics::drive_extended(
            &ict,
            &shapes,
            &weights,
            &avatar,
            ClusterOptions::default(),
            Followers::DEFAULT,
        )
        .map_err(|e| e.to_string())?;
        // In the reference comparison, a last row with everything that can follow the mask.
        let skirted = (prefix == "reference")
            .then(|| {
                metrics::drive_extended(
                    &ict,
                    &shapes,
                    &weights,
                    &avatar,
                    ClusterOptions::default(),
                    ALL,
                )
            })
            .transpose()
            .map_err(|e| e.to_string())?;
        let mut rows = Vec::new();
        if name == "ict" {
            let truth = truth(&ict, &shapes, &weights)?;
            // The mouth at jaw-open, larger.
            let mouth = mouth_view(&avatar);
            let mut shown = vec![&truth[0], &before.frames[0], &after.frames[0]];
            if let Some(s) = &skirted {
                shown.push(&s.frames[0]);
            }
            let panels = shown
                .iter()
                .map(|m| render(&avatar.mesh.triangles, m, mouth, 300))
                .collect::<Result<Vec<_>, _>>()?;
            write_png(&out.join(format!("{prefix}-ict-mouth.png")), &row(&panels))?;
            // The blink, the left eye, larger: truth, before, after (and the last row's).
            if let Some(s) = &skirted {
                let eye = eye_view(&avatar);
                let panels = [&truth[3], &before.frames[3], &after.frames[3], &s.frames[3]]
                    .iter()
                    .map(|m| render(&avatar.mesh.triangles, m, eye, 300))
                    .collect::<Result<Vec<_>, _>>()?;
                write_png(&out.join(format!("{prefix}-ict-blink.png")), &row(&panels))?;
            }
            rows.push(truth);
        }
        rows.push(before.frames);
        rows.push(after.frames);
        if let Some(s) = skirted {
            rows.push(s.frames);
        }
        let view = face_view(&avatar);
        let sheet = rows
            .iter()
            .map(|frames| {
                frames
                    .iter()
                    .map(|m| render(&avatar.mesh.triangles, m, view, 170))
                    .collect::<Result<Vec<_>, _>>()
                    .map(|panels| row(&panels))
            })
            .collect::<Result<Vec<_>, _>>()?;
        write_png(&out.join(format!("{prefix}-{name}.png")), &column(&sheet))?;
    }
    Ok(())
}

/// `parts`: what follows the mask on ICT, truth beside result. `parts-ict-mouth.png`: rows
/// jawOpen, jawOpen + smile, half jaw + wink; columns truth, the mask alone (session 5's
/// default), session 6's default (the jaw follows, the mouth socket still), everything of
/// session 6 (jaw, lid pieces, 12 mm skirt). `parts-ict-blink.png`: the left eye at the blink
/// and at the wink of half jaw + wink: truth, session 6's default, with the lid followers.
/// `socket-ict-mouth.png`: rows jawOpen, jawOpen + smile, half jaw + wink, smirk + brow; columns
/// truth, the mouth socket still (session 6), the default (the socket follows the rims and the
/// jaw, session 7). With `lids` only `lids-ict-blink.png`: the left eye at the blink and at the
/// wink of half jaw + wink; columns truth, the lashes still (session 7's default), the default
/// (the upper lashes turn about the eyeball), the default with the lid followers.
fn parts(out: &Path, lids_only: bool) -> Result<(), String> {
    let root = PathBuf::from(env!("CARGO_MANIFEST_DIR"));
    let ict = Rig::load(&root.join("configs/rigs/ict.toml")).map_err(|e| e.to_string())?;
    let shapes = Blendshapes::load(&root.join("assets/ict_facekit/expressions.fbbs"))
        .map_err(|e| e.to_string())?
        .to_metres();
    let weights = shape_weights(&shapes, [0usize, 1, 5, 3, 4].map(|i| EXPRESSIONS[i].1))?;
    let drive = |f: Followers| {
        metrics::drive_extended(&ict, &shapes, &weights, &ict, ClusterOptions::default(), f)
            .map(|d| d.frames)
            .map_err(|e| e.to_string())
    };
    // Session 6's default: the jaw, the mouth socket still.
    let jaw_only = Followers {
        socket: false,
        ..Followers::DEFAULT
    };
    let lids = Followers {
        lid_followers: true,
        ..jaw_only
    };
    let truth = truth(&ict, &shapes, &weights)?;
    let tri = &ict.mesh.triangles;
    let eye = eye_view(&ict);
    if lids_only {
        let still = Followers {
            lid_turn: false,
            ..Followers::DEFAULT
        };
        let followed = Followers {
            lid_followers: true,
            ..Followers::DEFAULT
        };
        let shown = [
            truth.clone(),
            drive(still)?,
            drive(Followers::DEFAULT)?,
            drive(followed)?,
        ];
        let sheet = sheet(tri, &shown.each_ref(), [3, 2].map(|i| (i, eye)), 300)?;
        return write_png(&out.join("lids-ict-blink.png"), &sheet);
    }
    let (mask, default, all, lidded, socket) = (
        drive(Followers::NONE)?,
        drive(jaw_only)?,
        drive(ALL)?,
        drive(lids)?,
        drive(Followers::DEFAULT)?,
    );
    let mouth = mouth_view(&ict);
    let columns = [&truth, &mask, &default, &all];
    let parts_mouth = sheet(tri, &columns, (0..3).map(|i| (i, mouth)), 260)?;
    write_png(&out.join("parts-ict-mouth.png"), &parts_mouth)?;
    let columns = [&truth, &default, &socket];
    let socket_mouth = sheet(tri, &columns, [0, 1, 2, 4].map(|i| (i, mouth)), 260)?;
    write_png(&out.join("socket-ict-mouth.png"), &socket_mouth)?;
    let columns = [&truth, &default, &lidded];
    let blink = sheet(tri, &columns, [3, 2].map(|i| (i, eye)), 300)?;
    write_png(&out.join("parts-ict-blink.png"), &blink)
}

/// The lid pictures of session 8 (the eye sockets that follow the lid rims):
/// `eyes-ict.png`, ICT's left eye; rows blink, half blink, a narrowed eye (0.35 blink + 0.7
/// browDown, ICT has no squint shape), browDown; columns truth, the eye sockets still (session
/// 7's default), the default.
fn eyes(out: &Path) -> Result<(), String> {
    let root = PathBuf::from(env!("CARGO_MANIFEST_DIR"));
    let ict = Rig::load(&root.join("configs/rigs/ict.toml")).map_err(|e| e.to_string())?;
    let shapes = Blendshapes::load(&root.join("assets/ict_facekit/expressions.fbbs"))
        .map_err(|e| e.to_string())?
        .to_metres();
    let shown: [&[(&str, f32)]; 4] = [
        &[("eyeBlink_L", 1.0)],
        &[("eyeBlink_L", 0.5)],
        &[("eyeBlink_L", 0.35), ("browDown_L", 0.7)],
        &[("browDown_L", 1.0)],
    ];
    let weights = shape_weights(&shapes, shown.iter().copied())?;
    let drive = |f: Followers| {
        metrics::drive_extended(&ict, &shapes, &weights, &ict, ClusterOptions::default(), f)
            .map(|d| d.frames)
            .map_err(|e| e.to_string())
    };
    let still = Followers {
        eye_sockets: 0.0,
        ..Followers::DEFAULT
    };
    let columns = [
        truth(&ict, &shapes, &weights)?,
        drive(still)?,
        drive(Followers::DEFAULT)?,
    ];
    let eye = eye_view(&ict);
    let rows = (0..weights.len()).map(|i| (i, eye));
    let sheet = sheet(&ict.mesh.triangles, &columns.each_ref(), rows, 300)?;
    write_png(&out.join("eyes-ict.png"), &sheet)
}

/// `border`: the cuts the masks leave, before (`[solver] socket = false`: still) beside after (the
/// default: they follow the rims), for the avatars without a truth. `border-<avatar>.png`: rows
/// jawOpen, jawOpen + smile (the mouth), blink (the left eye); columns still, following. And
/// `border-ict-mouth.png`: ICT's mouth at jawOpen, jawOpen + smile and smirk + brow, truth beside
/// the default.
/// Lee Perry-Smith's lip and chin points before session 10 (name, vertex): the lip points at the
/// lips' contact, the chin 5 mm below its pogonion. `configs/rigs/lee_perry_smith.toml` places
/// them where ICT's sit (the vermilion borders, the pogonion).
const SESSION9_LIPS: [(&str, u32); 7] = [
    ("UpperLipC", 2649),
    ("UpperLipL", 2472),
    ("UpperLipR", 7153),
    ("LowerLipC", 2920),
    ("LowerLipL", 2919),
    ("LowerLipR", 7561),
    ("Chin", 7458),
];

/// `placement-lee_perry_smith.png`: the mouth at jawOpen, jawOpen + smile and smirk + brow
/// (rows), with the session-9 lip and chin points (left) and today's (right); both framed on
/// today's points.
fn placement(out: &Path) -> Result<(), String> {
    let root = PathBuf::from(env!("CARGO_MANIFEST_DIR"));
    let file = root.join("configs/rigs/lee_perry_smith.toml");
    let load = |p: &Path| Rig::load(p).map_err(|e| e.to_string());
    let (ict, today) = (load(&root.join("configs/rigs/ict.toml"))?, load(&file)?);
    // The same rig file with the old vertices, beside it (its mesh path is relative).
    let mut text =
        std::fs::read_to_string(&file).map_err(|e| format!("{}: {e}", file.display()))?;
    for (name, vertex) in SESSION9_LIPS {
        let now = today.feature_points[today.fp_index(name).ok_or(name)?].vertex;
        let (from, to) = (format!("\"{name}\","), format!("vertex = {now},"));
        let at = text.find(&from).ok_or(name)?;
        let end = at + text[at..].find('\n').ok_or(name)?;
        let line = text[at..end].replacen(&to, &format!("vertex = {vertex},"), 1);
        text.replace_range(at..end, &line);
    }
    let old_file = root.join("configs/rigs/.session9-lee_perry_smith.toml");
    std::fs::write(&old_file, text).map_err(|e| format!("{}: {e}", old_file.display()))?;
    let old = load(&old_file);
    let _ = std::fs::remove_file(&old_file);
    let old = old?;
    let shapes = Blendshapes::load(&root.join("assets/ict_facekit/expressions.fbbs"))
        .map_err(|e| e.to_string())?
        .to_metres();
    let weights = shape_weights(&shapes, [0usize, 1, 4].map(|i| EXPRESSIONS[i].1))?;
    let drive = |avatar: &Rig| {
        metrics::drive_extended(
            &ict,
            &shapes,
            &weights,
            avatar,
            ClusterOptions::default(),
            Followers::DEFAULT,
        )
        .map(|d| d.frames)
        .map_err(|e| e.to_string())
    };
    let (before, after) = (drive(&old)?, drive(&today)?);
    let mouth = mouth_view(&today);
    let sheet = sheet(
        &today.mesh.triangles,
        &[&before, &after],
        [(0, mouth), (1, mouth), (2, mouth)],
        300,
    )?;
    write_png(&out.join("placement-lee_perry_smith.png"), &sheet)
}

fn border(out: &Path) -> Result<(), String> {
    let root = PathBuf::from(env!("CARGO_MANIFEST_DIR"));
    let load = |name: &str| {
        Rig::load(&root.join(format!("configs/rigs/{name}.toml"))).map_err(|e| e.to_string())
    };
    let ict = load("ict")?;
    let shapes = Blendshapes::load(&root.join("assets/ict_facekit/expressions.fbbs"))
        .map_err(|e| e.to_string())?
        .to_metres();
    let weights = shape_weights(&shapes, [0usize, 1, 3, 4].map(|i| EXPRESSIONS[i].1))?;
    let still = Followers {
        socket: false,
        ..Followers::DEFAULT
    };
    for name in ["mediapipe", "lee_perry_smith"] {
        let avatar = load(name)?;
        let drive = |f: Followers| {
            metrics::drive_extended(
                &ict,
                &shapes,
                &weights,
                &avatar,
                ClusterOptions::default(),
                f,
            )
            .map(|d| d.frames)
            .map_err(|e| e.to_string())
        };
        let (before, after) = (drive(still)?, drive(Followers::DEFAULT)?);
        let tri = &avatar.mesh.triangles;
        let (mouth, eye) = (mouth_view(&avatar), eye_view(&avatar));
        let rows = [(0, mouth), (1, mouth), (2, eye)];
        let sheet = sheet(tri, &[&before, &after], rows, 300)?;
        write_png(&out.join(format!("border-{name}.png")), &sheet)?;
    }
    let truth = truth(&ict, &shapes, &weights)?;
    let default = metrics::drive_extended(
        &ict,
        &shapes,
        &weights,
        &ict,
        ClusterOptions::default(),
        Followers::DEFAULT,
    )
    .map_err(|e| e.to_string())?
    .frames;
    let mouth = mouth_view(&ict);
    let rows = [0, 1, 3].map(|i| (i, mouth));
    let sheet = sheet(&ict.mesh.triangles, &[&truth, &default], rows, 300)?;
    write_png(&out.join("border-ict-mouth.png"), &sheet)
}

/// `stop`: the lids without their stop at the closed eye (`[solver] lid_stop = false`) beside
/// the default (`deform::LidStop`). `stop-<avatar>.png`: the left eye; rows blink, half blink,
/// half jaw + wink; columns (ICT: the truth,) without the stop, the default.
fn stop(out: &Path) -> Result<(), String> {
    let root = PathBuf::from(env!("CARGO_MANIFEST_DIR"));
    let rig = |name: &str| shipped_rig(&root, name);
    let (ict, shapes) = (rig("ict")?, ict_shapes(&root)?);
    let weights = [
        blend(&shapes, &[("eyeBlink_L", 1.0)])?,
        blend(&shapes, &[("eyeBlink_L", 0.5)])?,
        blend(&shapes, &[("jawOpen", 0.5), ("eyeBlink_L", 1.0)])?,
    ];
    let off = Followers {
        lid_stop: false,
        ..Followers::DEFAULT
    };
    for name in ["ict", "mediapipe", "lee_perry_smith"] {
        let avatar = rig(name)?;
        let mut shown = Vec::new();
        if name == "ict" {
            shown.push(truth(&ict, &shapes, &weights)?);
        }
        for f in [off, Followers::DEFAULT] {
            let d =
                metrics::drive_extended(&ict, &shapes, &weights, &avatar, Default::default(), f);
            shown.push(d.map_err(|e| e.to_string())?.frames);
        }
        let eye = eye_view(&avatar);
        let mut rows = Vec::new();
        for i in 0..weights.len() {
            let mut panels = Vec::new();
            for m in &shown {
                panels.push(render(&avatar.mesh.triangles, &m[i], eye, 300)?);
            }
            rows.push(row(&panels));
        }
        write_png(&out.join(format!("stop-{name}.png")), &column(&rows))?;
    }
    Ok(())
}

/// A shipped rig, `configs/rigs/<name>.toml`.
fn shipped_rig(root: &Path, name: &str) -> Result<Rig, String> {
    Rig::load(&root.join(format!("configs/rigs/{name}.toml"))).map_err(|e| e.to_string())
}

/// ICT-FaceKit's expression shapes, in metres.
fn ict_shapes(root: &Path) -> Result<Blendshapes, String> {
    let path = root.join("assets/ict_facekit/expressions.fbbs");
    Ok(Blendshapes::load(&path)
        .map_err(|e| e.to_string())?
        .to_metres())
}

/// Blend weights over `shapes` from (shape name, weight) pairs.
fn blend(shapes: &Blendshapes, parts: &[(&str, f32)]) -> Result<Vec<f32>, String> {
    let mut w = vec![0.0; shapes.len()];
    for (s, x) in parts {
        w[shapes.index_of(s).ok_or(format!("no shape {s}"))?] = *x;
    }
    Ok(w)
}

/// The truth: the ICT mesh blended by each expression's weights.
fn truth(ict: &Rig, shapes: &Blendshapes, weights: &[Vec<f32>]) -> Result<Vec<Vec<Vec3>>, String> {
    weights
        .iter()
        .map(|w| {
            let mut m = vec![Vec3::ZERO; ict.mesh.positions.len()];
            shapes.blend_into(w, &ict.mesh.positions, &mut m).map(|_| m)
        })
        .collect::<Result<_, _>>()
        .map_err(|e| e.to_string())
}

/// An axis-aligned window of the front (x, y) plane, metres.
#[derive(Debug, Clone, Copy)]
struct View {
    x0: f32,
    x1: f32,
    y0: f32,
    y1: f32,
}

fn fp_box(rig: &Rig, names: &[&str]) -> View {
    let mut v = View {
        x0: f32::INFINITY,
        x1: f32::NEG_INFINITY,
        y0: f32::INFINITY,
        y1: f32::NEG_INFINITY,
    };
    for f in &rig.feature_points {
        if names.is_empty() || names.contains(&f.name.as_str()) {
            v.x0 = v.x0.min(f.position.x);
            v.x1 = v.x1.max(f.position.x);
            v.y0 = v.y0.min(f.position.y);
            v.y1 = v.y1.max(f.position.y);
        }
    }
    v
}

/// The whole face: the feature points' box, widened by 30 % sideways and down to below the chin.
fn face_view(rig: &Rig) -> View {
    let b = fp_box(rig, &[]);
    let (w, h) = (b.x1 - b.x0, b.y1 - b.y0);
    View {
        x0: b.x0 - 0.3 * w,
        x1: b.x1 + 0.3 * w,
        y0: b.y0 - 0.35 * h,
        y1: b.y1 + 0.1 * h,
    }
}

/// The mouth and chin: from the nose base down past the chin, as wide as the jaw points.
fn mouth_view(rig: &Rig) -> View {
    let b = fp_box(rig, &["NoseBase", "MouthCornerL", "MouthCornerR", "Chin"]);
    let w = b.x1 - b.x0;
    let h = b.y1 - b.y0;
    View {
        x0: b.x0 - 0.45 * w,
        x1: b.x1 + 0.45 * w,
        y0: b.y0 - 0.6 * h,
        y1: b.y1 + 0.1 * h,
    }
}

fn eye_view(rig: &Rig) -> View {
    let b = fp_box(rig, &["UpperLidL", "LowerLidL", "BrowMidL"]);
    let h = b.y1 - b.y0;
    let (cx, cy) = (0.5 * (b.x0 + b.x1), b.y0 + 0.3 * h);
    View {
        x0: cx - 0.9 * h,
        x1: cx + 0.9 * h,
        y0: cy - 0.55 * h,
        y1: cy + 0.55 * h,
    }
}

/// Panels side by side (top-aligned, white where a panel is shorter).
/// A sheet of panels `width` wide: one row per `(frame, view)`, one panel per column (the frames
/// of one way of deforming), each column's frame drawn through that row's view.
fn sheet(
    triangles: &[[u32; 3]],
    columns: &[&Vec<Vec<Vec3>>],
    rows: impl IntoIterator<Item = (usize, View)>,
    width: u32,
) -> Result<Image, String> {
    let rows = rows
        .into_iter()
        .map(|(i, v)| {
            columns
                .iter()
                .map(|frames| render(triangles, &frames[i], v, width))
                .collect::<Result<Vec<_>, _>>()
                .map(|p| row(&p))
        })
        .collect::<Result<Vec<_>, _>>()?;
    Ok(column(&rows))
}

fn row(parts: &[Image]) -> Image {
    let h = parts.iter().map(|p| p.height).max().unwrap_or(0);
    let w = parts.iter().map(|p| p.width).sum();
    let mut out = Image::new(w, h, WHITE);
    let mut x = 0;
    for p in parts {
        out.blit(p, i64::from(x), 0);
        x += p.width;
    }
    out
}

/// Rows one under the other (left-aligned).
fn column(parts: &[Image]) -> Image {
    let w = parts.iter().map(|p| p.width).max().unwrap_or(0);
    let h = parts.iter().map(|p| p.height).sum();
    let mut out = Image::new(w, h, WHITE);
    let mut y = 0;
    for p in parts {
        out.blit(p, 0, i64::from(y));
        y += p.height;
    }
    out
}

const WHITE: Rgb = [255; 3];

/// Front orthographic view of the window `v` (looking down −Z, Y up), `width` pixels wide, with
/// the project's rasteriser (`facebridge::render`, as `facebridge preview` draws): flat Lambert
/// shading in grey from a light above the viewer, on white; back faces (folds, the mouth's
/// inside) dark grey.
fn render(triangles: &[[u32; 3]], p: &[Vec3], v: View, width: u32) -> Result<Image, String> {
    let height = ((v.y1 - v.y0) * width as f32 / (v.x1 - v.x0)).round() as u32;
    let window = [Vec3::new(v.x0, v.y0, 0.0), Vec3::new(v.x1, v.y1, 0.0)];
    let camera = Camera::framing(
        &window,
        p,
        CameraView::Front,
        Projection::Orthographic,
        width,
        height,
        0.0,
    )
    .map_err(|e| e.to_string())?;
    let options = RenderOptions {
        shading: Shading::Flat,
        color: [250; 3],
        background: WHITE,
        light: Vec3::new(0.25, 0.45, 1.0),
        ambient: 0.16,
        back_face: Some([45; 3]),
    };
    let mut img = Image::new(width, height, WHITE);
    Renderer::new().render_into(&camera, p, triangles, &options, &mut img);
    Ok(img)
}

fn write_png(path: &Path, img: &Image) -> Result<(), String> {
    let bytes = png::encode_png(img).map_err(|e| format!("{}: {e}", path.display()))?;
    std::fs::write(path, bytes).map_err(|e| format!("{}: {e}", path.display()))
}
