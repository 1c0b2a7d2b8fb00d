//! Ground-truth score of the retargeting method on a blendshape rig (ICT-FaceKit).
//!
//! A blendshape rig gives a known expression mesh for any blend weights, so the whole method can
//! be scored against the truth: sample the feature points from the blended mesh (what markers on
//! the actor's face would report), retarget the rig onto itself (identity: S0 = T0), deform the
//! neutral mesh by LBS, and compare every mask vertex with the true blended mesh. The reference is
//! doing nothing (the neutral mesh): a relative error of 1 means the deformation is as wrong as
//! not moving at all, 0 means perfect.
//!
//! The per-frame path is exactly the live one ([`Retargeter::solve_into`], including head
//! stabilisation on the rig's stable feature points, then [`Lbs::deform_mask_into`]); only the
//! set-up and the statistics allocate. `facebridge score` prints [`Report::to_markdown`], the
//! table in `docs/quality.md`.

pub mod gaps;
pub mod metrics;
pub mod smoothing;
pub mod takes;

use std::collections::HashMap;
use std::fmt;

use glam::Vec3;

use crate::deform::{
    cluster, ClusterError, ClusterInput, ClusterOptions, ClusterVariant, ClusterWeights, Falloff,
    Lbs, LbsError, RegionReach,
};
use crate::retarget::{
    Kernel, LengthMismatch, RbfOptions, RetargetError, RetargetOutput, Retargeter, StabilizeOptions,
};
use crate::rig::blendshapes::BlendError;
use crate::rig::{Blendshapes, Mesh, Rig, Tags};

/// The rig as the score needs it, plain (no file format). Everything in metres.
#[derive(Debug, Clone, Copy)]
pub struct ScoreRig<'a> {
    /// The neutral mesh.
    pub mesh: &'a Mesh,
    /// Expression blendshapes over `mesh` with deltas in metres.
    pub shapes: &'a Blendshapes,
    /// The vertex each feature point sits on.
    pub fp_vertices: &'a [u32],
    /// Feature points used for head stabilisation.
    pub stable: &'a [usize],
    /// Face mask (strictly increasing vertex ids).
    pub mask: &'a [u32],
    /// Region tags per vertex (empty = none).
    pub vertex_tags: &'a [Tags],
    /// Region tags per feature point (empty = none).
    pub fp_tags: &'a [Tags],
}

/// Scores a loaded rig (its mesh, feature points, stable points, mask and tags) against
/// blendshapes whose deltas are in metres in the rig's axes.
pub fn score_rig(
    rig: &Rig,
    shapes: &Blendshapes,
    expressions: &[Expression],
    methods: &[Method],
) -> Result<Report, ScoreError> {
    let fp_vertices = rig.fp_vertices();
    score(
        &ScoreRig {
            mesh: &rig.mesh,
            shapes,
            fp_vertices: &fp_vertices,
            stable: &rig.stable,
            mask: &rig.mask,
            vertex_tags: &rig.vertex_tags,
            fp_tags: &rig.fp_tags,
        },
        expressions,
        methods,
    )
}

/// One scored expression: blend weights over the rig's shapes.
#[derive(Debug, Clone, PartialEq)]
pub struct Expression {
    pub name: String,
    pub weights: Vec<f32>,
}

