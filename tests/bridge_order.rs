//! A misbehaving NatNet server on loopback, through the live client and the whole bridge:
//! duplicated, reordered, garbage and truncated datagrams, a foreign sender, and a server restart
//! that numbers frames from scratch and, like Motive, forgets its unicast clients (the bridge
//! must connect again by itself when the frames stop: its silence timeout is set longer than
//! the test, so only the client's re-subscription brings the second session). The JSON-lines sink must never see a frame twice or go back
//! in time except at the restart; every datagram the client refused is in a bucket of the
//! bridge's statistics (the NatNet client used to drop them uncounted: `malformed 0`), the books
//! balance, and the OSC `…/stats` message carries the same buckets.
//!
//! Loopback only (127.0.0.1 and 127.0.0.2, ephemeral ports), bounded waits.

mod common;

use std::net::{SocketAddr, UdpSocket};
use std::sync::atomic::{AtomicBool, Ordering};
use std::sync::Arc;
use std::time::{Duration, Instant};

use common::capture::Capture;
use common::jsonl::frame_order;
use common::udp::process_udp_drops;
use facebridge::bridge::run::driver_config;
use facebridge::bridge::{Bridge, NatNetSource};
use facebridge::pipeline::MalformedReason;
use facebridge::sim::natnet::{ServerConfig, ServerCore, Stamp};
use facebridge::sim::performance::{Performance, PerformanceConfig};

/// Frames of each server session (before and after the restart).
const FRAMES: u64 = 400;

/// What the misbehaving server sent besides clean frames.
#[derive(Debug, Default, Clone, Copy)]
struct Sent {
    garbage: u64,
    truncated: u64,
    unknown: u64,
    foreign: u64,
    duplicates: u64,
    reordered: u64,
}

/// Answers the client's requests with the simulator core and streams two sessions of
/// [`FRAMES`] frames at ~1 kHz to it with faults injected; returns what it injected.
fn misbehave(cmd: UdpSocket, stop: Arc<AtomicBool>) -> Sent {
    let perf = Performance::load_ict(PerformanceConfig::default()).unwrap();
    let server_config = ServerConfig {
        multicast: false,
        ..ServerConfig::default()
    };
    let mut core = ServerCore::new(server_config.clone(), perf.clone()).unwrap();
    let foreign = UdpSocket::bind("127.0.0.2:0").unwrap();
    cmd.set_read_timeout(Some(Duration::from_micros(500)))
        .unwrap();
    let mut sent = Sent::default();
    let mut rx = vec![0u8; 65_536];
    let mut reply = vec![0u8; 65_536];
    let mut frame = vec![0u8; 65_536];
    let mut client: Option<SocketAddr> = None;
    let mut ready = false;
    let (mut session, mut i) = (0u64, 0u64);
    let mut held: Option<Vec<u8>> = None;
    let end = Instant::now() + Duration::from_secs(30);
    while !stop.load(Ordering::Relaxed) && Instant::now() < end {
        if let Ok((n, from)) = cmd.recv_from(&mut rx) {
            if let Some(len) = core.handle_datagram(Stamp::now(), from, &rx[..n], &mut reply) {
                let _ = cmd.send_to(&reply[..len], from);
            }
            client = Some(from);
            // The first session streams once the bridge has the model definitions; the
            // restarted server as soon as the bridge connected to it again (it has the labels).
            ready |= core.stats().model_defs > 0 || (session > 0 && !core.clients().is_empty());
        }
        let (Some(to), true) = (client, ready) else {
            continue;
        };
        if session == 2 {
            continue;
        }
        let t = Stamp::now().ticks;
        core.prepare_frame(i, t, t);
        let n = core.emit_frame(t, &mut frame).unwrap();
        let bytes = &frame[..n];
        let send = |b: &[u8]| {
            let _ = cmd.send_to(b, to);
        };
        if let Some(h) = held.take() {
            // The frame held back goes out after its successor: a reordered pair.
            send(bytes);
            send(&h);
            sent.reordered += 1;
        } else if i % 17 == 5 {
            held = Some(bytes.to_vec());
        } else {
            send(bytes);
        }
        if i % 10 == 3 {
            send(bytes);
            sent.duplicates += 1;
        }
        if i % 20 == 7 {
            // A frame header with a body that cannot be a frame.
            let mut g = vec![7u8, 0, 40, 0];
            g.extend(std::iter::repeat_n(0xA5u8, 40));
            send(&g);
            sent.garbage += 1;
        }
        if i % 25 == 11 {
            send(&bytes[..n - 7]);
            sent.truncated += 1;
        }
        if i % 50 == 13 {
            send(&[0x34, 0x12, 0, 0]);
            sent.unknown += 1;
        }
        if i % 100 == 17 {
            let _ = foreign.send_to(bytes, to);
            sent.foreign += 1;
        }
        i += 1;
        if i == FRAMES {
            // The server restarts: frame numbers from scratch, and like Motive (and the
            // bundled simulator) it has forgotten its unicast clients: it streams again only
            // once the bridge connects again.
            session += 1;
            i = 0;
            if let Some(h) = held.take() {
                send(&h);
            }
            core = ServerCore::new(server_config.clone(), perf.clone()).unwrap();
            client = None;
            ready = false;
        }
        std::thread::sleep(Duration::from_micros(900));
    }
    sent
}

