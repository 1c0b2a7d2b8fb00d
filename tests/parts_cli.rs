//! What follows the mask, through the command line: a simulator take of the ICT performer
//! replayed with `facebridge replay take.pcapng --fixed-clock --speed max --out obj:DIR`. By
//! default ICT's lower teeth, gums and tongue (its `[jaw]`) turn with the jaw in the OBJ frames,
//! close to the truth; with `[solver] jaw = false` in a config file they stay at rest. `preview`
//! draws them where the solver put them.

mod common;

use std::path::Path;

use facebridge::rig::{Blendshapes, Rig};
use facebridge::sim::performance::{Performance, PerformanceConfig};
use glam::Vec3;

use common::cli::facebridge;
use common::obj::read_frame_obj;
use common::sim_log::{sim_take_with, RATE};

fn root() -> &'static Path {
    Path::new(env!("CARGO_MANIFEST_DIR"))
}

/// The simulator's default ICT performance on a short loop, so a short take opens the jaw.
fn performance() -> PerformanceConfig {
    PerformanceConfig {
        loop_seconds: 4.0,
        ..PerformanceConfig::default()
    }
}

/// A 4 s simulator take of the ICT performer in a temporary folder, with the rig, its
/// blendshapes and the performance that played it (the truth).
struct Take {
    rig: Rig,
    shapes: Blendshapes,
    perf: Performance,
    dir: tempfile::TempDir,
    take: std::path::PathBuf,
}

impl Take {
    fn new() -> Take {
        let rig = Rig::load(&root().join("configs/rigs/ict.toml")).unwrap();
        let shapes = Blendshapes::load(&root().join("assets/ict_facekit/expressions.fbbs"))
            .unwrap()
            .scaled(rig.metres_per_unit);
        let dir = tempfile::tempdir().unwrap();
        let take = dir.path().join("take.pcapng");
        sim_take_with(&take, 4 * RATE, |c| c.performance = performance());
        let perf = Performance::from_rig(
            &rig,
            shapes.clone(),
            PerformanceConfig {
                rate_hz: RATE as f64,
                ..performance()
            },
        )
        .unwrap();
        Take {
            rig,
            shapes,
            perf,
            dir,
            take,
        }
    }
}

/// Replays `take` into `dir` as OBJ frames, with `config` (a config file) when given.
fn replay(take: &Path, dir: &Path, config: Option<&Path>) {
    std::fs::create_dir_all(dir).unwrap();
    let out = format!("obj:{}", dir.display());
    let mut args = vec![
        "replay".to_string(),
        take.display().to_string(),
        "--fixed-clock".into(),
        "--speed".into(),
        "max".into(),
        "--out".into(),
        out,
    ];
    if let Some(c) = config {
        args.extend(["--config".into(), c.display().to_string()]);
    }
    let (code, stdout, stderr) = facebridge(&args);
    assert_eq!(code, 0, "{stdout}\n{stderr}");
}

/// Per OBJ frame in `dir` where the truth moves the jaw's parts by more than 5 mm on average:
/// (the parts' mean error against the truth, their mean truth displacement), metres.
fn jaw_errors(dir: &Path, rig: &Rig, shapes: &Blendshapes, perf: &Performance) -> Vec<(f64, f64)> {
    let parts = &rig.jaw.as_ref().unwrap().vertices;
    let mut w = vec![0.0f32; perf.shape_count()];
    let mut truth = vec![Vec3::ZERO; rig.mesh.vertex_count()];
    let mut out = Vec::new();
    for frame in 1..=(4 * RATE as u32) {
        if !dir
            .join(facebridge::io::files::obj_file_name(frame))
            .exists()
        {
            continue;
        }
        let got = read_frame_obj(dir, frame);
        assert_eq!(got.len(), rig.mesh.vertex_count());
        perf.weights_into(u64::from(frame), &mut w);
        shapes
            .blend_into(&w, &rig.mesh.positions, &mut truth)
            .unwrap();
        let (mut e, mut moved) = (0.0f64, 0.0f64);
        for &v in parts {
            let t = truth[v as usize].as_dvec3();
            e += got[v as usize].as_dvec3().distance(t);
            moved += rig.mesh.positions[v as usize].as_dvec3().distance(t);
        }
        let n = parts.len() as f64;
        if moved / n > 5e-3 {
            out.push((e / n, moved / n));
        }
    }
    out
}