/// The standard expression set: every shape alone at full strength, then a few mixes of the
/// shapes that exist (by ICT-FaceKit / ARKit name; a mix is skipped when a shape is missing).
pub fn standard_expressions(shapes: &Blendshapes) -> Vec<Expression> {
    let mut out: Vec<Expression> = shapes
        .names()
        .enumerate()
        .map(|(i, name)| {
            let mut weights = vec![0.0; shapes.len()];
            weights[i] = 1.0;
            Expression {
                name: name.to_string(),
                weights,
            }
        })
        .collect();
    let mixes: [(&str, &[(&str, f32)]); 4] = [
        ("blink_both", &[("eyeBlink_L", 1.0), ("eyeBlink_R", 1.0)]),
        (
            "smile_open",
            &[
                ("mouthSmile_L", 0.8),
                ("mouthSmile_R", 0.8),
                ("jawOpen", 0.5),
            ],
        ),
        (
            "surprise",
            &[
                ("browInnerUp_L", 1.0),
                ("browInnerUp_R", 1.0),
                ("jawOpen", 0.7),
            ],
        ),
        (
            "frown_pucker",
            &[
                ("browDown_L", 0.7),
                ("browDown_R", 0.7),
                ("mouthPucker", 0.8),
            ],
        ),
    ];
    'mix: for (name, parts) in mixes {
        let mut weights = vec![0.0; shapes.len()];
        for (shape, w) in parts {
            match shapes.index_of(shape) {
                Some(i) => weights[i] = *w,
                None => continue 'mix,
            }
        }
        out.push(Expression {
            name: name.to_string(),
            weights,
        });
    }
    out
}

/// One configuration of the method.
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct Method {
    pub cluster: ClusterOptions,
    pub rbf: RbfOptions,
    /// Run head stabilisation on the rig's stable points with this fit (`None`: off). The
    /// blendshape truth has no head motion, so this can only add error — it measures how well
    /// the fit tells expression motion of the stable points from head motion.
    pub stabilize: Option<StabilizeOptions>,
}

impl Method {
    /// The static grid's "affine" column: on / off, and the shrinkage when on.
    pub fn affine_column(&self) -> String {
        let on = if self.rbf.affine { "on" } else { "off" };
        if self.rbf.shrink > 0.0 {
            format!("{on}, shrink {:.1} mm", self.rbf.shrink * 1e3)
        } else {
            on.to_string()
        }
    }

    /// Short label of the RBF: its form, and the displacements' shrinkage when on.
    pub fn rbf_label(&self) -> String {
        let form = if self.rbf.affine {
            "affine"
        } else {
            "paper RBF"
        };
        if self.rbf.shrink > 0.0 {
            format!("{form}, shrink {:.1} mm", self.rbf.shrink * 1e3)
        } else {
            form.to_string()
        }
    }

    /// Short label of the falloff, as in the tables.
    pub fn falloff_label(&self) -> String {
        match self.cluster.falloff {
            Falloff::Partition => "partition (Σw=1)".to_string(),
            Falloff::Compact { radius_scale } => {
                let mut s = format!("compact ×{radius_scale}");
                let r = self.cluster.reach;
                if r != RegionReach::UNIFORM {
                    s += &format!(", lips ×{}, chin ×{}", r.lips, r.chin);
                }
                if self.cluster.shepard_power != 2.0 {
                    s += &format!(", 1/d^{}", self.cluster.shepard_power);
                }
                if self.cluster.smoothing > 0.0 {
                    s += &format!(", smoothed {:.0} mm", self.cluster.smoothing * 1e3);
                }
                if self.cluster.first_order > 0.0 {
                    s += &format!(", first order ×{}", self.cluster.first_order);
                }
                if self.cluster.stable_share < 1.0 {
                    s += &format!(", stable points ×{}", self.cluster.stable_share);
                }
                s
            }
            Falloff::Normalised { radius_scale } => {
                format!("quadratic Σw=1 ×{radius_scale} of the point's spacing")
            }
            Falloff::NormalisedMean { radius_scale } => {
                format!("quadratic Σw=1 ×{radius_scale} of the mean spacing")
            }
            Falloff::Relative { radius_scale } => {
                format!("quadratic Σw=1 ×{radius_scale} of the vertex's nearest")
            }
        }
    }

    /// Short label of the stabilisation, as in the tables.
    pub fn stabilize_label(&self) -> String {
        match &self.stabilize {
            None => "no".to_string(),
            Some(s) => s.label(),
        }
    }
}

