//! The score on takes users meet: expressions beyond the shipped shapes, a moving head with
//! marker noise, another person's face calibrated from its own neutral, and defaults judged on
//! shapes they were not chosen on.
//!
//! # Takes
//! A [`Take`] is a list of expressions (blend weights over the avatar's shapes: the truth) played
//! by a performer ([`Performer::Rig`] — the avatar's own face — or a warped face,
//! [`crate::sim::performer`]), optionally on a moving head with Gaussian marker noise, exactly as
//! the simulator streams them ([`crate::sim::performance::Performance::markers_for`] and
//! [`crate::sim::performance::Performance::head_pose`]; expression `i` sits at frame
//! `N₀ + 60 + 47·i` of a 240 Hz take whose first `N₀` frames are the neutral hold). The actor's
//! neutral S0 is either the rig's own feature points ([`ActorNeutral::Rig`], what `--actor
//! rig.toml` does) or **calibrated from the take's neutral frames** ([`ActorNeutral::Calibrated`],
//! through the [`Calibrate`] function the caller passes: the product's calibration). Each frame
//! runs the live path — [`Retargeter::solve_into`] with head stabilisation, then
//! [`Lbs::deform_mask_into`] — and the deformed mask is compared with the true expression on the
//! avatar, plus the lip and lid measurements of [`super::metrics`].
//!
//! # Leave-one-shape-out
//! On the take of the shipped shapes alone, every candidate method is scored; for each shape the
//! method with the lowest mean per-frame ratio to doing nothing on the *other* shapes is chosen,
//! and that method's frames of the left-out shape make up the shape's result. The "left out" row
//! pools those: it is what choosing defaults on the shipped shapes delivers on a shape it did not
//! see. The method chosen on all shapes (how `docs/quality.md` chose defaults before) is then
//! scored on every other take.
//!
//! # Reference
//! [`reference_method`]: geodesic k-NN clusters (each vertex's k = 4 nearest feature points), the
//! quadratic falloff `(1 − d/R)²` normalised to sum 1 over one radius, 1.5× the mean
//! nearest-marker spacing ([`Falloff::NormalisedMean`]), affine RBF, the shipped head
//! stabilisation: of the readings of issue 10's words tried (`docs/quality.md`, session 5) the
//! one nearest its figures (0.482 of doing nothing on the shipped shapes where the issue says
//! 0.46; the readings with a radius per feature point or per vertex score 0.61–0.64). Every row's
//! mean is also given as a ratio to the reference's on the same frames; the mean goal is judged
//! on it. [`reference_per_point`] (the session-4 reading: each feature point's own spacing) is a
//! row of its own.
//!
//! # The simulator's performance
//! [`performance_expressions`]: frames of what `facebridge-sim natnet` streams by default (the
//! shipped shapes on their channels, seeded blinks), the kind of take issue 10's figures and the
//! review pictures came from: most of its jaw-open frames are part-open.

use std::collections::HashMap;
use std::fmt::{self, Write};

use glam::Vec3;

use super::metrics::{FaceRegions, LipLidFrame, LipLidStats};
use super::{default_method, standard_methods, Expression, Method, ScoreError};
use crate::calibrate::{CalibrateOptions, LabelledFrame};
use crate::deform::{ClusterOptions, ClusterVariant, Falloff, Lbs, RegionReach};
use crate::retarget::{RbfOptions, RetargetOutput, Retargeter, StabilizeOptions};
use crate::rig::{ActorRig, Blendshapes, Rig};
use crate::sim::performance::{Performance, PerformanceConfig};
use crate::sim::performer::Performer;
use crate::sim::rng::{self, SplitMix64};

/// Frame rate of the generated takes (the simulator's default).
pub const TAKE_RATE_HZ: f64 = 240.0;
/// Seconds of neutral face at the start of a calibrated take (the user take).
pub const NEUTRAL_S: f64 = 0.5;
/// Frames between two scored expressions of a take (so the head pose differs).
const FRAME_STRIDE: u64 = 47;
/// Frames between the end of the neutral hold and the first expression.
const FIRST_FRAME: u64 = 60;
/// Seed purposes of the take generator.
const PURPOSE_NOISE: u64 = 0x5c01;
const PURPOSE_RANDOM: u64 = 0x5c02;

/// The reference setting of the issue (see module docs).
pub fn reference_method() -> Method {
    Method {
        cluster: ClusterOptions {
            variant: ClusterVariant::Geodesic,
            k: 4,
            falloff: Falloff::NormalisedMean { radius_scale: 1.5 },
            reach: RegionReach::UNIFORM,
            shepard_power: 2.0,
            smoothing: 0.0,
            first_order: 0.0,
            stable_share: 1.0,
        },
        rbf: RbfOptions::AFFINE,
        stabilize: Some(StabilizeOptions::default()),
    }
}

/// The session-4 reading of the reference's words ([`Falloff::Normalised`]): the same falloff
/// over 1.5× *each feature point's own* nearest-marker spacing. Its lip supports (11 mm) stop
/// short of the lower lip's inner surface, so it glues the lips at every jaw-open frame; shown
/// beside the reference because it was the reference before.
pub fn reference_per_point() -> Method {
    let mut m = reference_method();
    m.cluster.falloff = Falloff::Normalised { radius_scale: 1.5 };
    m
}

/// Where the actor's neutral feature points S0 come from.
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
pub enum ActorNeutral {
    /// The rig's own feature points (the actor is assumed to be the avatar's face).
    Rig,
    /// Calibrated from the take's neutral hold by the caller's [`Calibrate`] function.
    Calibrated,
}

/// One neutral frame of a take, for calibration: a position per feature point (rig order,
/// metres, mocap space) and its time.
#[derive(Debug, Clone, PartialEq)]
pub struct NeutralFrame {
    pub time_s: f64,
    pub points: Vec<Vec3>,
}

