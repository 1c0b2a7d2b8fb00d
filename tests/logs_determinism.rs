//! `facebridge replay --fixed-clock` is deterministic: the same log replayed twice at
//! `--speed max` gives byte-identical OSC datagrams, JSON lines and OBJ files. Also: a damaged
//! log through `replay` (replays up to the damage, says where, exits 1), and a real Motive
//! capture whose marker sets are not a face (a counted outcome, not a crash).
//!
//! Loopback only (127.0.0.1, ephemeral ports), bounded waits.

mod common;

use std::collections::BTreeMap;
use std::path::{Path, PathBuf};
use std::time::Duration;

use facebridge::cli::replay::{replay, ReplayConfig};
use facebridge::cli::run::RunArgs;
use facebridge::pipeline::PacketKind;

use common::capture::Capture;
use common::sim_log::{replay_max, sim_take};

fn args(log: &Path, extra: &[String], bridge: RunArgs) -> ReplayConfig {
    let mut a = replay_max(log, bridge);
    for e in extra {
        match e.as_str() {
            "--fixed-clock" => a.fixed_clock = true,
            other => panic!("unknown {other}"),
        }
    }
    a.into_config().unwrap()
}

fn files(dir: &Path) -> BTreeMap<String, Vec<u8>> {
    let mut out = BTreeMap::new();
    for e in std::fs::read_dir(dir).unwrap() {
        let e = e.unwrap();
        out.insert(
            e.file_name().to_string_lossy().into_owned(),
            std::fs::read(e.path()).unwrap(),
        );
    }
    out
}

struct Output {
    osc: Vec<Vec<u8>>,
    jsonl: Vec<u8>,
    obj: BTreeMap<String, Vec<u8>>,
    emitted: u64,
}

fn replay_once(log: &Path, dir: &Path, run: usize) -> Output {
    let cap = Capture::start();
    let jsonl = dir.join(format!("run{run}.jsonl"));
    let obj = dir.join(format!("obj{run}"));
    let bridge = RunArgs {
        osc: vec![format!("{}=fp", cap.addr)],
        out: vec![
            format!("jsonl:{}", jsonl.display()),
            format!("obj:{}", obj.display()),
        ],
        ..RunArgs::default()
    };
    let config = args(log, &["--fixed-clock".into()], bridge);
    let s = replay(&config, true, &|| false).unwrap();
    std::thread::sleep(Duration::from_millis(100));
    let osc = cap.stop();
    assert!(s.damaged.is_none());
    assert_eq!(s.stats.superseded, 0, "{}", s.stats);
    assert_eq!(s.stats.late, 0, "{}", s.stats);
    assert_eq!(s.stats.sink_errors, 0, "{}", s.stats);
    Output {
        osc,
        jsonl: std::fs::read(&jsonl).unwrap(),
        obj: files(&obj),
        emitted: s.stats.emitted,
    }
}

#[test]
fn fixed_clock_replays_are_byte_identical_in_osc_jsonl_and_obj() {
    let dir = tempfile::tempdir().unwrap();
    let log = dir.path().join("sim.pcapng");
    let frames = 60;
    sim_take(&log, frames);
    let a = replay_once(&log, dir.path(), 1);
    let b = replay_once(&log, dir.path(), 2);
    // Every frame of the take reached every output (lossless pipeline).
    assert_eq!(a.emitted, frames);
    assert_eq!(a.obj.len() as u64, frames);
    assert_eq!(
        a.jsonl.iter().filter(|&&c| c == b'\n').count() as u64,
        frames
    );
    assert!(a.osc.len() as u64 >= frames);
    // … and byte for byte the same both times.
    assert_eq!(a.emitted, b.emitted);
    assert!(a.jsonl == b.jsonl, "JSON lines differ between replays");
    assert_eq!(
        a.obj.keys().collect::<Vec<_>>(),
        b.obj.keys().collect::<Vec<_>>()
    );
    for (k, v) in &a.obj {
        assert!(&b.obj[k] == v, "{k} differs between replays");
    }
    assert_eq!(a.osc.len(), b.osc.len());
    for (i, (x, y)) in a.osc.iter().zip(&b.osc).enumerate() {
        assert!(x == y, "OSC datagram {i} differs between replays");
    }
    // The stamps are log-derived: the first frame was received 2 ms after the first packet.
    let first = std::str::from_utf8(&a.jsonl)
        .unwrap()
        .lines()
        .next()
        .unwrap();
    let v: serde_json::Value = serde_json::from_str(first).unwrap();
    assert_eq!(v["time"]["recv_ns"].as_u64(), Some(2_000_000));
    assert_eq!(v["time"]["sent_ns"].as_u64(), Some(2_000_000));
}

