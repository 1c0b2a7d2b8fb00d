//! `facebridge run --record`: the live bridge against the simulator on loopback records every
//! packet it receives (server info first) and reports `record_dropped`; the recorded take is a
//! face, so replaying it through the bridge reaches the outputs.
//!
//! Loopback only (127.0.0.1, ephemeral ports), bounded durations.

use std::process::Command;

use facebridge::io::replay::{LoadOptions, ReplayLog};
use facebridge::pipeline::PacketKind;
use facebridge::sim::natnet::{SimConfig, SimServer, Transport};
use facebridge::wire::natnet::{Header, MessageId};

#[test]
fn run_record_writes_server_info_first_and_the_take_replays_as_a_face() {
    let sim = SimServer::spawn(SimConfig {
        rate_hz: 120.0,
        transport: Transport::Unicast,
        ..SimConfig::default()
    })
    .unwrap();
    let dir = tempfile::tempdir().unwrap();
    let take = dir.path().join("take.pcapng");
    let server = sim.command_addr().to_string();
    let out = Command::new(env!("CARGO_BIN_EXE_facebridge"))
        .args([
            "run",
            "--server",
            &server,
            "--local",
            "127.0.0.1",
            "--unicast",
            "--deadline-ms",
            "none",
            "--duration",
            "2",
            "--record",
            take.to_str().unwrap(),
        ])
        .output()
        .unwrap();
    let sent = sim.stop().unwrap().frames_sent;
    let stdout = String::from_utf8_lossy(&out.stdout);
    assert!(
        out.status.success(),
        "{stdout}\n{}",
        String::from_utf8_lossy(&out.stderr)
    );
    assert!(stdout.contains("record_dropped 0"), "{stdout}");

    let log = ReplayLog::load(&take, LoadOptions::default()).unwrap();
    assert!(log.stopped().is_none());
    let packets = log.packets();
    // The server info first, so a replay knows the version from the start.
    assert_eq!(packets[0].kind, PacketKind::Command);
    let (h, _) = Header::parse(log.bytes(&packets[0])).unwrap();
    assert_eq!(h.id, MessageId::ServerInfo.as_u16());
    assert!(log.natnet_version().is_some());
    let frames = packets
        .iter()
        .filter(|p| p.kind == PacketKind::Data)
        .count() as u64;
    assert!(frames > 60, "{frames} frames recorded of {sent} sent");
    assert!(frames <= sent);

    // The take is a face: a fixed-clock replay solves and writes its frames.
    let jsonl = dir.path().join("replayed.jsonl");
    let out = Command::new(env!("CARGO_BIN_EXE_facebridge"))
        .args([
            "replay",
            take.to_str().unwrap(),
            "--speed",
            "max",
            "--fixed-clock",
            "--out",
            &format!("jsonl:{}", jsonl.display()),
        ])
        .output()
        .unwrap();
    let stdout = String::from_utf8_lossy(&out.stdout);
    assert!(
        out.status.success(),
        "{stdout}\n{}",
        String::from_utf8_lossy(&out.stderr)
    );
    let lines = std::fs::read_to_string(&jsonl).unwrap().lines().count() as u64;
    // Frames before the model definitions cannot be labeled (counted as awaiting them); the
    // rest are all written (lossless replay).
    assert!(
        lines > 0 && lines <= frames,
        "{lines} of {frames}\n{stdout}"
    );
    assert!(lines + 10 >= frames, "{lines} of {frames}\n{stdout}");
}
