//! The retiming error on the simulator's take: how far a retimed frame's feature points are
//! from where the face really is at the time the frame is predicted to, against sending the
//! frame as it is (holding it).
//!
//! The simulator's performance is a function of time (`frame n` is at `n / rate`), so the truth
//! at any moment is available: the stream is generated at the bench's rate, the truth on a grid
//! [`FINE`] times finer (a 360 Hz take has truth every 87 µs). Every streamed frame goes through
//! the bridge's solver (the frames as the bridge would get them: noise and occlusions of the
//! take included) and then through a [`Retimer`] whose horizon is exactly the row's horizon
//! (measured latency 0, the lead = the horizon, capped as a destination with that lead would be);
//! the noise-free markers at the frame's capture time plus the horizon go through a second
//! solver: the truth. The error of a frame is the Euclidean distance per avatar feature point in
//! the solver's head-stabilised frame; the head pose's own prediction error is reported beside
//! when the take moves the head. Offline, single-threaded, deterministic: no sockets, no clock.

use std::path::Path;

use glam::Vec3;
use serde::Serialize;

use crate::bridge::{BridgeSolver, SolverOptions};
use crate::pipeline::{Marker, MarkerFrame, SolvedFrame, Solver};
use crate::retarget::retime::{RetimeOptions, Retimer};
use crate::rig::Rig;
use crate::sim::natnet::SimConfig;
use crate::sim::performance::{MarkerSample, PerformanceConfig};

/// The truth grid is this many times finer than the stream.
pub const FINE: u64 = 32;

/// Error statistics of one way of sending, over every feature point of every frame (mm).
#[derive(Debug, Clone, Copy, Serialize, PartialEq)]
pub struct ErrorStats {
    /// Root mean square.
    pub rms_mm: f64,
    /// 99th percentile.
    pub p99_mm: f64,
    /// Largest.
    pub max_mm: f64,
}

/// One horizon on one take.
#[derive(Debug, Clone, Serialize, PartialEq)]
pub struct RetimeRow {
    /// The take (`default` or `noisy`).
    pub take: String,
    /// What the horizon stands for.
    pub label: String,
    /// Predicted ahead by (after the cap), ms.
    pub horizon_ms: f64,
    /// Frames compared (the first one of the take has no velocity and is left out).
    pub frames: u64,
    /// The frame sent as solved.
    pub hold: ErrorStats,
    /// The frame retimed.
    pub predicted: ErrorStats,
    /// Head translation error held / predicted, RMS mm (0 / 0 when the take keeps the head
    /// still).
    pub head_hold_rms_mm: f64,
    /// See `head_hold_rms_mm`.
    pub head_predicted_rms_mm: f64,
}

/// The whole measurement.
#[derive(Debug, Clone, Serialize, PartialEq)]
pub struct RetimeReport {
    /// Stream rate, Hz.
    pub rate_hz: f64,
    /// Seconds of take per row.
    pub seconds: f64,
    /// The rows.
    pub rows: Vec<RetimeRow>,
}

fn stats(mut errors: Vec<f64>) -> ErrorStats {
    if errors.is_empty() {
        return ErrorStats {
            rms_mm: f64::NAN,
            p99_mm: f64::NAN,
            max_mm: f64::NAN,
        };
    }
    errors.sort_by(f64::total_cmp);
    let rms = (errors.iter().map(|e| e * e).sum::<f64>() / errors.len() as f64).sqrt();
    let p99 = errors[((errors.len() - 1) as f64 * 0.99).round() as usize];
    ErrorStats {
        rms_mm: rms,
        p99_mm: p99,
        max_mm: errors[errors.len() - 1],
    }
}

fn marker_frame(samples: &[MarkerSample], truth: bool, out: &mut MarkerFrame) {
    out.clear();
    for (i, s) in samples.iter().enumerate() {
        let _ = out.push(Marker {
            slot: u16::try_from(i).unwrap_or(u16::MAX),
            position: if truth { s.truth } else { s.position }.to_array(),
            valid: truth || !s.occluded,
        });
    }
}

/// The takes measured: the bench's own (the simulator's defaults) and a harder one with head
/// motion, 0.2 mm marker noise and 1 % occlusions (the demo's `--hard`).
pub fn takes() -> Vec<(&'static str, PerformanceConfig)> {
    let default = SimConfig::default().performance;
    let noisy = PerformanceConfig {
        head_motion: true,
        noise_mm: 0.2,
        occlusion: 0.01,
        ..default.clone()
    };
    vec![("default", default), ("noisy", noisy)]
}

