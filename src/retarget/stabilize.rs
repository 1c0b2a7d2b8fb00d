//! Head stabilisation: remove the rigid head motion before retargeting.
//!
//! The RBF maps *expression* space, so the rigid motion of the actor's head must be taken out
//! first, and reported separately so the renderer can move the avatar's head. Each frame the
//! stable feature points (forehead, temples, nose bridge — points that expressions barely move)
//! are fitted to their neutral positions by the least-squares rigid transform (Kabsch 1976,
//! Umeyama 1991 without scale):
//!
//! ```text
//! H = Σ (q_i − q̄)(p_i − p̄)ᵀ = U S Vᵀ,   R = V diag(1, 1, sign det(V Uᵀ)) Uᵀ,   t = p̄ − R q̄
//! ```
//!
//! with `q` the neutral and `p` the current stable points; the sign fix keeps `R` a proper
//! rotation (never a reflection). Every point is then brought back to the neutral head frame by
//! `x' = Rᵀ (x − t)`. The pose `(R, t)` maps neutral to current: `p ≈ R q + t`.
//!
//! Occluded stable points (non-finite) are left out of the fit. With fewer than three finite,
//! non-collinear stable points the rotation is undetermined: the frame reports
//! [`PoseStatus::Held`] and the last good pose is used.
//!
//! # Real-time contract
//! [`Stabilizer::stabilize_into`] allocates nothing: the 3×3 SVD is nalgebra's fixed-size
//! (stack-only) decomposition, and the sums run in f64 over the stable indices.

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

/// Per-frame rigid head stabiliser (see module docs).
#[derive(Debug, Clone)]
pub struct Stabilizer {
    stable: Vec<usize>,
    /// Neutral positions of the stable points, in the order of `stable`.
    neutral: Vec<DVec3>,
    point_count: usize,
    pose: HeadPose,
    r: DMat3,
    t: DVec3,
}

impl Stabilizer {
    /// `neutral` holds all feature points of the neutral pose; `stable` indexes the stable ones.
    pub fn new(neutral: &[Vec3], stable: &[usize]) -> Result<Stabilizer, StabilizeError> {
        if stable.len() < 3 {
            return Err(StabilizeError::TooFewStable { got: stable.len() });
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
            pose: HeadPose::IDENTITY,
            r: DMat3::IDENTITY,
            t: DVec3::ZERO,
        })
    }

    /// The stable feature point indices.
    pub fn stable(&self) -> &[usize] {
        &self.stable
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
        let mut finite = 0usize;
        let mut pbar = DVec3::ZERO;
        let mut qbar = DVec3::ZERO;
        for (k, &i) in self.stable.iter().enumerate() {
            let p = points[i];
            if p.is_finite() {
                finite += 1;
                pbar += p.as_dvec3();
                qbar += self.neutral[k];
            }
        }
        if finite < 3 {
            return PoseStatus::Held { finite };
        }
        pbar /= finite as f64;
        qbar /= finite as f64;
        let mut h = Matrix3::<f64>::zeros();
        for (k, &i) in self.stable.iter().enumerate() {
            let p = points[i];
            if p.is_finite() {
                let q = self.neutral[k] - qbar;
                let p = p.as_dvec3() - pbar;
                let qv = nalgebra::Vector3::new(q.x, q.y, q.z);
                let pv = nalgebra::Vector3::new(p.x, p.y, p.z);
                h += qv * pv.transpose();
            }
        }
        let svd = h.svd(true, true);
        let (Some(u), Some(v_t)) = (svd.u, svd.v_t) else {
            return PoseStatus::Held { finite };
        };
        let s = svd.singular_values;
        let smax = s.max();
        // Rank check: the middle singular value (sorted on the stack) decides collinearity.
        let mut sorted = [s[0], s[1], s[2]];
        sorted.sort_by(|a, b| b.total_cmp(a));
        if smax.is_nan() || smax <= 0.0 || sorted[1] / sorted[0] < COLLINEAR {
            return PoseStatus::Held { finite };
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
        let t = pbar - r * qbar;
        self.r = r;
        self.t = t;
        self.pose = HeadPose {
            rotation: DQuat::from_mat3(&r).normalize().as_quat(),
            translation: t.as_vec3(),
        };
        PoseStatus::Fitted { used: finite }
    }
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
        let mut st = Stabilizer::new(&n, &[0, 1, 2]).unwrap();
        let mut out = vec![Vec3::ZERO; 3];
        assert!(st.stabilize_into(&n, &mut out).is_err());
    }
}
