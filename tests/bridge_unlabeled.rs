//! Frames that arrive before the model definitions are valid NatNet frames whose markers cannot
//! be labeled yet. The bridge counts them in their own bucket ("awaiting model definitions"),
//! not as malformed, and the pipeline's books still balance.
//!
//! The source plays what a client sees at the start of a live session (`common::session`): the
//! server info, a few frames, the model definitions, then the rest of the frames.

mod common;

use facebridge::bridge::config::shipped_rig;
use facebridge::bridge::run::pipeline_config;
use facebridge::bridge::{Bridge, RawConfig};
use facebridge::io::record::{LogChannel, LogConfig, LogWriter, NatNetInterface};
use facebridge::pipeline::{Deadline, PacketKind};
use facebridge::sim::natnet::{ServerConfig, ServerCore};
use facebridge::sim::performance::{Performance, PerformanceConfig};

use common::session::SessionSource;

/// Frames sent before the model definitions.
const EARLY: u64 = 7;
/// Frames in all.
const FRAMES: u64 = 200;

fn core() -> ServerCore {
    let perf = Performance::load_ict(PerformanceConfig::default()).unwrap();
    ServerCore::new(ServerConfig::default(), perf).unwrap()
}

#[test]
fn frames_before_the_model_definitions_are_awaiting_not_malformed() {
    let core = core();
    let rx = std::net::UdpSocket::bind("127.0.0.1:0").unwrap();
    let mut raw = RawConfig::default();
    raw.rigs.actor = Some(shipped_rig("ict"));
    raw.rigs.avatar = Some(shipped_rig("ict"));
    raw.osc.destinations = Some(vec![format!("{}=points", rx.local_addr().unwrap())]);
    let cfg = raw.validate().unwrap();
    let mut p = pipeline_config(&cfg);
    // Every frame after the model definitions goes through: nothing superseded or late.
    p.lossless = true;
    p.deadline = Deadline::None;
    let bridge =
        Bridge::start_with(&cfg, p, SessionSource::new(core, EARLY, FRAMES), |s| s).unwrap();
    let s = bridge.pipeline.wait().unwrap();
    assert_eq!(s.received, FRAMES + 2, "{s}");
    assert_eq!(s.accounted(), s.received, "{s}");
    assert_eq!(s.in_flight, 0, "{s}");
    assert_eq!(s.control, 2, "{s}");
    assert_eq!(s.unlabeled, EARLY, "{s}");
    assert_eq!(s.malformed, 0, "{s}");
    assert_eq!(s.emitted + s.failed, FRAMES - EARLY, "{s}");
    assert!(s.emitted > 0, "{s}");
    let text = s.to_string();
    assert!(
        text.contains(&format!("awaiting model definitions {EARLY}, malformed 0")),
        "{text}"
    );
}

/// A log cut after the handshake's server info but before the model definitions (a capture
/// started late, a client that never asked): `facebridge replay` says why nothing came out.
#[test]
fn replay_of_a_log_without_model_definitions_says_so() {
    let dir = tempfile::tempdir().unwrap();
    let log = dir.path().join("no-defs.pcapng");
    let mut core = core();
    let config = LogConfig::natnet(NatNetInterface::loopback("natnet 127.0.0.1:1510 unicast"));
    let mut w = LogWriter::create(&log, &config).unwrap();
    let t = |i: u64| std::time::Duration::from_millis(1_000 + i);
    let info = core.server_info_bytes().to_vec();
    w.write_packet(LogChannel::NatNet, PacketKind::Command, t(0), &info, None)
        .unwrap();
    let mut buf = vec![0u8; 65_536];
    for i in 0..EARLY {
        core.prepare_frame(i, i, i);
        let n = core.emit_frame(i, &mut buf).unwrap();
        w.write_packet(
            LogChannel::NatNet,
            PacketKind::Data,
            t(i + 1),
            &buf[..n],
            None,
        )
        .unwrap();
    }
    w.into_inner().unwrap();
    let out = std::process::Command::new(env!("CARGO_BIN_EXE_facebridge"))
        .args(["replay", log.to_str().unwrap(), "--speed", "max"])
        .output()
        .unwrap();
    let stdout = String::from_utf8_lossy(&out.stdout);
    assert_eq!(out.status.code(), Some(0), "{stdout}");
    assert!(
        stdout.contains(&format!(
            "(control 1, awaiting model definitions {EARLY}, malformed 0)"
        )),
        "{stdout}"
    );
    assert!(
        stdout.contains(&format!(
            "{EARLY} frame(s) came before any model definitions"
        )),
        "{stdout}"
    );
}
