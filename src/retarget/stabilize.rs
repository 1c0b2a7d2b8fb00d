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
//!    or Huber `w = min(1, c/r)`) for a fixed number of iterations, so every point the expression
//!    left alone (within `c`) counts and the moved ones drop out.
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
//! stack arrays (at most [`MAX_STABLE`]), the 3×3 SVD is nalgebra's fixed-size (stack-only)
//! decomposition, and the sums run in f64. The triple search costs `C(n, 3)` 3×3 SVDs (20 for the
//! six stable points of the shipped rigs).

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
                match kabsch(p, q, &w[..m], COLLINEAR) {
                    Some((r2, t2)) => {
                        r = r2;
                        t = t2;
                    }
                    None => break,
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

/// Weighted Kabsch fit `p ≈ R q + t` (module docs); `None` when the weighted points are
/// collinear (second singular value below `min_ratio` of the first) or the SVD fails.
fn kabsch(p: &[DVec3], q: &[DVec3], w: &[f64], min_ratio: f64) -> Option<(DMat3, DVec3)> {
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
    pbar /= sw;
    qbar /= sw;
    let mut h = Matrix3::<f64>::zeros();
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
    let mut fix = Matrix3::<f64>::identity();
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
}
