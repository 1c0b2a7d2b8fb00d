//! Running the `facebridge` binary the way a user does and reading what it said.
#![allow(dead_code)] // each test binary uses the part it needs

use std::ffi::OsStr;
use std::process::Command;

/// Runs `facebridge ARGS` to completion: its exit code (-1 when killed by a signal), stdout and
/// stderr (lossy UTF-8).
pub fn facebridge(args: &[impl AsRef<OsStr>]) -> (i32, String, String) {
    let out = Command::new(env!("CARGO_BIN_EXE_facebridge"))
        .args(args)
        .output()
        .unwrap();
    (
        out.status.code().unwrap_or(-1),
        String::from_utf8_lossy(&out.stdout).into_owned(),
        String::from_utf8_lossy(&out.stderr).into_owned(),
    )
}