/// The calibration the score uses for [`ActorNeutral::Calibrated`] takes: neutral frames → the
/// actor's neutral feature points S0 (rig order), or why not.
pub type Calibrate<'a> = &'a dyn Fn(&[NeutralFrame]) -> Result<Vec<Vec3>, String>;

/// The product's calibration — [`crate::calibrate::fit`] with its default options and the rig as
/// template, what `facebridge calibrate` and `run --calibrate` do — as the score's
/// [`Calibrate`] function.
pub fn product_calibration(rig: &Rig) -> impl Fn(&[NeutralFrame]) -> Result<Vec<Vec3>, String> {
    let template = ActorRig::from_rig(rig);
    move |frames: &[NeutralFrame]| {
        let labelled: Vec<LabelledFrame> = frames
            .iter()
            .map(|f| LabelledFrame {
                time_s: f.time_s,
                points: f.points.clone(),
            })
            .collect();
        crate::calibrate::fit(&template, &labelled, &CalibrateOptions::default())
            .map(|actor| actor.fp_positions())
            .map_err(|e| e.to_string())
    }
}

/// Which family a take belongs to (rows of the table are grouped by it).
#[derive(Debug, Clone, Copy, PartialEq, Eq, Hash)]
pub enum TakeKind {
    /// Every shipped shape alone (leave-one-shape-out runs here).
    Shapes,
    /// Hand-made mixes of shapes.
    Mixes,
    /// Seeded random combinations of shapes.
    Random,
    /// Random combinations on a moving head with marker noise.
    HeadNoise,
    /// Another person's face.
    Warped,
    /// Frames of the simulator's own performance (what `facebridge-sim natnet` streams).
    Performance,
}

/// A scored take (see module docs).
#[derive(Debug, Clone, PartialEq)]
pub struct Take {
    pub name: String,
    pub kind: TakeKind,
    pub performer: Performer,
    pub head_motion: bool,
    /// Gaussian marker noise, σ per axis, millimetres.
    pub noise_mm: f32,
    pub actor: ActorNeutral,
    /// Seed of the head motion and the noise.
    pub seed: u64,
    pub expressions: Vec<Expression>,
}

/// How big the standard takes are.
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
pub enum TakeSize {
    /// Few frames per take: for tests in the dev profile (a few seconds).
    Small,
    /// The table of `docs/quality.md` (run it in release).
    Full,
}

/// Every shape alone at the given strengths (named `shape` at 1, `shape ×w` otherwise).
pub fn shape_expressions(shapes: &Blendshapes, strengths: &[f32]) -> Vec<Expression> {
    let mut out = Vec::new();
    for &s in strengths {
        for (i, name) in shapes.names().enumerate() {
            let mut weights = vec![0.0; shapes.len()];
            weights[i] = s;
            out.push(Expression {
                name: if s == 1.0 {
                    name.to_string()
                } else {
                    format!("{name} ×{s}")
                },
                weights,
            });
        }
    }
    out
}

/// `n` seeded random combinations: each shape joins with probability 0.4 (jaw 0.5) at a weight
/// in [0.2, 1]; a left/right pair moves symmetrically half the time; at least two shapes each.
pub fn random_expressions(shapes: &Blendshapes, n: usize, seed: u64) -> Vec<Expression> {
    let names: Vec<&str> = shapes.names().collect();
    let partner = |i: usize| -> Option<usize> {
        let n = names[i];
        let other = if let Some(stem) = n.strip_suffix("_L") {
            format!("{stem}_R")
        } else if let Some(stem) = n.strip_suffix("_R") {
            format!("{stem}_L")
        } else {
            return None;
        };
        shapes.index_of(&other)
    };
    let mut g = SplitMix64::new(rng::hash(seed, PURPOSE_RANDOM, 0, 0));
    let mut out = Vec::with_capacity(n);
    while out.len() < n {
        let mut w = vec![0.0f32; names.len()];
        for (i, name) in names.iter().enumerate() {
            let p = if name.to_ascii_lowercase().contains("jaw") {
                0.5
            } else {
                0.4
            };
            if g.next_f64() < p {
                w[i] = (0.2 + 0.8 * g.next_f64()) as f32;
            }
        }
        for i in 0..names.len() {
            if let Some(j) = partner(i) {
                if i < j && (w[i] > 0.0 || w[j] > 0.0) && g.next_f64() < 0.5 {
                    let v = w[i].max(w[j]);
                    w[i] = v;
                    w[j] = v;
                }
            }
        }
        if w.iter().filter(|&&x| x > 0.0).count() < 2 {
            continue;
        }
        out.push(Expression {
            name: format!("random {}", out.len() + 1),
            weights: w,
        });
    }
    out
}

/// `count` frames of the simulator's own performance of the shipped shapes (the defaults of
/// `facebridge-sim natnet`: seed 1, every shape on its channel, seeded blinks), evenly spaced
/// over its loop: the kind of take the review pictures and issue 10's figures were made from,
/// where the jaw spends most of its time part-open.
pub fn performance_expressions(
    rig: &Rig,
    shapes: &Blendshapes,
    count: usize,
) -> Result<Vec<Expression>, ScoreError> {
    let perf = Performance::from_rig(
        rig,
        shapes.clone(),
        PerformanceConfig {
            rate_hz: TAKE_RATE_HZ,
            ..PerformanceConfig::default()
        },
    )
    .map_err(|e| ScoreError::Take(format!("simulator performance: {e}")))?;
    let frames = perf.loop_frames();
    Ok((0..count as u64)
        .map(|i| {
            let frame = i * frames / count.max(1) as u64;
            let mut weights = vec![0.0f32; shapes.len()];
            perf.weights_into(frame, &mut weights);
            Expression {
                name: format!("sim t={:.1} s", frame as f64 / TAKE_RATE_HZ),
                weights,
            }
        })
        .collect())
}