/// The int64 arguments of the last `/facebridge/stats` message captured.
fn last_stats(datagrams: &[Vec<u8>]) -> Option<Vec<i64>> {
    fn walk(p: &rosc::OscPacket, out: &mut Option<Vec<i64>>) {
        match p {
            rosc::OscPacket::Message(m) if m.addr == "/facebridge/stats" => {
                *out = Some(
                    m.args
                        .iter()
                        .map(|a| match a {
                            rosc::OscType::Long(v) => *v,
                            other => panic!("stats argument {other:?}"),
                        })
                        .collect(),
                );
            }
            rosc::OscPacket::Message(_) => {}
            rosc::OscPacket::Bundle(b) => b.content.iter().for_each(|c| walk(c, out)),
        }
    }
    let mut out = None;
    for d in datagrams {
        if let Ok((_, p)) = rosc::decoder::decode_udp(d) {
            walk(&p, &mut out);
        }
    }
    out
}

#[test]
fn a_misbehaving_server_gives_an_ordered_stream_and_honest_counts() {
    let cmd = UdpSocket::bind("127.0.0.1:0").unwrap();
    let server = cmd.local_addr().unwrap();
    let stop = Arc::new(AtomicBool::new(false));
    let st = stop.clone();
    let server_thread = std::thread::spawn(move || misbehave(cmd, st));

    let dir = tempfile::tempdir().unwrap();
    let jsonl = dir.path().join("frames.jsonl");
    let osc = Capture::start();
    let SocketAddr::V4(server) = server else {
        unreachable!("bound to 127.0.0.1")
    };
    let mut cfg = common::bridge::unicast_config(
        server,
        &[format!("{}=points", osc.addr)],
        &[format!("jsonl:{}", jsonl.display())],
    );
    cfg.file_queue = 4096;
    let mut p = common::bridge::relaxed(&cfg);
    p.stats_interval = Duration::from_millis(100);
    let mut d = driver_config(&cfg);
    // Longer than the test: only connecting again when the frames stop (the client's unicast
    // re-subscription) brings the restarted server back, not the silence timeout.
    d.client.silence_timeout = Duration::from_secs(600);
    let source = NatNetSource::connect(d).unwrap();
    let mut bridge = Bridge::start_with(&cfg, p, source, |s| s).unwrap();

    let t = Instant::now();
    while !server_thread.is_finished() {
        assert!(
            t.elapsed() < Duration::from_secs(30),
            "the restarted server never streamed to the bridge again: {}",
            bridge.pipeline.stats()
        );
        std::thread::sleep(Duration::from_millis(20));
        // Both sessions sent: give the last datagrams a moment.
        if bridge.pipeline.stats().epochs >= 1 && t.elapsed() > Duration::from_secs(1) {
            let before = bridge.pipeline.stats().received;
            std::thread::sleep(Duration::from_millis(200));
            if bridge.pipeline.stats().received == before {
                break;
            }
        }
    }
    std::thread::sleep(Duration::from_millis(200));
    let drops = process_udp_drops();
    stop.store(true, Ordering::Relaxed);
    let sent = server_thread.join().unwrap();
    let s = bridge.stop().unwrap();
    let captured = osc.stop();

    assert_eq!(s.accounted(), s.received, "books do not balance: {s}");
    assert_eq!(s.in_flight, 0, "{s}");
    // Every refused datagram is in its bucket (allowing only for what the kernel dropped).
    let refused = sent.garbage + sent.truncated + sent.unknown;
    assert!(
        s.malformed <= refused && s.malformed + drops >= refused,
        "{sent:?}, kernel drops {drops}: {s}"
    );
    assert!(
        s.malformed_of(MalformedReason::Truncated) + drops >= sent.truncated,
        "{sent:?}: {s}"
    );
    assert!(
        s.malformed_of(MalformedReason::Unsupported) + drops >= sent.unknown,
        "{sent:?}: {s}"
    );
    assert!(
        s.foreign <= sent.foreign && s.foreign + drops >= sent.foreign,
        "{sent:?}: {s}"
    );
    assert!(s.duplicate > 0, "{sent:?}: {s}");
    // The reordered pairs go back in order (the reorder window): without it every one of
    // them costs a stale frame.
    assert!(
        s.stale * 2 < sent.reordered,
        "reordered frames lost as stale: {sent:?}: {s}"
    );
    assert!(s.epochs >= 1, "the restart was not seen: {s}");
    assert!(s.emitted > 0, "{s}");

    // The sink never sees a frame twice or goes back, except once, at the restart.
    let order = frame_order(&jsonl);
    assert!(!order.is_empty());
    let backwards: Vec<(u32, u32)> = order
        .windows(2)
        .filter(|w| w[1] <= w[0])
        .map(|w| (w[0], w[1]))
        .collect();
    assert!(
        backwards.len() <= s.epochs as usize && backwards.iter().all(|(a, b)| a - b > 120),
        "frames went back in time: {backwards:?} ({s})"
    );
    assert_eq!(
        backwards.len(),
        1,
        "the restarted server's frames reached the sink: {s}"
    );

    // The OSC stream's statistics: received, then buckets that sum to it (docs/osc.md).
    let v = last_stats(&captured).expect("no /facebridge/stats message");
    let buckets = facebridge::pipeline::BUCKETS;
    assert!(v.len() > buckets, "{v:?}");
    assert_eq!(v[0], s.received as i64, "{v:?} vs {s}");
    assert_eq!(v[1..=buckets].iter().sum::<i64>(), v[0], "{v:?}");
    let names = s.buckets();
    let malformed = names.iter().position(|(n, _)| *n == "malformed").unwrap();
    assert_eq!(v[1 + malformed], s.malformed as i64, "{v:?} vs {s}");
}
