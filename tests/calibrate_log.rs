//! `facebridge calibrate LOG` on simulator takes (head motion, 0.2 mm noise, a neutral hold at
//! the start): the estimated neutral matches the ICT rig's marker vertices within noise; a
//! moving window, a take without a neutral, a missing marker and too few frames give named
//! errors and write nothing; `replay --actor actor.toml` on the take is as good as the ICT mesh
//! actor; every shipped avatar runs from the calibrated actor; `replay --calibrate`.

mod common;

use std::path::{Path, PathBuf};
use std::sync::OnceLock;

use facebridge::rig::{ActorRig, Rig};
use facebridge::sim::performance::{HeadPose, Performance, PerformanceConfig};
use glam::{Quat, Vec3};

use common::cli::facebridge;
use common::jsonl::{json_vec3, read_jsonl};
use common::sim_log::{sim_take_with, RATE};

const NEUTRAL_S: f64 = 1.0;
/// 11 s: the simulator's expressions build up slowly (jaw 0.6, brows 0.8 at 10–11 s).
const FRAMES: u64 = 11 * RATE;

fn take_config() -> PerformanceConfig {
    PerformanceConfig {
        seed: 11,
        head_motion: true,
        noise_mm: 0.2,
        neutral_s: NEUTRAL_S,
        ..PerformanceConfig::default()
    }
}

/// The take (11 s at 120 Hz, neutral for the first second), written once per test binary.
fn take() -> &'static Path {
    static TAKE: OnceLock<(tempfile::TempDir, PathBuf)> = OnceLock::new();
    &TAKE
        .get_or_init(|| {
            let dir = tempfile::tempdir().unwrap();
            let p = dir.path().join("take.pcapng");
            sim_take_with(&p, FRAMES, |c| c.performance = take_config());
            (dir, p)
        })
        .1
}

fn ict() -> Rig {
    Rig::load(&Path::new(env!("CARGO_MANIFEST_DIR")).join("configs/rigs/ict.toml")).unwrap()
}

fn s(p: &Path) -> &str {
    p.to_str().unwrap()
}

/// Calibrates on the take's neutral; returns the actor rig file.
fn calibrated(dir: &Path) -> PathBuf {
    let out = dir.join("actor.toml");
    let (code, stdout, stderr) =
        facebridge(&["calibrate", s(take()), "--seconds", "0.8", "--out", s(&out)]);
    assert_eq!(code, 0, "{stdout}\n{stderr}");
    assert!(
        stdout.contains("calibrated 33 markers from 96 frames"),
        "{stdout}"
    );
    out
}

#[test]
fn the_neutral_of_a_simulator_take_matches_the_ict_marker_vertices_within_noise() {
    let dir = tempfile::tempdir().unwrap();
    let actor = ActorRig::load(&calibrated(dir.path())).unwrap();
    assert!(!actor.from_mesh);
    let rig = ict();
    assert_eq!(actor.label_to_fp, rig.label_to_fp);
    assert_eq!(actor.stable, rig.stable);
    let mut worst = 0.0f32;
    let mut sum = 0.0f32;
    for (a, r) in actor.feature_points.iter().zip(&rig.feature_points) {
        assert_eq!(a.name, r.name);
        let d = a.position.distance(r.position);
        worst = worst.max(d);
        sum += d;
    }
    let mean = sum / 33.0;
    // 96 frames of σ 0.2 mm noise: a centre is good to ~0.03 mm; the head registration adds a
    // little. Anything near a millimetre would be a method error.
    assert!(
        mean < 0.06e-3 && worst < 0.15e-3,
        "mean {mean} m, worst {worst} m"
    );
    let c = actor.calibration.unwrap();
    assert_eq!(c.frames, 96);
    assert!(
        c.source.contains("take.pcapng") && c.utc.ends_with('Z'),
        "{c:?}"
    );
    assert!(c.head_rms > 0.1e-3 && c.head_rms < 0.5e-3, "{c:?}");
    assert!(c.spread_max < 1.0e-3, "{c:?}");
}

#[test]
fn a_moving_face_is_named_nothing_is_written_and_the_neutral_is_suggested() {
    let dir = tempfile::tempdir().unwrap();
    let out = dir.path().join("actor.toml");
    let (code, _, stderr) = facebridge(&[
        "calibrate",
        s(take()),
        "--seconds",
        "0.8",
        "--at",
        "9.5",
        "--out",
        s(&out),
    ]);
    assert_eq!(code, 1, "{stderr}");
    assert!(
        stderr.contains("the face was not still and neutral"),
        "{stderr}"
    );
    assert!(stderr.contains("moved more than 1.50 mm"), "{stderr}");
    assert!(
        stderr.contains("Face_Jaw") || stderr.contains("Face_Chin"),
        "{stderr}"
    );
    assert!(stderr.contains("try --at 0.00"), "{stderr}");
    assert!(stderr.contains("nothing written"), "{stderr}");
    assert!(!out.exists());
    assert_eq!(std::fs::read_dir(dir.path()).unwrap().count(), 0);
}

