//! Head stabilisation: remove the rigid head motion before retargeting.
//!
//! The RBF maps *expression* space, so the rigid motion of the actor's head must be taken out
//! first, and reported separately so the renderer can move the avatar's head. Each frame the
//! stable feature points (forehead, temples, nose bridge) are fitted to their neutral positions
//! by a rigid transform. The building block is the weighted least-squares fit (Kabsch 1976,
//! Umeyama 1991 without scale):
//!
//! ```text
//! p̄ = Σ w_i p_i / Σ w_i,  q̄ likewise,  H = Σ w_i (q_i − q̄)(p_i − p̄)ᵀ = U S Vᵀ,
//! R = V diag(1, 1, sign det(V Uᵀ)) Uᵀ,   t = p̄ − R q̄
//! ```
//!
//! with `q` the neutral and `p` the current stable points; the sign fix keeps `R` a proper
//! rotation (never a reflection). Every point is then brought back to the neutral head frame by
//! `x' = Rᵀ (x − t)`. The pose `(R, t)` maps neutral to current: `p ≈ R q + t`.
//!
//! # Why a robust fit
//! No facial point is rigid: on ICT-FaceKit a brow-down shape moves the forehead marker on its side
//! by 1.6 mm and the temple by 1.0 mm, an inner-brow raise moves the nose bridge by 0.85 mm. The
//! plain least-squares fit over all stable points reads those as head motion and moves the whole
//! face by up to ~1 mm — more than the brow shape itself moves the face on average (0.28 mm), so
//! the brow shapes scored worse than doing nothing (docs/quality.md). Expressions move only *some*
//! stable points at a time, so the default ([`StabilizeOptions::default`]) is a robust fit:
//!
//! 1. **Best triple (MSAC, Torr & Zisserman 2000).** Every triple of finite, well-spread stable
//!    points is fitted exactly; the one whose pose explains the others best — cost
//!    `Σ min(r_i², c²)` over all stable points, `r_i = ‖R q_i + t − p_i‖` — is the start. A
//!    triple of points the expression left alone fits the rigid motion exactly and wins.
//! 2. **Iteratively reweighted Kabsch** (Tukey biweight `w = (1 − (r/c)²)²` for `r < c`, else 0;
//!    or Huber `w = min(1, c/r)`) for up to a fixed number of iterations (stopping early once a
//!    step moves no fitted stable point by more than 1 nm), so every point the expression left
//!    alone (within `c`) counts and the moved ones drop out.
//!
//! A rigid motion alone (stable points unmoved relative to each other) gives every point residual
//! 0, so it is removed exactly, as by the plain fit. The cut-off `c` is in metres: it must exceed
//! marker noise (~0.1 mm for optical mocap) and stay below the expression motion of stable points
//! (~1 mm). The value shipped was chosen by `facebridge score` (docs/quality.md).
//!
//! Occluded stable points (non-finite) are left out of the fit. With fewer than three finite,
//! non-collinear stable points the rotation is undetermined: the frame reports
//! [`PoseStatus::Held`] and the last good pose is used.
//!
//! # Real-time contract
//! [`Stabilizer::stabilize_into`] allocates nothing: the stable points are copied into fixed-size
//! stack arrays (at most [`MAX_STABLE`]) and the sums run in f64. Each weighted fit is closed-form
//! (Horn's quaternion, its eigenvalue by Newton on the characteristic polynomial as in Theobald's
//! QCP; see `kabsch`), not an iterative SVD, so one fit costs a few hundred flops on the stack.
//! The triple search costs `C(n, 3)` fits (20 for the six stable points of the shipped rigs).

use glam::{DMat3, DQuat, DVec3, Quat, Vec3};
use nalgebra::Matrix3;

use super::LengthMismatch;

/// The rigid head pose: `current = rotation * neutral + translation`.
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct HeadPose {
    pub rotation: Quat,
    pub translation: Vec3,
}

impl HeadPose {
    pub const IDENTITY: HeadPose = HeadPose {
        rotation: Quat::IDENTITY,
        translation: Vec3::ZERO,
    };

    /// Applies the pose to a neutral-frame point.
    pub fn apply(&self, p: Vec3) -> Vec3 {
        self.rotation * p + self.translation
    }
}

impl Default for HeadPose {
    fn default() -> Self {
        HeadPose::IDENTITY
    }
}

/// What the stabiliser could do with one frame.
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
pub enum PoseStatus {
    /// A pose was fitted from `used` finite stable points.
    Fitted { used: usize },
    /// Too few (or collinear) finite stable points: the last pose was kept.
    Held { finite: usize },
}

/// Why a stabiliser could not be set up.
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
pub enum StabilizeError {
    /// Fewer than three stable points.
    TooFewStable { got: usize },
    /// More stable points than the per-frame arrays hold.
    TooManyStable { got: usize, max: usize },
    /// The robust cut-off is not a finite positive distance.
    BadCutoff,
    /// A stable index is out of range of the feature points.
    IndexOutOfRange { index: usize, len: usize },
    /// A stable index appears twice.
    DuplicateIndex { index: usize },
    /// A neutral stable point is not finite.
    NonFinite { index: usize },
    /// The neutral stable points are collinear, so no rotation can be fitted from them.
    Collinear,
}

