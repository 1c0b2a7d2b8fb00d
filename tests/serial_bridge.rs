//! `facebridge run --serial`: the serial simulator → pseudo-terminal → the bridge's pipeline →
//! JSON-lines sink. Frames flow, their feature points equal the NatNet path's for the same
//! performance frames (both simulators play the same seeded `Performance`), line faults are
//! counted in the serial statistics, and a serial source next to NatNet settings is a clear
//! configuration error. Everything local: a pty, temp files, bounded durations.

mod common;

use std::path::Path;
use std::process::Command;
use std::sync::atomic::{AtomicBool, Ordering};
use std::sync::Arc;
use std::time::Duration;

use common::jsonl::{frame_order, json_vec3, read_jsonl};
use common::serial_sim::spawn_serial_sim;
use common::text::count_before;
use facebridge::bridge::config::shipped_rig;
use facebridge::bridge::run::pipeline_config;
use facebridge::bridge::{
    Bridge, BridgeConfig, BridgeSolver, DecoderConfig, NatNetDecoder, RawConfig, SolverOptions,
};
use facebridge::pipeline::{
    Deadline, Decoded, FrameDecoder, MarkerFrame, PacketKind, Received, SolvedFrame, Solver,
};
use facebridge::rig::Rig;
use facebridge::sim::natnet::{ServerConfig, ServerCore};
use facebridge::sim::performance::{Performance, PerformanceConfig};
use facebridge::sim::serial::{self, Faults, SerialSim};
use glam::Vec3;
use serialport::{SerialPort, TTYPort};

const RATE: f64 = 240.0;

/// Head motion and noise, no occlusion: every frame's solve depends on that frame only, so the
/// bridge's frames (some superseded under load) can be compared one by one.
fn performance() -> Performance {
    Performance::load_ict(PerformanceConfig {
        seed: 7,
        rate_hz: RATE,
        head_motion: true,
        noise_mm: 0.2,
        ..PerformanceConfig::default()
    })
    .unwrap()
}

fn serial_config(device: &str, jsonl: &Path) -> BridgeConfig {
    let mut raw = RawConfig::default();
    raw.serial.device = Some(device.to_string());
    raw.rigs.actor = Some(shipped_rig("ict"));
    raw.rigs.avatar = Some(shipped_rig("ict"));
    raw.output.files = Some(vec![format!("jsonl:{}", jsonl.display())]);
    raw.output.queue = Some(1024);
    raw.validate().unwrap()
}

/// The NatNet path in memory for the same performance: the simulator's server core emits frame
/// `n` as a NatNet 3.0 datagram, the bridge's NatNet decoder and solver turn it into feature
/// points.
struct NatNetReference {
    core: ServerCore,
    decoder: NatNetDecoder,
    solver: BridgeSolver,
    buf: Vec<u8>,
    markers: MarkerFrame,
    out: SolvedFrame,
}

impl NatNetReference {
    fn new() -> Self {
        let core = ServerCore::new(ServerConfig::default(), performance()).unwrap();
        let rig = Rig::load(&shipped_rig("ict")).unwrap();
        let mut decoder = NatNetDecoder::new(&rig, DecoderConfig::default());
        let solver = BridgeSolver::new(&rig, &rig, SolverOptions::default()).unwrap();
        let mut markers = MarkerFrame::default();
        for p in [core.server_info_bytes(), core.model_def_bytes()] {
            let rx = Received {
                len: p.len(),
                recv_ns: 0,
                kind: PacketKind::Command,
            };
            assert_eq!(decoder.decode(p, &rx, &mut markers), Ok(Decoded::Control));
        }
        let out = SolvedFrame::new(solver.layout());
        NatNetReference {
            core,
            decoder,
            solver,
            buf: vec![0; 65_536],
            markers,
            out,
        }
    }