#[test]
fn a_take_without_a_neutral_says_so() {
    let dir = tempfile::tempdir().unwrap();
    let p = dir.path().join("busy.pcapng");
    sim_take_with(&p, 2 * RATE, |c| {
        c.performance = PerformanceConfig {
            neutral_s: 0.0,
            ..take_config()
        }
    });
    let out = dir.path().join("actor.toml");
    let (code, _, stderr) = facebridge(&["calibrate", s(&p), "--out", s(&out)]);
    assert_eq!(code, 1, "{stderr}");
    assert!(stderr.contains("not still and neutral"), "{stderr}");
    assert!(
        stderr.contains("holds a still, neutral face: record one"),
        "{stderr}"
    );
    assert!(!out.exists());
}

#[test]
fn a_missing_marker_and_too_few_frames_are_named() {
    let dir = tempfile::tempdir().unwrap();
    // A template that expects the chin marker under a label the take does not have.
    let ict_toml = std::fs::read_to_string(ict().file).unwrap();
    let template = dir.path().join("template.toml");
    let text = ict_toml.replace("Face_Chin = ", "Face_ChinX = ").replace(
        "../../assets",
        concat!(env!("CARGO_MANIFEST_DIR"), "/assets"),
    );
    std::fs::write(&template, text).unwrap();
    let out = dir.path().join("actor.toml");
    let (code, _, stderr) = facebridge(&[
        "calibrate",
        s(take()),
        "--seconds",
        "0.8",
        "--template",
        s(&template),
        "--out",
        s(&out),
    ]);
    assert_eq!(code, 1, "{stderr}");
    assert!(stderr.contains("1 marker(s) missing"), "{stderr}");
    assert!(stderr.contains("Face_ChinX (seen in 0)"), "{stderr}");
    assert!(!out.exists());

    let (code, _, stderr) = facebridge(&[
        "calibrate",
        s(take()),
        "--seconds",
        "0.05",
        "--out",
        s(&out),
    ]);
    assert_eq!(code, 1, "{stderr}");
    assert!(
        stderr.contains("too few frames to calibrate: 6"),
        "{stderr}"
    );
    assert!(!out.exists());

    let (code, _, stderr) =
        facebridge(&["calibrate", s(take()), "--seconds", "0", "--out", s(&out)]);
    assert_eq!(code, 2, "{stderr}");
    assert!(stderr.contains("--seconds 0: expected"), "{stderr}");
}

/// Mean distance of the replayed avatar feature points to the truth (actor = avatar = ICT, so
/// the truth is the blended ICT marker vertices in the neutral head frame), over the
/// expression frames.
fn replay_error(actor: &Path, jsonl: &Path) -> (f32, usize) {
    let out = format!("jsonl:{}", jsonl.display());
    let (code, stdout, stderr) = facebridge(&[
        "replay",
        s(take()),
        "--fixed-clock",
        "--speed",
        "max",
        "--actor",
        s(actor),
        "--out",
        &out,
    ]);
    assert_eq!(code, 0, "{stdout}\n{stderr}");
    let perf = Performance::from_rig(
        &ict(),
        facebridge::rig::Blendshapes::load(
            &Path::new(env!("CARGO_MANIFEST_DIR")).join("assets/ict_facekit/expressions.fbbs"),
        )
        .unwrap()
        .scaled(ict().metres_per_unit),
        PerformanceConfig {
            rate_hz: RATE as f64,
            ..take_config()
        },
    )
    .unwrap();
    let names: Vec<String> = ict()
        .feature_points
        .iter()
        .map(|f| f.name.clone())
        .collect();
    let pose = HeadPose {
        rotation: Quat::IDENTITY,
        translation: Vec3::ZERO,
    };
    let mut w = vec![0.0; perf.shape_count()];
    let mut truth = vec![Vec3::ZERO; 33];
    let (mut sum, mut n) = (0.0f32, 0usize);
    for (frame, v) in read_jsonl(jsonl) {
        if f64::from(frame) < (NEUTRAL_S + 0.5) * RATE as f64 {
            continue;
        }
        perf.weights_into(u64::from(frame), &mut w);
        perf.markers_for(&w, &pose, &mut truth).unwrap();
        for (i, name) in names.iter().enumerate() {
            sum += json_vec3(&v["points"][name]).distance(truth[i]);
            n += 1;
        }
    }
    (sum / n as f32, n / 33)
}