/// The shipped default: [`ClusterOptions::default`] and [`RbfOptions::default`], as the live
/// bridge runs it (with head stabilisation).
pub fn default_method() -> Method {
    Method {
        cluster: ClusterOptions::default(),
        rbf: RbfOptions::default(),
        stabilize: Some(StabilizeOptions::default()),
    }
}

/// The head-stabilisation candidates of the standard table (on the default clustering and RBF):
/// plain least squares, reweighting from the least-squares start, and the triple search.
pub fn stabilize_candidates() -> Vec<StabilizeOptions> {
    let irls = |kernel, cutoff_mm: f64, iterations, triples| StabilizeOptions {
        triples,
        kernel,
        cutoff: cutoff_mm * 1e-3,
        iterations,
    };
    vec![
        StabilizeOptions::LEAST_SQUARES,
        irls(Kernel::Huber, 0.1, 10, false),
        irls(Kernel::Huber, 0.25, 10, false),
        irls(Kernel::Tukey, 0.5, 4, false),
        irls(Kernel::Tukey, 1.0, 4, false),
        irls(Kernel::Huber, 0.1, 10, true),
        irls(Kernel::Tukey, 0.5, 4, true),
    ]
}

/// The standard grid: every clustering variant × {partition, compact ×1, ×1.5, ×2} falloff ×
/// affine off / on, k = 4, without stabilisation; then the default clustering and RBF with each
/// of [`stabilize_candidates`], and last the shipped default (if not among them).
pub fn standard_methods() -> Vec<Method> {
    let mut out = Vec::new();
    for variant in ClusterVariant::ALL {
        for falloff in [
            Falloff::Partition,
            Falloff::Compact { radius_scale: 1.0 },
            Falloff::Compact { radius_scale: 1.5 },
            Falloff::Compact { radius_scale: 2.0 },
        ] {
            for rbf in [RbfOptions::PAPER, RbfOptions::AFFINE] {
                out.push(Method {
                    cluster: ClusterOptions {
                        variant,
                        k: 4,
                        falloff,
                        reach: RegionReach::UNIFORM,
                        shepard_power: 2.0,
                        smoothing: 0.0,
                        first_order: 0.0,
                        stable_share: 1.0,
                    },
                    rbf,
                    stabilize: None,
                });
            }
        }
    }
    for s in stabilize_candidates() {
        out.push(Method {
            stabilize: Some(s),
            ..default_method()
        });
    }
    // The default before per-region reach, as the live bridge ran it.
    let uniform = Method {
        cluster: ClusterOptions::UNIFORM_2,
        ..default_method()
    };
    if !out.contains(&uniform) {
        out.push(uniform);
    }
    if !out.contains(&default_method()) {
        out.push(default_method());
    }
    out
}

/// Error statistics over (expression, mask vertex) pairs, in metres.
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct Stats {
    pub mean: f64,
    pub p95: f64,
    pub max: f64,
}

impl Stats {
    pub(crate) fn of(errors: &mut [f64]) -> Stats {
        if errors.is_empty() {
            return Stats {
                mean: 0.0,
                p95: 0.0,
                max: 0.0,
            };
        }
        let mean = errors.iter().sum::<f64>() / errors.len() as f64;
        errors.sort_by(f64::total_cmp);
        let at = ((errors.len() as f64 * 0.95).ceil() as usize).clamp(1, errors.len()) - 1;
        Stats {
            mean,
            p95: errors[at],
            max: errors[errors.len() - 1],
        }
    }
}

/// The score of one method.
#[derive(Debug, Clone, PartialEq)]
pub struct MethodScore {
    pub method: Method,
    /// Vertex error over the mask, all expressions pooled.
    pub vertex: Stats,
    /// Feature-point error `‖F(s) − s_true‖` (identity retarget: the RBF's own error).
    pub feature_points: Stats,
    /// Mean vertex error per expression, in the order of [`Report::expressions`].
    pub per_expression_mean: Vec<f64>,
}