impl std::fmt::Display for StabilizeError {
    fn fmt(&self, f: &mut std::fmt::Formatter<'_>) -> std::fmt::Result {
        match *self {
            StabilizeError::TooFewStable { got } => {
                write!(f, "head stabilisation needs at least 3 stable feature points, got {got}")
            }
            StabilizeError::TooManyStable { got, max } => write!(
                f,
                "head stabilisation takes at most {max} stable feature points, got {got}"
            ),
            StabilizeError::BadCutoff => write!(
                f,
                "head stabilisation cut-off must be a finite distance > 0 (metres)"
            ),
            StabilizeError::IndexOutOfRange { index, len } => write!(
                f,
                "stable feature point index {index} is out of range (there are {len} feature points)"
            ),
            StabilizeError::DuplicateIndex { index } => {
                write!(f, "stable feature point index {index} is listed twice")
            }
            StabilizeError::NonFinite { index } => {
                write!(f, "neutral stable feature point {index} is not finite")
            }
            StabilizeError::Collinear => {
                write!(f, "the neutral stable feature points are collinear")
            }
        }
    }
}

impl std::error::Error for StabilizeError {}

/// Relative size of the second singular value below which the stable points count as collinear.
const COLLINEAR: f64 = 1e-9;

/// Relative size of the second singular value below which a triple is too thin to start from:
/// its rotation about the long axis would amplify marker noise (~ thickness 10 % of the length).
const THIN_TRIPLE: f64 = 1e-2;

/// Reweighting stops early once an iteration moves no fitted stable point by more than this
/// (metres). 1 nm: stabilised points are f32 near 0.1 m (ulp ≈ 7 nm) and the IRLS steps shrink
/// geometrically, so what is left of the remaining iterations is below output rounding.
const CONVERGED: f64 = 1e-9;

/// Most stable points a [`Stabilizer`] takes (the per-frame arrays are fixed-size).
pub const MAX_STABLE: usize = 16;

/// How residuals weigh in the reweighted fit.
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
pub enum Kernel {
    /// Every point counts fully: the plain Kabsch fit (no reweighting).
    LeastSquares,
    /// Huber: `w = min(1, c / r)`. Moved points keep a little influence.
    Huber,
    /// Tukey biweight: `w = (1 − (r/c)²)²` for `r < c`, else 0. Moved points drop out.
    Tukey,
}

impl Kernel {
    fn weight(self, r: f64, c: f64) -> f64 {
        match self {
            Kernel::LeastSquares => 1.0,
            Kernel::Huber => {
                if r <= c {
                    1.0
                } else {
                    c / r
                }
            }
            Kernel::Tukey => {
                if r < c {
                    let u = r / c;
                    let v = 1.0 - u * u;
                    v * v
                } else {
                    0.0
                }
            }
        }
    }
}

/// How the head pose is fitted (see module docs).
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct StabilizeOptions {
    /// Start from the best exact fit of any three stable points (MSAC) instead of the
    /// least-squares fit of all of them.
    pub triples: bool,
    /// Reweighting kernel applied after the start.
    pub kernel: Kernel,
    /// Residual scale `c` in metres (MSAC truncation and kernel cut-off).
    pub cutoff: f64,
    /// Reweighting iterations (0 = the start alone).
    pub iterations: u32,
}

impl StabilizeOptions {
    /// The plain least-squares (Kabsch) fit over all stable points.
    pub const LEAST_SQUARES: StabilizeOptions = StabilizeOptions {
        triples: false,
        kernel: Kernel::LeastSquares,
        cutoff: 1.0,
        iterations: 0,
    };

    /// The shipped robust fit: Huber reweighting with `c` = 0.1 mm (about optical marker noise),
    /// 10 iterations from the least-squares start (chosen by docs/quality.md). With `c` that
    /// small the cost is close to the sum of distances (L1), which is convex, so the iteration
    /// cannot be caught in a wrong local minimum the way Tukey or the triple search can.
    pub const ROBUST: StabilizeOptions = StabilizeOptions {
        triples: false,
        kernel: Kernel::Huber,
        cutoff: 0.1e-3,
        iterations: 10,
    };

    /// Short label, as in the quality tables.
    pub fn label(&self) -> String {
        let kernel = match self.kernel {
            Kernel::LeastSquares => "ls",
            Kernel::Huber => "huber",
            Kernel::Tukey => "tukey",
        };
        let mut s = String::new();
        if self.triples {
            s.push_str("triples + ");
        }
        s.push_str(kernel);
        if self.triples || (self.kernel != Kernel::LeastSquares && self.iterations > 0) {
            s.push_str(&format!(" {} mm", self.cutoff * 1e3));
        }
        if self.kernel != Kernel::LeastSquares && self.iterations > 0 {
            s.push_str(&format!(" ×{}", self.iterations));
        }
        s
    }
}

impl Default for StabilizeOptions {
    fn default() -> Self {
        StabilizeOptions::ROBUST
    }
}

/// Per-frame rigid head stabiliser (see module docs).
#[derive(Debug, Clone)]
pub struct Stabilizer {
    stable: Vec<usize>,
    /// Neutral positions of the stable points, in the order of `stable`.
    neutral: Vec<DVec3>,
    point_count: usize,
    opts: StabilizeOptions,
    pose: HeadPose,
    r: DMat3,
    t: DVec3,
}

impl Stabilizer {
    /// `neutral` holds all feature points of the neutral pose; `stable` indexes the stable ones.
    /// Uses the default (robust) fit.
    pub fn new(neutral: &[Vec3], stable: &[usize]) -> Result<Stabilizer, StabilizeError> {
        Stabilizer::with_options(neutral, stable, StabilizeOptions::default())
    }

