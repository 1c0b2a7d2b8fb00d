//! Geometry core benchmarks: RBF fit and `map_into` (33 / 100 / 300 feature points), LBS
//! `deform_into` / `deform_mask_into` (1k … 1M vertices of a synthetic grid face clustered by
//! `cluster` with the default options, k = 4; in wall time as `lbs/…` and in thread CPU time as
//! `lbs_cpu/…`) and a Kabsch head stabilisation.
//!
//! The per-frame budget at 360 Hz is 2.78 ms for the whole solve; these measure the pieces.
//!
//! The per-frame RBF and stabiliser cases also run in thread CPU time (`rbf_cpu/…`,
//! `stabilize_cpu/…`), which a shared, loaded machine does not inflate.

use std::sync::OnceLock;
use std::time::{Duration, Instant};

use criterion::measurement::{Measurement, ValueFormatter, WallTime};
use criterion::{
    criterion_group, criterion_main, BenchmarkId, Criterion, SamplingMode, Throughput,
};
use facebridge::deform::{cluster, ClusterInput, ClusterOptions, Lbs};
use facebridge::retarget::{Rbf, RbfOptions, Stabilizer};
use facebridge::rig::Mesh;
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
    rbf_group(c, "rbf", true);
}

/// `map_into` in thread CPU time ([`ThreadCpu`]).
fn rbf_cpu(c: &mut Criterion<ThreadCpu>) {
    rbf_group(c, "rbf_cpu", false);
}

