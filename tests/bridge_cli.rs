//! `facebridge run` configuration errors: exit code 2 and a message naming the file or flag, the
//! key and what was expected.

mod common;

use std::process::Command;

fn facebridge(args: &[&str]) -> (i32, String) {
    let out = Command::new(env!("CARGO_BIN_EXE_facebridge"))
        .args(args)
        .output()
        .unwrap();
    (
        out.status.code().unwrap_or(-1),
        String::from_utf8_lossy(&out.stderr).into_owned(),
    )
}

#[test]
fn bad_config_values_name_file_key_and_expectation() {
    let dir = tempfile::tempdir().unwrap();
    let p = dir.path().join("bad.toml");
    std::fs::write(&p, "[natnet]\nserver = \"motive\"\n").unwrap();
    let (code, err) = facebridge(&["run", "--config", p.to_str().unwrap()]);
    assert_eq!(code, 2, "{err}");
    assert!(
        err.contains("bad.toml: natnet.server: expected an IPv4"),
        "{err}"
    );

    std::fs::write(&p, "[natnet]\nsever = \"1.2.3.4\"\n").unwrap();
    let (code, err) = facebridge(&["run", "--config", p.to_str().unwrap()]);
    assert_eq!(code, 2, "{err}");
    assert!(err.contains("bad.toml") && err.contains("sever"), "{err}");
}

#[test]
fn bad_flags_name_the_flag() {
    let (code, err) = facebridge(&["run", "--osc", "127.0.0.1:9000=cube"]);
    assert_eq!(code, 2, "{err}");
    assert!(err.contains("--osc: OSC mode"), "{err}");
    let (code, err) = facebridge(&["run", "--deadline-ms", "-3"]);
    assert_eq!(code, 2, "{err}");
    let (code, err) = facebridge(&["run", "--out", "png:x"]);
    assert_eq!(code, 2, "{err}");
    assert!(
        err.contains("--out: expected obj:DIR or jsonl:FILE"),
        "{err}"
    );
}

#[test]
fn a_missing_rig_file_is_a_config_error() {
    let (code, err) = facebridge(&[
        "run",
        "--avatar",
        "/nonexistent/rig.toml",
        "--duration",
        "1",
    ]);
    assert_eq!(code, 2, "{err}");
    assert!(err.contains("/nonexistent/rig.toml"), "{err}");
    assert!(err.contains("no such file"), "{err}");
}

/// `--actor`/`--avatar` take a shipped rig's name like `demo`, `export` and `bench` do, and a
/// word that is neither a shipped rig nor a .toml file is a usage error saying what was expected.
#[test]
fn rig_flags_take_shipped_names_and_say_what_else_they_expect() {
    for cmd in [&["run"][..], &["replay", "take.pcapng"][..]] {
        let mut args = cmd.to_vec();
        args.extend(["--avatar", "cube"]);
        let (code, err) = facebridge(&args);
        assert_eq!(code, 2, "{cmd:?}: {err}");
        assert!(
            err.contains(
                "--avatar: expected a shipped rig name (ict, mediapipe, lee_perry_smith) or a \
                 rig file ending in .toml, got \"cube\""
            ),
            "{cmd:?}: {err}"
        );
    }
    let (code, err) = facebridge(&["bench", "--actor", "ict.tom"]);
    assert_eq!(code, 2, "{err}");
    assert!(
        err.contains("--actor: expected a shipped rig name"),
        "{err}"
    );

    // Shipped names on the command line and in a config file's [rigs]: the replay runs.
    let dir = tempfile::tempdir().unwrap();
    let log = dir.path().join("take.pcapng");
    common::sim_log::sim_take(&log, 20);
    let cfg = dir.path().join("bridge.toml");
    std::fs::write(
        &cfg,
        "[rigs]\nactor = \"ict\"\navatar = \"lee_perry_smith\"\n",
    )
    .unwrap();
    for extra in [
        &["--actor", "ict", "--avatar", "mediapipe"][..],
        &["--config", cfg.to_str().unwrap()][..],
    ] {
        let jsonl = dir.path().join("frames.jsonl");
        let out = format!("jsonl:{}", jsonl.display());
        let mut args = vec![
            "replay",
            log.to_str().unwrap(),
            "--speed",
            "max",
            "--out",
            &out,
        ];
        args.extend_from_slice(extra);
        let (code, err) = facebridge(&args);
        assert_eq!(code, 0, "{args:?}: {err}");
        let frames = std::fs::read_to_string(&jsonl).unwrap().lines().count();
        assert!(frames > 10, "{args:?}: {frames} frames");
    }
}

