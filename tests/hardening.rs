//! The bridge when the rig or the renderer misbehaves (loopback only, bounded): a NatNet server
//! replaced mid-session by one of another version and other model definitions, a frame larger
//! than the receive buffer, a renderer that starts late, and the simulator's own fault
//! injection (loss, duplicates, reordering, garbage, truncation) counted, never fatal.
//! (A renderer that is absent — ICMP port unreachable — is `bridge_e2e`'s
//! `an_absent_osc_receiver_does_not_stop_the_bridge`; a serial device unplugged and replugged at
//! the same path is `serial_pty`'s `reconnects_when_the_device_disappears_and_reappears`.)

use std::net::UdpSocket;
use std::sync::atomic::Ordering;
use std::time::{Duration, Instant};

mod common;

use common::bridge::{relaxed, unicast_config as config};
use common::udp::process_udp_drops;
use facebridge::bridge::Bridge;
use facebridge::pipeline::MalformedReason;
use facebridge::sim::natnet::faults::Faults;
use facebridge::sim::natnet::{SimConfig, SimServer, Transport};
use facebridge::wire::natnet::Version;

fn wait_until(limit: Duration, mut f: impl FnMut() -> bool) -> bool {
    let end = Instant::now() + limit;
    while Instant::now() < end {
        if f() {
            return true;
        }
        std::thread::sleep(Duration::from_millis(20));
    }
    f()
}

fn jsonl_lines(p: &std::path::Path) -> Vec<serde_json::Value> {
    std::fs::read_to_string(p)
        .unwrap_or_default()
        .lines()
        .filter_map(|l| serde_json::from_str(l).ok())
        .collect()
}

/// Server A (NatNet 3.0, `Head` rigid body described) is stopped and server B (NatNet 4.1,
/// no rigid body: other model definitions) takes its ports: the bridge reconnects, decodes B's
/// frames with B's version and labels them with the new model generation.
#[test]
fn a_server_replaced_by_another_version_and_model_mid_session() {
    let a = SimServer::spawn(SimConfig {
        rate_hz: 120.0,
        transport: Transport::Unicast,
        ..SimConfig::default()
    })
    .unwrap();
    let (command, data) = (a.command_addr(), a.data_addr());
    let dir = tempfile::tempdir().unwrap();
    let jsonl = dir.path().join("f.jsonl");
    let cfg = config(command, &[], &[format!("jsonl:{}", jsonl.display())]);
    let bridge = Bridge::start_natnet_with(&cfg, relaxed(&cfg), |s| s).unwrap();
    let source = bridge.counters.source.clone().unwrap();
    let files = bridge.counters.files[0].clone();
    assert!(wait_until(Duration::from_secs(10), || files
        .written
        .load(Ordering::Relaxed)
        > 50));
    a.stop().unwrap();
    let b = SimServer::spawn(SimConfig {
        natnet_version: Version::new(4, 1),
        rate_hz: 120.0,
        transport: Transport::Unicast,
        command_port: command.port(),
        data_port: data.port(),
        head_rigid_body: false,
        ..SimConfig::default()
    })
    .unwrap();
    let before = files.written.load(Ordering::Relaxed);
    // The client notices the silence (3 s), reconnects, gets B's server info and models.
    assert!(
        wait_until(Duration::from_secs(15), || files
            .written
            .load(Ordering::Relaxed)
            > before + 100),
        "no frames from the second server"
    );
    let stats = bridge.stop().unwrap();
    b.stop().unwrap();
    assert_eq!(stats.failed, 0, "{stats}");
    assert_eq!(stats.received, stats.accounted(), "{stats}");
    assert!(source.server_infos.load(Ordering::Relaxed) >= 2);
    assert!(source.model_defs.load(Ordering::Relaxed) >= 2);
    let lines = jsonl_lines(&jsonl);
    let gens: Vec<u64> = lines
        .iter()
        .map(|l| l["model_generation"].as_u64().unwrap())
        .collect();
    let (first, last) = (gens[0], *gens.last().unwrap());
    assert!(
        last > first,
        "model generation did not change: {first} → {last}"
    );
    // B's frames are decoded: finite feature points with full confidence at the end.
    let tail = lines.last().unwrap();
    let conf = tail["confidence"].as_object().unwrap();
    assert_eq!(conf.len(), 33);
    assert!(tail["points"]["Chin"][1].as_f64().unwrap().is_finite());
}

