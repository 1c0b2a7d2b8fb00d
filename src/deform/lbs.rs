//! Linear blend skinning of the feature-point displacements over the mesh (paper §3.4, §4.3).
//!
//! Paper Eq. 5: `v_f = v_0 + Σ_i w_i · d_if`, summed over the sparse cluster weights of each mask
//! vertex ([`super::cluster`]). Only mask vertices move; every other vertex keeps its neutral
//! position.
//!
//! # Real-time contract
//! [`Lbs::deform_into`] and [`Lbs::deform_mask_into`] run per frame: no allocation, no lock, no
//! system call. The data is laid out for streaming: mask neutral positions, feature-point indices
//! and weights are three contiguous arrays walked in step (`k` slots per vertex, unused slots
//! weight 0, so the loop has no branches); the displacements (a few hundred bytes) stay in L1.
//! A non-finite displacement (an occluded marker the pipeline did not fill) moves the vertices it
//! influences to NaN — visible, never a panic; the pipeline is expected to hold or fill gaps.

use glam::Vec3;

use super::cluster::ClusterWeights;
use crate::retarget::LengthMismatch;

/// Why a deformer could not be built.
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
pub enum LbsError {
    /// The neutral mesh has a different vertex count than the weights were computed for.
    VertexCount { weights: usize, mesh: usize },
    /// A neutral position is not finite.
    NonFinite { vertex: usize },
}

impl std::fmt::Display for LbsError {
    fn fmt(&self, f: &mut std::fmt::Formatter<'_>) -> std::fmt::Result {
        match *self {
            LbsError::VertexCount { weights, mesh } => write!(
                f,
                "LBS weights are for {weights} vertices but the mesh has {mesh}"
            ),
            LbsError::NonFinite { vertex } => {
                write!(f, "LBS neutral vertex {vertex} is not finite")
            }
        }
    }
}

impl std::error::Error for LbsError {}

/// A set-up LBS deformer: neutral mesh plus sparse weights.
#[derive(Debug, Clone)]
pub struct Lbs {
    neutral: Vec<Vec3>,
    mask: Vec<u32>,
    mask_neutral: Vec<Vec3>,
    k: usize,
    indices: Vec<u32>,
    weights: Vec<f32>,
    fp_count: usize,
}

impl Lbs {
    /// Builds the deformer from the neutral positions of every mesh vertex and the weights.
    pub fn new(neutral: &[Vec3], weights: &ClusterWeights) -> Result<Lbs, LbsError> {
        if neutral.len() != weights.vertex_count() {
            return Err(LbsError::VertexCount {
                weights: weights.vertex_count(),
                mesh: neutral.len(),
            });
        }
        if let Some(vertex) = neutral.iter().position(|p| !p.is_finite()) {
            return Err(LbsError::NonFinite { vertex });
        }
        Ok(Lbs {
            neutral: neutral.to_vec(),
            mask: weights.mask().to_vec(),
            mask_neutral: weights
                .mask()
                .iter()
                .map(|&v| neutral[v as usize])
                .collect(),
            k: weights.k(),
            indices: weights.indices().to_vec(),
            weights: weights.weights().to_vec(),
            fp_count: weights.fp_count(),
        })
    }

    /// Vertices of the whole mesh.
    pub fn vertex_count(&self) -> usize {
        self.neutral.len()
    }

    /// The mask vertex ids, in the order of [`Lbs::deform_mask_into`]'s output.
    pub fn mask(&self) -> &[u32] {
        &self.mask
    }

    /// Feature points the weights refer to (the length `displacements` must have).
    pub fn fp_count(&self) -> usize {
        self.fp_count
    }

    /// The neutral positions of every vertex.
    pub fn neutral(&self) -> &[Vec3] {
        &self.neutral
    }

    /// Deforms the whole mesh: `out` holds every vertex, non-mask ones at their neutral position.
    pub fn deform_into(
        &self,
        displacements: &[Vec3],
        out: &mut [Vec3],
    ) -> Result<(), LengthMismatch> {
        LengthMismatch::check("LBS displacements", self.fp_count, displacements.len())?;
        LengthMismatch::check("LBS output mesh", self.neutral.len(), out.len())?;
        out.copy_from_slice(&self.neutral);
        let k = self.k;
        for (((&v, &p0), idx), w) in self
            .mask
            .iter()
            .zip(&self.mask_neutral)
            .zip(self.indices.chunks_exact(k))
            .zip(self.weights.chunks_exact(k))
        {
            out[v as usize] = blend(p0, idx, w, displacements);
        }
        Ok(())
    }