    /// As [`Stabilizer::new`] with an explicit fit.
    pub fn with_options(
        neutral: &[Vec3],
        stable: &[usize],
        opts: StabilizeOptions,
    ) -> Result<Stabilizer, StabilizeError> {
        if stable.len() < 3 {
            return Err(StabilizeError::TooFewStable { got: stable.len() });
        }
        if stable.len() > MAX_STABLE {
            return Err(StabilizeError::TooManyStable {
                got: stable.len(),
                max: MAX_STABLE,
            });
        }
        if !(opts.cutoff.is_finite() && opts.cutoff > 0.0) {
            return Err(StabilizeError::BadCutoff);
        }
        let mut seen = vec![false; neutral.len()];
        for &i in stable {
            if i >= neutral.len() {
                return Err(StabilizeError::IndexOutOfRange {
                    index: i,
                    len: neutral.len(),
                });
            }
            if seen[i] {
                return Err(StabilizeError::DuplicateIndex { index: i });
            }
            seen[i] = true;
            if !neutral[i].is_finite() {
                return Err(StabilizeError::NonFinite { index: i });
            }
        }
        let q: Vec<DVec3> = stable.iter().map(|&i| neutral[i].as_dvec3()).collect();
        let qbar = q.iter().copied().sum::<DVec3>() / q.len() as f64;
        let mut h = Matrix3::<f64>::zeros();
        for p in &q {
            let d = *p - qbar;
            let v = nalgebra::Vector3::new(d.x, d.y, d.z);
            h += v * v.transpose();
        }
        let sv = h.singular_values();
        if sv[0].is_nan() || sv[0] <= 0.0 || sv[1] / sv[0] < COLLINEAR {
            return Err(StabilizeError::Collinear);
        }
        Ok(Stabilizer {
            stable: stable.to_vec(),
            neutral: q,
            point_count: neutral.len(),
            opts,
            pose: HeadPose::IDENTITY,
            r: DMat3::IDENTITY,
            t: DVec3::ZERO,
        })
    }

    /// The stable feature point indices.
    pub fn stable(&self) -> &[usize] {
        &self.stable
    }

    /// The fit in use.
    pub fn options(&self) -> StabilizeOptions {
        self.opts
    }

    /// The last fitted (or held) pose.
    pub fn pose(&self) -> HeadPose {
        self.pose
    }

    /// Fits the head pose to `points` (all feature points of one frame, NaN = occluded) and writes
    /// the stabilised points to `out`. Non-finite points stay non-finite. No allocation.
    pub fn stabilize_into(
        &mut self,
        points: &[Vec3],
        out: &mut [Vec3],
    ) -> Result<PoseStatus, LengthMismatch> {
        LengthMismatch::check("stabiliser input", self.point_count, points.len())?;
        LengthMismatch::check("stabiliser output", self.point_count, out.len())?;
        let status = self.fit(points);
        let rt = self.r.transpose();
        for (p, o) in points.iter().zip(out.iter_mut()) {
            *o = (rt * (p.as_dvec3() - self.t)).as_vec3();
        }
        Ok(status)
    }

    /// Fits `(R, t)` over the finite stable points, or keeps the last pose.
    fn fit(&mut self, points: &[Vec3]) -> PoseStatus {
        let mut p = [DVec3::ZERO; MAX_STABLE];
        let mut q = [DVec3::ZERO; MAX_STABLE];
        let mut m = 0usize;
        for (k, &i) in self.stable.iter().enumerate() {
            let x = points.get(i).copied().unwrap_or(Vec3::NAN);
            if x.is_finite() && m < MAX_STABLE {
                p[m] = x.as_dvec3();
                q[m] = self.neutral[k];
                m += 1;
            }
        }
        if m < 3 {
            return PoseStatus::Held { finite: m };
        }
        let (p, q) = (&p[..m], &q[..m]);
        let c = self.opts.cutoff;
        let mut w = [1.0f64; MAX_STABLE];
        let start = if self.opts.triples && m > 3 {
            best_triple(p, q, c).or_else(|| kabsch(p, q, &w[..m], COLLINEAR))
        } else {
            kabsch(p, q, &w[..m], COLLINEAR)
        };
        let Some((mut r, mut t)) = start else {
            return PoseStatus::Held { finite: m };
        };
        if self.opts.kernel != Kernel::LeastSquares {
            for _ in 0..self.opts.iterations {
                let mut effective = 0;
                for k in 0..m {
                    let res = (r * q[k] + t - p[k]).length();
                    w[k] = self.opts.kernel.weight(res, c);
                    if w[k] > 0.0 {
                        effective += 1;
                    }
                }
                if effective < 3 {
                    break;
                }
                let Some((r2, t2)) = kabsch(p, q, &w[..m], COLLINEAR) else {
                    break;
                };
                // Converged: the step moved no stable point by more than CONVERGED. Stopping
                // here changes the pose by far less than f32 resolves in the output.
                let (dr, dt) = (r2 - r, t2 - t);
                let step2 = q
                    .iter()
                    .map(|&qk| (dr * qk + dt).length_squared())
                    .fold(0.0f64, f64::max);
                r = r2;
                t = t2;
                if step2 < CONVERGED * CONVERGED {
                    break;
                }
            }
        }
        self.r = r;
        self.t = t;
        self.pose = HeadPose {
            rotation: DQuat::from_mat3(&r).normalize().as_quat(),
            translation: t.as_vec3(),
        };
        PoseStatus::Fitted { used: m }
    }
}

