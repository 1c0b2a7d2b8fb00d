//! Serial sessions as packet logs, through the binaries: `facebridge-sim serial` on a
//! pseudo-terminal → `facebridge run --serial PTY --record` (and `facebridge record --serial`)
//! → a pcapng log with one `LINKTYPE_USER0` interface naming the device and baud → `facebridge
//! replay --fixed-clock`, twice, with byte-identical OSC datagrams, JSON lines and OBJ files and
//! one output frame per recorded frame. A log holding NatNet and serial packets is refused unless
//! `--channel` picks one.
//!
//! Pseudo-terminals, temp files, OSC to an ephemeral port on 127.0.0.1; bounded durations.

mod common;

use std::collections::BTreeMap;
use std::path::Path;
use std::process::{Command, Output};
use std::time::Duration;

use facebridge::io::capture::CaptureReader;
use facebridge::io::record::{LogChannel, LogConfig, LogWriter, NatNetInterface, LINKTYPE_USER0};
use facebridge::io::replay::{LoadOptions, ReplayLog};
use facebridge::pipeline::PacketKind;
use facebridge::sim::natnet::{ServerConfig, ServerCore, SimConfig};
use facebridge::sim::serial::{Faults, SerialSim};
use facebridge::wire::serial::{FrameRepr, MarkerRecord};

use common::capture::Capture;
use common::serial_sim::{spawn_serial_sim, SimChild};
use common::text::count_before;

/// `facebridge-sim serial` on a new pty for at most 30 s; returns the child and the pty path.
fn serial_sim() -> (SimChild, String) {
    spawn_serial_sim(&["--head-motion", "--noise-mm", "0.2"])
}

fn facebridge(args: &[&str]) -> Output {
    Command::new(env!("CARGO_BIN_EXE_facebridge"))
        .args(args)
        .output()
        .unwrap()
}

fn text(o: &Output) -> String {
    format!(
        "exit {:?}\n--- stdout\n{}\n--- stderr\n{}",
        o.status.code(),
        String::from_utf8_lossy(&o.stdout),
        String::from_utf8_lossy(&o.stderr)
    )
}

/// The log has exactly one interface, the serial one, described as `serial DEVICE BAUD`, and
/// `frames` serial records; returns them.
fn check_serial_log(log: &Path, device: &str, frames: u64) -> ReplayLog {
    let mut reader = CaptureReader::open(log)
        .unwrap()
        .pass_link_types(&[LINKTYPE_USER0]);
    let mut records = 0u64;
    while let Some(ev) = reader.next_event() {
        ev.unwrap();
        records += 1;
    }
    let ifaces = reader.interfaces();
    assert_eq!(ifaces.len(), 1, "{ifaces:?}");
    assert_eq!(ifaces[0].link_type, 147);
    assert_eq!(ifaces[0].name.as_deref(), Some("serial"));
    assert_eq!(
        ifaces[0].description.as_deref(),
        Some(format!("serial {device} 921600").as_str())
    );
    assert_eq!(records, frames);
    let loaded = ReplayLog::load(log, LoadOptions::default()).unwrap();
    assert!(loaded.stopped().is_none());
    assert_eq!(loaded.channel(), Ok(LogChannel::Serial));
    assert_eq!(loaded.packets().len() as u64, frames);
    assert!(loaded
        .packets()
        .iter()
        .all(|p| p.serial && p.kind == PacketKind::Data));
    loaded
}

struct Replayed {
    osc: Vec<Vec<u8>>,
    jsonl: Vec<u8>,
    obj: BTreeMap<String, Vec<u8>>,
}

/// `facebridge replay LOG --speed max --fixed-clock` with OSC, jsonl and obj outputs.
fn replay_fixed(log: &Path, dir: &Path, run: &str, extra: &[&str]) -> Replayed {
    let cap = Capture::start();
    let jsonl = dir.join(format!("{run}.jsonl"));
    let obj = dir.join(format!("{run}-obj"));
    let osc = format!("{}=fp", cap.addr);
    let jsonl_arg = format!("jsonl:{}", jsonl.display());
    let obj_arg = format!("obj:{}", obj.display());
    let mut args = vec![
        "replay",
        log.to_str().unwrap(),
        "--speed",
        "max",
        "--fixed-clock",
        "--osc",
        &osc,
        "--out",
        &jsonl_arg,
        "--out",
        &obj_arg,
    ];
    args.extend_from_slice(extra);
    let o = facebridge(&args);
    std::thread::sleep(Duration::from_millis(100));
    let osc = cap.stop();
    assert!(o.status.success(), "{}", text(&o));
    let stdout = String::from_utf8_lossy(&o.stdout);
    assert!(stdout.contains("serial packets"), "{}", text(&o));
    let mut files = BTreeMap::new();
    for e in std::fs::read_dir(&obj).unwrap() {
        let e = e.unwrap();
        files.insert(
            e.file_name().to_string_lossy().into_owned(),
            std::fs::read(e.path()).unwrap(),
        );
    }
    Replayed {
        osc,
        jsonl: std::fs::read(&jsonl).unwrap(),
        obj: files,
    }
}

