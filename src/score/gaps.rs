//! Ground-truth score of the gap policy (`facebridge score --occlusion F`): holding an occluded
//! marker against filling it from its neighbours ([`crate::retarget::gaps`]).
//!
//! The simulator's performance ([`crate::sim::performance`]: ICT-FaceKit blendshapes over time,
//! head motion on, the given occlusion fraction in dropout runs of up to 0.2 s) is fed frame by
//! frame through the live [`BridgeSolver`] (the rig retargeted onto itself), once with every
//! marker visible (the reference), once holding and once filling. Scored against the truth:
//!
//! * **occluded points**: `‖estimated − true‖` of every (frame, occluded feature point) pair, in
//!   the neutral head frame (the true local marker, the performance's head pose removed);
//! * **mask vertices**: the mean vertex error over the mask against the true blended mesh, on
//!   the frames with at least one occluded marker — what the renderer shows.
//!
//! Set-up and statistics allocate; the per-frame path is the solver's own.

use std::fmt::Write as _;

use glam::Vec3;

use crate::bridge::{BridgeSolver, SetupError, SolverOptions};
use crate::pipeline::{Marker, MarkerFrame, SolvedFrame, Solver};
use crate::retarget::{GapMode, GapOptions, RbfOptions};
use crate::rig::{Blendshapes, Rig};
use crate::sim::performance::{MarkerSample, Performance, PerformanceConfig, PerformanceError};

use super::Stats;

/// What the gap score runs.
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct GapScoreConfig {
    /// Fraction of frames each marker is occluded (the simulator's `--occlusion`, 0 – 0.25).
    pub occlusion: f32,
    /// Seconds of performance scored.
    pub seconds: f64,
    /// Frame rate, Hz.
    pub rate_hz: f64,
    /// Performance seed.
    pub seed: u64,
    /// Marker noise σ, mm.
    pub noise_mm: f32,
}

impl Default for GapScoreConfig {
    fn default() -> Self {
        GapScoreConfig {
            occlusion: 0.1,
            seconds: 20.0,
            rate_hz: 120.0,
            seed: 1,
            noise_mm: 0.0,
        }
    }
}

/// One gap policy's score.
#[derive(Debug, Clone, PartialEq)]
pub struct GapPolicyScore {
    /// `hold`, `fill, neighbours only` or `fill`.
    pub policy: &'static str,
    /// Error of occluded feature points, metres.
    pub occluded_points: Stats,
    /// Mean mask-vertex error over the frames with an occlusion, metres.
    pub vertex_mean: f64,
    /// Mean reported confidence of the occluded points.
    pub mean_confidence: f64,
}

/// The gap score.
#[derive(Debug, Clone, PartialEq)]
pub struct GapReport {
    pub config: GapScoreConfig,
    pub frames: usize,
    /// (frame, point) pairs occluded.
    pub occluded_pairs: usize,
    /// Frames with at least one occluded marker.
    pub frames_with_gaps: usize,
    /// Mean mask-vertex error of the all-visible reference on those frames, metres.
    pub reference_vertex_mean: f64,
    /// Hold, fill from the neighbours only, fill (the default: neighbours and mirror partner).
    pub policies: Vec<GapPolicyScore>,
}

impl GapReport {
    /// The Markdown table of docs/quality.md.
    pub fn to_markdown(&self) -> String {
        let mm = |m: f64| m * 1000.0;
        let c = &self.config;
        let mut s = String::new();
        let _ = writeln!(
            s,
            "Gap filling: {} s of the simulator's performance at {} Hz (seed {}, head motion, noise {} mm), \
             occlusion {} ({} occluded point-frames, {} of {} frames with a gap).\n",
            c.seconds, c.rate_hz, c.seed, c.noise_mm, c.occlusion, self.occluded_pairs,
            self.frames_with_gaps, self.frames
        );
        let _ = writeln!(
            s,
            "| gaps | occluded fp mean mm | p95 mm | max mm | mask mean mm (frames with a gap) | mean confidence |"
        );
        let _ = writeln!(s, "|---|---:|---:|---:|---:|---:|");
        let _ = writeln!(
            s,
            "| all visible (reference) | | | | {:.3} | |",
            mm(self.reference_vertex_mean)
        );
        for p in &self.policies {
            let _ = writeln!(
                s,
                "| {} | {:.3} | {:.3} | {:.3} | {:.3} | {:.2} |",
                p.policy,
                mm(p.occluded_points.mean),
                mm(p.occluded_points.p95),
                mm(p.occluded_points.max),
                mm(p.vertex_mean),
                p.mean_confidence
            );
        }
        s
    }

    /// The score of one policy (`hold`, `fill`).
    pub fn policy(&self, name: &str) -> Option<&GapPolicyScore> {
        self.policies.iter().find(|p| p.policy == name)
    }
}

/// Why the gap score could not run.
#[derive(Debug)]
pub enum GapScoreError {
    Performance(PerformanceError),
    Setup(SetupError),
}

impl std::fmt::Display for GapScoreError {
    fn fmt(&self, f: &mut std::fmt::Formatter<'_>) -> std::fmt::Result {
        match self {
            GapScoreError::Performance(e) => write!(f, "performance: {e}"),
            GapScoreError::Setup(e) => write!(f, "solver: {e}"),
        }
    }
}

