//! The `facebridge-sim serial` binary on a new pseudo-terminal, for the CLI serial tests.

#![allow(dead_code)] // each test binary uses the part it needs

use std::io::{BufRead, BufReader};
use std::process::{Command, Stdio};

/// Kills the simulator child if the test fails before it ends.
pub struct SimChild(pub std::process::Child);

impl Drop for SimChild {
    fn drop(&mut self) {
        let _ = self.0.kill();
        let _ = self.0.wait();
    }
}

/// `facebridge-sim serial --rate 120 --seed 7 EXTRA… --duration 30` on a new pty; returns the
/// child and the pty path it printed.
pub fn spawn_serial_sim(extra: &[&str]) -> (SimChild, String) {
    let mut sim = SimChild(
        Command::new(env!("CARGO_BIN_EXE_facebridge-sim"))
            .args(["serial", "--rate", "120", "--seed", "7"])
            .args(extra)
            .args(["--duration", "30"])
            .stdout(Stdio::piped())
            .stderr(Stdio::null())
            .spawn()
            .unwrap(),
    );
    let mut path = String::new();
    BufReader::new(sim.0.stdout.take().unwrap())
        .read_line(&mut path)
        .unwrap();
    let path = path.trim().to_string();
    assert!(path.starts_with("/dev/"), "{path:?}");
    (sim, path)
}