/// Measures every `(label, horizon)` on every take over `seconds` of stream at `rate_hz`.
pub fn measure(
    actor_path: &Path,
    avatar_path: &Path,
    rate_hz: f64,
    seconds: f64,
    horizons: &[(String, u64)],
) -> Result<RetimeReport, String> {
    let actor = Rig::load(actor_path).map_err(|e| e.to_string())?;
    let avatar = Rig::load(avatar_path).map_err(|e| e.to_string())?;
    let frames = (seconds * rate_hz).round().max(2.0) as u64;
    let mut rows = Vec::new();
    for (take, performance) in takes() {
        let sim = SimConfig {
            rate_hz: rate_hz * FINE as f64,
            rig: Some(actor_path.to_path_buf()),
            performance,
            ..SimConfig::default()
        };
        let mut perf = sim.load_performance().map_err(|e| e.to_string())?;
        let mut stream_solver = BridgeSolver::new(&actor, &avatar, SolverOptions::default())
            .map_err(|e| e.to_string())?;
        let mut truth_solver = BridgeSolver::new(&actor, &avatar, SolverOptions::default())
            .map_err(|e| e.to_string())?;
        let layout = stream_solver.layout();
        let points = layout.points;
        let mut samples = vec![MarkerSample::default(); perf.marker_count()];
        let mut mf = MarkerFrame::default();
        // The stream, solved once.
        let mut stream = Vec::with_capacity(frames as usize);
        for n in 0..frames {
            perf.sample_into(n * FINE, &mut samples);
            marker_frame(&samples, false, &mut mf);
            let mut out = SolvedFrame::new(layout);
            stream_solver
                .solve_into(&mf, &mut out)
                .map_err(|e| format!("solving frame {n}: {e}"))?;
            out.frame = n as u32;
            out.source_time.tick_hz = 1_000_000_000;
            out.source_time.mid_exposure_ticks = 1 + (n as f64 * 1e9 / rate_hz).round() as u64;
            stream.push(out);
        }
        for (label, horizon_ns) in horizons {
            let options = RetimeOptions::lead(*horizon_ns);
            let horizon = (*horizon_ns).min(options.max_horizon_ns);
            let mut retimer = Retimer::new(points, 0, options);
            let mut predicted = SolvedFrame::new(crate::pipeline::SolvedLayout {
                points,
                vertices: 0,
            });
            let (mut hold, mut pred) = (Vec::new(), Vec::new());
            let (mut head_hold, mut head_pred, mut heads) = (0.0f64, 0.0f64, 0u64);
            let mut truth = SolvedFrame::new(layout);
            for (n, f) in stream.iter().enumerate() {
                let Some(r) = retimer.predict_into(f, &mut predicted) else {
                    return Err("retimer refused the solver's frame layout".into());
                };
                if n == 0 {
                    continue;
                }
                debug_assert!(r.predicted || horizon == 0);
                let fine = n as u64 * FINE
                    + (horizon as f64 * 1e-9 * rate_hz * FINE as f64).round() as u64;
                perf.sample_into(fine, &mut samples);
                marker_frame(&samples, true, &mut mf);
                truth_solver
                    .solve_into(&mf, &mut truth)
                    .map_err(|e| format!("solving the truth of frame {n}: {e}"))?;
                let mm = |a: Vec3, b: Vec3| f64::from((a - b).length()) * 1e3;
                for ((s, p), t) in f.points.iter().zip(&predicted.points).zip(&truth.points) {
                    hold.push(mm(*s, *t));
                    pred.push(mm(*p, *t));
                }
                if f.head.valid && truth.head.valid {
                    let h = mm(f.head.translation, truth.head.translation);
                    let p = mm(predicted.head.translation, truth.head.translation);
                    head_hold += h * h;
                    head_pred += p * p;
                    heads += 1;
                }
            }
            let rms = |sum: f64| {
                if heads == 0 {
                    0.0
                } else {
                    (sum / heads as f64).sqrt()
                }
            };
            rows.push(RetimeRow {
                take: take.into(),
                label: label.clone(),
                horizon_ms: horizon as f64 * 1e-6,
                frames: frames - 1,
                hold: stats(hold),
                predicted: stats(pred),
                head_hold_rms_mm: rms(head_hold),
                head_predicted_rms_mm: rms(head_pred),
            });
        }
    }
    Ok(RetimeReport {
        rate_hz,
        seconds: frames as f64 / rate_hz,
        rows,
    })
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn stats_are_rms_p99_and_max() {
        let s = stats((1..=100).map(f64::from).collect());
        assert_eq!((s.p99_mm, s.max_mm), (99.0, 100.0));
        assert!((s.rms_mm - (338_350.0f64 / 100.0).sqrt()).abs() < 1e-9);
        assert!(stats(Vec::new()).rms_mm.is_nan());
    }
}
