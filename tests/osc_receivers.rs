//! Third-party OSC receivers read what the bridge sends, and agree with the bridge's own files:
//!
//! * liblo's `oscdump` (Debian `liblo-tools`) in `fp` mode: every frame's `P/frame`, `P/head`
//!   and 33 `P/fp/<name>` messages with the types of docs/osc.md and the values of the JSON-lines
//!   sink for the same frame;
//! * python-osc (PyPI `python-osc`) in `points` and `mesh` mode, through
//!   `tests/receivers/osc_receive.py`, a receiver written from docs/osc.md alone (mesh chunks
//!   reassembled by coverage, the mask from `P/desc/mask`): points equal the JSON lines, mesh
//!   vertices equal the OBJ sink's, bit for bit.
//!
//! The log is a simulator take replayed with `--fixed-clock` at a gentle speed. Loopback only;
//! the receivers run as child processes with bounded waits and are killed at the end. Frames that
//! did not arrive are allowed only as far as the kernel counted drops on the receiver's socket.
//!
//! When `oscdump` or python-osc is missing the tests say so and pass; `.ci/run` installs both and
//! sets `FACEBRIDGE_REQUIRE_RECEIVERS=1`, which turns the skip into a failure.
//! `FACEBRIDGE_PYTHON` names the Python with python-osc (default `python3`).

mod common;

use std::collections::BTreeMap;
use std::io::{BufRead, BufReader};
use std::path::{Path, PathBuf};
use std::process::{Child, ChildStdout, Command, Stdio};
use std::sync::mpsc;
use std::time::{Duration, Instant};

use facebridge::cli::replay::{replay, ReplayArgs};
use facebridge::cli::run::RunArgs;

use common::jsonl::{json_vec3, read_jsonl};
use common::sim_log::{replay_max, sim_take};
use common::udp::port_udp_drops;

/// Skips (returns true) when a receiver is missing, unless CI demands it.
fn missing(what: &str, why: &str) -> bool {
    if std::env::var_os("FACEBRIDGE_REQUIRE_RECEIVERS").is_some_and(|v| v == "1") {
        panic!("{what} is required (FACEBRIDGE_REQUIRE_RECEIVERS=1) but {why}");
    }
    eprintln!("SKIPPED: {what} not available ({why}); `.ci/run` installs it");
    true
}

/// Kills the child when dropped (a failed assertion must not leave a receiver running).
struct Reaper(Child);

impl Drop for Reaper {
    fn drop(&mut self) {
        let _ = self.0.kill();
        let _ = self.0.wait();
    }
}

/// Lines of a child's stdout, read on a thread so waits are bounded.
fn lines(out: ChildStdout) -> mpsc::Receiver<String> {
    let (tx, rx) = mpsc::channel();
    std::thread::spawn(move || {
        for l in BufReader::new(out).lines() {
            let Ok(l) = l else { break };
            if tx.send(l).is_err() {
                break;
            }
        }
    });
    rx
}

/// Replays `log` to `osc` (fixed clock, `speed`), writing the JSON-lines and OBJ sinks into `dir`.
fn replay_to(log: &Path, osc: &str, speed: &str, dir: &Path) -> (PathBuf, PathBuf) {
    let jsonl = dir.join("frames.jsonl");
    let obj = dir.join("obj");
    let a = ReplayArgs {
        speed: speed.into(),
        fixed_clock: true,
        ..replay_max(
            log,
            RunArgs {
                osc: vec![osc.into()],
                out: vec![
                    format!("jsonl:{}", jsonl.display()),
                    format!("obj:{}", obj.display()),
                ],
                ..RunArgs::default()
            },
        )
    };
    let s = replay(&a.into_config().unwrap(), true, &|| false).unwrap();
    assert!(s.stats.emitted > 0, "{}", s.stats);
    (jsonl, obj)
}

/// A free UDP port on 127.0.0.1 (bound, read, released).
fn free_port() -> u16 {
    std::net::UdpSocket::bind("127.0.0.1:0")
        .unwrap()
        .local_addr()
        .unwrap()
        .port()
}

/// One message as oscdump printed it: address, type tags, argument texts.
#[derive(Debug, Clone)]
struct Dumped {
    address: String,
    types: String,
    args: Vec<String>,
}