/// `fit` (set-up, wall time only) and `map_into` for 33 / 100 / 300 points, both forms.
fn rbf_group<M: Measurement>(c: &mut Criterion<M>, name: &str, fit: bool) {
    let mut g = c.benchmark_group(name);
    g.measurement_time(Duration::from_secs(2))
        .warm_up_time(Duration::from_millis(500))
        .sample_size(20);
    for n in [33usize, 100, 300] {
        let s = face_points(n);
        let t = avatar(&s);
        for (name, opts) in [("paper", RbfOptions::PAPER), ("affine", RbfOptions::AFFINE)] {
            if fit {
                g.bench_with_input(BenchmarkId::new(format!("fit_{name}"), n), &n, |b, _| {
                    b.iter(|| Rbf::fit(&s, &t, opts).unwrap())
                });
            }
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

/// A synthetic face of exactly `n` vertices (the LBS and clustering benches): a grid of rows of
/// `w ≈ √(1.6 n)` vertices (the last row partial), 16 × 10 cm, bulged like a half ellipsoid
/// 5 cm deep, triangulated; the mask is the inscribed ellipse (≈ 78.5 % of the vertices, a face
/// on a head) and the 33 feature points lie on a golden spiral over it, snapped to vertices.
/// Every size therefore gets real [`cluster`] output with the same density of markers.
fn grid_face(n: usize) -> (Mesh, Vec<u32>, Vec<u32>) {
    let w = ((n as f64 * 1.6).sqrt().round() as usize).max(2);
    let rows = n.div_ceil(w).max(2);
    let xy = |i: usize| {
        let (c, r) = (i % w, i / w);
        (
            (c as f32 / (w - 1) as f32 - 0.5) * 0.16,
            (r as f32 / (rows - 1) as f32 - 0.5) * 0.10,
        )
    };
    let positions: Vec<Vec3> = (0..n)
        .map(|i| {
            let (x, y) = xy(i);
            let h = 1.0 - (x / 0.09).powi(2) - (y / 0.06).powi(2);
            Vec3::new(x, y, 0.05 * h.max(0.0).sqrt())
        })
        .collect();
    let mut triangles = Vec::with_capacity(2 * n);
    for r in 0..rows - 1 {
        for c in 0..w - 1 {
            let a = (r * w + c) as u32;
            let (b, cc, d) = (a + 1, a + w as u32, a + w as u32 + 1);
            if (d as usize) < n {
                triangles.push([a, b, d]);
                triangles.push([a, d, cc]);
            } else if (cc as usize) < n {
                triangles.push([a, b, cc]);
            }
        }
    }
    let inside = |i: usize| {
        let (x, y) = xy(i);
        (x / 0.08).powi(2) + (y / 0.05).powi(2) < 1.0
    };
    let mask: Vec<u32> = (0..n).filter(|&i| inside(i)).map(|i| i as u32).collect();
    let golden = std::f32::consts::PI * (3.0 - 5f32.sqrt());
    let fp: Vec<u32> = (0..33)
        .map(|i| {
            let rho = 0.9 * ((i as f32 + 0.5) / 33.0).sqrt();
            let (x, y) = (
                0.08 * rho * (golden * i as f32).cos(),
                0.05 * rho * (golden * i as f32).sin(),
            );
            let c = ((x / 0.16 + 0.5) * (w - 1) as f32).round() as usize;
            let r = ((y / 0.10 + 0.5) * (rows - 1) as f32).round() as usize;
            (r * w + c) as u32
        })
        .collect();
    (
        Mesh {
            positions,
            triangles,
        },
        mask,
        fp,
    )
}

/// CPU time of the benchmark thread (`/proc/thread-self/schedstat`: ns on CPU), so the LBS
/// figures can be quoted without the shared machine's run-queue waits, which inflate wall time
/// by up to 3× here (docs/latency.md). The kernel updates the figure at every context switch and
/// scheduler tick (4 ms on this machine), so the group uses flat sampling with ~200 ms samples;
/// the read's own cost (a few µs per sample) is negligible against that.
struct ThreadCpu(WallTime);

fn thread_cpu_ns() -> u64 {
    // sched_yield accounts the running time up to now (yield_task_fair → update_curr), so the
    // figure is exact at the read instead of up to one tick old (the RBF/stabiliser groups use
    // criterion's default linear sampling, whose first samples are only a few ms long).
    std::thread::yield_now();
    std::fs::read_to_string("/proc/thread-self/schedstat")
        .ok()
        .and_then(|s| s.split_whitespace().next()?.parse().ok())
        .expect("/proc/thread-self/schedstat (Linux) gives the thread's CPU ns")
}

impl Measurement for ThreadCpu {
    type Intermediate = u64;
    type Value = Duration;
    fn start(&self) -> u64 {
        thread_cpu_ns()
    }
    fn end(&self, i: u64) -> Duration {
        Duration::from_nanos(thread_cpu_ns().saturating_sub(i))
    }
    fn add(&self, a: &Duration, b: &Duration) -> Duration {
        *a + *b
    }
    fn zero(&self) -> Duration {
        Duration::ZERO
    }
    fn to_f64(&self, v: &Duration) -> f64 {
        v.as_nanos() as f64
    }
    fn formatter(&self) -> &dyn ValueFormatter {
        self.0.formatter()
    }
}

/// One LBS size: the clustered grid face, its deformer and a frame of displacements.
struct LbsSetup {
    n: usize,
    lbs: Lbs,
    d: Vec<Vec3>,
}

/// The LBS sizes, clustered once for both the wall-time and the CPU-time group.
fn lbs_setups() -> &'static [LbsSetup] {
    static SETUPS: OnceLock<Vec<LbsSetup>> = OnceLock::new();
    SETUPS.get_or_init(|| {
        [1_000usize, 10_000, 26_719, 100_000, 1_000_000]
            .into_iter()
            .map(|n| {
                let (mesh, mask, fp) = grid_face(n);
                let input = ClusterInput {
                    mesh: &mesh,
                    fp_vertices: &fp,
                    mask: &mask,
                    vertex_tags: &[],
                    fp_tags: &[],
                    stable: &[],
                };
                let t = Instant::now();
                let w = cluster(input, ClusterOptions::default()).expect("grid face clusters");
                eprintln!(
                    "lbs/{n}: {} mask vertices, {} feature points, cluster (default options) {:.3} s",
                    mask.len(),
                    fp.len(),
                    t.elapsed().as_secs_f64()
                );
                // A smile-sized displacement per feature point.
                let d = (0..fp.len())
                    .map(|i| Vec3::new(0.001 * (i % 5) as f32, -0.002, 0.0005 * (i % 3) as f32))
                    .collect();
                LbsSetup {
                    n,
                    lbs: Lbs::new(&mesh.positions, &w).expect("grid face deformer"),
                    d,
                }
            })
            .collect()
    })
}

fn lbs_group<M: Measurement>(c: &mut Criterion<M>, name: &str, cpu: bool) {
    let mut g = c.benchmark_group(name);
    g.measurement_time(Duration::from_secs(2))
        .warm_up_time(Duration::from_millis(500))
        .sample_size(20);
    if cpu {
        // The CPU clock advances in scheduler ticks (4 ms here): equal samples of ~200 ms each
        // keep that granularity below a few percent per sample, and unbiased on the mean.
        g.sampling_mode(SamplingMode::Flat).sample_size(10);
    }
    for s in lbs_setups() {
        let n = s.n;
        let mut full = vec![Vec3::ZERO; n];
        let mut masked = vec![Vec3::ZERO; s.lbs.mask().len()];
        g.throughput(Throughput::Elements(n as u64));
        g.bench_with_input(BenchmarkId::new("deform_into", n), &n, |b, _| {
            b.iter(|| {
                s.lbs
                    .deform_into(std::hint::black_box(&s.d), &mut full)
                    .unwrap()
            })
        });
        g.bench_with_input(BenchmarkId::new("deform_mask_into", n), &n, |b, _| {
            b.iter(|| {
                s.lbs
                    .deform_mask_into(std::hint::black_box(&s.d), &mut masked)
                    .unwrap()
            })
        });
    }
    g.finish();
}

/// LBS over the synthetic grid face (real cluster output, default options) at every size;
/// criterion wall time, throughput in mesh vertices.
fn lbs(c: &mut Criterion) {
    lbs_group(c, "lbs", false);
}

/// The same benchmarks in thread CPU time ([`ThreadCpu`]).
fn lbs_cpu(c: &mut Criterion<ThreadCpu>) {
    lbs_group(c, "lbs_cpu", true);
}

fn stabilize(c: &mut Criterion) {
    stabilize_group(c, "stabilize");
}

/// The stabiliser cases in thread CPU time ([`ThreadCpu`]).
fn stabilize_cpu(c: &mut Criterion<ThreadCpu>) {
    stabilize_group(c, "stabilize_cpu");
}

/// The shipped robust fit (Huber, up to 10 reweightings) on 8 stable points of 33: a pure rigid
/// motion (`kabsch_33fp_8stable`: residuals 0, so the reweighting converges at once) and an
/// expression that moves three of the stable points by 0.4–1.6 mm (`robust_33fp_8stable_expr`,
/// like a brow-down on ICT: the reweighting runs to its limit).
fn stabilize_group<M: Measurement>(c: &mut Criterion<M>, name: &str) {
    let mut g = c.benchmark_group(name);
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
    let mut expr = s0.clone();
    expr[1] += Vec3::new(0.0, -0.0016, 0.0002);
    expr[4] += Vec3::new(0.0004, -0.0008, 0.0);
    expr[6] += Vec3::new(0.0, 0.0, 0.0005);
    let expr_frame: Vec<Vec3> = expr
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
    g.bench_function("robust_33fp_8stable_expr", |b| {
        b.iter(|| {
            st.stabilize_into(std::hint::black_box(&expr_frame), &mut out)
                .unwrap()
        })
    });
    g.finish();
}

criterion_group!(benches, rbf, lbs, stabilize);
criterion_group! {
    name = cpu_benches;
    config = Criterion::default().with_measurement(ThreadCpu(WallTime));
    targets = lbs_cpu, rbf_cpu, stabilize_cpu
}
criterion_main!(benches, cpu_benches);
