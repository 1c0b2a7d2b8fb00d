//! The `facebridge-sim` binary: help, argument validation and exit codes, and a short run on
//! ephemeral loopback ports.

use std::process::Command;

fn sim() -> Command {
    Command::new(env!("CARGO_BIN_EXE_facebridge-sim"))
}

#[test]
fn no_arguments_prints_help() {
    let out = sim().output().unwrap();
    assert!(out.status.success());
    let text = String::from_utf8_lossy(&out.stdout);
    assert!(text.contains("Usage: facebridge-sim"), "{text}");
    assert!(text.contains("natnet"), "{text}");
}

#[test]
fn natnet_help_lists_every_option() {
    let out = sim().args(["natnet", "--help"]).output().unwrap();
    assert!(out.status.success());
    let text = String::from_utf8_lossy(&out.stdout);
    for flag in [
        "--natnet-version",
        "--rate",
        "--multicast",
        "--unicast",
        "--group",
        "--interface",
        "--ttl",
        "--command-port",
        "--data-port",
        "--seed",
        "--head-motion",
        "--noise-mm",
        "--occlusion",
        "--duration",
        "--rig",
        "[default: 127.0.0.1]",
        "[default: 239.255.42.99]",
    ] {
        assert!(text.contains(flag), "missing {flag} in:\n{text}");
    }
}

#[test]
fn bad_values_exit_2_naming_the_option() {
    for (args, needle) in [
        (
            &["natnet", "--natnet-version", "9.0"][..],
            "--natnet-version",
        ),
        (&["natnet", "--rate", "0"][..], "--rate"),
        (&["natnet", "--group", "10.1.2.3"][..], "--group"),
        (
            &[
                "natnet",
                "--occlusion",
                "0.9",
                "--command-port",
                "0",
                "--data-port",
                "0",
            ][..],
            "occlusion",
        ),
        (&["natnet", "--multicast", "--unicast"][..], "--unicast"),
    ] {
        let out = sim().args(args).output().unwrap();
        assert_eq!(out.status.code(), Some(2), "{args:?}");
        let err = String::from_utf8_lossy(&out.stderr);
        assert!(err.contains(needle), "{args:?}: {err}");
    }
}

#[test]
fn runs_for_the_duration_and_reports() {
    let out = sim()
        .args([
            "natnet",
            "--command-port",
            "0",
            "--data-port",
            "0",
            "--rate",
            "500",
            "--duration",
            "0.4",
            "--head-motion",
            "--noise-mm",
            "0.2",
            "--occlusion",
            "0.01",
            "--natnet-version",
            "4.1",
        ])
        .output()
        .unwrap();
    let err = String::from_utf8_lossy(&out.stderr);
    assert!(out.status.success(), "{err}");
    assert!(
        err.contains("NatNet 4.1 server, 500 Hz, commands on 127.0.0.1:"),
        "{err}"
    );
    assert!(err.contains("via 127.0.0.1 (TTL 1)"), "{err}");
    let frames: u64 = err
        .split("facebridge-sim: ")
        .nth(2)
        .and_then(|l| l.split(' ').next())
        .and_then(|n| n.parse().ok())
        .unwrap_or_else(|| panic!("no summary in {err}"));
    assert!(
        (150..=210).contains(&frames),
        "{frames} frames in 0.4 s at 500 Hz"
    );
}