/// Parses an oscdump line (`[timetag] ADDRESS TYPES ARG...`; strings are quoted).
fn parse_dump(line: &str) -> Option<Dumped> {
    let start = line
        .find(" /")
        .map(|i| i + 1)
        .or(line.starts_with('/').then_some(0))?;
    let mut it = line[start..].split_whitespace();
    let address = it.next()?.to_string();
    let types = it.next().unwrap_or("").to_string();
    Some(Dumped {
        address,
        types,
        args: it.map(str::to_string).collect(),
    })
}

fn num(s: &str) -> f64 {
    s.parse()
        .unwrap_or_else(|_| panic!("oscdump printed {s:?} for a number"))
}

#[test]
fn oscdump_reads_fp_mode_and_agrees_with_the_json_lines() {
    if Command::new("oscdump").arg("-h").output().is_err() {
        missing(
            "liblo's oscdump (Debian liblo-tools)",
            "`oscdump` is not on PATH",
        );
        return;
    }
    let dir = tempfile::tempdir().unwrap();
    let log = dir.path().join("take.pcapng");
    sim_take(&log, 60);
    let port = free_port();
    let mut child = Command::new("oscdump")
        .args(["-L", &port.to_string()])
        .stdout(Stdio::piped())
        .stderr(Stdio::null())
        .spawn()
        .unwrap();
    let rx = lines(child.stdout.take().unwrap());
    let _reaper = Reaper(child);
    // Wait until it listens: probe until it prints the probe.
    let probe = rosc::encoder::encode(&rosc::OscPacket::Message(rosc::OscMessage {
        addr: "/probe".into(),
        args: vec![rosc::OscType::Int(1)],
    }))
    .unwrap();
    let sock = std::net::UdpSocket::bind("127.0.0.1:0").unwrap();
    let t0 = Instant::now();
    let mut ready = false;
    while !ready && t0.elapsed() < Duration::from_secs(10) {
        sock.send_to(&probe, ("127.0.0.1", port)).unwrap();
        while let Ok(l) = rx.recv_timeout(Duration::from_millis(100)) {
            if l.contains("/probe") {
                ready = true;
                break;
            }
        }
    }
    assert!(
        ready,
        "oscdump did not print a probe sent to port {port} within 10 s"
    );
    while rx.try_recv().is_ok() {}

    let (jsonl, _) = replay_to(&log, &format!("127.0.0.1:{port}=fp"), "1", dir.path());
    let expected = read_jsonl(&jsonl);
    // Collect until a second without output after the last frame.
    let mut msgs = Vec::new();
    while let Ok(l) = rx.recv_timeout(Duration::from_secs(1)) {
        if let Some(m) = parse_dump(&l) {
            msgs.push(m);
        }
    }
    let drops = port_udp_drops(port);

    // Group by the frame each P/frame message opens.
    let mut frames: BTreeMap<u32, Vec<Dumped>> = BTreeMap::new();
    let mut current = None;
    for m in msgs {
        if m.address == "/facebridge/frame" {
            assert_eq!(m.types, "iidhhhhhhhhhi", "{m:?}");
            assert_eq!(m.args.len(), 13, "{m:?}");
            let f: u32 = m.args[0].parse().unwrap();
            let e = expected
                .get(&f)
                .unwrap_or_else(|| panic!("frame {f} is not in the JSON lines"));
            assert_eq!(
                num(&m.args[8]) as u64,
                e["time"]["recv_ns"].as_u64().unwrap(),
                "frame {f} receive ns"
            );
            assert_eq!(m.args[12], "0", "vertex count outside mesh mode");
            current = Some(f);
            frames.entry(f).or_default();
        } else if let Some(f) = current {
            frames.get_mut(&f).unwrap().push(m);
        }
    }
    let missing_frames = expected.len() - frames.len();
    assert!(
        missing_frames as u64 <= drops,
        "{missing_frames} of {} frames never reached oscdump, the kernel dropped {drops} datagrams",
        expected.len()
    );
    assert!(
        frames.len() * 2 >= expected.len(),
        "only {} frames arrived",
        frames.len()
    );
    let tol = 6e-7; // oscdump prints floats with six decimals
    let mut checked = 0;
    for (f, ms) in &frames {
        let e = &expected[f];
        let head = ms
            .iter()
            .find(|m| m.address == "/facebridge/head")
            .unwrap_or_else(|| panic!("frame {f}: no P/head"));
        assert_eq!(head.types, "iifffffff");
        assert_eq!(head.args[0], f.to_string());
        assert_eq!(head.args[1] == "1", e["head"]["valid"].as_bool().unwrap());
        let t = json_vec3(&e["head"]["translation"]);
        for (i, want) in [t.x, t.y, t.z].into_iter().enumerate() {
            assert!(
                (num(&head.args[2 + i]) - f64::from(want)).abs() <= tol,
                "frame {f} head {head:?}"
            );
        }
        let fps: Vec<&Dumped> = ms
            .iter()
            .filter(|m| m.address.starts_with("/facebridge/fp/"))
            .collect();
        let points = e["points"].as_object().unwrap();
        if fps.len() < points.len() {
            // A datagram of this frame was lost (counted above against the kernel's drops).
            continue;
        }
        assert_eq!(fps.len(), points.len(), "frame {f}");
        for m in fps {
            let name = &m.address["/facebridge/fp/".len()..];
            // x, y, z, then the confidence (a trailing argument added to the schema later).
            assert_eq!(m.types, "ffff", "{m:?}");
            let want = json_vec3(&points[name]);
            let confidence = e["confidence"][name].as_f64().unwrap() as f32;
            for (i, w) in [want.x, want.y, want.z, confidence].into_iter().enumerate() {
                let got = num(&m.args[i]);
                assert!(
                    (got - f64::from(w)).abs() <= tol,
                    "frame {f} {name}[{i}]: oscdump {got}, JSON lines {w}"
                );
            }
        }
        checked += 1;
    }
    assert!(checked > 0);
}

