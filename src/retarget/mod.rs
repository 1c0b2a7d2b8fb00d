//! Retargeting: actor feature points → avatar feature points (paper §3.3, §4.2).
//!
//! Geometry layer: pure and deterministic. [`Retargeter::new`] (stabiliser set-up and RBF fit)
//! runs once and may allocate; [`Retargeter::solve_into`] runs per frame and allocates nothing,
//! takes no lock and makes no system call.
//!
//! One frame: the actor's feature points are stabilised (rigid head motion removed, pose reported,
//! [`stabilize`]), mapped through the RBF space transform `F` fitted on the neutral poses
//! ([`rbf`]), and turned into avatar feature-point displacements `d_i = F(s_i) − t_i0` that the
//! LBS deformer ([`crate::deform`]) spreads over the mesh.

pub mod gaps;
pub mod rbf;
pub mod retime;
pub mod smooth;
pub mod stabilize;

use glam::Vec3;

pub use gaps::{FillCounts, GapFiller, GapMode, GapOptions};
pub use rbf::{shrink, Rbf, RbfError, RbfOptions};
pub use smooth::{OneEuro, OneEuroError, OneEuroOptions};
pub use stabilize::{
    HeadPose, Kernel, PoseStatus, StabilizeError, StabilizeOptions, Stabilizer, MAX_STABLE,
};

/// A per-frame buffer had the wrong length. Lengths are fixed at set-up, so this is a wiring bug
/// of the caller, reported instead of panicking in the real-time thread.
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
pub struct LengthMismatch {
    /// Which buffer.
    pub what: &'static str,
    pub expected: usize,
    pub got: usize,
}

impl LengthMismatch {
    /// `Ok` when `got == expected`.
    pub fn check(what: &'static str, expected: usize, got: usize) -> Result<(), LengthMismatch> {
        if expected == got {
            Ok(())
        } else {
            Err(LengthMismatch {
                what,
                expected,
                got,
            })
        }
    }
}

impl std::fmt::Display for LengthMismatch {
    fn fmt(&self, f: &mut std::fmt::Formatter<'_>) -> std::fmt::Result {
        write!(
            f,
            "{} has {} elements, expected {}",
            self.what, self.got, self.expected
        )
    }
}

impl std::error::Error for LengthMismatch {}

/// Why a [`Retargeter`] could not be set up.
#[derive(Debug, Clone, Copy, PartialEq)]
pub enum RetargetError {
    /// Actor and avatar neutral feature points differ in number.
    FeaturePointCount {
        actor: usize,
        avatar: usize,
    },
    Stabilize(StabilizeError),
    Rbf(RbfError),
}

impl std::fmt::Display for RetargetError {
    fn fmt(&self, f: &mut std::fmt::Formatter<'_>) -> std::fmt::Result {
        match self {
            RetargetError::FeaturePointCount { actor, avatar } => write!(
                f,
                "actor has {actor} neutral feature points but avatar has {avatar}"
            ),
            RetargetError::Stabilize(e) => e.fmt(f),
            RetargetError::Rbf(e) => e.fmt(f),
        }
    }
}

impl std::error::Error for RetargetError {}

impl From<StabilizeError> for RetargetError {
    fn from(e: StabilizeError) -> Self {
        RetargetError::Stabilize(e)
    }
}

impl From<RbfError> for RetargetError {
    fn from(e: RbfError) -> Self {
        RetargetError::Rbf(e)
    }
}

/// Everything one retargeted frame produces. Allocate once with [`RetargetOutput::new`].
#[derive(Debug, Clone, PartialEq)]
pub struct RetargetOutput {
    /// Actor feature points with the rigid head motion removed (actor space, neutral head frame).
    pub stabilized: Vec<Vec3>,
    /// The actor's head pose (neutral → current).
    pub head_pose: HeadPose,
    /// Whether the pose was fitted this frame or held.
    pub pose_status: PoseStatus,
    /// Avatar feature-point positions `F(s)` (neutral head frame).
    pub avatar_points: Vec<Vec3>,
    /// Avatar feature-point displacements `d = F(s) − t0`, the LBS input.
    pub displacements: Vec<Vec3>,
}

impl RetargetOutput {
    /// Buffers for `n` feature points.
    pub fn new(n: usize) -> RetargetOutput {
        RetargetOutput {
            stabilized: vec![Vec3::ZERO; n],
            head_pose: HeadPose::IDENTITY,
            pose_status: PoseStatus::Held { finite: 0 },
            avatar_points: vec![Vec3::ZERO; n],
            displacements: vec![Vec3::ZERO; n],
        }
    }
}