/// The standard takes (see module docs and `docs/quality.md`).
pub fn standard_takes(
    rig: &Rig,
    shapes: &Blendshapes,
    size: TakeSize,
) -> Result<Vec<Take>, ScoreError> {
    let small = size == TakeSize::Small;
    let mixes: Vec<Expression> = super::standard_expressions(shapes)
        .into_iter()
        .skip(shapes.len())
        .collect();
    let random = random_expressions(shapes, if small { 6 } else { 40 }, 1);
    let plain = |name: &str, kind, expressions| Take {
        name: name.to_string(),
        kind,
        performer: Performer::Rig,
        head_motion: false,
        noise_mm: 0.0,
        actor: ActorNeutral::Rig,
        seed: 1,
        expressions,
    };
    let strengths: &[f32] = if small { &[1.0] } else { &[1.0, 0.5] };
    let mut takes = vec![
        plain(
            "shipped shapes",
            TakeKind::Shapes,
            shape_expressions(shapes, strengths),
        ),
        plain("mixes", TakeKind::Mixes, mixes.clone()),
        plain("random combinations", TakeKind::Random, random.clone()),
        Take {
            head_motion: true,
            noise_mm: 0.2,
            ..plain(
                "random, head motion + 0.2 mm noise",
                TakeKind::HeadNoise,
                random,
            )
        },
    ];
    takes.push(Take {
        noise_mm: 0.2,
        ..plain(
            "simulator performance, 0.2 mm noise",
            TakeKind::Performance,
            performance_expressions(rig, shapes, if small { 8 } else { 120 })?,
        )
    });
    let seeds: &[u64] = if small { &[1] } else { &[1, 2, 3] };
    for &seed in seeds {
        let mut ex = if small {
            shape_expressions(shapes, &[1.0])
                .into_iter()
                .filter(|e| e.name.contains("jaw") || e.name.contains("Blink_L"))
                .collect()
        } else {
            shape_expressions(shapes, &[1.0])
        };
        if !small {
            ex.extend(mixes.iter().cloned());
        }
        ex.extend(random_expressions(
            shapes,
            if small { 4 } else { 16 },
            100 + seed,
        ));
        for actor in [ActorNeutral::Rig, ActorNeutral::Calibrated] {
            takes.push(Take {
                name: format!(
                    "warped performer warp:{seed}, {}",
                    match actor {
                        ActorNeutral::Rig => "rig as actor (no calibration)",
                        ActorNeutral::Calibrated => "calibrated from its neutral",
                    }
                ),
                kind: TakeKind::Warped,
                performer: Performer::Warp { seed },
                head_motion: true,
                noise_mm: 0.2,
                actor,
                seed: 10 + seed,
                expressions: ex.clone(),
            });
        }
    }
    Ok(takes)
}

/// One frame's result for one method.
#[derive(Debug, Clone, PartialEq)]
pub struct FrameScore {
    /// Error per mask vertex, metres.
    pub errors: Vec<f32>,
    /// Their mean.
    pub mean: f64,
    pub lips_lids: LipLidFrame,
}

/// A take's frames, doing nothing's scores, and S0 or why there is none.
type OpenTake = (TakeFrames, Vec<FrameScore>, Result<Vec<Vec3>, String>);

/// A take's frames as the score runs them ([`Scorer::frames`]).
#[derive(Debug, Clone)]
pub struct TakeFrames {
    /// The neutral frames before the expressions (0.5 s; none when the rig is the actor).
    pub neutral: Vec<NeutralFrame>,
    /// Per expression, the markers in the rig's feature-point order (metres, mocap space).
    pub markers: Vec<Vec<Vec3>>,
    /// Per expression, the true expression at the rig's mask vertices.
    pub truth_mask: Vec<Vec<Vec3>>,
}

/// One take scored with several methods.
#[derive(Debug, Clone)]
pub struct TakeScore {
    pub take: Take,
    /// Why the take was not scored (calibration unavailable or failed); then `methods` is empty.
    pub skipped: Option<String>,
    /// Do nothing (the neutral mesh), per frame.
    pub nothing: Vec<FrameScore>,
    /// Per method, per frame.
    pub methods: Vec<(Method, Vec<FrameScore>)>,
}

impl TakeScore {
    /// The frames of one method.
    pub fn frames(&self, m: &Method) -> Option<&[FrameScore]> {
        self.methods
            .iter()
            .find(|(x, _)| x == m)
            .map(|(_, f)| f.as_slice())
    }
}

/// The avatar and the cached set-up shared by every take.
pub struct Scorer<'a> {
    rig: &'a Rig,
    shapes: &'a Blendshapes,
    fp_vertices: Vec<u32>,
    t0: Vec<Vec3>,
    mask_neutral: Vec<Vec3>,
    regions: FaceRegions,
    lbs: HashMap<String, Lbs>,
}