    fn points(&mut self, frame: u64) -> &[Vec3] {
        self.core.prepare_frame(frame, 0, 0);
        let n = self.core.emit_frame(0, &mut self.buf).unwrap();
        let rx = Received {
            len: n,
            recv_ns: 0,
            kind: PacketKind::Data,
        };
        self.markers.clear();
        let d = self
            .decoder
            .decode(&self.buf[..n], &rx, &mut self.markers)
            .unwrap();
        assert_eq!(d, Decoded::Frame);
        self.solver
            .solve_into(&self.markers, &mut self.out)
            .unwrap();
        &self.out.points
    }
}

#[test]
fn serial_frames_flow_and_match_the_natnet_path() {
    let (mut master, slave) = TTYPort::pair().unwrap();
    master.set_timeout(Duration::from_millis(10)).unwrap();
    let device = slave.name().unwrap();
    let dir = tempfile::tempdir().unwrap();
    let jsonl = dir.path().join("serial.jsonl");
    let cfg = serial_config(&device, &jsonl);
    let mut pipe = pipeline_config(&cfg);
    // These tests are about values, not timing: no frame is dropped as late on a busy machine.
    pipe.deadline = Deadline::Fixed(2_000_000_000);
    let bridge = Bridge::start_serial_with(&cfg, pipe, |s| s).unwrap();
    let names = bridge.fp_names.clone();
    let serial_counters = bridge.counters.serial.clone().unwrap();

    let frames = 480; // 2 s at 240 Hz
    let stop = Arc::new(AtomicBool::new(false));
    let writer = std::thread::spawn(move || {
        let mut sim = SerialSim::new(performance(), Faults::default()).unwrap();
        let stats = serial::stream(&mut sim, &mut master, RATE, None, Some(frames), &stop).unwrap();
        // Let the reader take the last frames before the line is closed.
        std::thread::sleep(Duration::from_millis(300));
        (stats, master)
    });
    let (sent, master) = writer.join().unwrap();
    let stats = bridge.stop().unwrap();
    drop((master, slave));

    assert_eq!(sent.frames, frames);
    assert_eq!(stats.received, stats.accounted(), "{stats}");
    assert_eq!(stats.malformed, 0, "{stats}");
    assert_eq!(stats.failed, 0, "{stats}");
    let link = &serial_counters.link;
    assert_eq!(link.crc_errors.load(Ordering::Relaxed), 0);
    assert_eq!(serial_counters.unmapped.load(Ordering::Relaxed), 0);
    let got = link.frames.load(Ordering::Relaxed);
    assert_eq!(got, stats.received, "{stats}");
    // Nothing lost on a pty unless the writer timed out on a stalled reader (then counted).
    assert!(
        got + sent.unsent + 2 >= frames && got >= frames / 2,
        "sent {frames} ({} unsent), reader got {got}: {stats}",
        sent.unsent
    );
    assert!(stats.emitted as f64 >= 0.5 * frames as f64, "{stats}");

    let lines = read_jsonl(&jsonl);
    assert_eq!(lines.len() as u64, stats.emitted, "{stats}");
    let mut reference = NatNetReference::new();
    let mut worst = 0.0f32;
    for (&n, line) in &lines {
        assert!(u64::from(n) < frames);
        // Device clock n / rate, as the serial protocol's timestamp.
        let t = line["time"]["source_s"].as_f64().unwrap();
        assert!((t - f64::from(n) / RATE).abs() < 1e-6, "frame {n}: {t}");
        assert!(line["head"]["valid"].as_bool().unwrap(), "frame {n}");
        let want = reference.points(u64::from(n));
        for (name, w) in names.iter().zip(want) {
            let p = json_vec3(&line["points"][name]);
            worst = worst.max(p.distance(*w));
        }
    }
    // Same f32 marker positions in, same solver: equal to float round-off (1 µm is generous).
    assert!(worst <= 1e-6, "worst feature-point difference {worst} m");
    // And the points do move: this is a performance, not a neutral face.
    let first = lines.values().next().unwrap();
    let last = lines.values().last().unwrap();
    let moved = names
        .iter()
        .map(|n| json_vec3(&first["points"][n]).distance(json_vec3(&last["points"][n])))
        .fold(0.0f32, f32::max);
    assert!(moved > 1e-3, "{moved}");
}

