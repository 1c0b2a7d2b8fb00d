//! Retiming in the OSC sink: a destination with `retime` gets frames predicted over the measured
//! latency plus its lead, a destination without it gets them as solved, the predictor allocates
//! nothing per frame, and the flag syntax reaches the sink.

mod common;

use std::net::UdpSocket;
use std::sync::Arc;
use std::time::Duration;

use common::alloc;
use facebridge::bench::oscread::for_each_message;
use facebridge::bridge::config::parse_osc;
use facebridge::io::osc::{AvatarLayout, OscMode, OscSink, OscSinkConfig};
use facebridge::pipeline::{Sink, SolvedFrame, SolvedLayout};
use facebridge::retarget::retime::RetimeOptions;
use glam::Vec3;

fn layout(points: usize, vertices: usize) -> Arc<AvatarLayout> {
    Arc::new(AvatarLayout {
        feature_points: (0..points).map(|i| format!("fp{i}")).collect(),
        vertex_count: vertices as u32,
        mask: (0..vertices as u32).collect(),
        rest: vec![Vec3::ZERO; vertices],
        ..Default::default()
    })
}

/// Frame `i` of a face moving at 1 m/s along x, at 100 Hz on a 1 GHz capture clock, 1 ms from
/// exposure to transmit and 1 ms in the bridge.
fn frame(i: u64, points: usize, vertices: usize) -> SolvedFrame {
    let mut f = SolvedFrame::new(SolvedLayout { points, vertices });
    let t = i as f32 * 0.01;
    f.frame = i as u32;
    f.source_time.tick_hz = 1_000_000_000;
    f.source_time.mid_exposure_ticks = 1_000_000_000 + i * 10_000_000;
    f.source_time.transmit_ticks = f.source_time.mid_exposure_ticks + 1_000_000;
    f.recv_ns = 1_000 + i * 10_000_000;
    f.sent_ns = f.recv_ns + 1_000_000;
    f.points.fill(Vec3::new(t, 0.0, 0.0));
    f.vertices.fill(Vec3::new(t, 1.0, 0.0));
    f.head.valid = true;
    f
}

/// The x of the first feature point and the first mesh vertex in the datagrams `rx` holds.
fn received_x(rx: &UdpSocket) -> (Vec<f32>, Vec<f32>) {
    let mut buf = [0u8; 65_536];
    let (mut points, mut mesh) = (Vec::new(), Vec::new());
    while let Ok(n) = rx.recv(&mut buf) {
        for_each_message(&buf[..n], &mut |m| {
            let x = |b: &[u8]| f32::from_le_bytes([b[0], b[1], b[2], b[3]]);
            match m.address {
                "/facebridge/points" => points.push(x(m.blob(2).unwrap())),
                "/facebridge/mesh" if m.int(1) == Some(0) => mesh.push(x(m.blob(3).unwrap())),
                _ => {}
            }
        })
        .unwrap();
    }
    (points, mesh)
}

fn receiver() -> UdpSocket {
    let rx = UdpSocket::bind("127.0.0.1:0").unwrap();
    rx.set_read_timeout(Some(Duration::from_millis(300)))
        .unwrap();
    rx
}

#[test]
fn a_retimed_destination_gets_frames_predicted_and_a_plain_one_as_solved() {
    let (plain_rx, retimed_rx) = (receiver(), receiver());
    let mut plain = OscSink::new(
        OscSinkConfig::new(plain_rx.local_addr().unwrap(), OscMode::Mesh),
        layout(3, 50),
    )
    .unwrap();
    let mut cfg = OscSinkConfig::new(retimed_rx.local_addr().unwrap(), OscMode::Mesh);
    // 8 ms lead + 1 ms source + 1 ms bridge = 10 ms: one frame (1 cm) ahead.
    cfg.retime = Some(RetimeOptions::lead(8_000_000));
    let mut retimed = OscSink::new(cfg, layout(3, 50)).unwrap();
    let counters = retimed.counters();
    for i in 0..3 {
        let f = frame(i, 3, 50);
        plain.emit(&f).unwrap();
        retimed.emit(&f).unwrap();
    }
    let (points, mesh) = received_x(&plain_rx);
    assert_eq!(points, [0.0, 0.01, 0.02]);
    assert_eq!(mesh, [0.0, 0.01, 0.02]);
    let (points, mesh) = received_x(&retimed_rx);
    let want = [0.0, 0.02, 0.03];
    for (got, want) in points.iter().chain(&mesh).zip(want.iter().chain(&want)) {
        assert!((got - want).abs() < 1e-6, "{points:?} {mesh:?}");
    }
    assert_eq!(
        counters.snapshot().retimed,
        2,
        "the first frame has no velocity"
    );
}

#[test]
fn retiming_allocates_nothing_per_frame() {
    let rx = receiver();
    let drain = rx.try_clone().unwrap();
    let dest = parse_osc(&format!(
        "{}=mesh16,retime=8,retime_max=12",
        rx.local_addr().unwrap()
    ))
    .unwrap();
    assert_eq!(
        dest.retime,
        Some(RetimeOptions {
            lead_ns: 8_000_000,
            max_horizon_ns: 12_000_000
        })
    );
    let mut cfg = OscSinkConfig::new(dest.address, dest.mode);
    cfg.retime = dest.retime;
    let mut sink = OscSink::new(cfg, layout(33, 9_409)).unwrap();
    let counters = sink.counters();
    let frames: Vec<SolvedFrame> = (0..30).map(|i| frame(i, 33, 9_409)).collect();
    sink.emit(&frames[0]).unwrap();
    let reader = std::thread::spawn(move || {
        let mut buf = [0u8; 2048];
        while drain.recv(&mut buf).is_ok() {}
    });
    let ((), allocs) = alloc::on_this_thread(|| {
        for f in &frames[1..] {
            // A full receive buffer is counted, not an allocation.
            let _ = sink.emit(f);
        }
    });
    assert_eq!(allocs, 0);
    reader.join().unwrap();
    let s = counters.snapshot();
    assert_eq!((s.frames, s.retimed), (30, 29), "{s:?}");
}