/// The exact fit of the triple of points whose pose explains all points best (MSAC cost
/// `Σ min(r², c²)`); `None` when every triple is too thin.
fn best_triple(p: &[DVec3], q: &[DVec3], c: f64) -> Option<(DMat3, DVec3)> {
    let m = p.len();
    let c2 = c * c;
    let ones = [1.0f64; 3];
    let mut best: Option<(f64, DMat3, DVec3)> = None;
    for i in 0..m {
        for j in i + 1..m {
            for k in j + 1..m {
                let tp = [p[i], p[j], p[k]];
                let tq = [q[i], q[j], q[k]];
                let Some((r, t)) = kabsch(&tp, &tq, &ones, THIN_TRIPLE) else {
                    continue;
                };
                let cost: f64 = p
                    .iter()
                    .zip(q)
                    .map(|(&pl, &ql)| (r * ql + t - pl).length_squared().min(c2))
                    .sum();
                if best.is_none_or(|(b, _, _)| cost < b) {
                    best = Some((cost, r, t));
                }
            }
        }
    }
    best.map(|(_, r, t)| (r, t))
}

/// The weighted centroids `(p̄, q̄)` of both point sets; `None` when the weights sum to zero or
/// NaN (nothing to fit).
fn weighted_centroids(p: &[DVec3], q: &[DVec3], w: &[f64]) -> Option<(DVec3, DVec3)> {
    let mut sw = 0.0;
    let mut pbar = DVec3::ZERO;
    let mut qbar = DVec3::ZERO;
    for ((&pi, &qi), &wi) in p.iter().zip(q).zip(w) {
        sw += wi;
        pbar += pi * wi;
        qbar += qi * wi;
    }
    if sw.is_nan() || sw <= 0.0 {
        return None;
    }
    Some((pbar / sw, qbar / sw))
}

/// Weighted Kabsch fit `p ≈ R q + t` (module docs); `None` when the weighted points are
/// collinear (second singular value of `H` below `min_ratio` of the first) or nothing is finite.
///
/// Same optimum as the SVD form `R = V diag(1, 1, sign det(V Uᵀ)) Uᵀ`, computed in closed form
/// (see [`optimal_rotation`]): this runs 11 times per frame in the shipped robust fit, and
/// nalgebra's iterative 3×3 SVD cost ~2 µs each.
fn kabsch(p: &[DVec3], q: &[DVec3], w: &[f64], min_ratio: f64) -> Option<(DMat3, DVec3)> {
    let (pbar, qbar) = weighted_centroids(p, q, w)?;
    // H[a][b] = Σ w (q − q̄)_a (p − p̄)_b, and the weighted squared spreads of both sets.
    let mut h = [[0.0f64; 3]; 3];
    let mut spread = 0.0;
    for ((&pi, &qi), &wi) in p.iter().zip(q).zip(w) {
        let a = (qi - qbar).to_array();
        let b = (pi - pbar).to_array();
        spread += wi * (a[0] * a[0] + a[1] * a[1] + a[2] * a[2]);
        spread += wi * (b[0] * b[0] + b[1] * b[1] + b[2] * b[2]);
        for (row, &ak) in h.iter_mut().zip(&a) {
            let wa = wi * ak;
            row[0] += wa * b[0];
            row[1] += wa * b[1];
            row[2] += wa * b[2];
        }
    }
    let (s1, s2) = top_singular_values(&h);
    if s1.is_nan() || s1 <= 0.0 || s2 / s1 < min_ratio {
        return None;
    }
    let r = DMat3::from_quat(optimal_rotation(&h, 0.5 * spread)?);
    if !r.is_finite() {
        return None;
    }
    Some((r, pbar - r * qbar))
}

/// The two largest singular values `σ₁ ≥ σ₂` of a 3×3 matrix, from its invariants.
///
/// `σ²` are the roots of `x³ − f x² + g x − d² = 0` with `f = ‖H‖²_F = Σσ²`,
/// `g = ‖cof H‖²_F = σ₁²σ₂² + σ₁²σ₃² + σ₂²σ₃²` and `d = det H = ±σ₁σ₂σ₃`. `σ₁²` is found by Newton
/// from above (`f ≥ σ₁²`, the cubic is convex and increasing right of its largest root, so the
/// iterates decrease monotonically onto it). Then `σ₂² + σ₃² = (g − d²/σ₁²)/σ₁²` and
/// `σ₂²σ₃² = d²/σ₁²` — taken from the 2×2 minors rather than as `f − σ₁²`, so a nearly collinear
/// set (σ₂ ≪ σ₁) keeps its small σ₂ to full relative precision, as the SVD did.
fn top_singular_values(h: &[[f64; 3]; 3]) -> (f64, f64) {
    let cof =
        |r0: usize, r1: usize, c0: usize, c1: usize| h[r0][c0] * h[r1][c1] - h[r0][c1] * h[r1][c0];
    let c = [
        cof(1, 2, 1, 2),
        cof(1, 2, 0, 2),
        cof(1, 2, 0, 1),
        cof(0, 2, 1, 2),
        cof(0, 2, 0, 2),
        cof(0, 2, 0, 1),
        cof(0, 1, 1, 2),
        cof(0, 1, 0, 2),
        cof(0, 1, 0, 1),
    ];
    let f: f64 = h.iter().flatten().map(|v| v * v).sum();
    let g: f64 = c.iter().map(|v| v * v).sum();
    let d = h[0][0] * c[0] - h[0][1] * c[1] + h[0][2] * c[2];
    let d2 = d * d;
    if f.is_nan() || f <= 0.0 || f.is_infinite() {
        return (f.sqrt(), 0.0);
    }
    let mut x = f;
    for _ in 0..64 {
        let v = ((x - f) * x + g) * x - d2;
        let dv = (3.0 * x - 2.0 * f) * x + g;
        if dv.is_nan() || dv <= 0.0 {
            break;
        }
        let step = v / dv;
        x -= step;
        if step.is_nan() || step.abs() <= 1e-15 * x {
            break;
        }
    }
    let s1sq = x;
    if s1sq.is_nan() || s1sq <= 0.0 {
        return (0.0, 0.0);
    }
    let prod = d2 / s1sq;
    let sum = ((g - prod) / s1sq).max(0.0);
    let s2sq = 0.5 * (sum + (sum * sum - 4.0 * prod).max(0.0).sqrt());
    (s1sq.sqrt(), s2sq.sqrt())
}

