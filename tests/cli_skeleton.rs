//! The binary's contract: help for every subcommand, exit codes 0/1/2.

use std::process::Command;

fn facebridge(args: &[&str]) -> std::process::Output {
    Command::new(env!("CARGO_BIN_EXE_facebridge"))
        .args(args)
        .env_remove("RUST_LOG")
        .output()
        .expect("run facebridge")
}

#[test]
fn help_lists_inspect_and_exits_zero() {
    let out = facebridge(&["--help"]);
    assert_eq!(out.status.code(), Some(0));
    let text = String::from_utf8_lossy(&out.stdout);
    assert!(text.contains("inspect"), "{text}");
    let out = facebridge(&["inspect", "--help"]);
    assert_eq!(out.status.code(), Some(0));
    let text = String::from_utf8_lossy(&out.stdout);
    assert!(text.contains("--port"), "{text}");
    assert!(text.contains("pcapng"), "{text}");
}

#[test]
fn usage_errors_exit_two() {
    assert_eq!(facebridge(&[]).status.code(), Some(2));
    assert_eq!(facebridge(&["no-such-subcommand"]).status.code(), Some(2));
    assert_eq!(
        facebridge(&["inspect"]).status.code(),
        Some(2),
        "FILE is required"
    );
    let out = facebridge(&["inspect", "--port", "0", "x.bin"]);
    assert_eq!(out.status.code(), Some(2));
    assert!(String::from_utf8_lossy(&out.stderr).contains("--port"));
    assert_eq!(
        facebridge(&["-v", "-q", "inspect", "x"]).status.code(),
        Some(2)
    );
}

#[test]
fn missing_file_is_a_runtime_error_naming_the_file() {
    let dir = tempfile::tempdir().unwrap();
    let missing = dir.path().join("missing.pcapng");
    let out = facebridge(&["inspect", missing.to_str().unwrap()]);
    assert_eq!(out.status.code(), Some(1));
    let all = format!(
        "{}{}",
        String::from_utf8_lossy(&out.stdout),
        String::from_utf8_lossy(&out.stderr)
    );
    assert!(all.contains("missing.pcapng"), "{all}");
}

#[test]
fn raw_packet_file_is_read() {
    let dir = tempfile::tempdir().unwrap();
    let path = dir.path().join("request-modeldef.bin");
    // NAT_REQUEST_MODELDEF as NatNetLib 3.0 sends it: id 4, no payload.
    std::fs::write(&path, [4u8, 0, 0, 0]).unwrap();
    let out = facebridge(&["inspect", path.to_str().unwrap()]);
    assert_eq!(out.status.code(), Some(0), "{out:?}");
    assert!(String::from_utf8_lossy(&out.stdout).contains("request-modeldef.bin"));
}
