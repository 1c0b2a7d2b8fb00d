//! Who performs: the ICT face itself, or another person's face made from it by a smooth,
//! seeded warp of its proportions (`--performer warp:SEED`).
//!
//! # The warp
//! `W(p) = c + S · (q − c)` with `q = p + Σ_k b_k(p)`, in the rig's mesh frame (metres):
//!
//! * **proportions** `S = diag(s_x, s_y, s_z)`, each `s = 1 + u`, `u` uniform in
//!   ±[`MAX_SCALE`] (width, height, depth), about the centre `c` of the neutral markers;
//! * **local bumps** `b_k(p) = a_k · e_k · exp(−|p − m_k|² / 2σ_k²)`: [`BUMPS`] Gaussian bumps
//!   centred on distinct neutral marker positions at least [`BUMP_SEPARATION`] apart, of width
//!   `σ_k` in [`BUMP_SIGMA`] and height `a_k` in [`BUMP_HEIGHT`] (about a centimetre), pushing
//!   mostly outward from `c` (a fuller cheek, a longer nose, a heavier brow) with a seeded tilt and
//!   sign.
//!
//! **Smooth and invertible.** One bump's displacement field has Lipschitz constant
//! `a/σ · e^{−1/2} ≤ 0.45` for the ranges above, and bumps centred ≥ 5 cm apart add at most a
//! few hundredths to each other's slope near their centres, so `p ↦ q` is a contraction
//! perturbation of the identity (`|J_b| < 1`): a diffeomorphism, whose Jacobian determinant
//! stays positive. `S` is positive diagonal. Tests pin `det J > 0.5` on every neutral mesh vertex
//! and check the face keeps its layout (`tests/sim_performance.rs`).
//!
//! A warped performer's markers are `W(n + Σ w_s d_s)`: the warp applied to neutral +
//! expression, so a marker's displacement is the warp's image of the ICT displacement, while the
//! blendshape weights — the truth on the ICT avatar — stay those of the unwarped expression.
//!
//! Set-up allocates nothing beyond the [`Warp`] itself; [`Warp::apply`] is pure arithmetic (no
//! allocation, no system call) and runs per marker per frame.

use std::fmt;
use std::str::FromStr;

use glam::Vec3;

use super::rng::{self, SplitMix64};

/// Largest relative change of width, height and depth (±).
pub const MAX_SCALE: f32 = 0.15;
/// Number of local bumps.
pub const BUMPS: usize = 5;
/// Width `σ` of a bump, metres (min, max).
pub const BUMP_SIGMA: (f32, f32) = (0.015, 0.025);
/// Height of a bump, metres (min, max).
pub const BUMP_HEIGHT: (f32, f32) = (0.007, 0.011);
/// Smallest distance between two bump centres, metres.
pub const BUMP_SEPARATION: f32 = 0.05;

/// Seed purpose of the warp's draws (distinct from the performance's own purposes).
const PURPOSE_WARP: u64 = 0x57a2;

/// Who performs (the face whose markers are streamed).
#[derive(Debug, Clone, Copy, PartialEq, Eq, Default)]
pub enum Performer {
    /// The rig's own face (the avatar performs itself).
    #[default]
    Rig,
    /// The rig's face under the seeded [`Warp`] of this seed: another person.
    Warp { seed: u64 },
}

impl fmt::Display for Performer {
    fn fmt(&self, f: &mut fmt::Formatter<'_>) -> fmt::Result {
        match self {
            Performer::Rig => f.write_str("rig"),
            Performer::Warp { seed } => write!(f, "warp:{seed}"),
        }
    }
}

/// Why a performer name did not parse.
#[derive(Debug, Clone, PartialEq, Eq)]
pub struct PerformerParseError(pub String);

impl fmt::Display for PerformerParseError {
    fn fmt(&self, f: &mut fmt::Formatter<'_>) -> fmt::Result {
        write!(
            f,
            "expected `rig` (the rig's own face) or `warp:SEED` (another face, SEED an unsigned integer), not {:?}",
            self.0
        )
    }
}

impl std::error::Error for PerformerParseError {}

impl FromStr for Performer {
    type Err = PerformerParseError;

    fn from_str(s: &str) -> Result<Self, Self::Err> {
        let bad = || PerformerParseError(s.to_string());
        match s.split_once(':') {
            None if s == "rig" || s == "ict" => Ok(Performer::Rig),
            Some(("warp", seed)) => seed
                .parse()
                .map(|seed| Performer::Warp { seed })
                .map_err(|_| bad()),
            _ => Err(bad()),
        }
    }
}

#[derive(Debug, Clone, Copy, PartialEq)]
struct Bump {
    centre: Vec3,
    /// `a · e` (metres).
    push: Vec3,
    /// `1 / (2σ²)`.
    inv_two_sigma2: f32,
}

/// A smooth, invertible change of a face's proportions (see module docs).
#[derive(Debug, Clone, PartialEq)]
pub struct Warp {
    centre: Vec3,
    scale: Vec3,
    bumps: Vec<Bump>,
}