/// The Python with python-osc: `FACEBRIDGE_PYTHON` or `python3`; `None` (after saying why)
/// when it cannot import pythonosc.
fn python() -> Option<String> {
    let py = std::env::var("FACEBRIDGE_PYTHON").unwrap_or_else(|_| "python3".into());
    match Command::new(&py).args(["-c", "import pythonosc"]).output() {
        Ok(o) if o.status.success() => Some(py),
        Ok(_) => {
            missing(
                "python-osc (PyPI python-osc)",
                &format!("`{py}` cannot import pythonosc"),
            );
            None
        }
        Err(e) => {
            missing("python-osc (PyPI python-osc)", &format!("`{py}`: {e}"));
            None
        }
    }
}

/// Runs the Python receiver in `mode` while the take is replayed to it; returns its complete
/// frames (JSON objects), its final counts, the kernel's drops on its socket and the sinks.
fn python_receive(
    py: &str,
    mode: &str,
    frames: u64,
    speed: &str,
) -> (
    Vec<serde_json::Value>,
    serde_json::Value,
    u64,
    tempfile::TempDir,
    PathBuf,
    PathBuf,
) {
    let dir = tempfile::tempdir().unwrap();
    let log = dir.path().join("take.pcapng");
    sim_take(&log, frames);
    let script = Path::new(env!("CARGO_MANIFEST_DIR")).join("tests/receivers/osc_receive.py");
    let mut child = Command::new(py)
        .arg(&script)
        .args([
            "--mode",
            mode,
            "--frames",
            &frames.to_string(),
            "--idle",
            "3",
        ])
        .stdout(Stdio::piped())
        .spawn()
        .unwrap();
    let rx = lines(child.stdout.take().unwrap());
    let mut reaper = Reaper(child);
    let first = rx
        .recv_timeout(Duration::from_secs(20))
        .expect("the receiver printed no port");
    let port: u16 = first
        .strip_prefix("PORT ")
        .and_then(|p| p.parse().ok())
        .unwrap_or_else(|| panic!("first line {first:?}"));
    let (jsonl, obj) = replay_to(&log, &format!("127.0.0.1:{port}={mode}"), speed, dir.path());
    let mut got = Vec::new();
    let mut done = None;
    let mut drops = 0;
    let deadline = Instant::now() + Duration::from_secs(60);
    while done.is_none() && Instant::now() < deadline {
        drops = drops.max(port_udp_drops(port));
        match rx.recv_timeout(Duration::from_millis(200)) {
            Ok(l) => {
                let v: serde_json::Value = serde_json::from_str(&l).unwrap();
                if v.get("done").is_some() {
                    done = Some(v["done"].clone());
                } else {
                    got.push(v);
                }
            }
            Err(mpsc::RecvTimeoutError::Timeout) => {}
            Err(mpsc::RecvTimeoutError::Disconnected) => break,
        }
    }
    let status = reaper.0.wait().unwrap();
    assert!(status.success(), "the Python receiver failed: {status}");
    let done = done.expect("the receiver printed no summary");
    (got, done, drops, dir, jsonl, obj)
}

