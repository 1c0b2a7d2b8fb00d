//! Simulator per-frame cost: sampling the face performance (33 markers, 10 blendshapes, head
//! motion, noise, occlusion) and building + encoding one NatNet frame (2.10, 3.0, 4.1). At
//! 1000 Hz the server has 1 ms per frame for this, the send and the wait.

use std::time::Duration;

use criterion::{criterion_group, criterion_main, BenchmarkId, Criterion};
use facebridge::sim::natnet::{ServerConfig, ServerCore};
use facebridge::sim::performance::{MarkerSample, Performance, PerformanceConfig};
use facebridge::wire::natnet::{Version, MAX_PACKET_SIZE};

fn busy() -> Performance {
    Performance::load_ict(PerformanceConfig {
        head_motion: true,
        noise_mm: 0.2,
        occlusion: 0.01,
        ..PerformanceConfig::default()
    })
    .expect("the shipped ICT rig and blendshapes load")
}

fn bench(c: &mut Criterion) {
    let perf = busy();
    let mut g = c.benchmark_group("sim");
    g.measurement_time(Duration::from_secs(3));

    let mut p = perf.clone();
    let mut out = vec![MarkerSample::default(); p.marker_count()];
    let mut frame = 0u64;
    g.bench_function("performance_sample_into", |b| {
        b.iter(|| {
            frame += 1;
            p.sample_into(frame, &mut out);
            out[0].position
        })
    });

    for v in [Version::new(2, 10), Version::new(3, 0), Version::new(4, 1)] {
        let config = ServerConfig {
            version: v,
            ..ServerConfig::default()
        };
        let mut core = ServerCore::new(config, perf.clone()).expect("server core");
        let mut buf = vec![0u8; MAX_PACKET_SIZE];
        let mut frame = 0u64;
        g.bench_with_input(BenchmarkId::new("prepare_and_emit_frame", v), &v, |b, _| {
            b.iter(|| {
                frame += 1;
                core.prepare_frame(frame, frame, frame);
                core.emit_frame(frame, &mut buf).expect("emit")
            })
        });
    }
    g.finish();
}

criterion_group!(benches, bench);
criterion_main!(benches);