/// The whole score: the do-nothing baseline and every method.
#[derive(Debug, Clone, PartialEq)]
pub struct Report {
    pub expressions: Vec<String>,
    pub mask_vertices: usize,
    pub feature_points: usize,
    /// Error of the neutral mesh against the truth.
    pub do_nothing: Stats,
    pub do_nothing_per_expression: Vec<f64>,
    /// Largest feature-point displacement at the neutral pose, per RBF form (affine off, on):
    /// the identity retarget must give 0.
    pub neutral_displacement: [f64; 2],
    pub methods: Vec<MethodScore>,
}

impl Report {
    /// The best method by mean vertex error.
    pub fn best(&self) -> Option<&MethodScore> {
        self.methods
            .iter()
            .min_by(|a, b| a.vertex.mean.total_cmp(&b.vertex.mean))
    }

    /// The score of one method, if it was measured.
    pub fn find(&self, method: &Method) -> Option<&MethodScore> {
        self.methods.iter().find(|m| m.method == *method)
    }

    /// Markdown tables (mm, and relative to doing nothing).
    pub fn to_markdown(&self) -> String {
        use fmt::Write;
        let mm = |m: f64| m * 1000.0;
        let mut s = String::new();
        let _ = writeln!(
            s,
            "{} expressions, {} mask vertices, {} feature points; identity retarget (rig onto itself); k = 4.\n",
            self.expressions.len(),
            self.mask_vertices,
            self.feature_points
        );
        let _ = writeln!(
            s,
            "Do nothing (neutral mesh): mean {:.3} mm, p95 {:.3} mm, max {:.3} mm.  ",
            mm(self.do_nothing.mean),
            mm(self.do_nothing.p95),
            mm(self.do_nothing.max)
        );
        let _ = writeln!(
            s,
            "Largest feature-point displacement at the neutral pose: {:.2e} mm (paper form), {:.2e} mm (affine).\n",
            mm(self.neutral_displacement[0]),
            mm(self.neutral_displacement[1])
        );
        let _ = writeln!(
            s,
            "| clustering | falloff | affine | stabilise | mean mm | p95 mm | mean / nothing | p95 / nothing | fp mean mm | fp max mm |"
        );
        let _ = writeln!(s, "|---|---|---|---|---:|---:|---:|---:|---:|---:|");
        let rel = |a: f64, b: f64| if b > 0.0 { a / b } else { f64::NAN };
        for m in &self.methods {
            let _ = writeln!(
                s,
                "| {} | {} | {} | {} | {:.3} | {:.3} | {:.3} | {:.3} | {:.3} | {:.3} |",
                m.method.cluster.variant.name(),
                m.method.falloff_label(),
                m.method.affine_column(),
                m.method.stabilize_label(),
                mm(m.vertex.mean),
                mm(m.vertex.p95),
                rel(m.vertex.mean, self.do_nothing.mean),
                rel(m.vertex.p95, self.do_nothing.p95),
                mm(m.feature_points.mean),
                mm(m.feature_points.max),
            );
        }
        let _ = writeln!(
            s,
            "\nMean vertex error per expression relative to doing nothing (> 1: worse than not moving):\n"
        );
        let _ = write!(s, "| clustering | falloff | affine | stabilise |");
        for e in &self.expressions {
            let _ = write!(s, " {e} |");
        }
        let _ = writeln!(s);
        let _ = write!(s, "|---|---|---|---|");
        for _ in &self.expressions {
            let _ = write!(s, "---:|");
        }
        let _ = writeln!(s);
        let _ = write!(s, "| do nothing (mm) | | | |");
        for v in &self.do_nothing_per_expression {
            let _ = write!(s, " {:.2} |", mm(*v));
        }
        let _ = writeln!(s);
        for m in &self.methods {
            let _ = write!(
                s,
                "| {} | {} | {} | {} |",
                m.method.cluster.variant.name(),
                m.method.falloff_label(),
                m.method.affine_column(),
                m.method.stabilize_label()
            );
            for (v, b) in m
                .per_expression_mean
                .iter()
                .zip(&self.do_nothing_per_expression)
            {
                let _ = write!(s, " {:.2} |", rel(*v, *b));
            }
            let _ = writeln!(s);
        }
        s
    }
}

