//! OSC encoding of one solved frame with `FramePacker` (no sockets): points mode (33 feature
//! points) and mesh mode for 1k, 10k and 26.7k (ICT-FaceKit face mask size) vertices, at the
//! default 1472-byte datagram and at 4000 bytes; plus the plain rosc encoder of the same mesh
//! frame as a reference for the choice made in `src/wire/osc.rs`; and sending one ICT mesh
//! frame (9,409 mask vertices, 1472-byte datagrams) through the real `OscSink` to a loopback
//! socket, with UDP GSO (`auto`) and one send per datagram (`off`), while a thread drains the
//! receiving socket with plain reads (as a renderer does).

use std::hint::black_box;
use std::net::UdpSocket;
use std::sync::atomic::{AtomicBool, Ordering};
use std::sync::Arc;
use std::time::Duration;

use criterion::{criterion_group, criterion_main, BenchmarkId, Criterion, Throughput};
use facebridge::io::osc::{AvatarLayout, GsoMode, OscSink, OscSinkConfig};
use facebridge::pipeline::{Sink, SolvedFrame, SolvedLayout};
use facebridge::wire::osc::{FrameData, FramePacker, OscMode, PackerConfig};
use glam::{Quat, Vec3};

fn frame<'a>(points: &'a [Vec3], vertices: &'a [Vec3]) -> FrameData<'a> {
    FrameData {
        frame: 1,
        model_generation: 1,
        source_timestamp_s: 1.0,
        mid_exposure_ticks: 1,
        transmit_ticks: 2,
        tick_hz: 10_000_000,
        recv_ns: 1,
        parsed_ns: 2,
        solved_ns: 3,
        deformed_ns: 4,
        sent_ns: 5,
        sent_unix_ns: 6,
        head_valid: true,
        rotation: Quat::IDENTITY,
        translation: Vec3::ZERO,
        points,
        confidence: &[],
        vertices,
    }
}

fn bench(c: &mut Criterion) {
    let points: Vec<Vec3> = (0..33).map(|i| Vec3::splat(i as f32)).collect();
    let names: Vec<String> = (0..33).map(|i| format!("fp{i}")).collect();
    let names: Vec<&str> = names.iter().map(String::as_str).collect();
    let mut g = c.benchmark_group("osc_pack_frame");
    g.measurement_time(Duration::from_secs(2))
        .sample_size(20)
        .warm_up_time(Duration::from_millis(500));
    for (mode, n) in [
        (OscMode::Points, 0usize),
        (OscMode::Mesh, 1_000),
        (OscMode::Mesh, 10_000),
        (OscMode::Mesh, 26_719),
        (OscMode::Mesh, 9_409),
        (OscMode::Mesh16, 9_409),
    ] {
        let vertices: Vec<Vec3> = (0..n).map(|i| Vec3::new(i as f32, 1.0, 2.0)).collect();
        for max in [1472usize, 4000] {
            let cfg = PackerConfig {
                mode,
                max_datagram: max,
                ..PackerConfig::default()
            };
            let mut packer = FramePacker::new(cfg, &names).unwrap();
            if mode == OscMode::Mesh16 {
                // Rest at a small offset of each vertex, so the offsets are a few steps.
                let rest: Vec<Vec3> = vertices.iter().map(|v| *v - Vec3::splat(1e-4)).collect();
                packer.set_rest(&rest, Some(4.4e-6)).unwrap();
            }
            let f = frame(&points, &vertices);
            g.throughput(Throughput::Elements(n.max(1) as u64));
            g.bench_with_input(BenchmarkId::new(format!("{mode}/{max}"), n), &f, |b, f| {
                b.iter(|| {
                    let mut bytes = 0usize;
                    packer
                        .pack_frame(f, &mut |d| bytes += black_box(d).len())
                        .unwrap();
                    bytes
                })
            });
        }
    }
    g.finish();

    // Reference: building and encoding the same 26.7k-vertex frame as rosc messages (one
    // OscMessage per 1472-byte chunk, Strings and Vecs built per frame as rosc requires).
    let mut g = c.benchmark_group("osc_rosc_reference");
    g.measurement_time(Duration::from_secs(2)).sample_size(20);
    let vertices: Vec<Vec3> = (0..26_719).map(|i| Vec3::new(i as f32, 1.0, 2.0)).collect();
    g.bench_function("mesh/1472/26719", |b| {
        let mut out = Vec::with_capacity(2048);
        b.iter(|| {
            let mut bytes = 0usize;
            for (k, chunk) in vertices.chunks(119).enumerate() {
                let mut blob = Vec::with_capacity(chunk.len() * 12);
                for v in chunk {
                    for x in [v.x, v.y, v.z] {
                        blob.extend_from_slice(&x.to_le_bytes());
                    }
                }
                let msg = rosc::OscPacket::Message(rosc::OscMessage {
                    addr: "/facebridge/mesh".to_owned(),
                    args: vec![
                        rosc::OscType::Int(1),
                        rosc::OscType::Int((k * 119) as i32),
                        rosc::OscType::Int(chunk.len() as i32),
                        rosc::OscType::Blob(blob),
                    ],
                });
                out.clear();
                bytes += rosc::encoder::encode_into(&msg, &mut out).unwrap();
            }
            black_box(bytes)
        })
    });
    g.finish();
}