/// The rotation `R` maximising `Σ w (p − p̄)ᵀ R (q − q̄)` for `h = Σ w (q − q̄)(p − p̄)ᵀ`, as a unit
/// quaternion: the eigenvector of the largest eigenvalue of Horn's symmetric 4×4 matrix `N(H)`
/// (Horn 1987, "Closed-form solution of absolute orientation using unit quaternions", §4). This is
/// the same proper rotation the SVD form gives, reflection fix included.
///
/// The eigenvalue is the largest root of `det(N − λI) = λ⁴ + c₂λ² + c₁λ + c₀` (N is traceless),
/// `c₂ = −2‖H‖²_F`, `c₁ = −8 det H`, `c₀ = det N` (Horn §4.B), found by Newton from
/// `e0 = (Σw‖q − q̄‖² + Σw‖p − p̄‖²)/2`, an upper bound of it (Theobald 2005, "Rapid calculation of
/// RMSDs using a quaternion-based characteristic polynomial"; the QCP method). The eigenvector is
/// the largest column of the adjugate of `N − λI` (rank 3 at a simple eigenvalue: every non-zero
/// column is a multiple of it; Liu, Agrafiotis & Theobald 2010). `None` when nothing is finite.
fn optimal_rotation(h: &[[f64; 3]; 3], e0: f64) -> Option<DQuat> {
    let [[sxx, sxy, sxz], [syx, syy, syz], [szx, szy, szz]] = *h;
    let n = [
        [sxx + syy + szz, syz - szy, szx - sxz, sxy - syx],
        [syz - szy, sxx - syy - szz, sxy + syx, szx + sxz],
        [szx - sxz, sxy + syx, -sxx + syy - szz, syz + szy],
        [sxy - syx, szx + sxz, syz + szy, -sxx - syy + szz],
    ];
    let f: f64 = h.iter().flatten().map(|v| v * v).sum();
    let det_h = sxx * (syy * szz - syz * szy) - sxy * (syx * szz - syz * szx)
        + sxz * (syx * szy - syy * szx);
    let c2 = -2.0 * f;
    let c1 = -8.0 * det_h;
    let c0 = det4(&n);
    let mut lambda = e0;
    for _ in 0..64 {
        let l2 = lambda * lambda;
        let v = (l2 + c2) * l2 + c1 * lambda + c0;
        let dv = (4.0 * l2 + 2.0 * c2) * lambda + c1;
        if dv.is_nan() || dv <= 0.0 {
            break;
        }
        let step = v / dv;
        lambda -= step;
        if step.is_nan() || step.abs() <= 1e-14 * lambda.abs() {
            break;
        }
    }
    let mut a = n;
    for (k, row) in a.iter_mut().enumerate() {
        row[k] -= lambda;
    }
    // Columns of adj(A) (A symmetric, so columns = rows of cofactors); keep the largest.
    let mut best = [0.0f64; 4];
    let mut best_norm = 0.0f64;
    for j in 0..4 {
        let mut v = [0.0f64; 4];
        for (i, vi) in v.iter_mut().enumerate() {
            let m = minor3(&a, j, i);
            *vi = if (i + j) % 2 == 0 { m } else { -m };
        }
        let norm = v.iter().map(|x| x * x).sum::<f64>();
        if norm > best_norm {
            best_norm = norm;
            best = v;
        }
    }
    if best_norm.is_nan() || best_norm <= 0.0 || best_norm.is_infinite() {
        return None;
    }
    let s = 1.0 / best_norm.sqrt();
    Some(DQuat::from_xyzw(
        best[1] * s,
        best[2] * s,
        best[3] * s,
        best[0] * s,
    ))
}