#[test]
fn demo_runs_end_to_end_and_exits_zero() {
    let out = Command::new(env!("CARGO_BIN_EXE_facebridge"))
        .args(["demo", "--duration", "2", "--hard"])
        .output()
        .unwrap();
    let stdout = String::from_utf8_lossy(&out.stdout);
    assert!(
        out.status.success(),
        "{stdout}\n{}",
        String::from_utf8_lossy(&out.stderr)
    );
    assert!(stdout.contains("receiver: "), "{stdout}");
    assert!(!stdout.contains("receiver: 0 complete"), "{stdout}");
}

#[test]
fn run_against_the_simulator_writes_frames_and_final_stats() {
    use facebridge::sim::natnet::{SimConfig, SimServer, Transport};
    let sim = SimServer::spawn(SimConfig {
        rate_hz: 120.0,
        transport: Transport::Unicast,
        ..SimConfig::default()
    })
    .unwrap();
    let dir = tempfile::tempdir().unwrap();
    let jsonl = dir.path().join("f.jsonl");
    let server = sim.command_addr().to_string();
    let out_arg = format!("jsonl:{}", jsonl.display());
    let out = Command::new(env!("CARGO_BIN_EXE_facebridge"))
        .args([
            "run",
            "--config",
            concat!(env!("CARGO_MANIFEST_DIR"), "/configs/bridge.toml"),
            "--server",
            &server,
            "--osc",
            "127.0.0.1:9=points",
            "--out",
            &out_arg,
            "--duration",
            "1.5",
            "--keep-awake",
        ])
        .output()
        .unwrap();
    sim.stop().unwrap();
    let stdout = String::from_utf8_lossy(&out.stdout);
    let stderr = String::from_utf8_lossy(&out.stderr);
    assert!(out.status.success(), "{stdout}\n{stderr}");
    assert!(stdout.contains("final: received"), "{stdout}");
    // `--keep-awake` says what it started (the spinners stop with the bridge: the process exits).
    assert!(
        stderr.contains("SCHED_IDLE spinners (they yield to every other thread)"),
        "{stderr}"
    );
    let lines = std::fs::read_to_string(&jsonl).unwrap().lines().count();
    assert!(lines > 50, "{lines} lines\n{stdout}");
}

#[test]
fn sigterm_stops_the_demo_cleanly_with_final_statistics() {
    let child = Command::new(env!("CARGO_BIN_EXE_facebridge"))
        .args(["demo", "--duration", "60"])
        .stdout(std::process::Stdio::piped())
        .stderr(std::process::Stdio::piped())
        .spawn()
        .unwrap();
    std::thread::sleep(std::time::Duration::from_millis(2500));
    let killed = Command::new("kill")
        .args(["-TERM", &child.id().to_string()])
        .status()
        .unwrap();
    assert!(killed.success());
    let started = std::time::Instant::now();
    let out = child.wait_with_output().unwrap();
    assert!(started.elapsed() < std::time::Duration::from_secs(20));
    let stdout = String::from_utf8_lossy(&out.stdout);
    assert!(
        out.status.success(),
        "{stdout}\n{}",
        String::from_utf8_lossy(&out.stderr)
    );
    assert!(stdout.contains("bridge: received"), "{stdout}");
    assert!(stdout.contains("in flight 0"), "{stdout}");
}