/// Why the score could not be computed.
#[derive(Debug, Clone, PartialEq)]
pub enum ScoreError {
    /// The blendshapes are for a mesh with another vertex count.
    VertexCount {
        mesh: usize,
        shapes: usize,
    },
    /// An expression's weights do not match the shapes.
    Blend {
        expression: usize,
        error: BlendError,
    },
    Cluster(ClusterError),
    Retarget(RetargetError),
    Lbs(LbsError),
    Buffer(LengthMismatch),
    /// A take could not be generated (names the take).
    Take(String),
}

impl fmt::Display for ScoreError {
    fn fmt(&self, f: &mut fmt::Formatter<'_>) -> fmt::Result {
        match self {
            ScoreError::VertexCount { mesh, shapes } => write!(
                f,
                "blendshapes are for {shapes} vertices but the rig mesh has {mesh}"
            ),
            ScoreError::Blend { expression, error } => {
                write!(f, "expression {expression}: {error}")
            }
            ScoreError::Cluster(e) => write!(f, "clustering: {e}"),
            ScoreError::Retarget(e) => write!(f, "retargeting set-up: {e}"),
            ScoreError::Lbs(e) => write!(f, "LBS set-up: {e}"),
            ScoreError::Buffer(e) => e.fmt(f),
            ScoreError::Take(e) => write!(f, "take {e}"),
        }
    }
}

impl std::error::Error for ScoreError {}

impl From<LengthMismatch> for ScoreError {
    fn from(e: LengthMismatch) -> Self {
        ScoreError::Buffer(e)
    }
}

/// Clusters the rig with `opts` (shared by the score and its tests).
pub fn cluster_rig(rig: &ScoreRig<'_>, opts: ClusterOptions) -> Result<ClusterWeights, ScoreError> {
    cluster(
        ClusterInput {
            mesh: rig.mesh,
            fp_vertices: rig.fp_vertices,
            mask: rig.mask,
            vertex_tags: rig.vertex_tags,
            fp_tags: rig.fp_tags,
            stable: rig.stable,
        },
        opts,
    )
    .map_err(ScoreError::Cluster)
}