/// Determinant of a 4×4 matrix by Laplace expansion over the 2×2 minors of its first two rows.
fn det4(a: &[[f64; 4]; 4]) -> f64 {
    let s0 = a[0][0] * a[1][1] - a[1][0] * a[0][1];
    let s1 = a[0][0] * a[1][2] - a[1][0] * a[0][2];
    let s2 = a[0][0] * a[1][3] - a[1][0] * a[0][3];
    let s3 = a[0][1] * a[1][2] - a[1][1] * a[0][2];
    let s4 = a[0][1] * a[1][3] - a[1][1] * a[0][3];
    let s5 = a[0][2] * a[1][3] - a[1][2] * a[0][3];
    let c5 = a[2][2] * a[3][3] - a[3][2] * a[2][3];
    let c4 = a[2][1] * a[3][3] - a[3][1] * a[2][3];
    let c3 = a[2][1] * a[3][2] - a[3][1] * a[2][2];
    let c2 = a[2][0] * a[3][3] - a[3][0] * a[2][3];
    let c1 = a[2][0] * a[3][2] - a[3][0] * a[2][2];
    let c0 = a[2][0] * a[3][1] - a[3][0] * a[2][1];
    s0 * c5 - s1 * c4 + s2 * c3 + s3 * c2 - s4 * c1 + s5 * c0
}

/// The 3×3 minor of `a` without row `r` and column `c`.
fn minor3(a: &[[f64; 4]; 4], r: usize, c: usize) -> f64 {
    let rows = match r {
        0 => [1, 2, 3],
        1 => [0, 2, 3],
        2 => [0, 1, 3],
        _ => [0, 1, 2],
    };
    let cols = match c {
        0 => [1, 2, 3],
        1 => [0, 2, 3],
        2 => [0, 1, 3],
        _ => [0, 1, 2],
    };
    let m = |i: usize, j: usize| a[rows[i]][cols[j]];
    m(0, 0) * (m(1, 1) * m(2, 2) - m(1, 2) * m(2, 1))
        - m(0, 1) * (m(1, 0) * m(2, 2) - m(1, 2) * m(2, 0))
        + m(0, 2) * (m(1, 0) * m(2, 1) - m(1, 1) * m(2, 0))
}

#[cfg(test)]
mod tests {
    use super::*;

    fn face() -> Vec<Vec3> {
        (0..12)
            .map(|i| {
                let a = i as f32 * 0.5;
                Vec3::new(
                    a.cos() * 0.08,
                    (i as f32 * 0.37).sin() * 0.1,
                    a.sin() * 0.05,
                )
            })
            .collect()
    }

    #[test]
    fn removes_a_known_rigid_motion_and_reports_it() {
        let neutral = face();
        let stable = [0, 1, 2, 3];
        let mut st = Stabilizer::new(&neutral, &stable).unwrap();
        // An expression that leaves the stable points alone.
        let mut expr = neutral.clone();
        for (i, p) in expr.iter_mut().enumerate().skip(4) {
            *p += Vec3::new(0.0, -0.004 * i as f32, 0.001);
        }
        let rot = Quat::from_euler(glam::EulerRot::YXZ, 0.4, -0.3, 0.2);
        let tr = Vec3::new(0.1, 1.6, -0.3);
        let moved: Vec<Vec3> = expr.iter().map(|p| rot * *p + tr).collect();
        let mut out = vec![Vec3::ZERO; neutral.len()];
        let status = st.stabilize_into(&moved, &mut out).unwrap();
        assert_eq!(status, PoseStatus::Fitted { used: 4 });
        for (a, b) in out.iter().zip(&expr) {
            assert!(a.distance(*b) < 1e-6, "{a} vs {b}");
        }
        let pose = st.pose();
        assert!(pose.rotation.angle_between(rot) < 1e-5);
        assert!(pose.translation.distance(tr) < 1e-6);
    }

    fn all_fits() -> [StabilizeOptions; 4] {
        let mut triples = StabilizeOptions::ROBUST;
        triples.triples = true;
        let tukey = StabilizeOptions {
            triples: true,
            kernel: Kernel::Tukey,
            cutoff: 0.5e-3,
            iterations: 4,
        };
        [
            StabilizeOptions::LEAST_SQUARES,
            StabilizeOptions::ROBUST,
            triples,
            tukey,
        ]
    }

    #[test]
    fn every_fit_removes_a_pure_rigid_motion_exactly() {
        let neutral = face();
        let stable = [0, 2, 4, 6, 8, 10];
        let rot = Quat::from_euler(glam::EulerRot::YXZ, -0.5, 0.25, 0.1);
        let tr = Vec3::new(-0.4, 1.7, 0.2);
        let moved: Vec<Vec3> = neutral.iter().map(|p| rot * *p + tr).collect();
        for opts in all_fits() {
            let mut st = Stabilizer::with_options(&neutral, &stable, opts).unwrap();
            let mut out = vec![Vec3::ZERO; neutral.len()];
            st.stabilize_into(&moved, &mut out).unwrap();
            for (a, b) in out.iter().zip(&neutral) {
                assert!(a.distance(*b) < 1e-6, "{opts:?}: {a} vs {b}");
            }
            assert!(st.pose().rotation.angle_between(rot) < 1e-5, "{opts:?}");
        }
    }