/// A frame bigger than the pipeline's receive buffer is refused by the source, counted as
/// malformed, and the bridge keeps running.
#[test]
fn a_frame_larger_than_the_receive_buffer_is_counted() {
    let sim = SimServer::spawn(SimConfig {
        rate_hz: 120.0,
        transport: Transport::Unicast,
        ..SimConfig::default()
    })
    .unwrap();
    let cfg = config(sim.command_addr(), &[], &[]);
    let mut p = relaxed(&cfg);
    // Larger than the server info and model definitions, smaller than a 33-marker frame.
    p.max_packet = 600;
    let mut bridge = Bridge::start_natnet_with(&cfg, p, |s| s).unwrap();
    assert!(wait_until(Duration::from_secs(10), || bridge
        .pipeline
        .stats()
        .malformed
        > 20));
    assert!(!bridge.pipeline.is_finished());
    let stats = bridge.stop().unwrap();
    sim.stop().unwrap();
    assert_eq!(stats.emitted, 0, "{stats}");
    assert_eq!(stats.received, stats.accounted(), "{stats}");
    // Refused as too large, not mistaken for a cut or corrupt frame (or parsed from a prefix).
    assert_eq!(
        stats.malformed_of(MalformedReason::TooLarge),
        stats.malformed,
        "{stats}"
    );
}

/// A renderer that starts after the bridge gets frames from then on (the sink keeps sending
/// to a refusing port and counts it, then the port answers).
#[test]
fn a_renderer_that_starts_late_receives_frames() {
    let sim = SimServer::spawn(SimConfig {
        rate_hz: 120.0,
        transport: Transport::Unicast,
        ..SimConfig::default()
    })
    .unwrap();
    let port = UdpSocket::bind("127.0.0.1:0").unwrap();
    let addr = port.local_addr().unwrap();
    drop(port);
    let cfg = config(sim.command_addr(), &[format!("{addr}=points")], &[]);
    let bridge = Bridge::start_natnet_with(&cfg, relaxed(&cfg), |s| s).unwrap();
    let osc = bridge.counters.osc[0].clone();
    assert!(wait_until(Duration::from_secs(10), || osc
        .refused
        .load(Ordering::Relaxed)
        > 5));
    let renderer = UdpSocket::bind(addr).unwrap();
    renderer
        .set_read_timeout(Some(Duration::from_millis(200)))
        .unwrap();
    let mut buf = [0u8; 4096];
    let mut got = 0;
    let end = Instant::now() + Duration::from_secs(10);
    while got < 20 && Instant::now() < end {
        if renderer.recv(&mut buf).is_ok() {
            got += 1;
        }
    }
    let stats = bridge.stop().unwrap();
    sim.stop().unwrap();
    assert!(got >= 20, "late renderer got {got} datagrams: {stats}");
}

/// Issue #13's network faults from the simulator: the bridge keeps delivering, and the
/// garbage and truncated datagrams are counted (by the client or the pipeline), never fatal.
#[test]
fn injected_network_faults_are_counted_not_fatal() {
    let sim = SimServer::spawn(SimConfig {
        rate_hz: 240.0,
        transport: Transport::Unicast,
        faults: Faults::scenario(9, None),
        ..SimConfig::default()
    })
    .unwrap();
    let cfg = config(sim.command_addr(), &[], &[]);
    let mut bridge = Bridge::start_natnet_with(&cfg, relaxed(&cfg), |s| s).unwrap();
    assert!(wait_until(Duration::from_secs(10), || bridge
        .pipeline
        .stats()
        .emitted
        > 300));
    // The simulator stops first, so the bridge sees everything it sent.
    let sim_stats = sim.stop().unwrap();
    std::thread::sleep(Duration::from_millis(300));
    let drops = process_udp_drops();
    let stats = bridge.stop().unwrap();
    let f = sim_stats.faults;
    assert!(f.lost > 0 && f.garbage > 0 && f.truncated > 0 && f.duplicated > 0 && f.reordered > 0);
    // Every malformed datagram the simulator says it sent is in the bridge's malformed bucket
    // (the NatNet client refuses it, the pipeline counts it), but for what the kernel dropped;
    // and nothing else is.
    assert!(
        stats.malformed <= f.malformed_sent && stats.malformed + drops >= f.malformed_sent,
        "{f:?}, kernel drops {drops}: {stats}"
    );

    assert_eq!(stats.failed, 0, "{stats}");
    assert_eq!(stats.received, stats.accounted(), "{stats}");
}