impl<'a> Scorer<'a> {
    /// Set-up on an avatar rig and its blendshapes (deltas in metres on `rig.mesh`).
    pub fn new(rig: &'a Rig, shapes: &'a Blendshapes) -> Result<Scorer<'a>, ScoreError> {
        if shapes.vertex_count() != rig.mesh.vertex_count() {
            return Err(ScoreError::VertexCount {
                mesh: rig.mesh.vertex_count(),
                shapes: shapes.vertex_count(),
            });
        }
        let fp_vertices = rig.fp_vertices();
        Ok(Scorer {
            rig,
            shapes,
            t0: fp_vertices
                .iter()
                .map(|&v| rig.mesh.positions[v as usize])
                .collect(),
            fp_vertices,
            mask_neutral: rig
                .mask
                .iter()
                .map(|&v| rig.mesh.positions[v as usize])
                .collect(),
            regions: FaceRegions::find(&rig.mesh, &rig.mask, &rig.vertex_tags),
            lbs: HashMap::new(),
        })
    }

    /// The lip rims and lids found on the avatar.
    pub fn regions(&self) -> &FaceRegions {
        &self.regions
    }

    /// The LBS of the avatar clustered with `opts` (clustered once, cached): what
    /// [`Scorer::score_take`] deforms with.
    pub fn lbs(&mut self, opts: ClusterOptions) -> Result<&Lbs, ScoreError> {
        self.prepare(opts)?;
        Ok(&self.lbs[&format!("{opts:?}")])
    }

    /// Clusters the avatar for `opts` once (cached).
    fn prepare(&mut self, opts: ClusterOptions) -> Result<(), ScoreError> {
        let key = format!("{opts:?}");
        if !self.lbs.contains_key(&key) {
            let w = super::cluster_rig(
                &super::ScoreRig {
                    mesh: &self.rig.mesh,
                    shapes: self.shapes,
                    fp_vertices: &self.fp_vertices,
                    stable: &self.rig.stable,
                    mask: &self.rig.mask,
                    vertex_tags: &self.rig.vertex_tags,
                    fp_tags: &self.rig.fp_tags,
                },
                opts,
            )?;
            let lbs = Lbs::new(&self.rig.mesh.positions, &w).map_err(ScoreError::Lbs)?;
            self.lbs.insert(key, lbs);
        }
        Ok(())
    }

    /// The take's frames as the simulator would stream them: its performer's markers (head
    /// motion and noise as the take says) for the neutral and for each expression, and the
    /// truth on this rig.
    pub fn frames(&self, take: &Take) -> Result<TakeFrames, ScoreError> {
        let perf = Performance::from_rig(
            self.rig,
            self.shapes.clone(),
            PerformanceConfig {
                seed: take.seed,
                performer: take.performer,
                rate_hz: TAKE_RATE_HZ,
                head_motion: take.head_motion,
                ..PerformanceConfig::default()
            },
        )
        .map_err(|e| ScoreError::Take(format!("{}: {e}", take.name)))?;
        let sigma = f64::from(take.noise_mm) * 1e-3;
        let n = self.fp_vertices.len();
        let noisy = |frame: u64, weights: &[f32]| -> Result<Vec<Vec3>, ScoreError> {
            let mut out = vec![Vec3::ZERO; n];
            perf.markers_for(weights, &perf.head_pose(frame), &mut out)
                .map_err(|e| ScoreError::Take(format!("{}: {e}", take.name)))?;
            if sigma > 0.0 {
                for (m, p) in out.iter_mut().enumerate() {
                    let g = |axis: u64| {
                        let a = rng::hash(take.seed, PURPOSE_NOISE, frame, m as u64 * 8 + axis);
                        (rng::gaussian(a, rng::mix64(a)) * sigma) as f32
                    };
                    *p += Vec3::new(g(0), g(1), g(2));
                }
            }
            Ok(out)
        };
        let zeros = vec![0.0f32; self.shapes.len()];
        let n0 = match take.actor {
            ActorNeutral::Rig => 0,
            ActorNeutral::Calibrated => (NEUTRAL_S * TAKE_RATE_HZ).round() as u64,
        };
        let mut neutral = Vec::with_capacity(n0 as usize);
        for f in 0..n0 {
            neutral.push(NeutralFrame {
                time_s: f as f64 / TAKE_RATE_HZ,
                points: noisy(f, &zeros)?,
            });
        }
        let mut markers = Vec::with_capacity(take.expressions.len());
        let mut truth_mask = Vec::with_capacity(take.expressions.len());
        let mut blended = vec![Vec3::ZERO; self.rig.mesh.vertex_count()];
        for (i, e) in take.expressions.iter().enumerate() {
            self.shapes
                .blend_into(&e.weights, &self.rig.mesh.positions, &mut blended)
                .map_err(|error| ScoreError::Blend {
                    expression: i,
                    error,
                })?;
            truth_mask.push(self.rig.mask.iter().map(|&v| blended[v as usize]).collect());
            markers.push(noisy(
                n0 + FIRST_FRAME + FRAME_STRIDE * i as u64,
                &e.weights,
            )?);
        }
        Ok(TakeFrames {
            neutral,
            markers,
            truth_mask,
        })
    }

    fn frame_score(&self, truth: &[Vec3], deformed: &[Vec3]) -> FrameScore {
        let errors: Vec<f32> = deformed
            .iter()
            .zip(truth)
            .map(|(a, b)| a.as_dvec3().distance(b.as_dvec3()) as f32)
            .collect();
        let mean = errors.iter().map(|&e| f64::from(e)).sum::<f64>() / errors.len().max(1) as f64;
        FrameScore {
            errors,
            mean,
            lips_lids: LipLidFrame::measure(&self.regions, &self.mask_neutral, truth, deformed),
        }
    }

    /// A take's frames, doing nothing's scores, and the actor's neutral S0 — or why there is
    /// none (a calibrated take without `calibrate`, or whose calibration failed).
    fn open_take(
        &self,
        take: &Take,
        calibrate: Option<Calibrate<'_>>,
    ) -> Result<OpenTake, ScoreError> {
        let frames = self.frames(take)?;
        let nothing = frames
            .truth_mask
            .iter()
            .map(|t| self.frame_score(t, &self.mask_neutral))
            .collect();
        let s0 = match (take.actor, calibrate) {
            (ActorNeutral::Rig, _) => Ok(self.t0.clone()),
            (ActorNeutral::Calibrated, None) => Err("no calibration function given".to_string()),
            (ActorNeutral::Calibrated, Some(c)) => {
                c(&frames.neutral).map_err(|e| format!("calibration failed: {e}"))
            }
        };
        Ok((frames, nothing, s0))
    }

    /// Scores one take with every method. A calibrated take without `calibrate`, or whose
    /// calibration fails, is returned with [`TakeScore::skipped`] set.
    pub fn score_take(
        &mut self,
        take: &Take,
        methods: &[Method],
        calibrate: Option<Calibrate<'_>>,
    ) -> Result<TakeScore, ScoreError> {
        let (frames, nothing, s0) = self.open_take(take, calibrate)?;
        let mut score = TakeScore {
            take: take.clone(),
            skipped: None,
            nothing,
            methods: Vec::with_capacity(methods.len()),
        };
        let s0 = match s0 {
            Ok(s0) => s0,
            Err(why) => {
                score.skipped = Some(why);
                return Ok(score);
            }
        };
        for m in methods {
            self.prepare(m.cluster)?;
        }
        for m in methods {
            let lbs = &self.lbs[&format!("{:?}", m.cluster)];
            let per_frame = self.run_frames(&frames, &s0, m, lbs)?;
            score.methods.push((*m, per_frame));
        }
        Ok(score)
    }

    /// Scores one take with weights the caller built (experiments with weights no
    /// [`ClusterOptions`] describes): per entry, the RBF and stabilisation of `method` (its
    /// clustering is ignored) and the LBS of those weights. Returns doing nothing's frames and
    /// each entry's; a calibrated take whose calibration is unavailable or fails is an error.
    pub fn score_take_with(
        &mut self,
        take: &Take,
        methods: &[(Method, &Lbs)],
        calibrate: Option<Calibrate<'_>>,
    ) -> Result<(Vec<FrameScore>, Vec<Vec<FrameScore>>), ScoreError> {
        let (frames, nothing, s0) = self.open_take(take, calibrate)?;
        let s0 = s0.map_err(|why| ScoreError::Take(format!("{}: {why}", take.name)))?;
        let mut out = Vec::with_capacity(methods.len());
        for (m, lbs) in methods {
            out.push(self.run_frames(&frames, &s0, m, lbs)?);
        }
        Ok((nothing, out))
    }

    /// The live path over a take's frames with one method and LBS.
    fn run_frames(
        &self,
        frames: &TakeFrames,
        s0: &[Vec3],
        m: &Method,
        lbs: &Lbs,
    ) -> Result<Vec<FrameScore>, ScoreError> {
        let mut out = RetargetOutput::new(self.t0.len());
        let mut deformed = vec![Vec3::ZERO; self.rig.mask.len()];
        let mut r = Retargeter::with_options(
            s0,
            &self.t0,
            &self.rig.stable,
            m.stabilize.unwrap_or_default(),
            m.rbf,
        )
        .map_err(ScoreError::Retarget)?;
        let mut per_frame = Vec::with_capacity(frames.markers.len());
        for (mk, tm) in frames.markers.iter().zip(&frames.truth_mask) {
            r.solve_into(mk, &mut out)?;
            lbs.deform_mask_into(&out.displacements, &mut deformed)?;
            per_frame.push(self.frame_score(tm, &deformed));
        }
        Ok(per_frame)
    }
}

