//! Jitter against lag of the One Euro filter ([`crate::retarget::smooth`]) through the live
//! solver (`facebridge score --smoothing`), at 240 Hz with 0.2 mm marker noise (σ per axis):
//!
//! * **jitter**: the face held neutral for 2 s; RMS distance of the output feature points from
//!   the neutral ones over the last 1.5 s (µm). Without smoothing this is the noise as it comes
//!   through stabilisation and the RBF.
//! * **step**: neutral for 1 s, then `jawOpen` at full strength from one frame to the next; the
//!   time until the chin has covered 90 % of its displacement (ms; the filter's worst case).
//! * **jaw ramp**: `jawOpen` from 0 to 1 over 0.2 s (a fast, real opening); the largest chin
//!   error against the true chin during the ramp and 0.1 s after (mm).
//!
//! Noise comes from the simulator's counter-based generator ([`crate::sim::rng`]), so the table
//! is reproducible.

use std::fmt::Write as _;

use glam::Vec3;

use crate::bridge::{BridgeSolver, SetupError, SolverOptions};
use crate::pipeline::{Marker, MarkerFrame, SolvedFrame, Solver};
use crate::retarget::OneEuroOptions;
use crate::rig::{Blendshapes, Rig};
use crate::sim::rng;

/// Frame rate of the measurement, Hz.
pub const RATE_HZ: f64 = 240.0;
/// Marker noise, σ per axis, metres.
pub const NOISE_M: f64 = 0.2e-3;

/// One measured setting.
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct SmoothingRow {
    /// `None`: no smoothing.
    pub filter: Option<OneEuroOptions>,
    /// RMS distance from neutral on a still face, metres.
    pub jitter_rms: f64,
    /// Time to 90 % of a jaw step, seconds (`NaN` if never reached).
    pub step_90: f64,
    /// Largest chin error during a 0.2 s jaw opening, metres.
    pub ramp_max_error: f64,
}

/// The settings of the table: off, then a few (min cut-off, β).
pub fn standard_settings() -> Vec<Option<OneEuroOptions>> {
    let mut v = vec![None];
    for (min_cutoff_hz, beta) in [
        (1.0, 0.0),
        (1.0, 10.0),
        (1.0, 50.0),
        (0.5, 50.0),
        (2.0, 50.0),
        (1.0, 200.0),
    ] {
        v.push(Some(OneEuroOptions {
            min_cutoff_hz,
            beta,
            d_cutoff_hz: 1.0,
        }));
    }
    v
}

fn noisy_frame(n: u64, points: &[Vec3]) -> MarkerFrame {
    let mut f = MarkerFrame::default();
    f.frame = n as u32;
    f.source_time.timestamp_s = n as f64 / RATE_HZ;
    for (i, p) in points.iter().enumerate() {
        let g = |axis: u64| {
            let a = rng::hash(7, 3, n, i as u64 * 8 + axis);
            (rng::gaussian(a, rng::mix64(a)) * NOISE_M) as f32
        };
        let _ = f.push(Marker {
            slot: i as u16,
            position: (*p + Vec3::new(g(0), g(1), g(2))).to_array(),
            valid: true,
        });
    }
    f
}

/// Measures every setting on `rig` (retargeted onto itself) with its `jawOpen` shape.
pub fn measure(
    rig: &Rig,
    shapes: &Blendshapes,
    settings: &[Option<OneEuroOptions>],
) -> Result<Vec<SmoothingRow>, SetupError> {
    let neutral = rig.fp_positions();
    let chin = rig.fp_index("Chin").unwrap_or(0);
    let jaw = shapes.index_of("jawOpen");
    let fp_vertices = rig.fp_vertices();
    let expression = |w: f32| -> Vec<Vec3> {
        let mut weights = vec![0.0; shapes.len()];
        if let Some(j) = jaw {
            weights[j] = w;
        }
        let mut p = vec![Vec3::ZERO; neutral.len()];
        if shapes
            .sample_into(&weights, &fp_vertices, &rig.mesh.positions, &mut p)
            .is_err()
        {
            p.copy_from_slice(&neutral);
        }
        p
    };
    let open = expression(1.0);
    let mut rows = Vec::with_capacity(settings.len());
    for &filter in settings {
        let opts = SolverOptions {
            smoothing: filter,
            ..SolverOptions::default()
        };
        let mut solver = BridgeSolver::new(rig, rig, opts)?;
        let mut out = SolvedFrame::new(solver.layout());
        // Still face.
        let (mut sum2, mut count) = (0.0f64, 0usize);
        let still = (2.0 * RATE_HZ) as u64;
        for n in 0..still {
            if solver
                .solve_into(&noisy_frame(n, &neutral), &mut out)
                .is_err()
            {
                continue;
            }
            if n as f64 >= 0.5 * RATE_HZ {
                for (p, q) in out.points.iter().zip(&neutral) {
                    sum2 += f64::from(p.distance_squared(*q));
                    count += 1;
                }
            }
        }
        let jitter_rms = (sum2 / count.max(1) as f64).sqrt();
        // Step.
        solver.reset();
        let mut step_90 = f64::NAN;
        let target = open[chin] - neutral[chin];
        let onset = RATE_HZ as u64;
        for n in 0..(2 * onset) {
            let pts = if n < onset { &neutral } else { &open };
            if solver.solve_into(&noisy_frame(n, pts), &mut out).is_err() {
                continue;
            }
            if n >= onset && step_90.is_nan() {
                let covered =
                    (out.points[chin] - neutral[chin]).dot(target) / target.length_squared();
                if covered >= 0.9 {
                    step_90 = (n - onset) as f64 / RATE_HZ;
                }
            }
        }
        // Ramp over 0.2 s.
        solver.reset();
        let ramp = (0.2 * RATE_HZ) as u64;
        let mut ramp_max_error = 0.0f64;
        for n in 0..(onset + ramp + ramp / 2) {
            let w = if n < onset {
                0.0
            } else {
                ((n - onset) as f32 / ramp as f32).min(1.0)
            };
            let pts = expression(w);
            if solver.solve_into(&noisy_frame(n, &pts), &mut out).is_err() {
                continue;
            }
            if n >= onset {
                ramp_max_error =
                    ramp_max_error.max(f64::from(out.points[chin].distance(pts[chin])));
            }
        }
        rows.push(SmoothingRow {
            filter,
            jitter_rms,
            step_90,
            ramp_max_error,
        });
    }
    Ok(rows)
}

/// The Markdown table of docs/bridge.md.
pub fn to_markdown(rows: &[SmoothingRow]) -> String {
    let mut s = String::new();
    let _ = writeln!(
        s,
        "One Euro smoothing at {RATE_HZ} Hz, marker noise σ = {} mm per axis (ICT rig onto itself):\n",
        NOISE_M * 1e3
    );
    let _ = writeln!(
        s,
        "| smoothing | min cut-off Hz | β | jitter RMS µm (still face) | jaw step: 90 % after ms | jaw opening in 0.2 s: max chin error mm |"
    );
    let _ = writeln!(s, "|---|---:|---:|---:|---:|---:|");
    for r in rows {
        let (name, mc, b) = match r.filter {
            None => ("off".to_string(), String::new(), String::new()),
            Some(o) => (
                "one euro".to_string(),
                format!("{}", o.min_cutoff_hz),
                format!("{}", o.beta),
            ),
        };
        let _ = writeln!(
            s,
            "| {name} | {mc} | {b} | {:.1} | {:.1} | {:.3} |",
            r.jitter_rms * 1e6,
            r.step_90 * 1e3,
            r.ramp_max_error * 1e3
        );
    }
    s
}