/// Two fixed-clock replays of `log` are byte-identical and have one frame per recorded frame.
fn check_deterministic_replay(log: &Path, dir: &Path, frames: u64) {
    let a = replay_fixed(log, dir, "a", &[]);
    let b = replay_fixed(log, dir, "b", &[]);
    let lines = a.jsonl.iter().filter(|&&c| c == b'\n').count() as u64;
    assert_eq!(lines, frames, "one JSON line per recorded frame");
    assert_eq!(a.obj.len() as u64, frames, "one OBJ per recorded frame");
    assert!(!a.osc.is_empty());
    assert!(a.jsonl == b.jsonl, "JSON lines differ between replays");
    assert!(a.obj == b.obj, "OBJ files differ between replays");
    assert_eq!(a.osc.len(), b.osc.len());
    assert!(a.osc == b.osc, "OSC datagrams differ between replays");
}

#[test]
fn run_serial_record_then_fixed_clock_replays_are_identical() {
    let dir = tempfile::tempdir().unwrap();
    let take = dir.path().join("serial.pcapng");
    let (sim, device) = serial_sim();
    let o = facebridge(&[
        "run",
        "--serial",
        &device,
        "--baud",
        "921600",
        "--deadline-ms",
        "none",
        "--duration",
        "2",
        "--record",
        take.to_str().unwrap(),
    ]);
    drop(sim);
    assert!(o.status.success(), "{}", text(&o));
    let stdout = String::from_utf8_lossy(&o.stdout).into_owned();
    let record_line = stdout
        .lines()
        .find(|l| l.starts_with("final: record "))
        .unwrap_or_else(|| panic!("no record statistics in {}", text(&o)));
    assert!(record_line.contains("record_dropped 0"), "{record_line}");
    let written = count_before(record_line, "packets written");
    // Every frame the serial reader yielded was recorded (no CRC failures on a clean pty).
    let serial_line = stdout
        .lines()
        .find(|l| l.starts_with("final:") && l.contains("serial: "))
        .unwrap_or_else(|| panic!("no serial statistics in {}", text(&o)));
    let frames = count_before(serial_line.split_once("serial: ").unwrap().1, "frames,");
    assert_eq!(written, frames, "{serial_line}\n{record_line}");
    // ~2 s at 120 Hz, minus start-up on a loaded machine.
    assert!(frames >= 60, "{serial_line}");
    check_serial_log(&take, &device, frames);
    check_deterministic_replay(&take, dir.path(), frames);
}

#[test]
fn record_serial_then_fixed_clock_replays_are_identical() {
    let dir = tempfile::tempdir().unwrap();
    let take = dir.path().join("recorded.pcapng");
    let (sim, device) = serial_sim();
    let o = facebridge(&[
        "record",
        "--serial",
        &device,
        "--baud",
        "921600",
        "--duration",
        "1.5",
        "--out",
        take.to_str().unwrap(),
    ]);
    drop(sim);
    assert!(o.status.success(), "{}", text(&o));
    let err = String::from_utf8_lossy(&o.stderr).into_owned();
    let frames = count_before(&err, "frames from serial");
    assert!(err.contains("record_dropped = 0"), "{err}");
    assert!(err.contains(" 0 frames rejected"), "{err}");
    assert!(frames >= 45, "~1.5 s at 120 Hz: {err}");
    check_serial_log(&take, &device, frames);
    check_deterministic_replay(&take, dir.path(), frames);

    // NatNet connection flags make no sense next to a device.
    let o = facebridge(&[
        "record",
        "--serial",
        &device,
        "--server",
        "10.0.0.2",
        "--out",
        take.to_str().unwrap(),
    ]);
    assert_eq!(o.status.code(), Some(2), "{}", text(&o));
    // A missing device is reported by name, and no log is left behind.
    let missing = dir.path().join("missing.pcapng");
    let o = facebridge(&[
        "record",
        "--serial",
        "/nonexistent/tty-facebridge",
        "--duration",
        "1",
        "--out",
        missing.to_str().unwrap(),
    ]);
    assert_eq!(o.status.code(), Some(1), "{}", text(&o));
    assert!(
        String::from_utf8_lossy(&o.stderr).contains("/nonexistent/tty-facebridge"),
        "{}",
        text(&o)
    );
    assert!(!missing.exists());
}

/// Serial frame `index` of the simulator's face performance, unstuffed (as the serial reader
/// yields and the recorder stores it).
fn serial_frame(sim: &mut SerialSim, index: u64) -> Vec<u8> {
    let mut records = vec![MarkerRecord::default(); sim.performance().marker_count()];
    sim.records_into(index, &mut records);
    let f = FrameRepr {
        sequence: index as u32,
        timestamp_us: sim.timestamp_us(index),
        markers: &records,
    };
    let mut raw = vec![0u8; f.frame_len()];
    f.emit_unstuffed(&mut raw).unwrap();
    raw
}