#[test]
fn replay_to_obj_turns_icts_lower_teeth_with_the_jaw_unless_configured_off() {
    let Take {
        rig,
        shapes,
        perf,
        dir,
        take,
    } = Take::new();
    let off = dir.path().join("off.toml");
    std::fs::write(&off, "[solver]\njaw = false\n").unwrap();
    replay(&take, &dir.path().join("on"), None);
    replay(&take, &dir.path().join("off"), Some(&off));
    let on = jaw_errors(&dir.path().join("on"), &rig, &shapes, &perf);
    let off = jaw_errors(&dir.path().join("off"), &rig, &shapes, &perf);
    assert!(
        on.len() > 20 && on.len() == off.len(),
        "{} / {}",
        on.len(),
        off.len()
    );
    let mean =
        |v: &[(f64, f64)], f: fn(&(f64, f64)) -> f64| v.iter().map(f).sum::<f64>() / v.len() as f64;
    let (e_on, e_off, moved) = (mean(&on, |x| x.0), mean(&off, |x| x.0), mean(&on, |x| x.1));
    eprintln!(
        "{} jaw frames: jaw parts' mean error {:.2} mm following, {:.2} mm still (truth moves them {:.2} mm)",
        on.len(),
        e_on * 1e3,
        e_off * 1e3,
        moved * 1e3
    );
    // Still, the error is the truth's motion; following, a small part of it.
    assert!((e_off - moved).abs() < 1e-4, "{e_off} vs {moved}");
    assert!(e_on < 0.25 * e_off, "{e_on} vs {e_off}");
}

/// `facebridge preview` at the take's widest jaw opening draws the turned jaw: the picture
/// differs from the one with `[solver] jaw = false` (before, preview drew only the rig's mask,
/// so the two were the same), and only in the mouth, below the nose.
#[test]
fn preview_draws_the_jaw_where_the_solver_turned_it() {
    let Take {
        shapes,
        perf,
        dir,
        take,
        ..
    } = Take::new();
    let jaw = shapes.index_of("jawOpen").unwrap();
    let mut w = vec![0.0f32; perf.shape_count()];
    let (mut best, mut at) = (0.0f32, 0u64);
    for frame in 0..4 * RATE {
        perf.weights_into(frame, &mut w);
        if w[jaw] > best {
            (best, at) = (w[jaw], frame);
        }
    }
    assert!(best > 0.5, "the take opens the jaw: {best}");
    let off = dir.path().join("off.toml");
    std::fs::write(&off, "[solver]\njaw = false\n").unwrap();
    let seconds = format!("{:.4}", at as f64 / RATE as f64);
    let draw = |name: &str, config: Option<&Path>| {
        let out = dir.path().join(name);
        let mut args = vec![
            "preview".to_string(),
            take.display().to_string(),
            "--at".into(),
            seconds.clone(),
            "--size".into(),
            "200x200".into(),
            "-o".into(),
            out.display().to_string(),
        ];
        if let Some(c) = config {
            args.extend(["--config".into(), c.display().to_string()]);
        }
        let (code, stdout, stderr) = facebridge(&args);
        assert_eq!(code, 0, "{stdout}\n{stderr}");
        let decoder = png::Decoder::new(std::io::Cursor::new(std::fs::read(&out).unwrap()));
        let mut reader = decoder.read_info().unwrap();
        let mut buf = vec![0; reader.output_buffer_size().unwrap()];
        let f = reader.next_frame(&mut buf).unwrap();
        buf.truncate(f.buffer_size());
        (f.width as usize, buf)
    };
    let (width, on) = draw("on.png", None);
    let (_, still) = draw("still.png", Some(&off));
    let changed: Vec<usize> = on
        .chunks_exact(3)
        .zip(still.chunks_exact(3))
        .enumerate()
        .filter(|(_, (a, b))| a != b)
        .map(|(i, _)| i / width)
        .collect();
    eprintln!(
        "jawOpen {best:.2} at {seconds} s: {} pixels differ, rows {:?}..{:?}",
        changed.len(),
        changed.first(),
        changed.last()
    );
    assert!(changed.len() > 20, "{} pixels differ", changed.len());
    // The face fills the picture from the brows to below the chin: the mouth is in its lower
    // half.
    assert!(changed.iter().all(|&row| row > 200 / 3), "{changed:?}");
}
