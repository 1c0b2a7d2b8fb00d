//! Geometry core benchmarks: RBF fit and `map_into` (33 / 100 / 300 feature points), LBS
//! `deform_into` (1k … 1M vertices, synthetic weights, k = 4) and a Kabsch head stabilisation.
//!
//! The per-frame budget at 360 Hz is 2.78 ms for the whole solve; these measure the pieces.

use std::time::Duration;

use criterion::{criterion_group, criterion_main, BenchmarkId, Criterion, Throughput};
use facebridge::deform::{ClusterWeights, Lbs};
use facebridge::retarget::{Rbf, RbfOptions, Stabilizer};
use glam::{Quat, Vec3};

/// `n` points spread over a face-sized half ellipsoid, deterministic.
fn face_points(n: usize) -> Vec<Vec3> {
    let golden = std::f32::consts::PI * (3.0 - 5f32.sqrt());
    (0..n)
        .map(|i| {
            let y = 1.0 - 2.0 * (i as f32 + 0.5) / n as f32;
            let r = (1.0 - y * y).sqrt();
            let a = golden * i as f32;
            Vec3::new(0.07 * r * a.cos(), 0.1 * y, 0.05 * (r * a.sin()).abs())
        })
        .collect()
}

fn avatar(points: &[Vec3]) -> Vec<Vec3> {
    points
        .iter()
        .map(|p| {
            Vec3::new(
                p.x * 1.2,
                p.y * 0.9 + 0.01 * (p.x * 30.0).sin(),
                p.z + 3.0 * p.x * p.x,
            )
        })
        .collect()
}

fn rbf(c: &mut Criterion) {
    let mut g = c.benchmark_group("rbf");
    g.measurement_time(Duration::from_secs(2))
        .warm_up_time(Duration::from_millis(500))
        .sample_size(20);
    for n in [33usize, 100, 300] {
        let s = face_points(n);
        let t = avatar(&s);
        for (name, opts) in [("paper", RbfOptions::PAPER), ("affine", RbfOptions::AFFINE)] {
            g.bench_with_input(BenchmarkId::new(format!("fit_{name}"), n), &n, |b, _| {
                b.iter(|| Rbf::fit(&s, &t, opts).unwrap())
            });
            let f = Rbf::fit(&s, &t, opts).unwrap();
            let frame: Vec<Vec3> = s
                .iter()
                .map(|p| *p + Vec3::new(0.0, -0.002, 0.001))
                .collect();
            let mut out = vec![Vec3::ZERO; n];
            g.bench_with_input(
                BenchmarkId::new(format!("map_into_{name}"), n),
                &n,
                |b, _| b.iter(|| f.map_into(std::hint::black_box(&frame), &mut out).unwrap()),
            );
        }
    }
    g.finish();
}

fn lbs(c: &mut Criterion) {
    let mut g = c.benchmark_group("lbs");
    g.measurement_time(Duration::from_secs(2))
        .warm_up_time(Duration::from_millis(500))
        .sample_size(20);
    let fp = 33usize;
    let k = 4usize;
    let d: Vec<Vec3> = (0..fp)
        .map(|i| Vec3::new(0.001 * i as f32, -0.002, 0.0005))
        .collect();
    for n in [1_000usize, 10_000, 26_719, 100_000, 1_000_000] {
        let neutral: Vec<Vec3> = (0..n)
            .map(|i| Vec3::new((i % 1000) as f32 * 1e-4, (i / 1000) as f32 * 1e-4, 0.0))
            .collect();
        // Three quarters of the mesh in the mask (a face on a head), scattered indices.
        let mask: Vec<u32> = (0..n as u32).filter(|v| v % 4 != 3).collect();
        let indices: Vec<u32> = (0..mask.len() * k)
            .map(|i| ((i * 2654435761usize) >> 7) as u32 % fp as u32)
            .collect();
        let weights: Vec<f32> = (0..mask.len() * k)
            .map(|i| 0.25 - 0.05 * (i % 2) as f32)
            .collect();
        let w = ClusterWeights::from_parts(n, fp, k, mask, indices, weights).unwrap();
        let lbs = Lbs::new(&neutral, &w).unwrap();
        let mut full = vec![Vec3::ZERO; n];
        let mut masked = vec![Vec3::ZERO; lbs.mask().len()];
        g.throughput(Throughput::Elements(n as u64));
        g.bench_with_input(BenchmarkId::new("deform_into", n), &n, |b, _| {
            b.iter(|| {
                lbs.deform_into(std::hint::black_box(&d), &mut full)
                    .unwrap()
            })
        });
        g.bench_with_input(BenchmarkId::new("deform_mask_into", n), &n, |b, _| {
            b.iter(|| {
                lbs.deform_mask_into(std::hint::black_box(&d), &mut masked)
                    .unwrap()
            })
        });
    }
    g.finish();
}

fn stabilize(c: &mut Criterion) {
    let mut g = c.benchmark_group("stabilize");
    g.measurement_time(Duration::from_secs(2))
        .warm_up_time(Duration::from_millis(500))
        .sample_size(20);
    let s0 = face_points(33);
    let stable: Vec<usize> = (0..8).collect();
    let mut st = Stabilizer::new(&s0, &stable).unwrap();
    let pose = Quat::from_rotation_y(0.3) * Quat::from_rotation_x(-0.1);
    let frame: Vec<Vec3> = s0
        .iter()
        .map(|p| pose * *p + Vec3::new(0.1, 1.6, 0.0))
        .collect();
    let mut out = vec![Vec3::ZERO; s0.len()];
    g.bench_function("kabsch_33fp_8stable", |b| {
        b.iter(|| {
            st.stabilize_into(std::hint::black_box(&frame), &mut out)
                .unwrap()
        })
    });
    g.finish();
}

criterion_group!(benches, rbf, lbs, stabilize);
criterion_main!(benches);