    /// Deforms only the mask vertices: `out[j]` is vertex `mask()[j]`.
    pub fn deform_mask_into(
        &self,
        displacements: &[Vec3],
        out: &mut [Vec3],
    ) -> Result<(), LengthMismatch> {
        LengthMismatch::check("LBS displacements", self.fp_count, displacements.len())?;
        LengthMismatch::check("LBS output mask", self.mask.len(), out.len())?;
        let k = self.k;
        match k {
            // The common k gets a fixed-size loop the compiler unrolls.
            4 => {
                for (((o, &p0), idx), w) in out
                    .iter_mut()
                    .zip(&self.mask_neutral)
                    .zip(self.indices.chunks_exact(4))
                    .zip(self.weights.chunks_exact(4))
                {
                    *o = blend4(p0, idx, w, displacements);
                }
            }
            _ => {
                for (((o, &p0), idx), w) in out
                    .iter_mut()
                    .zip(&self.mask_neutral)
                    .zip(self.indices.chunks_exact(k))
                    .zip(self.weights.chunks_exact(k))
                {
                    *o = blend(p0, idx, w, displacements);
                }
            }
        }
        Ok(())
    }
}

/// Eq. 5 for one vertex. Indices were validated against `fp_count` at set-up, and `d` has that
/// length (checked per call), so the lookups cannot fail; `get` keeps it panic-free regardless.
#[inline(always)]
fn blend(p0: Vec3, idx: &[u32], w: &[f32], d: &[Vec3]) -> Vec3 {
    let mut p = p0;
    for (&i, &w) in idx.iter().zip(w) {
        p += d.get(i as usize).copied().unwrap_or(Vec3::ZERO) * w;
    }
    p
}

#[inline(always)]
fn blend4(p0: Vec3, idx: &[u32], w: &[f32], d: &[Vec3]) -> Vec3 {
    let g = |j: usize| d.get(idx[j] as usize).copied().unwrap_or(Vec3::ZERO) * w[j];
    p0 + (g(0) + g(1)) + (g(2) + g(3))
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn eq5_moves_mask_vertices_only() {
        let neutral = vec![Vec3::ZERO, Vec3::X, Vec3::Y, Vec3::Z];
        let w = ClusterWeights::from_parts(
            4,
            2,
            2,
            vec![1, 3],
            vec![0, 1, 1, 0],
            vec![0.25, 0.75, 1.0, 0.0],
        )
        .unwrap();
        let lbs = Lbs::new(&neutral, &w).unwrap();
        let d = [Vec3::new(4.0, 0.0, 0.0), Vec3::new(0.0, 8.0, 0.0)];
        let mut out = vec![Vec3::NAN; 4];
        lbs.deform_into(&d, &mut out).unwrap();
        assert_eq!(out[0], Vec3::ZERO);
        assert_eq!(out[1], Vec3::new(2.0, 6.0, 0.0));
        assert_eq!(out[2], Vec3::Y);
        assert_eq!(out[3], Vec3::new(0.0, 8.0, 1.0));
        let mut m = vec![Vec3::ZERO; 2];
        lbs.deform_mask_into(&d, &mut m).unwrap();
        assert_eq!(m, vec![out[1], out[3]]);
        assert!(lbs.deform_mask_into(&d[..1], &mut m).is_err());
        assert!(lbs.deform_into(&d, &mut m).is_err());
    }

    #[test]
    fn k4_fast_path_matches_generic() {
        let n = 50;
        let neutral: Vec<Vec3> = (0..n).map(|i| Vec3::splat(i as f32 * 0.01)).collect();
        let mask: Vec<u32> = (0..n as u32).step_by(2).collect();
        let idx: Vec<u32> = (0..mask.len() * 4).map(|i| (i * 7 % 5) as u32).collect();
        let wts: Vec<f32> = (0..mask.len() * 4).map(|i| (i % 4) as f32 * 0.1).collect();
        let w = ClusterWeights::from_parts(n, 5, 4, mask, idx, wts).unwrap();
        let lbs = Lbs::new(&neutral, &w).unwrap();
        let d: Vec<Vec3> = (0..5)
            .map(|i| Vec3::new(i as f32, 1.0, -(i as f32)))
            .collect();
        let mut full = vec![Vec3::ZERO; n];
        let mut m = vec![Vec3::ZERO; lbs.mask().len()];
        lbs.deform_into(&d, &mut full).unwrap();
        lbs.deform_mask_into(&d, &mut m).unwrap();
        for (j, &v) in lbs.mask().iter().enumerate() {
            assert!((full[v as usize] - m[j]).length() < 1e-6);
        }
    }

    #[test]
    fn bad_setups_are_rejected() {
        let w = ClusterWeights::from_parts(3, 1, 1, vec![0], vec![0], vec![1.0]).unwrap();
        assert_eq!(
            Lbs::new(&[Vec3::ZERO; 2], &w).unwrap_err(),
            LbsError::VertexCount {
                weights: 3,
                mesh: 2
            }
        );
        assert_eq!(
            Lbs::new(&[Vec3::ZERO, Vec3::NAN, Vec3::ZERO], &w).unwrap_err(),
            LbsError::NonFinite { vertex: 1 }
        );
        assert!(ClusterWeights::from_parts(3, 1, 1, vec![0], vec![1], vec![1.0]).is_err());
        assert!(ClusterWeights::from_parts(3, 1, 1, vec![0], vec![0], vec![1.5]).is_err());
        assert!(
            ClusterWeights::from_parts(3, 1, 1, vec![2, 1], vec![0, 0], vec![1.0, 1.0]).is_err()
        );
    }
}
