//! NatNet codec benchmarks: validating frame parse (the per-frame hot path), parse + reading
//! every labeled marker, 4.1+ section skipping, frame emit (the simulator's path) and a model
//! definition parse. Inputs: two real Motive captures (3.0, 336 B; 2.10 with a 21-bone
//! skeleton, 3061 B) and a synthetic 4.1 frame with a 33-marker face marker set, one rigid body
//! (the head) and 200 labeled markers (a dense face rig).

use std::hint::black_box;

use criterion::{criterion_group, criterion_main, Criterion, Throughput};
use facebridge::wire::natnet::*;

fn capture(name: &str) -> Vec<u8> {
    let path = std::path::Path::new(env!("CARGO_MANIFEST_DIR"))
        .join("tests/data/natnet")
        .join(name);
    std::fs::read(path).expect("capture present")
}

fn synthetic_41(markers: usize) -> Vec<u8> {
    let v = Version::new(4, 1);
    let mut f = FrameRepr::new(v, 1);
    f.labeled_markers = (0..markers)
        .map(|i| LabeledMarker {
            id: (1 << 16) | i as u32,
            position: [i as f32 * 0.001, 1.5, -0.2],
            size: 0.004,
            params: Some(0x0A),
            residual: Some(0.0002),
        })
        .collect();
    f.marker_sets = vec![MarkerSet {
        name: "Face".into(),
        markers: vec![[0.0, 1.5, 0.1]; 33],
    }];
    f.rigid_bodies = vec![RigidBody {
        id: 1,
        position: [0.0, 1.6, 0.0],
        orientation: [0.0, 0.0, 0.0, 1.0],
        markers: vec![],
        mean_error: 0.0003,
        params: Some(1),
    }];
    let mut buf = vec![0u8; f.buffer_len()];
    f.emit(&mut buf).expect("fits");
    buf
}

fn sum_markers(f: &FrameView<'_>) -> f32 {
    f.labeled_markers()
        .map(|m| m.position[0] + m.position[1] + m.position[2])
        .sum()
}

fn bench(c: &mut Criterion) {
    let inputs = [
        (
            "3.0-capture-336B",
            Version::new(3, 0),
            capture("motive-2.1.0-natnet-3.0-frame-162734.bin"),
        ),
        (
            "2.10-skeleton-3061B",
            Version::new(2, 10),
            capture("motive-1.10-natnet-2.10-frame-109238-skeleton.bin"),
        ),
        (
            "4.1-synthetic-200-markers",
            Version::new(4, 1),
            synthetic_41(200),
        ),
    ];
    let mut g = c.benchmark_group("natnet_frame_parse");
    for (name, v, bytes) in &inputs {
        g.throughput(Throughput::Bytes(bytes.len() as u64));
        g.bench_function(format!("validate/{name}"), |b| {
            b.iter(|| FrameOfData::parse(black_box(bytes), *v).map(|f| f.frame_number()))
        });
        g.bench_function(format!("validate+labeled/{name}"), |b| {
            b.iter(|| FrameOfData::parse(black_box(bytes), *v).map(|f| sum_markers(&f)))
        });
    }
    let (_, v, bytes) = &inputs[2];
    g.bench_function("labeled-only-skip-others/4.1-synthetic-200-markers", |b| {
        b.iter(|| {
            FrameOfData::parse_with(black_box(bytes), *v, Sections::LABELED_MARKERS)
                .map(|f| sum_markers(&f))
        })
    });
    g.finish();

    let mut g = c.benchmark_group("natnet_frame_emit");
    for (name, v, bytes) in &inputs {
        let repr = FrameRepr::parse(bytes, *v).expect("parses");
        let mut out = vec![0u8; MAX_PACKET_SIZE];
        g.throughput(Throughput::Bytes(bytes.len() as u64));
        g.bench_function(*name, |b| b.iter(|| black_box(&repr).emit(&mut out)));
    }
    g.finish();

    let md = capture("motive-1.10-natnet-2.10-modeldef-skeleton.bin");
    c.bench_function("natnet_modeldef_parse/2.10-skeleton-2088B", |b| {
        b.iter(|| ModelDefView::parse(black_box(&md), Version::new(2, 10)).map(|m| m.len()))
    });
}

criterion_group!(benches, bench);
criterion_main!(benches);