/// Aggregate of a set of (method frame, do-nothing frame, expression) triples.
#[derive(Debug, Clone, PartialEq)]
pub struct RowStats {
    pub frames: usize,
    /// Mean vertex error, metres.
    pub mean: f64,
    /// Pooled mean error / pooled do-nothing error.
    pub mean_ratio: f64,
    /// p95 of the vertex errors / p95 of the do-nothing errors.
    pub p95_ratio: f64,
    /// The expression with the largest per-frame ratio to doing nothing, and that ratio.
    pub worst: (String, f64),
    pub lips_lids: LipLidStats,
}

impl RowStats {
    /// Aggregates frames (`method`, `nothing` and `names` in the same order).
    pub fn of<'f>(
        items: impl IntoIterator<Item = (&'f FrameScore, &'f FrameScore, &'f str)>,
    ) -> RowStats {
        let mut errs: Vec<f32> = Vec::new();
        let mut nothing: Vec<f32> = Vec::new();
        let mut worst = (String::new(), f64::NAN);
        let mut ll = Vec::new();
        let mut frames = 0;
        for (m, z, name) in items {
            frames += 1;
            errs.extend_from_slice(&m.errors);
            nothing.extend_from_slice(&z.errors);
            let r = if z.mean > 0.0 { m.mean / z.mean } else { 0.0 };
            if worst.1.is_nan() || r > worst.1 {
                worst = (name.to_string(), r);
            }
            ll.push(m.lips_lids);
        }
        let sum = |v: &[f32]| v.iter().map(|&x| f64::from(x)).sum::<f64>();
        let (se, sn) = (sum(&errs), sum(&nothing));
        let mean = if errs.is_empty() {
            f64::NAN
        } else {
            se / errs.len() as f64
        };
        RowStats {
            frames,
            mean,
            mean_ratio: if sn > 0.0 { se / sn } else { f64::NAN },
            p95_ratio: p95(&mut errs) / p95(&mut nothing),
            worst,
            lips_lids: LipLidStats::of(&ll),
        }
    }
}

fn p95(v: &mut [f32]) -> f64 {
    if v.is_empty() {
        return f64::NAN;
    }
    let at = ((v.len() as f64 * 0.95).ceil() as usize).clamp(1, v.len()) - 1;
    let (_, x, _) = v.select_nth_unstable_by(at, f32::total_cmp);
    f64::from(*x)
}

/// The mean per-frame ratio to doing nothing of `m` over the frames `keep` selects: the
/// criterion the score chooses methods by (each expression counts once, whatever its size).
pub fn choice_criterion(score: &TakeScore, m: &Method, keep: impl Fn(usize) -> bool) -> f64 {
    let Some(frames) = score.frames(m) else {
        return f64::INFINITY;
    };
    let (mut sum, mut n) = (0.0, 0);
    for (i, (f, z)) in frames.iter().zip(&score.nothing).enumerate() {
        if keep(i) && z.mean > 0.0 {
            sum += f.mean / z.mean;
            n += 1;
        }
    }
    if n == 0 {
        f64::INFINITY
    } else {
        sum / n as f64
    }
}

/// The shape an expression of the shapes take is (its largest weight).
fn shape_of(e: &Expression) -> usize {
    e.weights
        .iter()
        .enumerate()
        .max_by(|a, b| a.1.total_cmp(b.1))
        .map_or(0, |(i, _)| i)
}