/// Stabiliser + RBF space transform, fitted on the neutral poses.
#[derive(Debug, Clone)]
pub struct Retargeter {
    stabilizer: Stabilizer,
    rbf: Rbf,
    avatar_neutral: Vec<Vec3>,
}

impl Retargeter {
    /// `actor_neutral` (S0) and `avatar_neutral` (T0) are the feature points of both neutral
    /// poses, in the same order; `stable` indexes the feature points used for head stabilisation.
    pub fn new(
        actor_neutral: &[Vec3],
        avatar_neutral: &[Vec3],
        stable: &[usize],
        opts: RbfOptions,
    ) -> Result<Retargeter, RetargetError> {
        Retargeter::with_options(
            actor_neutral,
            avatar_neutral,
            stable,
            StabilizeOptions::default(),
            opts,
        )
    }

    /// As [`Retargeter::new`] with an explicit head-stabilisation fit.
    pub fn with_options(
        actor_neutral: &[Vec3],
        avatar_neutral: &[Vec3],
        stable: &[usize],
        stabilize: StabilizeOptions,
        opts: RbfOptions,
    ) -> Result<Retargeter, RetargetError> {
        if actor_neutral.len() != avatar_neutral.len() {
            return Err(RetargetError::FeaturePointCount {
                actor: actor_neutral.len(),
                avatar: avatar_neutral.len(),
            });
        }
        let stabilizer = Stabilizer::with_options(actor_neutral, stable, stabilize)?;
        let rbf = Rbf::fit(actor_neutral, avatar_neutral, opts)?;
        Ok(Retargeter {
            stabilizer,
            rbf,
            avatar_neutral: avatar_neutral.to_vec(),
        })
    }

    /// Number of feature points.
    pub fn len(&self) -> usize {
        self.avatar_neutral.len()
    }

    /// Always false once set up (the RBF needs at least one centre).
    pub fn is_empty(&self) -> bool {
        self.avatar_neutral.is_empty()
    }

    /// The head stabiliser.
    pub fn stabilizer(&self) -> &Stabilizer {
        &self.stabilizer
    }

    /// The fitted space transform.
    pub fn rbf(&self) -> &Rbf {
        &self.rbf
    }

    /// The avatar's neutral feature points T0.
    pub fn avatar_neutral(&self) -> &[Vec3] {
        &self.avatar_neutral
    }

    /// Retargets one frame of actor feature points (NaN = occluded; those come out NaN).
    /// No allocation.
    pub fn solve_into(
        &mut self,
        actor_points: &[Vec3],
        out: &mut RetargetOutput,
    ) -> Result<(), LengthMismatch> {
        out.pose_status = self
            .stabilizer
            .stabilize_into(actor_points, &mut out.stabilized)?;
        out.head_pose = self.stabilizer.pose();
        self.rbf.map_into(&out.stabilized, &mut out.avatar_points)?;
        LengthMismatch::check("displacements", self.len(), out.displacements.len())?;
        self.rbf.shrink_points_into(
            &mut out.avatar_points,
            &self.avatar_neutral,
            &mut out.displacements,
        );
        Ok(())
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    fn points() -> Vec<Vec3> {
        (0..20)
            .map(|i| {
                let a = i as f32 * 0.7;
                Vec3::new(
                    a.cos() * 0.07,
                    (i as f32 * 0.31).sin() * 0.09,
                    a.sin() * 0.04,
                )
            })
            .collect()
    }

    #[test]
    fn identity_retarget_has_zero_displacement_at_neutral() {
        let s0 = points();
        for opts in [RbfOptions::PAPER, RbfOptions::AFFINE] {
            let mut r = Retargeter::new(&s0, &s0, &[0, 1, 2, 3], opts).unwrap();
            let mut out = RetargetOutput::new(s0.len());
            r.solve_into(&s0, &mut out).unwrap();
            for d in &out.displacements {
                assert!(d.length() < 1e-6, "{opts:?}: {d}");
            }
            assert_eq!(out.pose_status, PoseStatus::Fitted { used: 4 });
        }
    }

    #[test]
    fn mismatched_setups_and_buffers_are_errors() {
        let s0 = points();
        assert_eq!(
            Retargeter::new(&s0, &s0[..5], &[0, 1, 2], RbfOptions::AFFINE).unwrap_err(),
            RetargetError::FeaturePointCount {
                actor: 20,
                avatar: 5
            }
        );
        let mut r = Retargeter::new(&s0, &s0, &[0, 1, 2], RbfOptions::AFFINE).unwrap();
        let mut out = RetargetOutput::new(3);
        assert!(r.solve_into(&s0, &mut out).is_err());
    }
}