/// Scores every method on every expression (see module docs).
pub fn score(
    rig: &ScoreRig<'_>,
    expressions: &[Expression],
    methods: &[Method],
) -> Result<Report, ScoreError> {
    let nv = rig.mesh.positions.len();
    if rig.shapes.vertex_count() != nv {
        return Err(ScoreError::VertexCount {
            mesh: nv,
            shapes: rig.shapes.vertex_count(),
        });
    }
    let neutral = &rig.mesh.positions;
    let nfp = rig.fp_vertices.len();
    // The truth per expression: mask positions and feature points.
    let mut truth_mask: Vec<Vec<Vec3>> = Vec::with_capacity(expressions.len());
    let mut truth_fp: Vec<Vec<Vec3>> = Vec::with_capacity(expressions.len());
    let mut blended = vec![Vec3::ZERO; nv];
    for (i, e) in expressions.iter().enumerate() {
        rig.shapes
            .blend_into(&e.weights, neutral, &mut blended)
            .map_err(|error| ScoreError::Blend {
                expression: i,
                error,
            })?;
        truth_mask.push(rig.mask.iter().map(|&v| blended[v as usize]).collect());
        truth_fp.push(
            rig.fp_vertices
                .iter()
                .map(|&v| blended.get(v as usize).copied().unwrap_or(Vec3::NAN))
                .collect(),
        );
    }
    let s0: Vec<Vec3> = rig
        .fp_vertices
        .iter()
        .map(|&v| neutral.get(v as usize).copied().unwrap_or(Vec3::NAN))
        .collect();
    let mask_neutral: Vec<Vec3> = rig.mask.iter().map(|&v| neutral[v as usize]).collect();

    // Do nothing.
    let mut errs = Vec::with_capacity(expressions.len() * rig.mask.len());
    let mut do_nothing_per_expression = Vec::with_capacity(expressions.len());
    for t in &truth_mask {
        let before = errs.len();
        errs.extend(
            t.iter()
                .zip(&mask_neutral)
                .map(|(a, b)| a.as_dvec3().distance(b.as_dvec3())),
        );
        do_nothing_per_expression.push(mean(&errs[before..]));
    }
    let do_nothing = Stats::of(&mut errs);

    // Identity at neutral, both RBF forms.
    let mut neutral_displacement = [0.0; 2];
    let mut out = RetargetOutput::new(nfp);
    for (slot, opts) in [RbfOptions::PAPER, RbfOptions::AFFINE]
        .into_iter()
        .enumerate()
    {
        let mut r = Retargeter::new(&s0, &s0, rig.stable, opts).map_err(ScoreError::Retarget)?;
        r.solve_into(&s0, &mut out)?;
        neutral_displacement[slot] = out
            .displacements
            .iter()
            .map(|d| d.as_dvec3().length())
            .fold(0.0, f64::max);
    }

    let mut lbs_cache: HashMap<String, Lbs> = HashMap::new();
    let mut deformed = vec![Vec3::ZERO; rig.mask.len()];
    let mut scores = Vec::with_capacity(methods.len());
    for m in methods {
        let key = format!("{:?}", m.cluster);
        if !lbs_cache.contains_key(&key) {
            let w = cluster_rig(rig, m.cluster)?;
            let lbs = Lbs::new(neutral, &w).map_err(ScoreError::Lbs)?;
            lbs_cache.insert(key.clone(), lbs);
        }
        let lbs = &lbs_cache[&key];
        let mut r =
            Retargeter::with_options(&s0, &s0, rig.stable, m.stabilize.unwrap_or_default(), m.rbf)
                .map_err(ScoreError::Retarget)?;
        let mut verrs = Vec::with_capacity(expressions.len() * rig.mask.len());
        let mut ferrs = Vec::with_capacity(expressions.len() * nfp);
        let mut per_expression_mean = Vec::with_capacity(expressions.len());
        for (tm, tf) in truth_mask.iter().zip(&truth_fp) {
            if m.stabilize.is_some() {
                r.solve_into(tf, &mut out)?;
            } else {
                r.rbf().map_into(tf, &mut out.avatar_points)?;
                r.rbf()
                    .displacements_into(tf, r.avatar_neutral(), &mut out.displacements)?;
            }
            ferrs.extend(
                out.avatar_points
                    .iter()
                    .zip(tf)
                    .map(|(a, b)| a.as_dvec3().distance(b.as_dvec3())),
            );
            lbs.deform_mask_into(&out.displacements, &mut deformed)?;
            let before = verrs.len();
            verrs.extend(
                deformed
                    .iter()
                    .zip(tm)
                    .map(|(a, b)| a.as_dvec3().distance(b.as_dvec3())),
            );
            per_expression_mean.push(mean(&verrs[before..]));
        }
        scores.push(MethodScore {
            method: *m,
            vertex: Stats::of(&mut verrs),
            feature_points: Stats::of(&mut ferrs),
            per_expression_mean,
        });
    }
    Ok(Report {
        expressions: expressions.iter().map(|e| e.name.clone()).collect(),
        mask_vertices: rig.mask.len(),
        feature_points: nfp,
        do_nothing,
        do_nothing_per_expression,
        neutral_displacement,
        methods: scores,
    })
}

fn mean(v: &[f64]) -> f64 {
    if v.is_empty() {
        0.0
    } else {
        v.iter().sum::<f64>() / v.len() as f64
    }
}