/// Leave-one-shape-out on a scored shapes take: per shape, the method chosen on the others.
pub fn leave_one_shape_out(score: &TakeScore, candidates: &[Method]) -> Vec<(usize, Method)> {
    let shapes: Vec<usize> = score.take.expressions.iter().map(shape_of).collect();
    let mut distinct = shapes.clone();
    distinct.sort_unstable();
    distinct.dedup();
    distinct
        .into_iter()
        .map(|s| {
            let best = candidates
                .iter()
                .min_by(|a, b| {
                    let ca = choice_criterion(score, a, |i| shapes[i] != s);
                    let cb = choice_criterion(score, b, |i| shapes[i] != s);
                    ca.total_cmp(&cb)
                })
                .copied()
                .unwrap_or_else(default_method);
            (s, best)
        })
        .collect()
}

/// Options of [`generalisation`].
#[derive(Debug, Clone)]
pub struct GeneralisationOptions {
    pub size: TakeSize,
    /// Methods the score chooses among (leave-one-shape-out and "chosen on all shapes").
    pub candidates: Vec<Method>,
    /// More methods to show on every take (beside the reference, the default and the chosen).
    pub extra: Vec<(String, Method)>,
}

impl GeneralisationOptions {
    /// The standard grid of [`standard_methods`] plus the reference as candidates (every row
    /// stabilised: a take may move the head), nothing extra.
    pub fn standard(size: TakeSize) -> GeneralisationOptions {
        let mut candidates: Vec<Method> = Vec::new();
        for m in standard_methods().into_iter().chain([reference_method()]) {
            let m = Method {
                stabilize: Some(m.stabilize.unwrap_or_default()),
                ..m
            };
            if !candidates.contains(&m) {
                candidates.push(m);
            }
        }
        GeneralisationOptions {
            size,
            candidates,
            extra: vec![
                (
                    "reference, per-point radius (session-4 reading)".into(),
                    reference_per_point(),
                ),
                (
                    "session-2 default (uniform ×2)".into(),
                    // As it ran then: without the shrinkage of small displacements.
                    Method {
                        cluster: ClusterOptions::UNIFORM_2,
                        rbf: RbfOptions::AFFINE,
                        ..default_method()
                    },
                ),
            ],
        }
    }
}

/// One row of the generalisation table.
#[derive(Debug, Clone, PartialEq)]
pub struct Row {
    pub take: String,
    pub kind: TakeKind,
    /// `reference`, `default`, `chosen on all shapes`, `chosen without the shape`, or an extra.
    pub setting: String,
    pub stats: RowStats,
    /// Mean error / the reference's mean error on the same frames.
    pub vs_reference: f64,
    /// The goals apply to this row (shapes left out; the calibrated warped performer).
    pub judged: bool,
}

impl Row {
    /// Mean ≤ 0.75× the reference's on the same frames.
    pub fn meets_mean_goal(&self) -> bool {
        self.vs_reference <= MEAN_GOAL
    }
    /// No jaw-open frame with glued lips.
    pub fn meets_lip_goal(&self) -> bool {
        self.stats.lips_lids.glued == 0
    }
    /// Blinks ≤ 0.8× of not moving.
    pub fn meets_blink_goal(&self) -> bool {
        self.stats.lips_lids.blink_ratio <= BLINK_GOAL
    }
    /// All three goals.
    pub fn meets_goals(&self) -> bool {
        self.meets_mean_goal() && self.meets_lip_goal() && self.meets_blink_goal()
    }
}

/// Goal: mean error at most this share of the reference's.
pub const MEAN_GOAL: f64 = 0.75;
/// Goal: eyelid error during blinks at most this share of not moving.
pub const BLINK_GOAL: f64 = 0.8;

/// The whole generalisation score.
#[derive(Debug, Clone)]
pub struct Generalisation {
    pub takes: Vec<TakeScore>,
    /// Leave-one-shape-out choices: (shape index, method).
    pub left_out: Vec<(usize, Method)>,
    /// The method chosen on all shipped shapes.
    pub chosen: Method,
    pub rows: Vec<Row>,
    pub shape_names: Vec<String>,
    pub mask_vertices: usize,
    /// Lip-rim and eyelid vertices found (upper rim, lower rim, lids, lip contact pairs).
    pub regions: (usize, usize, usize, usize),
}