/// One ICT mesh frame through `OscSink::emit` to a drained loopback socket.
fn send(c: &mut Criterion) {
    let vertices = 9_409;
    let layout = Arc::new(AvatarLayout {
        feature_points: (0..33).map(|i| format!("fp{i}")).collect(),
        vertex_count: 26_719,
        mask: (0..vertices as u32).collect(),
        rest: vec![Vec3::ZERO; vertices],
        ..Default::default()
    });
    let mut frame = SolvedFrame::new(SolvedLayout {
        points: 33,
        vertices,
    });
    for (i, v) in frame.vertices.iter_mut().enumerate() {
        *v = Vec3::new(i as f32, 1.0, 2.0);
    }
    let mut g = c.benchmark_group("osc_send_frame");
    g.measurement_time(Duration::from_secs(3))
        .sample_size(20)
        .warm_up_time(Duration::from_millis(500));
    for gso in [GsoMode::Auto, GsoMode::Off] {
        let rx = UdpSocket::bind("127.0.0.1:0").unwrap();
        rx.set_read_timeout(Some(Duration::from_millis(20)))
            .unwrap();
        let mut cfg = OscSinkConfig::new(rx.local_addr().unwrap(), OscMode::Mesh);
        cfg.gso = gso;
        cfg.description_interval = Duration::from_secs(3600);
        let mut sink = OscSink::new(cfg, layout.clone()).unwrap();
        let stop = Arc::new(AtomicBool::new(false));
        let drain = {
            let stop = stop.clone();
            std::thread::spawn(move || {
                let mut buf = vec![0u8; 65_536];
                while !stop.load(Ordering::Relaxed) {
                    let _ = rx.recv(&mut buf);
                }
            })
        };
        g.throughput(Throughput::Elements(vertices as u64));
        g.bench_function(BenchmarkId::new("ict_mesh_1472", gso.to_string()), |b| {
            b.iter(|| {
                frame.sent_ns += 1;
                let _ = sink.emit(black_box(&frame));
            })
        });
        let s = sink.counters().snapshot();
        eprintln!(
            "gso {gso}: {} frames, {} datagrams, {} sends ({:.1} per frame), {} dropped (buffer full)",
            s.frames,
            s.datagrams,
            s.sends,
            s.sends as f64 / s.frames.max(1) as f64,
            s.would_block
        );
        stop.store(true, Ordering::Relaxed);
        drain.join().unwrap();
    }
    g.finish();
}

criterion_group!(benches, bench, send);
criterion_main!(benches);