#[test]
fn replay_with_the_calibrated_actor_is_as_good_as_the_ict_mesh_actor() {
    let dir = tempfile::tempdir().unwrap();
    let actor = calibrated(dir.path());
    let (mesh, frames_mesh) = replay_error(&ict().file, &dir.path().join("mesh.jsonl"));
    let (cal, frames_cal) = replay_error(&actor, &dir.path().join("cal.jsonl"));
    assert_eq!(frames_mesh, frames_cal);
    assert!(frames_cal > 150, "{frames_cal}");
    // Both are dominated by the 0.2 mm marker noise; the calibrated neutral may add a few
    // hundredths of a millimetre, no more.
    assert!(
        cal < mesh * 1.15 + 0.02e-3,
        "calibrated {cal} m vs mesh {mesh} m"
    );
    assert!(mesh < 1.0e-3, "{mesh}");
}

#[test]
fn every_shipped_avatar_runs_from_a_calibrated_actor() {
    let dir = tempfile::tempdir().unwrap();
    let actor = calibrated(dir.path());
    for avatar in ["ict", "mediapipe", "lee_perry_smith"] {
        let rig = Path::new(env!("CARGO_MANIFEST_DIR")).join(format!("configs/rigs/{avatar}.toml"));
        let jsonl = dir.path().join(format!("{avatar}.jsonl"));
        let out = format!("jsonl:{}", jsonl.display());
        let (code, stdout, stderr) = facebridge(&[
            "replay",
            s(take()),
            "--fixed-clock",
            "--speed",
            "max",
            "--actor",
            s(&actor),
            "--avatar",
            s(&rig),
            "--out",
            &out,
        ]);
        assert_eq!(code, 0, "{avatar}: {stdout}\n{stderr}");
        assert!(
            stdout.contains(&format!("emitted {FRAMES}")),
            "{avatar}: {stdout}"
        );
        assert!(stdout.contains("failed 0"), "{avatar}: {stdout}");
        let frames = read_jsonl(&jsonl);
        assert_eq!(frames.len() as u64, FRAMES, "{avatar}");
        // The neutral frames stay at the avatar's neutral (within noise), expressions move it.
        let avatar_rig = Rig::load(&rig).unwrap();
        let chin = avatar_rig.fp_index("Chin").unwrap();
        let neutral_chin = avatar_rig.feature_points[chin].position;
        let at = |f: u32| json_vec3(&frames[&f]["points"]["Chin"]);
        let scale = avatar_rig.feature_points[0].position.distance(neutral_chin);
        assert!(at(60).distance(neutral_chin) < 0.02 * scale, "{avatar}");
        let moved = (9 * RATE as u32..FRAMES as u32)
            .map(|f| at(f).distance(neutral_chin))
            .fold(0.0, f32::max);
        assert!(
            moved > 0.05 * scale,
            "{avatar}: chin moved at most {moved} m"
        );
    }
}

#[test]
fn replay_calibrate_calibrates_on_the_first_seconds_then_bridges_the_rest() {
    let dir = tempfile::tempdir().unwrap();
    let jsonl = dir.path().join("f.jsonl");
    let kept = dir.path().join("kept.toml");
    let out = format!("jsonl:{}", jsonl.display());
    let (code, stdout, stderr) = facebridge(&[
        "replay",
        s(take()),
        "--fixed-clock",
        "--speed",
        "max",
        "--calibrate",
        "0.8",
        "--calibrate-out",
        s(&kept),
        "--out",
        &out,
    ]);
    assert_eq!(code, 0, "{stdout}\n{stderr}");
    assert!(
        stdout.contains("calibrated the actor on 96 frames of the log (0.00–0.80 s; not bridged)"),
        "{stdout}"
    );
    let frames = read_jsonl(&jsonl);
    // The frames of the calibration window were not bridged.
    let first = *frames.keys().next().unwrap();
    assert!((96..=98).contains(&first), "first bridged frame {first}");
    assert!(ActorRig::load(&kept).unwrap().calibration.is_some());

    // A window that is not neutral fails before anything is bridged, and says where to look.
    let (code, _, stderr) = facebridge(&[
        "replay",
        s(take()),
        "--speed",
        "max",
        "--from",
        "9.5",
        "--calibrate",
        "0.8",
    ]);
    assert_eq!(code, 1, "{stderr}");
    assert!(
        stderr.contains("not still and neutral") && stderr.contains("try --from 0.00"),
        "{stderr}"
    );
}