fn f32s(v: &serde_json::Value) -> [f32; 3] {
    let a = v.as_array().unwrap();
    [0, 1, 2].map(|i| a[i].as_f64().unwrap() as f32)
}

#[test]
fn python_osc_reads_points_mode_and_agrees_with_the_json_lines() {
    let Some(py) = python() else { return };
    let (got, done, drops, _dir, jsonl, _) = python_receive(&py, "points", 60, "1");
    let expected = read_jsonl(&jsonl);
    assert_eq!(done["undecodable"], 0, "{done}");
    let lost = expected.len() - got.len();
    assert!(
        lost as u64 <= drops,
        "{lost} frames missing, kernel drops {drops}; {done}"
    );
    assert!(!got.is_empty());
    for g in &got {
        let f = g["frame"].as_u64().unwrap() as u32;
        let e = &expected[&f]["points"];
        let names = g["fp_names"].as_array().unwrap();
        let points = g["points"].as_array().unwrap();
        assert_eq!(points.len(), 33);
        for (name, p) in names.iter().zip(points) {
            let name = name
                .as_str()
                .unwrap_or_else(|| panic!("frame {f}: P/desc/fp missing"));
            let want = json_vec3(&e[name]).to_array();
            assert_eq!(f32s(p), want, "frame {f} {name}");
        }
    }
}

#[test]
fn python_osc_reassembles_mesh_mode_and_agrees_with_the_obj_files() {
    let Some(py) = python() else { return };
    // 12 frames over about a second (82 datagrams each): gentle for a Python receiver.
    let (got, done, drops, _dir, jsonl, obj) = python_receive(&py, "mesh", 12, "0.1");
    let expected = read_jsonl(&jsonl);
    assert_eq!(done["undecodable"], 0, "{done}");
    let lost = expected.len() - got.len();
    assert!(
        lost as u64 <= drops,
        "{lost} frames incomplete, kernel drops {drops}; {done}"
    );
    assert!(!got.is_empty(), "{done}");
    for g in &got {
        let f = g["frame"].as_u64().unwrap();
        let text = std::fs::read_to_string(obj.join(format!("frame_{f:06}.obj"))).unwrap();
        let positions: Vec<[f32; 3]> = text
            .lines()
            .filter_map(|l| l.strip_prefix("v "))
            .map(|l| {
                let v: Vec<f32> = l.split_whitespace().map(|x| x.parse().unwrap()).collect();
                [v[0], v[1], v[2]]
            })
            .collect();
        let mask = g["mask"]
            .as_array()
            .expect("P/desc/mask did not cover the mask");
        let verts = g["vertices"].as_array().unwrap();
        assert_eq!(mask.len(), verts.len());
        assert_eq!(
            verts.len(),
            9409 + 3894 + 2046 + 684 + 582,
            "ICT face mask, jaw, mouth socket, upper lashes and eye sockets"
        );
        for (id, v) in mask.iter().zip(verts) {
            let id = id.as_u64().unwrap() as usize;
            assert_eq!(f32s(v), positions[id], "frame {f} vertex {id}");
        }
        // The feature points came along too (P/points before the chunks).
        let e = &expected[&(f as u32)]["points"];
        let names = g["fp_names"].as_array().unwrap();
        let p0 = &g["points"][0];
        assert_eq!(
            f32s(p0),
            json_vec3(&e[names[0].as_str().unwrap()]).to_array()
        );
    }
}