    #[test]
    fn robust_fits_ignore_one_moved_stable_point() {
        let neutral = face();
        let stable = [0, 1, 2, 3, 4, 5, 6, 7];
        let mut expr = neutral.clone();
        expr[2] += Vec3::new(0.0, 0.003, 0.001); // an expression moves one "stable" point 3 mm
        let rot = Quat::from_rotation_y(0.3);
        let tr = Vec3::new(0.0, 1.5, 0.0);
        let moved: Vec<Vec3> = expr.iter().map(|p| rot * *p + tr).collect();
        let mut out = vec![Vec3::ZERO; neutral.len()];
        let mut err = |opts| {
            let mut st = Stabilizer::with_options(&neutral, &stable, opts).unwrap();
            st.stabilize_into(&moved, &mut out).unwrap();
            // Worst error of the stabilised unmoved points.
            (0..neutral.len())
                .filter(|&i| i != 2)
                .map(|i| out[i].distance(neutral[i]))
                .fold(0.0f32, f32::max)
        };
        let ls = err(StabilizeOptions::LEAST_SQUARES);
        assert!(
            ls > 2e-4,
            "least squares is pulled by the moved point: {ls}"
        );
        for opts in &all_fits()[1..] {
            let e = err(*opts);
            assert!(e < ls / 5.0, "{opts:?}: {e} vs least squares {ls}");
        }
    }

    #[test]
    fn occluded_stable_points_are_skipped_then_pose_is_held() {
        let neutral = face();
        let mut st = Stabilizer::new(&neutral, &[0, 1, 2, 3, 4]).unwrap();
        let rot = Quat::from_rotation_z(0.3);
        let tr = Vec3::new(0.0, 0.2, 0.0);
        let mut moved: Vec<Vec3> = neutral.iter().map(|p| rot * *p + tr).collect();
        moved[1] = Vec3::NAN;
        let mut out = vec![Vec3::ZERO; neutral.len()];
        assert_eq!(
            st.stabilize_into(&moved, &mut out).unwrap(),
            PoseStatus::Fitted { used: 4 }
        );
        assert!(out[1].is_nan());
        assert!(out[7].distance(neutral[7]) < 1e-6);
        // Only two stable points left: hold the pose, still stabilise with it.
        moved[2] = Vec3::NAN;
        moved[3] = Vec3::NAN;
        assert_eq!(
            st.stabilize_into(&moved, &mut out).unwrap(),
            PoseStatus::Held { finite: 2 }
        );
        assert!(out[7].distance(neutral[7]) < 1e-6);
    }

    #[test]
    fn bad_setups_are_rejected() {
        let n = face();
        assert_eq!(
            Stabilizer::new(&n, &[0, 1]).unwrap_err(),
            StabilizeError::TooFewStable { got: 2 }
        );
        assert_eq!(
            Stabilizer::new(&n, &[0, 1, 99]).unwrap_err(),
            StabilizeError::IndexOutOfRange { index: 99, len: 12 }
        );
        assert_eq!(
            Stabilizer::new(&n, &[0, 1, 1]).unwrap_err(),
            StabilizeError::DuplicateIndex { index: 1 }
        );
        let line: Vec<Vec3> = (0..4).map(|i| Vec3::X * i as f32).collect();
        assert_eq!(
            Stabilizer::new(&line, &[0, 1, 2, 3]).unwrap_err(),
            StabilizeError::Collinear
        );
        let many: Vec<usize> = (0..n.len()).collect();
        let big: Vec<Vec3> = (0..20)
            .map(|i| face()[i % 12] + Vec3::X * i as f32)
            .collect();
        let twenty: Vec<usize> = (0..20).collect();
        assert_eq!(
            Stabilizer::new(&big, &twenty).unwrap_err(),
            StabilizeError::TooManyStable {
                got: 20,
                max: MAX_STABLE
            }
        );
        let bad = StabilizeOptions {
            cutoff: 0.0,
            ..StabilizeOptions::ROBUST
        };
        assert_eq!(
            Stabilizer::with_options(&n, &many, bad).unwrap_err(),
            StabilizeError::BadCutoff
        );
        let mut st = Stabilizer::new(&n, &[0, 1, 2]).unwrap();
        let mut out = vec![Vec3::ZERO; 3];
        assert!(st.stabilize_into(&n, &mut out).is_err());
    }

    /// The SVD form of the weighted Kabsch fit the closed form replaced (nalgebra's 3×3 SVD):
    /// the reference for [`kabsch`].
    fn kabsch_svd(p: &[DVec3], q: &[DVec3], w: &[f64], min_ratio: f64) -> Option<(DMat3, DVec3)> {
        let (pbar, qbar) = weighted_centroids(p, q, w)?;
        let mut h = nalgebra::Matrix3::<f64>::zeros();
        for ((&pi, &qi), &wi) in p.iter().zip(q).zip(w) {
            let a = (qi - qbar) * wi;
            let b = pi - pbar;
            let qv = nalgebra::Vector3::new(a.x, a.y, a.z);
            let pv = nalgebra::Vector3::new(b.x, b.y, b.z);
            h += qv * pv.transpose();
        }
        let svd = h.svd(true, true);
        let (Some(u), Some(v_t)) = (svd.u, svd.v_t) else {
            return None;
        };
        let s = svd.singular_values;
        // Rank check: the middle singular value (sorted on the stack) decides collinearity.
        let mut sorted = [s[0], s[1], s[2]];
        sorted.sort_by(|a, b| b.total_cmp(a));
        if sorted[0].is_nan() || sorted[0] <= 0.0 || sorted[1] / sorted[0] < min_ratio {
            return None;
        }
        let v = v_t.transpose();
        let d = (v * u.transpose()).determinant().signum();
        // Flip the axis of the smallest singular value (the reflection fix).
        let smallest = (0..3).min_by(|&a, &b| s[a].total_cmp(&s[b])).unwrap_or(2);
        let mut fix = nalgebra::Matrix3::<f64>::identity();
        fix[(smallest, smallest)] = d;
        let r = v * fix * u.transpose();
        let r = DMat3::from_cols_array(&[
            r[(0, 0)],
            r[(1, 0)],
            r[(2, 0)],
            r[(0, 1)],
            r[(1, 1)],
            r[(2, 1)],
            r[(0, 2)],
            r[(1, 2)],
            r[(2, 2)],
        ]);
        if !r.is_finite() {
            return None;
        }
        Some((r, pbar - r * qbar))
    }