/// Runs the standard takes: leave-one-shape-out on the shapes, then every other take with the
/// reference, the shipped default, the method chosen on all shapes and `opts.extra`.
pub fn generalisation(
    rig: &Rig,
    shapes: &Blendshapes,
    opts: &GeneralisationOptions,
    calibrate: Option<Calibrate<'_>>,
) -> Result<Generalisation, ScoreError> {
    let mut scorer = Scorer::new(rig, shapes)?;
    let takes = standard_takes(rig, shapes, opts.size)?;
    let reference = reference_method();
    let default = default_method();
    let mut candidates = opts.candidates.clone();
    for m in [reference, default] {
        if !candidates.contains(&m) {
            candidates.push(m);
        }
    }
    let mut scores = Vec::with_capacity(takes.len());
    let shapes_take = takes
        .iter()
        .find(|t| t.kind == TakeKind::Shapes)
        .ok_or_else(|| ScoreError::Take("no shapes take".into()))?;
    // The extra rows are scored on the shapes too, but never chosen.
    let mut scored = candidates.clone();
    for (_, m) in &opts.extra {
        if !scored.contains(m) {
            scored.push(*m);
        }
    }
    let shapes_score = scorer.score_take(shapes_take, &scored, calibrate)?;
    let left_out = leave_one_shape_out(&shapes_score, &candidates);
    let chosen = candidates
        .iter()
        .min_by(|a, b| {
            choice_criterion(&shapes_score, a, |_| true).total_cmp(&choice_criterion(
                &shapes_score,
                b,
                |_| true,
            ))
        })
        .copied()
        .unwrap_or(default);
    let mut shown: Vec<(String, Method)> = vec![
        ("reference".into(), reference),
        ("default".into(), default),
        ("chosen on all shapes".into(), chosen),
    ];
    shown.extend(opts.extra.iter().cloned());
    let shown_methods: Vec<Method> = shown.iter().map(|(_, m)| *m).collect();
    for t in &takes {
        if t.kind == TakeKind::Shapes {
            scores.push(shapes_score.clone());
        } else {
            scores.push(scorer.score_take(t, &shown_methods, calibrate)?);
        }
    }

    let mut rows = Vec::new();
    for s in &scores {
        if s.skipped.is_some() {
            continue;
        }
        let names: Vec<&str> = s.take.expressions.iter().map(|e| e.name.as_str()).collect();
        let stats_of = |m: &Method| -> Option<RowStats> {
            let f = s.frames(m)?;
            Some(RowStats::of(
                f.iter()
                    .zip(&s.nothing)
                    .zip(&names)
                    .map(|((a, b), n)| (a, b, *n)),
            ))
        };
        let Some(ref_stats) = stats_of(&reference) else {
            continue;
        };
        let judged_take =
            s.take.kind == TakeKind::Warped && s.take.actor == ActorNeutral::Calibrated;
        for (label, m) in &shown {
            if let Some(st) = stats_of(m) {
                rows.push(Row {
                    take: s.take.name.clone(),
                    kind: s.take.kind,
                    setting: label.clone(),
                    vs_reference: st.mean / ref_stats.mean,
                    judged: judged_take && label == "default",
                    stats: st,
                });
            }
        }
        if s.take.kind == TakeKind::Shapes {
            // Each shape's frames from the method chosen without it.
            let shape_idx: Vec<usize> = s.take.expressions.iter().map(shape_of).collect();
            let mut items = Vec::new();
            let mut ref_items = Vec::new();
            for (shape, m) in &left_out {
                let (Some(f), Some(rf)) = (s.frames(m), s.frames(&reference)) else {
                    continue;
                };
                for i in (0..names.len()).filter(|&i| shape_idx[i] == *shape) {
                    items.push((&f[i], &s.nothing[i], names[i]));
                    ref_items.push((&rf[i], &s.nothing[i], names[i]));
                }
            }
            let st = RowStats::of(items);
            let rs = RowStats::of(ref_items);
            rows.push(Row {
                take: s.take.name.clone(),
                kind: s.take.kind,
                setting: "chosen without the shape (left out)".into(),
                vs_reference: st.mean / rs.mean,
                judged: true,
                stats: st,
            });
        }
    }
    let regions = scorer.regions();
    Ok(Generalisation {
        regions: (
            regions.upper_rim.len(),
            regions.lower_rim.len(),
            regions.lids.len(),
            regions.contact.len(),
        ),
        takes: scores,
        left_out,
        chosen,
        rows,
        shape_names: shapes.names().map(str::to_string).collect(),
        mask_vertices: rig.mask.len(),
    })
}

/// A method as the tables name it.
pub fn method_label(m: &Method) -> String {
    format!(
        "{} · {} · {} · {}",
        m.cluster.variant.name(),
        m.falloff_label(),
        m.rbf_label(),
        m.stabilize_label()
    )
}

impl Generalisation {
    /// The row of a take and setting.
    pub fn row(&self, take_kind: TakeKind, setting: &str) -> impl Iterator<Item = &Row> {
        let setting = setting.to_string();
        self.rows
            .iter()
            .filter(move |r| r.kind == take_kind && r.setting == setting)
    }

    /// The judged rows (the goals).
    pub fn judged(&self) -> impl Iterator<Item = &Row> {
        self.rows.iter().filter(|r| r.judged)
    }

    /// Markdown: the generalisation table, the goals, the leave-one-shape-out choices.
    pub fn to_markdown(&self) -> String {
        let mut s = String::new();
        let mm = |m: f64| m * 1000.0;
        let pct = |x: f64| {
            if x.is_nan() {
                "—".to_string()
            } else {
                format!("{:.0} %", 100.0 * x)
            }
        };
        let num = |x: f64| {
            if x.is_nan() {
                "—".to_string()
            } else {
                format!("{x:.2}")
            }
        };
        let _ = writeln!(
            s,
            "{} mask vertices; lip contact line {} vertex pairs, inner rims {} upper + {} lower vertices (central half), {} eyelid vertices. \
Jaw-open: the truth's lips are > 5 mm apart all along the middle of the mouth (clearance); glued: the deformed lips still touch there (clearance < 2 mm); \
lip-gap err: |deformed − true opening| at jaw-open frames on the contact line (front) / on the inner rims; blink: truth lids move > 1 mm.\n",
            self.mask_vertices, self.regions.3, self.regions.0, self.regions.1, self.regions.2
        );
        let _ = writeln!(
            s,
            "| take | setting | frames | mean / nothing | p95 / nothing | mean / reference | worst expression | lip-gap err mm (front / rim) | glued | blink / nothing | goals |"
        );
        let _ = writeln!(s, "|---|---|---:|---:|---:|---:|---|---:|---:|---:|---|");
        for r in &self.rows {
            let ll = &r.stats.lips_lids;
            let goals = if r.judged {
                format!(
                    "{} mean, {} lips, {} blink",
                    tick(r.meets_mean_goal()),
                    tick(r.meets_lip_goal()),
                    tick(r.meets_blink_goal())
                )
            } else {
                String::new()
            };
            let _ = writeln!(
                s,
                "| {} | {} | {} | {:.3} | {:.3} | {:.2} | {} {:.2} | {} / {} | {}/{} ({}) | {} | {} |",
                r.take,
                r.setting,
                r.stats.frames,
                r.stats.mean_ratio,
                r.stats.p95_ratio,
                r.vs_reference,
                r.stats.worst.0,
                r.stats.worst.1,
                num(mm(ll.gap_error)),
                num(mm(ll.rim_error)),
                ll.glued,
                ll.jaw_open,
                pct(ll.glued_share()),
                num(ll.blink_ratio),
                goals
            );
        }
        for t in &self.takes {
            if let Some(why) = &t.skipped {
                let _ = writeln!(s, "\n*{}: not scored ({why}).*", t.take.name);
            }
        }
        let _ = writeln!(s, "\nSettings:\n");
        let _ = writeln!(s, "* reference: {}", method_label(&reference_method()));
        let _ = writeln!(s, "* default: {}", method_label(&default_method()));
        let _ = writeln!(s, "* chosen on all shapes: {}", method_label(&self.chosen));
        let _ = writeln!(
            s,
            "\nLeave-one-shape-out: the method chosen on the other shapes (lowest mean per-frame ratio to doing nothing), and the left-out shape's mean ratio with it, with the reference and with the default:\n"
        );
        let _ = writeln!(
            s,
            "| left-out shape | chosen without it | left out | reference | default |"
        );
        let _ = writeln!(s, "|---|---|---:|---:|---:|");
        if let Some(shapes) = self.takes.iter().find(|t| t.take.kind == TakeKind::Shapes) {
            let idx: Vec<usize> = shapes.take.expressions.iter().map(shape_of).collect();
            for (shape, m) in &self.left_out {
                let ratio = |m: &Method| {
                    let keep = |i: usize| idx[i] == *shape;
                    choice_criterion(shapes, m, keep)
                };
                let _ = writeln!(
                    s,
                    "| {} | {} | {:.3} | {:.3} | {:.3} |",
                    self.shape_names.get(*shape).map_or("?", |n| n.as_str()),
                    method_label(m),
                    ratio(m),
                    ratio(&reference_method()),
                    ratio(&default_method())
                );
            }
        }
        s
    }
}