impl std::error::Error for GapScoreError {}

fn marker_frame(n: u64, rate: f64, samples: &[MarkerSample], all_visible: bool) -> MarkerFrame {
    let mut f = MarkerFrame::default();
    f.frame = n as u32;
    f.source_time.timestamp_s = n as f64 / rate;
    for (i, s) in samples.iter().enumerate() {
        let _ = f.push(Marker {
            slot: i as u16,
            position: s.position.to_array(),
            valid: all_visible || !s.occluded,
        });
    }
    f
}

/// Runs the gap score on `rig` (retargeted onto itself) with blendshapes in metres.
pub fn score_gaps(
    rig: &Rig,
    shapes: &Blendshapes,
    config: GapScoreConfig,
) -> Result<GapReport, GapScoreError> {
    let mut perf = Performance::from_rig(
        rig,
        shapes.clone(),
        PerformanceConfig {
            seed: config.seed,
            rate_hz: config.rate_hz,
            head_motion: true,
            noise_mm: config.noise_mm,
            occlusion: config.occlusion,
            ..PerformanceConfig::default()
        },
    )
    .map_err(GapScoreError::Performance)?;
    let solver = |gaps| {
        BridgeSolver::new(
            rig,
            rig,
            // The shrinkage of small displacements off: it would add the same damping to every
            // policy's points; the gap figures are about the filling.
            SolverOptions {
                gaps,
                rbf: RbfOptions {
                    shrink: 0.0,
                    ..RbfOptions::default()
                },
                ..SolverOptions::default()
            },
        )
        .map_err(GapScoreError::Setup)
    };
    let policies = [
        ("hold", GapOptions::HOLD_FOREVER),
        (
            "fill, neighbours only",
            GapOptions {
                mode: GapMode::Fill,
                mirror: false,
                ..GapOptions::DEFAULT
            },
        ),
        ("fill", GapOptions::DEFAULT),
    ];
    let mut reference = solver(GapOptions::DEFAULT)?;
    let mut solvers = Vec::with_capacity(policies.len());
    for (_, g) in policies {
        solvers.push(solver(g)?);
    }
    let layout = reference.layout();
    let mut out = SolvedFrame::new(layout);
    let n_markers = perf.marker_count();
    let mut samples = vec![MarkerSample::default(); n_markers];
    let mut weights = vec![0.0f32; perf.shape_count()];
    let neutral = &rig.mesh.positions;
    let mut blended = vec![Vec3::ZERO; neutral.len()];
    let mask: Vec<u32> = reference.mask().to_vec();

    let frames = (config.seconds * config.rate_hz).round().max(1.0) as usize;
    let mut point_errors: Vec<Vec<f64>> = vec![Vec::new(); policies.len()];
    let mut confidence_sum = vec![0.0f64; policies.len()];
    let mut vertex_sum = vec![0.0f64; policies.len()];
    let mut reference_sum = 0.0f64;
    let mut frames_with_gaps = 0usize;
    let mut occluded_pairs = 0usize;
    let vertex_error = |out: &SolvedFrame, blended: &[Vec3]| -> f64 {
        let sum: f64 = out
            .vertices
            .iter()
            .zip(&mask)
            .map(|(v, &id)| f64::from(v.distance(blended[id as usize])))
            .sum();
        sum / mask.len().max(1) as f64
    };
    for n in 0..frames as u64 {
        perf.sample_into(n, &mut samples);
        let pose = perf.head_pose(n);
        let inv = pose.rotation.inverse();
        let gaps = samples.iter().filter(|s| s.occluded).count();
        let ok = reference
            .solve_into(&marker_frame(n, config.rate_hz, &samples, true), &mut out)
            .is_ok();
        if gaps > 0 && ok {
            perf.weights_into(n, &mut weights);
            if shapes.blend_into(&weights, neutral, &mut blended).is_err() {
                blended.copy_from_slice(neutral);
            }
            reference_sum += vertex_error(&out, &blended);
        }
        let input = marker_frame(n, config.rate_hz, &samples, false);
        for (k, s) in solvers.iter_mut().enumerate() {
            if s.solve_into(&input, &mut out).is_err() || gaps == 0 || !ok {
                continue;
            }
            for (i, m) in samples.iter().enumerate() {
                if m.occluded {
                    let truth = inv * (m.truth - pose.translation);
                    point_errors[k].push(f64::from(out.points[i].distance(truth)));
                    confidence_sum[k] += f64::from(out.confidence[i]);
                }
            }
            vertex_sum[k] += vertex_error(&out, &blended);
        }
        if gaps > 0 && ok {
            frames_with_gaps += 1;
            occluded_pairs += gaps;
        }
    }
    let per_frame = |v: f64| v / frames_with_gaps.max(1) as f64;
    let scores = policies
        .iter()
        .enumerate()
        .map(|(k, (name, _))| GapPolicyScore {
            policy: name,
            mean_confidence: confidence_sum[k] / point_errors[k].len().max(1) as f64,
            occluded_points: Stats::of(&mut point_errors[k]),
            vertex_mean: per_frame(vertex_sum[k]),
        })
        .collect();
    Ok(GapReport {
        config,
        frames,
        occluded_pairs,
        frames_with_gaps,
        reference_vertex_mean: per_frame(reference_sum),
        policies: scores,
    })
}