/// A log with a NatNet interface (server info, model definitions, a few frames) and a serial
/// interface (a few frames), interleaved.
fn mixed_log(path: &Path) {
    let performance = SimConfig::default().load_performance().unwrap();
    let mut sim = SerialSim::new(performance.clone(), Faults::default()).unwrap();
    let mut core = ServerCore::new(
        ServerConfig {
            multicast: false,
            ..ServerConfig::default()
        },
        performance,
    )
    .unwrap();
    let mut config = LogConfig::natnet(NatNetInterface::loopback("natnet 127.0.0.1:1510 unicast"));
    config.serial = Some("serial /dev/ttyFAKE0 921600".into());
    let mut w = LogWriter::create(path, &config).unwrap();
    let t = |ms: u64| Duration::from_millis(1_765_000_000_000 + ms);
    w.write_packet(
        LogChannel::NatNet,
        PacketKind::Command,
        t(0),
        core.server_info_bytes(),
        None,
    )
    .unwrap();
    w.write_packet(
        LogChannel::NatNet,
        PacketKind::Command,
        t(1),
        core.model_def_bytes(),
        None,
    )
    .unwrap();
    let mut buf = vec![0u8; 65_536];
    for i in 0..5u32 {
        core.prepare_frame(u64::from(i), 0, 0);
        let n = core.emit_frame(0, &mut buf).unwrap();
        w.write_packet(
            LogChannel::NatNet,
            PacketKind::Data,
            t(10 + 8 * u64::from(i)),
            &buf[..n],
            None,
        )
        .unwrap();
        w.write_packet(
            LogChannel::Serial,
            PacketKind::Data,
            t(12 + 8 * u64::from(i)),
            &serial_frame(&mut sim, u64::from(i)),
            None,
        )
        .unwrap();
    }
    w.into_inner().unwrap();
}

#[test]
fn a_mixed_log_needs_channel_and_replays_the_chosen_one() {
    let dir = tempfile::tempdir().unwrap();
    let log = dir.path().join("mixed.pcapng");
    mixed_log(&log);

    // The library: both channels loaded, `channel()` names both interfaces.
    let all = ReplayLog::load(&log, LoadOptions::default()).unwrap();
    assert_eq!(all.packets().len(), 12);
    let e = all.channel().unwrap_err();
    assert_eq!((e.natnet_packets, e.serial_packets), (7, 5));
    let serial_only = ReplayLog::load(
        &log,
        LoadOptions {
            channel: Some(LogChannel::Serial),
            ..LoadOptions::default()
        },
    )
    .unwrap();
    assert_eq!(serial_only.channel(), Ok(LogChannel::Serial));
    assert_eq!(serial_only.packets().len(), 5);
    assert_eq!(serial_only.stats().other_channel, 7);
    assert_eq!(
        serial_only.packets()[0].t_ns,
        0,
        "time starts at the first kept packet"
    );

    // The CLI: refused (usage, exit 2) with both interfaces named and the flag to use.
    let jsonl = dir.path().join("mixed.jsonl");
    let jsonl_arg = format!("jsonl:{}", jsonl.display());
    let o = facebridge(&[
        "replay",
        log.to_str().unwrap(),
        "--speed",
        "max",
        "--out",
        &jsonl_arg,
    ]);
    assert_eq!(o.status.code(), Some(2), "{}", text(&o));
    let err = String::from_utf8_lossy(&o.stderr);
    assert!(
        err.contains("natnet 127.0.0.1:1510 unicast")
            && err.contains("serial /dev/ttyFAKE0 921600")
            && err.contains("--channel"),
        "{}",
        text(&o)
    );
    // `--channel serial` replays the five serial frames with the serial decoder.
    let o = facebridge(&[
        "replay",
        log.to_str().unwrap(),
        "--speed",
        "max",
        "--fixed-clock",
        "--channel",
        "serial",
        "--out",
        &jsonl_arg,
    ]);
    assert!(o.status.success(), "{}", text(&o));
    let lines = std::fs::read_to_string(&jsonl).unwrap();
    let frames: Vec<u64> = lines
        .lines()
        .map(|l| {
            serde_json::from_str::<serde_json::Value>(l).unwrap()["frame"]
                .as_u64()
                .unwrap()
        })
        .collect();
    assert_eq!(frames, [0, 1, 2, 3, 4], "{}", text(&o));
    // `--channel natnet` replays the NatNet frames (decoded as NatNet, not refused).
    let o = facebridge(&[
        "replay",
        log.to_str().unwrap(),
        "--speed",
        "max",
        "--fixed-clock",
        "--channel",
        "natnet",
        "--out",
        &jsonl_arg,
    ]);
    assert!(o.status.success(), "{}", text(&o));
    assert!(
        String::from_utf8_lossy(&o.stdout).contains("replayed 7 NatNet packets"),
        "{}",
        text(&o)
    );
    // A replay reads its log, not a device.
    let o = facebridge(&["replay", log.to_str().unwrap(), "--serial", "/dev/ttyUSB0"]);
    assert_eq!(o.status.code(), Some(2), "{}", text(&o));
}