    /// A small deterministic generator (xorshift), so the comparison covers many configurations
    /// without a dependency.
    struct Rng(u64);
    impl Rng {
        fn next(&mut self) -> f64 {
            self.0 ^= self.0 << 13;
            self.0 ^= self.0 >> 7;
            self.0 ^= self.0 << 17;
            (self.0 >> 11) as f64 / (1u64 << 53) as f64 * 2.0 - 1.0
        }
        fn vec(&mut self) -> DVec3 {
            DVec3::new(self.next(), self.next(), self.next())
        }
    }

    #[test]
    fn closed_form_matches_the_svd_fit() {
        let mut rng = Rng(0x9e37_79b9_7f4a_7c15);
        let mut worst_r = 0.0f64;
        let mut worst_t = 0.0f64;
        for case in 0..2000 {
            let m = 3 + case % 9;
            let q: Vec<DVec3> = (0..m)
                .map(|_| rng.vec() * DVec3::new(0.08, 0.1, 0.05))
                .collect();
            let axis = rng.vec().normalize();
            let rot = DQuat::from_axis_angle(axis, rng.next() * std::f64::consts::PI);
            let tr = rng.vec() + DVec3::new(0.0, 1.6, 0.0);
            // Noise from none to far beyond marker noise (a few cases are nowhere near rigid,
            // some near a reflection), and weights as IRLS produces them.
            let noise = [0.0, 1e-4, 1e-3, 3e-2][case % 4];
            let p: Vec<DVec3> = q
                .iter()
                .map(|&x| rot * x + tr + rng.vec() * noise)
                .collect();
            let w: Vec<f64> = (0..m)
                .map(|_| {
                    if case % 3 == 0 {
                        1.0
                    } else {
                        0.05 + 0.95 * rng.next().abs()
                    }
                })
                .collect();
            for min_ratio in [COLLINEAR, THIN_TRIPLE] {
                let a = kabsch(&p, &q, &w, min_ratio);
                let b = kabsch_svd(&p, &q, &w, min_ratio);
                match (a, b) {
                    (Some((ra, ta)), Some((rb, tb))) => {
                        // The closed form is the exact optimum: never a worse fit than the SVD's.
                        let cost = |r: DMat3, t: DVec3| -> f64 {
                            p.iter()
                                .zip(&q)
                                .zip(&w)
                                .map(|((&pi, &qi), &wi)| wi * (r * qi + t - pi).length_squared())
                                .sum()
                        };
                        let (ca, cb) = (cost(ra, ta), cost(rb, tb));
                        assert!(
                            ca <= cb * (1.0 + 1e-9) + 1e-24,
                            "case {case}: {ca:e} > {cb:e}"
                        );
                        let dr = (ra - rb)
                            .to_cols_array()
                            .iter()
                            .fold(0.0f64, |x, v| x.max(v.abs()));
                        worst_r = worst_r.max(dr);
                        worst_t = worst_t.max(ta.distance(tb));
                        assert!((ra.determinant() - 1.0).abs() < 1e-12, "case {case}: det");
                    }
                    (None, None) => {}
                    other => panic!("case {case}: closed form and SVD disagree on rank: {other:?}"),
                }
            }
        }
        println!("closed form vs SVD: rotation {worst_r:e}, translation {worst_t:e} m");
        assert!(worst_r < 1e-9, "rotation entries differ by {worst_r:e}");
        assert!(worst_t < 1e-9, "translations differ by {worst_t:e} m");
    }

    #[test]
    fn closed_form_rejects_what_the_svd_fit_rejects() {
        let line: Vec<DVec3> = (0..5)
            .map(|i| DVec3::new(0.02 * i as f64, 0.0, 0.0))
            .collect();
        let moved: Vec<DVec3> = line
            .iter()
            .map(|&x| x + DVec3::new(0.1, 1.6, 0.0))
            .collect();
        let ones = [1.0; 5];
        assert!(kabsch(&moved, &line, &ones, COLLINEAR).is_none());
        assert!(kabsch_svd(&moved, &line, &ones, COLLINEAR).is_none());
        // A thin triple: accepted as non-collinear, rejected as a start.
        let thin = [
            DVec3::new(0.0, 0.0, 0.0),
            DVec3::new(0.1, 0.0, 0.0),
            DVec3::new(0.05, 1e-4, 0.0),
        ];
        let ones = [1.0; 3];
        assert!(kabsch(&thin, &thin, &ones, COLLINEAR).is_some());
        assert!(kabsch(&thin, &thin, &ones, THIN_TRIPLE).is_none());
        assert!(kabsch_svd(&thin, &thin, &ones, THIN_TRIPLE).is_none());
        // Nothing finite, no weight.
        assert!(kabsch(&thin, &thin, &[0.0; 3], COLLINEAR).is_none());
        let nan = [DVec3::NAN; 3];
        assert!(kabsch(&nan, &thin, &ones, COLLINEAR).is_none());
    }
}