fn copy_cut(src: &Path, dst: &Path, len: usize) {
    let bytes = std::fs::read(src).unwrap();
    std::fs::write(dst, &bytes[..len]).unwrap();
}

#[test]
fn a_damaged_log_replays_up_to_the_damage_and_says_where() {
    let dir = tempfile::tempdir().unwrap();
    let log = dir.path().join("sim.pcapng");
    sim_take(&log, 40);
    let full = std::fs::metadata(&log).unwrap().len() as usize;
    let cut = dir.path().join("cut.pcapng");
    // Cut inside the last third: the frames before the damage all come out.
    copy_cut(&log, &cut, full * 2 / 3 + 7);
    let jsonl = dir.path().join("cut.jsonl");
    let bridge = RunArgs {
        out: vec![format!("jsonl:{}", jsonl.display())],
        ..RunArgs::default()
    };
    let config = args(&cut, &["--fixed-clock".into()], bridge);
    let s = replay(&config, true, &|| false).unwrap();
    let damaged = s.damaged.expect("damage reported");
    assert!(damaged.contains("cut.pcapng"), "{damaged}");
    assert!(damaged.contains("damaged at byte"), "{damaged}");
    let loaded = facebridge::io::replay::ReplayLog::load(&cut, Default::default()).unwrap();
    let frames_before = loaded
        .packets()
        .iter()
        .filter(|p| p.kind == PacketKind::Data)
        .count() as u64;
    assert!(frames_before > 10 && frames_before < 40);
    assert_eq!(s.stats.emitted, frames_before, "{}", s.stats);
    let lines = std::fs::read_to_string(&jsonl).unwrap().lines().count() as u64;
    assert_eq!(lines, frames_before);

    // The binary exits 1 and names where it stopped, after writing the outputs.
    let out = std::process::Command::new(env!("CARGO_BIN_EXE_facebridge"))
        .args([
            "replay",
            cut.to_str().unwrap(),
            "--speed",
            "max",
            "--fixed-clock",
        ])
        .output()
        .unwrap();
    assert_eq!(out.status.code(), Some(1));
    let err = String::from_utf8_lossy(&out.stderr);
    assert!(err.contains("damaged at byte"), "{err}");
    let stdout = String::from_utf8_lossy(&out.stdout);
    assert!(stdout.contains("final:"), "{stdout}");
}

fn motive_capture() -> PathBuf {
    Path::new(env!("CARGO_MANIFEST_DIR"))
        .join("tests/data/natnet/motive-2.1.0-natnet-3.0-session.pcapng")
}

#[test]
fn a_real_motive_capture_without_a_face_is_a_counted_outcome() {
    let config = args(&motive_capture(), &[], RunArgs::default());
    let s = replay(&config, true, &|| false).unwrap();
    assert!(s.damaged.is_none());
    assert!(s.packets > 0);
    assert_eq!(s.stats.emitted, 0, "{}", s.stats);
    assert_eq!(s.stats.received, s.stats.accounted(), "{}", s.stats);
    assert!(s.stats.malformed > 0, "{}", s.stats);
    // Why: the log's marker sets ("RaceQuad", "all") have no member the face rig maps.
    assert!(
        s.refusals.iter().any(|r| r.contains("no marker set")),
        "{:?}",
        s.refusals
    );

    let out = std::process::Command::new(env!("CARGO_BIN_EXE_facebridge"))
        .args([
            "replay",
            motive_capture().to_str().unwrap(),
            "--speed",
            "max",
        ])
        .output()
        .unwrap();
    assert_eq!(
        out.status.code(),
        Some(0),
        "{}",
        String::from_utf8_lossy(&out.stderr)
    );
    let stdout = String::from_utf8_lossy(&out.stdout);
    assert!(stdout.contains("no frame reached the outputs"), "{stdout}");
    assert!(stdout.contains("no marker set"), "{stdout}");
}
