//! The OSC sink on loopback: a receiver reassembles a mesh frame from its chunks; a destination
//! nobody listens on neither stops nor stalls sending, and the other destinations still get
//! every frame.

use std::net::{SocketAddr, UdpSocket};
use std::sync::Arc;
use std::time::{Duration, Instant};

use facebridge::io::osc::{AvatarLayout, OscMode, OscSink, OscSinkConfig};
use facebridge::pipeline::{Sink, SolvedFrame, SolvedLayout};
use glam::Vec3;
use rosc::{OscPacket, OscType};

fn receiver() -> (UdpSocket, SocketAddr) {
    let s = UdpSocket::bind("127.0.0.1:0").unwrap();
    s.set_read_timeout(Some(Duration::from_secs(2))).unwrap();
    let a = s.local_addr().unwrap();
    (s, a)
}

fn layout(vertices: usize) -> Arc<AvatarLayout> {
    Arc::new(AvatarLayout {
        feature_points: (0..33).map(|i| format!("fp{i}")).collect(),
        vertex_count: (vertices * 2) as u32,
        mask: (0..vertices as u32).map(|i| i * 2).collect(),
        rest: vec![Vec3::ZERO; vertices],
        ..Default::default()
    })
}

fn solved(frame: u32, vertices: usize) -> SolvedFrame {
    let mut f = SolvedFrame::new(SolvedLayout {
        points: 33,
        vertices,
    });
    f.frame = frame;
    for (i, v) in f.vertices.iter_mut().enumerate() {
        *v = Vec3::new(i as f32, frame as f32, 0.25);
    }
    f.sent_ns = u64::from(frame) * 1_000_000;
    f
}

/// Receives datagrams until `/facebridge/mesh/end` for `frame`; returns the mesh and the mask.
fn receive_frame(sock: &UdpSocket, frame: i32) -> (Vec<Vec3>, Vec<u32>) {
    let mut buf = [0u8; 4096];
    let mut verts = Vec::new();
    let mut mask = Vec::new();
    loop {
        let n = sock.recv(&mut buf).expect("datagram within 2 s");
        assert!(n <= 1472);
        let (_, p) = rosc::decoder::decode_udp(&buf[..n]).unwrap();
        let OscPacket::Bundle(b) = p else { panic!() };
        for p in b.content {
            let OscPacket::Message(m) = p else { panic!() };
            match (m.addr.as_str(), m.args.as_slice()) {
                ("/facebridge/desc/mask", [OscType::Int(off), _, OscType::Blob(b)]) => {
                    assert_eq!(*off as usize, mask.len());
                    mask.extend(
                        b.chunks_exact(4)
                            .map(|c| u32::from_le_bytes(c.try_into().unwrap())),
                    );
                }
                ("/facebridge/mesh", [OscType::Int(f), OscType::Int(off), _, OscType::Blob(b)])
                    if *f == frame =>
                {
                    assert_eq!(*off as usize, verts.len());
                    for c in b.chunks_exact(12) {
                        let x = |i: usize| f32::from_le_bytes(c[i..i + 4].try_into().unwrap());
                        verts.push(Vec3::new(x(0), x(4), x(8)));
                    }
                }
                ("/facebridge/mesh/end", [OscType::Int(f), OscType::Int(n), _]) if *f == frame => {
                    assert_eq!(*n as usize, verts.len());
                    return (verts, mask);
                }
                _ => {}
            }
        }
    }
}

#[test]
fn loopback_receiver_reassembles_a_mesh_frame() {
    let (rx, addr) = receiver();
    let vertices = 2500;
    let mut sink = OscSink::new(OscSinkConfig::new(addr, OscMode::Mesh), layout(vertices)).unwrap();
    let counters = sink.counters();
    let frame = solved(7, vertices);
    sink.emit(&frame).unwrap();
    let (verts, mask) = receive_frame(&rx, 7);
    assert_eq!(verts, frame.vertices);
    assert_eq!(mask, layout(vertices).mask);
    let s = counters.snapshot();
    assert_eq!((s.frames, s.descriptions, s.refused), (1, 1, 0));
    assert!(s.datagrams > 8, "{s:?}");
}

#[test]
fn absent_receiver_neither_stops_nor_stalls_sending() {
    // A port that was bound and dropped: nobody listens there.
    let dead = UdpSocket::bind("127.0.0.1:0")
        .unwrap()
        .local_addr()
        .unwrap();
    let (rx, live) = receiver();
    let vertices = 1000;
    let mut dead_sink =
        OscSink::new(OscSinkConfig::new(dead, OscMode::Mesh), layout(vertices)).unwrap();
    let mut live_sink =
        OscSink::new(OscSinkConfig::new(live, OscMode::Points), layout(vertices)).unwrap();
    let dead_counters = dead_sink.counters();
    let mut dead_errors = 0;
    let mut dead_time = Duration::ZERO;
    let mut buf = [0u8; 4096];
    for f in 1..=200 {
        let frame = solved(f, vertices);
        let t = Instant::now();
        if dead_sink.emit(&frame).is_err() {
            dead_errors += 1;
        }
        dead_time += t.elapsed();
        live_sink.emit(&frame).unwrap();
        // The live destination gets this very frame (read now: UDP buffers are finite).
        let mut got = None;
        while got.is_none() {
            let n = rx.recv(&mut buf).expect("live destination receives");
            let (_, p) = rosc::decoder::decode_udp(&buf[..n]).unwrap();
            let OscPacket::Bundle(b) = p else { panic!() };
            for p in b.content {
                if let OscPacket::Message(m) = p {
                    if m.addr == "/facebridge/frame" {
                        got = Some(m.args[0].clone());
                    }
                }
            }
        }
        assert_eq!(got, Some(OscType::Int(f as i32)));
    }
    // Bounded, not a benchmark: 200 frames to nobody must not wait on anything.
    assert!(dead_time < Duration::from_secs(2), "{dead_time:?}");
    let s = dead_counters.snapshot();
    assert_eq!(s.frames, 200);
    assert!(dead_errors > 0 && s.refused > 0, "{s:?}");
    // The dead destination kept being tried: every datagram was attempted.
    assert!(
        s.datagrams + s.refused + s.would_block + s.other_errors > 200 * 8,
        "{s:?}"
    );
}

#[test]
fn ipv6_loopback_works_too() {
    let Ok(rx) = UdpSocket::bind("[::1]:0") else {
        eprintln!("no IPv6 loopback in this sandbox; IPv4 covered above");
        return;
    };
    rx.set_read_timeout(Some(Duration::from_secs(2))).unwrap();
    let addr = rx.local_addr().unwrap();
    let mut sink = OscSink::new(OscSinkConfig::new(addr, OscMode::Mesh), layout(300)).unwrap();
    let frame = solved(3, 300);
    sink.emit(&frame).unwrap();
    let (verts, _) = receive_frame(&rx, 3);
    assert_eq!(verts, frame.vertices);
}

#[test]
fn description_repeats_at_its_interval() {
    let (_rx, addr) = receiver();
    let mut cfg = OscSinkConfig::new(addr, OscMode::Mesh);
    cfg.description_interval = Duration::from_millis(10);
    let mut sink = OscSink::new(cfg, layout(10)).unwrap();
    let c = sink.counters();
    // Frames 1..=50 have sent_ns 1 ms apart: a description at 1, 11, 21, 31, 41.
    for f in 1..=50 {
        sink.emit(&solved(f, 10)).unwrap();
    }
    assert_eq!(c.snapshot().descriptions, 5);
}