fn facebridge(args: &[&str]) -> (i32, String, String) {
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

#[test]
fn binaries_sim_serial_into_run_serial_with_faults_counted() {
    let dir = tempfile::tempdir().unwrap();
    let ids = dir.path().join("ids.txt");
    // The simulator's marker order, written as an id table: same mapping as the default.
    let labels = performance().marker_labels().join("\n");
    std::fs::write(&ids, format!("# facebridge-sim serial order\n{labels}\n")).unwrap();
    let jsonl = dir.path().join("run.jsonl");
    let (sim, path) = spawn_serial_sim(&["--garbage", "0.1", "--drop", "0.0002"]);
    let path = path.as_str();
    let (code, out, err) = facebridge(&[
        "run",
        "--serial",
        path,
        "--baud",
        "921600",
        "--serial-ids",
        ids.to_str().unwrap(),
        "--deadline-ms",
        "none",
        "--duration",
        "3",
        "--out",
        &format!("jsonl:{}", jsonl.display()),
    ]);
    drop(sim);
    assert_eq!(code, 0, "{out}\n{err}");
    assert!(
        err.contains(&format!("bridging serial {path} at 921600 baud")),
        "{err}"
    );
    let serial_line = out
        .lines()
        .find(|l| l.starts_with("final:") && l.contains("serial:"))
        .and_then(|l| l.split_once("serial: "))
        .map(|(_, rest)| rest)
        .unwrap_or_else(|| panic!("no final serial statistics in {out}"));
    let frames = count_before(serial_line, "frames,");
    let crc = count_before(serial_line, "CRC errors");
    let other = count_before(serial_line, "other bad");
    assert_eq!(
        count_before(serial_line, "unmapped markers"),
        0,
        "{serial_line}"
    );
    // ~3 s at 120 Hz minus set-up; garbage bursts before 10 % of the frames are rejected runs.
    assert!(frames >= 60, "{serial_line}");
    assert!(crc + other >= 1, "{serial_line}");
    let lines = read_jsonl(&jsonl);
    assert!(lines.len() >= 30, "{} lines\n{out}", lines.len());
    let (_, first) = lines.iter().next().unwrap();
    assert_eq!(first["points"].as_object().unwrap().len(), 33);
}

/// A serial device unplugged and replugged at the same path while the bridge runs (#13). The
/// device is a pty behind a symlink (a pty master cannot be reopened: `serial_pty.rs`); the
/// replugged device has been power-cycled, so its sequence numbers start from 0 again. Its
/// frames must reach the sink as a new order — not be dropped as stale behind the first
/// device's higher numbers — and within each device session no frame comes twice or goes back.
#[test]
fn a_device_replugged_at_the_same_path_streams_on_through_the_bridge() {
    let dir = tempfile::tempdir().unwrap();
    let link = dir.path().join("ttyFACE0");
    let jsonl = dir.path().join("replug.jsonl");
    let (mut master1, slave1) = TTYPort::pair().unwrap();
    master1.set_timeout(Duration::from_millis(10)).unwrap();
    std::os::unix::fs::symlink(slave1.name().unwrap(), &link).unwrap();
    let cfg = serial_config(link.to_str().unwrap(), &jsonl);
    let mut pipe = pipeline_config(&cfg);
    pipe.deadline = Deadline::Fixed(2_000_000_000);
    let mut bridge = Bridge::start_serial_with(&cfg, pipe, |s| s).unwrap();
    let counters = bridge.counters.serial.clone().unwrap();
    let frames: u64 = 240; // 1 s at 240 Hz per device session
    let session = |master: &mut TTYPort| {
        let stop = AtomicBool::new(false);
        let mut sim = SerialSim::new(performance(), Faults::default()).unwrap();
        serial::stream(&mut sim, master, RATE, None, Some(frames), &stop).unwrap();
        // Let the reader take the last frames.
        std::thread::sleep(Duration::from_millis(300));
    };
    session(&mut master1);
    let first = bridge.pipeline.stats().emitted;

    // Unplug: the device hangs up and its node goes away.
    drop((master1, slave1));
    std::fs::remove_file(&link).unwrap();
    let end = std::time::Instant::now() + Duration::from_secs(10);
    while counters.link.disconnects.load(Ordering::Relaxed) == 0 {
        assert!(std::time::Instant::now() < end, "the unplug was not seen");
        std::thread::sleep(Duration::from_millis(10));
    }
    // Plug a device in again at the same path; it numbers its frames from 0.
    let (mut master2, slave2) = TTYPort::pair().unwrap();
    master2.set_timeout(Duration::from_millis(10)).unwrap();
    std::os::unix::fs::symlink(slave2.name().unwrap(), &link).unwrap();
    let end = std::time::Instant::now() + Duration::from_secs(10);
    while counters.link.state() != facebridge::io::serial::LinkState::Connected {
        assert!(
            std::time::Instant::now() < end,
            "the replugged device was not opened"
        );
        std::thread::sleep(Duration::from_millis(10));
    }
    session(&mut master2);
    let stats = bridge.stop().unwrap();
    drop((master2, slave2));

    assert_eq!(stats.received, stats.accounted(), "{stats}");
    assert!(first >= frames / 2, "first device: {stats}");
    assert!(
        stats.epochs >= 1,
        "the replug started no new order: {stats}"
    );
    let order = frame_order(&jsonl);
    let back: Vec<usize> = (1..order.len())
        .filter(|&i| order[i] <= order[i - 1])
        .collect();
    assert_eq!(back.len(), 1, "one step back, at the replug: {order:?}");
    let (one, two) = order.split_at(back[0]);
    assert!(one.len() as u64 >= frames / 2, "{stats}");
    assert!(
        two.len() as u64 >= frames / 2,
        "the replugged device's frames were dropped: {stats}"
    );
    assert!(
        two[0] < 60,
        "the second device's first frames: {:?}",
        &two[..5]
    );
}

#[test]
fn serial_and_natnet_sources_together_are_a_clear_error() {
    let (code, _, err) = facebridge(&["run", "--serial", "/dev/ttyUSB0", "--server", "10.0.0.2"]);
    assert_eq!(code, 2, "{err}");
    assert!(
        err.contains("--serial") && err.contains("--server") && err.contains("cannot be used with"),
        "{err}"
    );
    let (code, _, err) = facebridge(&["run", "--serial-ids", "ids.txt", "--unicast"]);
    assert_eq!(code, 2, "{err}");

    let dir = tempfile::tempdir().unwrap();
    let p = dir.path().join("both.toml");
    std::fs::write(
        &p,
        "[natnet]\nserver = \"10.0.0.2\"\n[serial]\ndevice = \"/dev/ttyUSB0\"\n",
    )
    .unwrap();
    let (code, _, err) = facebridge(&["run", "--config", p.to_str().unwrap()]);
    assert_eq!(code, 2, "{err}");
    assert!(
        err.contains("both.toml: serial.device: a serial device and [natnet] settings"),
        "{err}"
    );

    // An id table naming a label the actor rig does not know: config error naming file + line.
    let ids = dir.path().join("ids.txt");
    std::fs::write(&ids, "# ids\nNotAMarker\n").unwrap();
    let (code, _, err) = facebridge(&[
        "run",
        "--serial",
        "/nonexistent/tty-facebridge",
        "--serial-ids",
        ids.to_str().unwrap(),
    ]);
    assert_eq!(code, 2, "{err}");
    assert!(
        err.contains("ids.txt: line 2") && err.contains("NotAMarker"),
        "{err}"
    );

    // A device that is not there: a run-time error naming it (exit 1).
    let (code, _, err) = facebridge(&[
        "run",
        "--serial",
        "/nonexistent/tty-facebridge",
        "--duration",
        "1",
    ]);
    assert_eq!(code, 1, "{err}");
    assert!(
        err.contains("cannot open serial device /nonexistent/tty-facebridge at 921600 baud"),
        "{err}"
    );
}