impl Warp {
    /// The warp of `seed` for a face whose neutral markers are `markers` (mesh frame, metres):
    /// the centre is their centroid and the bumps sit on some of them.
    pub fn new(seed: u64, markers: &[Vec3]) -> Warp {
        let mut g = SplitMix64::new(rng::hash(seed, PURPOSE_WARP, 0, 0));
        let mut uniform = |lo: f32, hi: f32| lo + (hi - lo) * g.next_f64() as f32;
        let centre = if markers.is_empty() {
            Vec3::ZERO
        } else {
            markers.iter().copied().sum::<Vec3>() / markers.len() as f32
        };
        let scale = Vec3::new(
            1.0 + uniform(-MAX_SCALE, MAX_SCALE),
            1.0 + uniform(-MAX_SCALE, MAX_SCALE),
            1.0 + uniform(-MAX_SCALE, MAX_SCALE),
        );
        // Bump centres: markers in a seeded order, each kept when far enough from those kept.
        let mut order: Vec<(u64, usize)> = (0..markers.len())
            .map(|i| (rng::hash(seed, PURPOSE_WARP, 1, i as u64), i))
            .collect();
        order.sort_unstable();
        let mut bumps: Vec<Bump> = Vec::with_capacity(BUMPS);
        for (_, i) in order {
            if bumps.len() == BUMPS {
                break;
            }
            let m = markers[i];
            if !m.is_finite() || bumps.iter().any(|b| b.centre.distance(m) < BUMP_SEPARATION) {
                continue;
            }
            let sigma = uniform(BUMP_SIGMA.0, BUMP_SIGMA.1);
            let height = uniform(BUMP_HEIGHT.0, BUMP_HEIGHT.1);
            let tilt = Vec3::new(uniform(-1.0, 1.0), uniform(-1.0, 1.0), uniform(-1.0, 1.0));
            let sign = if uniform(0.0, 1.0) < 0.3 { -1.0 } else { 1.0 };
            let outward = (m - centre).normalize_or(Vec3::Z);
            let dir = (outward + 0.5 * tilt).normalize_or(outward);
            bumps.push(Bump {
                centre: m,
                push: dir * height * sign,
                inv_two_sigma2: 1.0 / (2.0 * sigma * sigma),
            });
        }
        Warp {
            centre,
            scale,
            bumps,
        }
    }

    /// The identity (no warp).
    pub fn identity() -> Warp {
        Warp {
            centre: Vec3::ZERO,
            scale: Vec3::ONE,
            bumps: Vec::new(),
        }
    }

    /// Width, height and depth factors.
    pub fn scale(&self) -> Vec3 {
        self.scale
    }

    /// Number of bumps (fewer than [`BUMPS`] only on a face too small to place them apart).
    pub fn bump_count(&self) -> usize {
        self.bumps.len()
    }

    /// `W(p)`. No allocation.
    pub fn apply(&self, p: Vec3) -> Vec3 {
        let mut q = p;
        for b in &self.bumps {
            q += b.push * (-(p - b.centre).length_squared() * b.inv_two_sigma2).exp();
        }
        self.centre + self.scale * (q - self.centre)
    }

    /// The Jacobian `∂W/∂p` at `p` (columns: ∂/∂x, ∂/∂y, ∂/∂z), for tests and plots.
    pub fn jacobian(&self, p: Vec3) -> glam::Mat3 {
        let mut j = glam::Mat3::IDENTITY;
        for b in &self.bumps {
            let r = p - b.centre;
            let g = (-r.length_squared() * b.inv_two_sigma2).exp();
            // ∂(push · g)/∂p = push ⊗ (−2 r / 2σ² · g)
            let grad = r * (-2.0 * b.inv_two_sigma2 * g);
            j += glam::Mat3::from_cols(b.push * grad.x, b.push * grad.y, b.push * grad.z);
        }
        glam::Mat3::from_diagonal(self.scale) * j
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn performer_names_round_trip_and_bad_ones_are_errors() {
        for p in [
            Performer::Rig,
            Performer::Warp { seed: 0 },
            Performer::Warp { seed: 42 },
        ] {
            assert_eq!(p.to_string().parse::<Performer>(), Ok(p));
        }
        assert_eq!("ict".parse::<Performer>(), Ok(Performer::Rig));
        for bad in ["", "warp", "warp:", "warp:-1", "warp:x", "mesh:3", "rig:1"] {
            let e = bad.parse::<Performer>().unwrap_err();
            assert!(e.to_string().contains("warp:SEED"), "{bad}: {e}");
        }
    }

    fn face() -> Vec<Vec3> {
        // A 33-point face-sized cloud: 12 cm wide, 16 cm tall, 8 cm deep.
        (0..33)
            .map(|i| {
                let a = i as f32 * 0.61;
                Vec3::new(
                    0.06 * a.cos(),
                    0.08 * (i as f32 * 0.37).sin(),
                    0.04 * a.sin(),
                )
            })
            .collect()
    }

    #[test]
    fn warp_is_deterministic_bounded_and_smooth() {
        let m = face();
        let w = Warp::new(7, &m);
        assert_eq!(w, Warp::new(7, &m));
        assert_ne!(w, Warp::new(8, &m));
        assert_eq!(w.bump_count(), BUMPS);
        for s in w.scale().to_array() {
            assert!((1.0 - MAX_SCALE..=1.0 + MAX_SCALE).contains(&s), "{s}");
        }
        // The Jacobian matches finite differences and stays invertible.
        for &p in &m {
            let j = w.jacobian(p);
            assert!(j.determinant() > 0.3, "{}", j.determinant());
            let h = 1e-4;
            for (axis, col) in [
                (Vec3::X, j.x_axis),
                (Vec3::Y, j.y_axis),
                (Vec3::Z, j.z_axis),
            ] {
                let fd = (w.apply(p + axis * h) - w.apply(p - axis * h)) / (2.0 * h);
                assert!((fd - col).length() < 2e-3, "{fd} vs {col}");
            }
        }
        assert_eq!(
            Warp::identity().apply(Vec3::new(1.0, 2.0, 3.0)),
            Vec3::new(1.0, 2.0, 3.0)
        );
    }
}