fn tick(ok: bool) -> &'static str {
    if ok {
        "✓"
    } else {
        "✗"
    }
}

impl fmt::Display for TakeKind {
    fn fmt(&self, f: &mut fmt::Formatter<'_>) -> fmt::Result {
        f.write_str(match self {
            TakeKind::Shapes => "shapes",
            TakeKind::Mixes => "mixes",
            TakeKind::Random => "random",
            TakeKind::HeadNoise => "head + noise",
            TakeKind::Warped => "warped",
            TakeKind::Performance => "performance",
        })
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    fn frame(mean: f64) -> FrameScore {
        FrameScore {
            errors: vec![mean as f32; 4],
            mean,
            lips_lids: LipLidFrame::default(),
        }
    }

    /// Leave-one-shape-out must not see the shape it scores: method `a` is by far the best on
    /// shape 0 and slightly worse on the others, so shape 0 gets `b` (chosen on 1 and 2) and
    /// shapes 1 and 2 get `a` (its win on shape 0 outweighs its loss on the other one).
    #[test]
    fn the_left_out_shape_does_not_vote() {
        let a = default_method();
        let b = reference_method();
        let one_hot = |i: usize| Expression {
            name: format!("s{i}"),
            weights: (0..3).map(|j| if i == j { 1.0 } else { 0.0 }).collect(),
        };
        let take = Take {
            name: "t".into(),
            kind: TakeKind::Shapes,
            performer: Performer::Rig,
            head_motion: false,
            noise_mm: 0.0,
            actor: ActorNeutral::Rig,
            seed: 1,
            expressions: (0..3).map(one_hot).collect(),
        };
        let score = TakeScore {
            take,
            skipped: None,
            nothing: vec![frame(1.0), frame(1.0), frame(1.0)],
            methods: vec![
                (a, vec![frame(0.1), frame(0.55), frame(0.55)]),
                (b, vec![frame(0.9), frame(0.5), frame(0.5)]),
            ],
        };
        let choices = leave_one_shape_out(&score, &[a, b]);
        assert_eq!(choices, vec![(0, b), (1, a), (2, a)]);
        // On all shapes `a` wins.
        assert!(choice_criterion(&score, &a, |_| true) < choice_criterion(&score, &b, |_| true));
    }

    #[test]
    fn rows_pool_errors_and_name_the_worst_expression() {
        let (m, z) = ([frame(0.5), frame(0.25)], [frame(1.0), frame(1.0)]);
        let r = RowStats::of([(&m[0], &z[0], "x"), (&m[1], &z[1], "y")]);
        assert_eq!(r.frames, 2);
        assert!((r.mean_ratio - 0.375).abs() < 1e-9);
        assert!((r.p95_ratio - 0.5).abs() < 1e-9);
        assert_eq!(r.worst.0, "x");
    }

    #[test]
    fn random_expressions_are_seeded_mixes() {
        let neutral = vec![Vec3::ZERO; 2];
        let names = ["jawOpen", "smile_L", "smile_R", "pucker"];
        let ex: Vec<(String, Vec<Vec3>)> = names
            .iter()
            .map(|n| (n.to_string(), vec![Vec3::X; 2]))
            .collect();
        let shapes = Blendshapes::from_meshes(&neutral, &ex, 1.0).unwrap();
        let a = random_expressions(&shapes, 30, 5);
        assert_eq!(a, random_expressions(&shapes, 30, 5));
        assert_ne!(a, random_expressions(&shapes, 30, 6));
        for e in &a {
            assert!(e.weights.iter().filter(|&&w| w > 0.0).count() >= 2, "{e:?}");
            assert!(e
                .weights
                .iter()
                .all(|&w| w == 0.0 || (0.2..=1.0).contains(&w)));
        }
        // Some left/right pairs move together, some do not.
        let sym = a
            .iter()
            .filter(|e| e.weights[1] > 0.0 && e.weights[1] == e.weights[2]);
        let asym = a.iter().filter(|e| e.weights[1] != e.weights[2]);
        assert!(sym.count() > 0 && asym.count() > 0);
    }
}
