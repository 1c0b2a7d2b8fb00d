//! Live calibration against the simulators on loopback / a pseudo-terminal: `facebridge
//! calibrate` from NatNet and from serial, a live face that moves (named error, nothing
//! written), and `run --calibrate` followed by a re-calibration on SIGUSR1.

mod common;

use std::io::{BufRead, BufReader};
use std::path::Path;
use std::process::{Command, Stdio};
use std::time::{Duration, Instant};

use facebridge::rig::{ActorRig, Rig};
use facebridge::sim::natnet::{SimConfig, SimHandle, SimServer, Transport};
use facebridge::sim::performance::PerformanceConfig;

use common::cli::facebridge;
use common::serial_sim::spawn_serial_sim;

fn sim(neutral_s: f64) -> SimHandle {
    SimServer::spawn(SimConfig {
        rate_hz: 120.0,
        transport: Transport::Unicast,
        performance: PerformanceConfig {
            // Seed 11: brows and smile build up within the first two seconds.
            seed: 11,
            head_motion: true,
            noise_mm: 0.2,
            neutral_s,
            ..PerformanceConfig::default()
        },
        ..SimConfig::default()
    })
    .unwrap()
}

fn connect_args(sim: &SimHandle) -> Vec<String> {
    let a = sim.command_addr();
    vec![
        "--server".into(),
        a.ip().to_string(),
        "--command-port".into(),
        a.port().to_string(),
        "--unicast".into(),
    ]
}

fn mean_error_to_ict(actor: &Path) -> f32 {
    let a = ActorRig::load(actor).unwrap();
    let ict =
        Rig::load(&Path::new(env!("CARGO_MANIFEST_DIR")).join("configs/rigs/ict.toml")).unwrap();
    a.feature_points
        .iter()
        .zip(&ict.feature_points)
        .map(|(x, y)| x.position.distance(y.position))
        .sum::<f32>()
        / 33.0
}

#[test]
fn live_natnet_calibration_writes_the_performers_neutral() {
    let sim = sim(3600.0);
    let dir = tempfile::tempdir().unwrap();
    let out = dir.path().join("live.toml");
    let mut args: Vec<String> = ["calibrate", "--seconds", "0.5", "--out"]
        .map(String::from)
        .to_vec();
    args.push(out.display().to_string());
    args.extend(connect_args(&sim));
    let (code, stdout, stderr) = facebridge(&args);
    sim.stop().unwrap();
    assert_eq!(code, 0, "{stdout}\n{stderr}");
    assert!(stdout.contains("wrote"), "{stdout}");
    let err = mean_error_to_ict(&out);
    assert!(err < 0.1e-3, "mean {err} m");
    let c = ActorRig::load(&out).unwrap().calibration.unwrap();
    assert!(c.source.starts_with("natnet 127.0.0.1:"), "{c:?}");
    assert!(c.frames >= 40, "{c:?}");
}

#[test]
fn a_live_face_that_moves_is_refused_and_nothing_is_written() {
    let sim = sim(0.0);
    let dir = tempfile::tempdir().unwrap();
    let out = dir.path().join("moving.toml");
    let mut args: Vec<String> = ["calibrate", "--seconds", "2", "--out"]
        .map(String::from)
        .to_vec();
    args.push(out.display().to_string());
    args.extend(connect_args(&sim));
    let (code, stdout, stderr) = facebridge(&args);
    sim.stop().unwrap();
    assert_eq!(code, 1, "{stdout}\n{stderr}");
    assert!(stderr.contains("not still and neutral"), "{stderr}");
    assert!(stderr.contains("nothing written"), "{stderr}");
    assert!(!out.exists());
}

#[test]
fn live_serial_calibration() {
    let (_child, pty) =
        spawn_serial_sim(&["--head-motion", "--noise-mm", "0.2", "--neutral-s", "60"]);
    let dir = tempfile::tempdir().unwrap();
    let out = dir.path().join("serial.toml");
    let args: Vec<String> = [
        "calibrate",
        "--serial",
        &pty,
        "--seconds",
        "0.5",
        "--out",
        &out.display().to_string(),
    ]
    .map(String::from)
    .to_vec();
    let (code, stdout, stderr) = facebridge(&args);
    assert_eq!(code, 0, "{stdout}\n{stderr}");
    let err = mean_error_to_ict(&out);
    assert!(err < 0.1e-3, "mean {err} m");
}

#[test]
fn run_calibrate_bridges_after_the_window_and_sigusr1_recalibrates() {
    let sim = sim(3600.0);
    let dir = tempfile::tempdir().unwrap();
    let jsonl = dir.path().join("f.jsonl");
    let kept = dir.path().join("kept.toml");
    let mut args: Vec<String> = vec![
        "run".into(),
        "--calibrate".into(),
        "0.5".into(),
        "--calibrate-out".into(),
        kept.display().to_string(),
        "--out".into(),
        format!("jsonl:{}", jsonl.display()),
        "--duration".into(),
        "30".into(),
    ];
    let a = sim.command_addr();
    args.extend(["--server".into(), a.to_string(), "--unicast".into()]);
    let mut child = Command::new(env!("CARGO_BIN_EXE_facebridge"))
        .args(&args)
        .stdout(Stdio::piped())
        .stderr(Stdio::piped())
        .spawn()
        .unwrap();
    let stderr = BufReader::new(child.stderr.take().unwrap());
    let (tx, rx) = std::sync::mpsc::channel();
    std::thread::spawn(move || {
        for line in stderr.lines().map_while(Result::ok) {
            let _ = tx.send(line);
        }
    });
    let mut log = Vec::new();
    let wait_for = |what: &str, log: &mut Vec<String>| {
        let start = Instant::now();
        while start.elapsed() < Duration::from_secs(20) {
            if let Ok(l) = rx.recv_timeout(Duration::from_millis(100)) {
                let hit = l.contains(what);
                log.push(l);
                if hit {
                    return true;
                }
            }
        }
        false
    };
    assert!(wait_for("calibrated from", &mut log), "{log:#?}");
    assert!(kept.exists());
    let kill = |sig: &str| {
        Command::new("kill")
            .args([sig, &child.id().to_string()])
            .status()
            .unwrap()
    };
    assert!(kill("-USR1").success());
    assert!(
        wait_for("calibrating: hold a neutral face", &mut log),
        "{log:#?}"
    );
    assert!(wait_for("calibrated from", &mut log), "{log:#?}");
    assert!(kill("-TERM").success());
    let out = child.wait_with_output().unwrap();
    sim.stop().unwrap();
    let stdout = String::from_utf8_lossy(&out.stdout);
    assert!(out.status.success(), "{stdout}\n{log:#?}");
    assert!(
        stdout.contains("calibration: 2 requested, 2 installed, 0 failed"),
        "{stdout}"
    );
    assert!(stdout.contains("withheld (calibrating)"), "{stdout}");
    let frames = std::fs::read_to_string(&jsonl).unwrap().lines().count();
    assert!(frames > 30, "{frames}\n{stdout}");
}
