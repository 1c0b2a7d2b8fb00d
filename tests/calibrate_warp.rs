//! Issue #10's "done when", through the command line: a take of **another person's face** (the
//! simulator's `warp:SEED` performer — the ICT face with other proportions and local bumps — with
//! head motion, 0.2 mm marker noise and a 0.5 s neutral hold), then
//!
//! ```text
//! facebridge calibrate take.pcapng --seconds 0.4 --out actor.toml
//! facebridge replay take.pcapng --actor actor.toml --avatar configs/rigs/ict.toml --out obj:DIR
//! ```
//!
//! The truth on the ICT avatar is known: the unwarped expression (the take's blendshape weights on
//! the ICT mesh). The OBJ frames are compared with it over the avatar's face mask, beside doing
//! nothing (the rest mesh) and beside bridging with the ICT mesh as the actor (what the bridge
//! assumed before calibration: the performer *is* the avatar).

mod common;

use std::path::{Path, PathBuf};

use facebridge::rig::{Blendshapes, Rig};
use facebridge::sim::performance::{Performance, PerformanceConfig};
use facebridge::sim::performer::Performer;
use glam::Vec3;

use common::cli::facebridge;
use common::obj::read_frame_obj;
use common::sim_log::{sim_take_with, RATE};

const NEUTRAL_S: f64 = 0.5;
/// The performance's loop, seconds: short, so that a short take goes through its expressions
/// (jaw, brows, smiles, blinks) soon after the neutral hold.
const LOOP_S: f64 = 4.0;
/// The replayed (scored) span of the take, seconds: after the hold and the fade-in.
const SCORED: (f64, f64) = (1.5, 2.75);

fn root() -> &'static Path {
    Path::new(env!("CARGO_MANIFEST_DIR"))
}

fn ict() -> Rig {
    Rig::load(&root().join("configs/rigs/ict.toml")).unwrap()
}

fn shapes(rig: &Rig) -> Blendshapes {
    Blendshapes::load(&root().join("assets/ict_facekit/expressions.fbbs"))
        .unwrap()
        .scaled(rig.metres_per_unit)
}

fn config(seed: u64) -> PerformanceConfig {
    PerformanceConfig {
        seed: 5,
        performer: Performer::Warp { seed },
        head_motion: true,
        noise_mm: 0.2,
        neutral_s: NEUTRAL_S,
        loop_seconds: LOOP_S,
        ..PerformanceConfig::default()
    }
}

fn s(p: &Path) -> &str {
    p.to_str().unwrap()
}

/// Replays the scored span of `take` with `actor` onto ICT into `dir`, as OBJ frames.
fn replay(take: &Path, actor: &Path, dir: &Path) {
    std::fs::create_dir_all(dir).unwrap();
    let out = format!("obj:{}", dir.display());
    let (from, to) = (SCORED.0.to_string(), SCORED.1.to_string());
    let (code, stdout, stderr) = facebridge(&[
        "replay",
        s(take),
        "--fixed-clock",
        "--speed",
        "max",
        "--from",
        &from,
        "--to",
        &to,
        "--actor",
        s(actor),
        "--avatar",
        s(&root().join("configs/rigs/ict.toml")),
        "--out",
        &out,
    ]);
    assert_eq!(code, 0, "{stdout}\n{stderr}");
}

/// Mean over the scored frames of the mean distance over the face mask, for the OBJ frames in
/// `dir` and for doing nothing (the rest mesh), against the truth.
fn errors(dir: &Path, rig: &Rig, shapes: &Blendshapes, perf: &Performance) -> (f64, f64, usize) {
    let mut w = vec![0.0f32; perf.shape_count()];
    let mut truth = vec![Vec3::ZERO; rig.mesh.vertex_count()];
    let (mut bridged, mut nothing, mut frames) = (0.0f64, 0.0f64, 0usize);
    let first = (SCORED.0 * RATE as f64).ceil() as u32 + 1;
    let last = (SCORED.1 * RATE as f64).floor() as u32 - 1;
    for frame in first..=last {
        let p = dir.join(facebridge::io::files::obj_file_name(frame));
        if !p.exists() {
            continue;
        }
        let out = read_frame_obj(dir, frame);
        assert_eq!(out.len(), rig.mesh.vertex_count());
        perf.weights_into(u64::from(frame), &mut w);
        shapes
            .blend_into(&w, &rig.mesh.positions, &mut truth)
            .unwrap();
        let (mut b, mut z) = (0.0f64, 0.0f64);
        for &v in &rig.mask {
            let t = truth[v as usize].as_dvec3();
            b += out[v as usize].as_dvec3().distance(t);
            z += rig.mesh.positions[v as usize].as_dvec3().distance(t);
        }
        bridged += b / rig.mask.len() as f64;
        nothing += z / rig.mask.len() as f64;
        frames += 1;
    }
    assert!(frames > 0, "no OBJ frames in {}", dir.display());
    (bridged / frames as f64, nothing / frames as f64, frames)
}

fn calibrate(take: &Path, out: &Path) -> String {
    let (code, stdout, stderr) =
        facebridge(&["calibrate", s(take), "--seconds", "0.4", "--out", s(out)]);
    assert_eq!(code, 0, "{stdout}\n{stderr}");
    assert!(out.exists());
    stdout
}

#[test]
fn a_warped_performer_calibrated_from_its_neutral_drives_the_ict_avatar_close_to_the_truth() {
    let rig = ict();
    let shapes = shapes(&rig);
    for seed in [3u64, 8] {
        let dir = tempfile::tempdir().unwrap();
        let take: PathBuf = dir.path().join("take.pcapng");
        let frames = (SCORED.1 * RATE as f64) as u64 + RATE / 2;
        sim_take_with(&take, frames, |c| c.performance = config(seed));
        let actor = dir.path().join("actor.toml");
        let said = calibrate(&take, &actor);
        assert!(said.contains("calibrated 33 markers"), "{said}");

        replay(&take, &actor, &dir.path().join("cal"));
        replay(&take, &rig.file, &dir.path().join("mesh"));
        let perf = Performance::from_rig(
            &rig,
            shapes.clone(),
            PerformanceConfig {
                rate_hz: RATE as f64,
                ..config(seed)
            },
        )
        .unwrap();
        let (cal, nothing, n_cal) = errors(&dir.path().join("cal"), &rig, &shapes, &perf);
        let (mesh, _, n_mesh) = errors(&dir.path().join("mesh"), &rig, &shapes, &perf);
        eprintln!(
            "warp:{seed}: {n_cal} frames; mean mask error: calibrated {:.3} mm ({:.2}× doing nothing), \
             ICT mesh as the actor {:.3} mm ({:.2}×), doing nothing {:.3} mm",
            cal * 1e3,
            cal / nothing,
            mesh * 1e3,
            mesh / nothing,
            nothing * 1e3
        );
        assert_eq!(n_cal, n_mesh);
        assert!(n_cal as u64 > RATE, "{n_cal} frames");
        assert!(
            nothing > 0.5e-3,
            "the scored span has expressions: {nothing} m"
        );
        // Calibrated: well under doing nothing; the uncalibrated actor (the ICT mesh's neutral
        // for another person's face) is far worse.
        assert!(cal < 0.6 * nothing, "calibrated {cal} vs nothing {nothing}");
        assert!(
            mesh > 1.5 * cal,
            "ICT mesh actor {mesh} vs calibrated {cal}"
        );
    }
}
