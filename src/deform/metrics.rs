//! What a person sees in a deformed face, as numbers: folded triangles, seams at the border of
//! the deformed region, and how far the lips part.
//!
//! * **Folds.** A triangle whose normal turns by more than 90° between the rest mesh and the
//!   deformed mesh (`n_rest · n_deformed ≤ 0`) is folded over: it shows as a bright or black
//!   facet where a smooth surface should be. Against a truth (a blendshape expression), only the
//!   triangles the truth does *not* fold count ([`new_flips`]): ICT's own jaw opening creases 32
//!   triangles at the mouth corners.
//! * **Seams.** Edges across the border of the deformed region: the *mask border* (one end in
//!   the face mask, one outside, which never moves) and the *zero-weight border* (both ends in the
//!   mask, one with weights summing to 0, the other not). A falloff that ends too steeply
//!   stretches or crushes these edges ([`BorderEdges`], [`max_strain`]).
//! * **Lip gap.** The distance between the upper and the lower lip's inner rim at the middle of
//!   the mouth ([`LipRim`]): glued lips keep it at rest while the truth opens.
//!
//! Offline (score, tests): these functions allocate and are not for the per-frame path.

use glam::{DVec3, Vec3};

use super::{
    cluster, ClusterError, ClusterInput, ClusterOptions, ClusterWeights, Followers, JawError, Lbs,
    LbsError,
};
use crate::retarget::{LengthMismatch, RbfOptions, RetargetError, RetargetOutput, Retargeter};
use crate::rig::blendshapes::BlendError;
use crate::rig::{Blendshapes, Mesh, Rig, Tags};

/// A rest triangle with less area than this (m²) has no reliable normal and is never counted.
const DEGENERATE_AREA: f64 = 1e-14;

fn normal(t: &[u32; 3], p: &[Vec3]) -> DVec3 {
    let [a, b, c] = t.map(|v| p[v as usize].as_dvec3());
    (b - a).cross(c - a)
}

/// Indices of the triangles folded over between `rest` and `deformed` (full meshes, same length
/// as the positions the triangles index). Degenerate rest triangles are skipped.
pub fn flipped_triangles(triangles: &[[u32; 3]], rest: &[Vec3], deformed: &[Vec3]) -> Vec<usize> {
    triangles
        .iter()
        .enumerate()
        .filter(|(_, t)| {
            let n0 = normal(t, rest);
            n0.length() * 0.5 > DEGENERATE_AREA && n0.dot(normal(t, deformed)) <= 0.0
        })
        .map(|(i, _)| i)
        .collect()
}

/// The triangles folded in `deformed` that are not folded in `truth` (when given).
pub fn new_flips(
    triangles: &[[u32; 3]],
    rest: &[Vec3],
    deformed: &[Vec3],
    truth: Option<&[Vec3]>,
) -> Vec<usize> {
    let ours = flipped_triangles(triangles, rest, deformed);
    match truth {
        None => ours,
        Some(truth) => {
            let theirs = flipped_triangles(triangles, rest, truth);
            ours.into_iter()
                .filter(|i| theirs.binary_search(i).is_err())
                .collect()
        }
    }
}

/// The triangles with at least one vertex in the mask (the only ones a deformation can fold).
pub fn mask_triangles(mesh: &Mesh, in_mask: &[bool]) -> Vec<[u32; 3]> {
    mesh.triangles
        .iter()
        .filter(|t| t.iter().any(|&v| in_mask.get(v as usize) == Some(&true)))
        .copied()
        .collect()
}

/// The edges across the border of the deformed region (each once, ends in ascending order).
#[derive(Debug, Clone, PartialEq, Default)]
pub struct BorderEdges {
    /// One end in the mask, the other outside (mouth and eye rims, the outline of the face).
    pub mask: Vec<[u32; 2]>,
    /// Both ends in the mask, one with weights summing to 0 and the other not.
    pub zero_weight: Vec<[u32; 2]>,
}

impl BorderEdges {
    /// Finds the border edges of `weights` on `mesh`.
    pub fn new(mesh: &Mesh, weights: &ClusterWeights) -> BorderEdges {
        let n = mesh.positions.len();
        // Σw per vertex: None outside the mask.
        let mut sum: Vec<Option<f32>> = vec![None; n];
        let k = weights.k();
        for (j, &v) in weights.mask().iter().enumerate() {
            if let Some(s) = sum.get_mut(v as usize) {
                *s = Some(weights.weights()[j * k..(j + 1) * k].iter().sum());
            }
        }
        let mut edges: Vec<[u32; 2]> = mesh
            .triangles
            .iter()
            .flat_map(|t| [[t[0], t[1]], [t[1], t[2]], [t[2], t[0]]])
            .filter(|e| e[0] != e[1] && e.iter().all(|&v| (v as usize) < n))
            .map(|[a, b]| [a.min(b), a.max(b)])
            .collect();
        edges.sort_unstable();
        edges.dedup();
        let mut out = BorderEdges::default();
        for e in edges {
            match (sum[e[0] as usize], sum[e[1] as usize]) {
                (Some(_), None) | (None, Some(_)) => out.mask.push(e),
                (Some(a), Some(b)) if (a == 0.0) != (b == 0.0) => out.zero_weight.push(e),
                _ => {}
            }
        }
        out
    }
}

/// The largest strain `|ℓ_deformed / ℓ_rest − 1|` over `edges` (0 for none). Edges shorter than
/// 10 µm at rest are skipped (their ratio is noise).
pub fn max_strain(edges: &[[u32; 2]], rest: &[Vec3], deformed: &[Vec3]) -> f64 {
    edges
        .iter()
        .filter_map(|&[a, b]| {
            let l0 = rest[a as usize]
                .as_dvec3()
                .distance(rest[b as usize].as_dvec3());
            let l1 = deformed[a as usize]
                .as_dvec3()
                .distance(deformed[b as usize].as_dvec3());
            if l0 > 1e-5 {
                Some((l1 / l0 - 1.0).abs())
            } else {
                None
            }
        })
        .fold(0.0, f64::max)
}

/// The inner rim of the lips at the middle of the mouth: the mask-boundary vertices tagged
/// `upper_lip` / `lower_lip` nearest to the upper / lower lip's centre feature point.
#[derive(Debug, Clone, PartialEq)]
pub struct LipRim {
    pub upper: Vec<u32>,
    pub lower: Vec<u32>,
}

impl LipRim {
    /// Vertices per rim side averaged into its centre.
    pub const PER_SIDE: usize = 3;

    /// Finds the rim on a mesh whose mask (`in_mask`) cuts the mouth open, from the vertices of
    /// the upper and lower lip centre feature points. `None` when either lip has no tagged
    /// boundary vertex (a mask that does not open the mouth).
    pub fn new(
        mesh: &Mesh,
        in_mask: &[bool],
        vertex_tags: &[Tags],
        upper_centre: u32,
        lower_centre: u32,
    ) -> Option<LipRim> {
        let n = mesh.positions.len();
        let inside = |v: u32| in_mask.get(v as usize) == Some(&true);
        let mut boundary = vec![false; n];
        for [a, b] in super::cluster::boundary_edges(mesh, inside) {
            boundary[a as usize] = true;
            boundary[b as usize] = true;
        }
        let tag = |v: usize| vertex_tags.get(v).copied().unwrap_or(Tags::NONE);
        let side = |t: Tags, centre: u32| -> Vec<u32> {
            let Some(c) = mesh.positions.get(centre as usize).map(|p| p.as_dvec3()) else {
                return Vec::new();
            };
            let mut rim: Vec<(f64, u32)> = (0..n)
                .filter(|&v| boundary[v] && tag(v).contains(t))
                .map(|v| (mesh.positions[v].as_dvec3().distance(c), v as u32))
                .collect();
            rim.sort_by(|a, b| a.0.total_cmp(&b.0));
            rim.into_iter()
                .take(Self::PER_SIDE)
                .map(|(_, v)| v)
                .collect()
        };
        let (upper, lower) = (
            side(Tags::UPPER_LIP, upper_centre),
            side(Tags::LOWER_LIP, lower_centre),
        );
        (!upper.is_empty() && !lower.is_empty()).then_some(LipRim { upper, lower })
    }

    /// The lip gap of a full mesh: the distance between the two rim centres (m).
    pub fn gap(&self, positions: &[Vec3]) -> f64 {
        let centre = |vs: &[u32]| {
            vs.iter()
                .map(|&v| positions[v as usize].as_dvec3())
                .sum::<DVec3>()
                / vs.len() as f64
        };
        centre(&self.upper).distance(centre(&self.lower))
    }
}

/// The fold and seam figures of one deformed frame ([`FrameCheck::frame`]).
#[derive(Debug, Clone, Copy, PartialEq, Default)]
pub struct FrameGeometry {
    /// Triangles folded in the result (and, with a truth, not folded in the truth).
    pub flips: usize,
    /// Of those, the ones with a vertex outside the mask (folded against the still mesh).
    pub flips_at_mask_border: usize,
    /// Largest strain of a mask-border edge in the result, and in the truth (0 without one).
    pub mask_border_strain: f64,
    pub mask_border_strain_truth: f64,
    /// Largest strain of a zero-weight-border edge in the result, and in the truth.
    pub zero_border_strain: f64,
    pub zero_border_strain_truth: f64,
}

/// Set-up for checking many frames of one deformer: the triangles it can fold and its border
/// edges.
#[derive(Debug, Clone)]
pub struct FrameCheck {
    triangles: Vec<[u32; 3]>,
    /// Per entry of `triangles`: does it have a vertex outside the mask.
    at_border: Vec<bool>,
    pub border: BorderEdges,
}

impl FrameCheck {
    /// For the deformer built from `weights` over `mesh`.
    pub fn new(mesh: &Mesh, weights: &ClusterWeights) -> FrameCheck {
        let mut in_mask = vec![false; mesh.positions.len()];
        for &v in weights.mask() {
            if let Some(m) = in_mask.get_mut(v as usize) {
                *m = true;
            }
        }
        let triangles = mask_triangles(mesh, &in_mask);
        let at_border = triangles
            .iter()
            .map(|t| t.iter().any(|&v| !in_mask[v as usize]))
            .collect();
        FrameCheck {
            triangles,
            at_border,
            border: BorderEdges::new(mesh, weights),
        }
    }

    /// The figures of one frame: `rest`, `deformed` and `truth` are full meshes.
    pub fn frame(&self, rest: &[Vec3], deformed: &[Vec3], truth: Option<&[Vec3]>) -> FrameGeometry {
        let flips = new_flips(&self.triangles, rest, deformed, truth);
        let strain =
            |edges: &[[u32; 2]], p: Option<&[Vec3]>| p.map_or(0.0, |p| max_strain(edges, rest, p));
        FrameGeometry {
            flips: flips.len(),
            flips_at_mask_border: flips.iter().filter(|&&i| self.at_border[i]).count(),
            mask_border_strain: strain(&self.border.mask, Some(deformed)),
            mask_border_strain_truth: strain(&self.border.mask, truth),
            zero_border_strain: strain(&self.border.zero_weight, Some(deformed)),
            zero_border_strain_truth: strain(&self.border.zero_weight, truth),
        }
    }
}

/// An avatar driven by a blendshape performer (ICT-FaceKit's shapes over the actor rig's mesh):
/// per expression, the deformed full avatar mesh, through the live path (head stabilisation, RBF
/// onto the avatar, LBS). The offline counterpart of a take replayed onto the avatar, for the
/// checks above, the fold tests and the pictures (`examples/face_pictures.rs`).
#[derive(Debug, Clone)]
pub struct Driven {
    /// The avatar's weights under the clustering options used.
    pub weights: ClusterWeights,
    /// Per expression, every avatar vertex.
    pub frames: Vec<Vec<Vec3>>,
}

/// Why [`drive`] failed.
#[derive(Debug, Clone, PartialEq)]
pub enum DriveError {
    /// The avatar lacks a feature point of the actor (by name).
    MissingFeaturePoint(String),
    Cluster(ClusterError),
    Lbs(LbsError),
    Jaw(JawError),
    Retarget(RetargetError),
    Blend(BlendError),
    Buffer(LengthMismatch),
}

impl std::fmt::Display for DriveError {
    fn fmt(&self, f: &mut std::fmt::Formatter<'_>) -> std::fmt::Result {
        match self {
            DriveError::MissingFeaturePoint(n) => {
                write!(f, "the avatar has no feature point {n:?}")
            }
            DriveError::Cluster(e) => write!(f, "clustering: {e}"),
            DriveError::Lbs(e) => write!(f, "LBS set-up: {e}"),
            DriveError::Jaw(e) => write!(f, "jaw set-up: {e}"),
            DriveError::Retarget(e) => write!(f, "retargeting set-up: {e}"),
            DriveError::Blend(e) => write!(f, "blendshapes: {e}"),
            DriveError::Buffer(e) => e.fmt(f),
        }
    }
}

impl std::error::Error for DriveError {}

/// Drives `avatar` with `actor` (whose mesh `shapes` are over) making each expression in
/// `weights` (blend weights over `shapes`), clustered with `opts`. Feature points are matched by
/// name. Allocates (offline).
pub fn drive(
    actor: &Rig,
    shapes: &Blendshapes,
    expressions: &[Vec<f32>],
    avatar: &Rig,
    opts: ClusterOptions,
) -> Result<Driven, DriveError> {
    drive_extended(actor, shapes, expressions, avatar, opts, Followers::NONE)
}

/// [`drive`] with the weights extended to what `followers` turns on (sockets, the jaw, the upper
/// lashes' turns, lid pieces: [`super::follow`], as the bridge sets them up; [`Followers::DEFAULT`] is the bridge's
/// default deformation).
pub fn drive_extended(
    actor: &Rig,
    shapes: &Blendshapes,
    expressions: &[Vec<f32>],
    avatar: &Rig,
    opts: ClusterOptions,
    followers: Followers,
) -> Result<Driven, DriveError> {
    let fpv = avatar.fp_vertices();
    let weights = cluster(
        ClusterInput {
            mesh: &avatar.mesh,
            fp_vertices: &fpv,
            mask: &avatar.mask,
            vertex_tags: &avatar.vertex_tags,
            fp_tags: &avatar.fp_tags,
            stable: &avatar.stable,
        },
        opts,
    )
    .map_err(DriveError::Cluster)?;
    let all: Vec<usize> = (0..avatar.fp_count()).collect();
    let (weights, jaw) =
        super::follow(avatar, &weights, &all, followers).map_err(DriveError::Jaw)?;
    let lbs = Lbs::new(&avatar.mesh.positions, &weights).map_err(DriveError::Lbs)?;
    let lids = if followers.lid_stop {
        super::LidStop::new(
            &avatar.mesh,
            &weights,
            &lbs,
            jaw.as_ref(),
            &avatar.fp_tags,
            &avatar.fp_positions(),
        )
    } else {
        super::LidStop::none()
    };
    let order = actor
        .fp_names()
        .iter()
        .map(|n| {
            avatar
                .fp_index(n)
                .ok_or_else(|| DriveError::MissingFeaturePoint(n.to_string()))
        })
        .collect::<Result<Vec<usize>, _>>()?;
    let t0_all = avatar.fp_positions();
    let t0: Vec<Vec3> = order.iter().map(|&i| t0_all[i]).collect();
    let s0 = actor.fp_positions();
    let mut r = Retargeter::new(&s0, &t0, &actor.stable, RbfOptions::default())
        .map_err(DriveError::Retarget)?;
    let actor_fpv = actor.fp_vertices();
    let mut blended = vec![Vec3::ZERO; actor.mesh.positions.len()];
    let mut out = RetargetOutput::new(s0.len());
    let mut d = vec![Vec3::ZERO; lbs.fp_count()];
    let mut s = vec![Vec3::ZERO; s0.len()];
    let mut frames = Vec::with_capacity(expressions.len());
    for w in expressions {
        shapes
            .blend_into(w, &actor.mesh.positions, &mut blended)
            .map_err(DriveError::Blend)?;
        for (p, &v) in s.iter_mut().zip(&actor_fpv) {
            *p = blended.get(v as usize).copied().unwrap_or(Vec3::NAN);
        }
        r.solve_into(&s, &mut out).map_err(DriveError::Buffer)?;
        for (j, &i) in order.iter().enumerate() {
            d[i] = out.displacements[j];
        }
        lids.apply(&mut d);
        if let Some(j) = &jaw {
            j.drive_into(&mut d).map_err(DriveError::Buffer)?;
        }
        let mut mesh = vec![Vec3::ZERO; avatar.mesh.positions.len()];
        lbs.deform_into(&d, &mut mesh).map_err(DriveError::Buffer)?;
        frames.push(mesh);
    }
    Ok(Driven { weights, frames })
}

#[cfg(test)]
mod tests {
    use super::*;

    fn quad() -> Mesh {
        Mesh {
            positions: vec![
                Vec3::new(0.0, 0.0, 0.0),
                Vec3::new(0.01, 0.0, 0.0),
                Vec3::new(0.01, 0.01, 0.0),
                Vec3::new(0.0, 0.01, 0.0),
            ],
            triangles: vec![[0, 1, 2], [0, 2, 3]],
        }
    }

    #[test]
    fn a_vertex_pushed_across_its_opposite_edge_folds_both_of_its_triangles() {
        let m = quad();
        let mut d = m.positions.clone();
        assert!(flipped_triangles(&m.triangles, &m.positions, &d).is_empty());
        // Vertex 2 pushed past the diagonal's far side: triangle 0 (0,1,2) turns over.
        d[2] = Vec3::new(-0.005, -0.005, 0.0);
        assert_eq!(
            flipped_triangles(&m.triangles, &m.positions, &d),
            vec![0, 1]
        );
        // Against a truth that folds the same way, nothing new.
        assert!(new_flips(&m.triangles, &m.positions, &d, Some(&d)).is_empty());
        assert_eq!(
            new_flips(&m.triangles, &m.positions, &d, Some(&m.positions)),
            vec![0, 1]
        );
        // A rigid motion folds nothing; a degenerate rest triangle is never counted.
        let moved: Vec<Vec3> = m.positions.iter().map(|p| *p + Vec3::ONE).collect();
        assert!(flipped_triangles(&m.triangles, &m.positions, &moved).is_empty());
        let flat = vec![Vec3::ZERO; 4];
        assert!(flipped_triangles(&m.triangles, &flat, &d).is_empty());
    }

    #[test]
    fn border_edges_and_strain() {
        let m = quad();
        // Mask {0, 1, 2}; vertex 2 has zero weight.
        let w = ClusterWeights::from_parts(4, 1, 1, vec![0, 1, 2], vec![0; 3], vec![1.0, 0.5, 0.0])
            .unwrap();
        let b = BorderEdges::new(&m, &w);
        assert_eq!(b.mask, vec![[0, 3], [2, 3]]);
        assert_eq!(b.zero_weight, vec![[0, 2], [1, 2]]);
        let mut d = m.positions.clone();
        d[0].x -= 0.005; // edge 0-3 (1 cm) becomes sqrt(1 + 0.25) cm
        let s = max_strain(&b.mask, &m.positions, &d);
        assert!((s - (1.25f64.sqrt() - 1.0)).abs() < 1e-6, "{s}");
        assert_eq!(max_strain(&[], &m.positions, &d), 0.0);
    }

    #[test]
    fn lip_rim_gap_follows_the_rims() {
        // Two strips of three rows, upper (y = 5, 1.5, 1 cm) and lower (mirrored); the mouth
        // between them is not meshed, so the facing rows (y = ±1 cm) are the inner rims and the
        // outer rows (±5 cm) the far boundary. The centre points sit on the middle rows.
        let mut positions = Vec::new();
        for y in [0.05f32, 0.015, 0.01, -0.01, -0.015, -0.05] {
            for x in 0..5 {
                positions.push(Vec3::new(x as f32 * 0.01, y, 0.0));
            }
        }
        let mut triangles = Vec::new();
        for r in [0u32, 1, 3, 4] {
            for c in 0..4u32 {
                let (a, b) = (r * 5 + c, (r + 1) * 5 + c);
                triangles.push([a, b, b + 1]);
                triangles.push([a, b + 1, a + 1]);
            }
        }
        let m = Mesh {
            positions,
            triangles,
        };
        let tags: Vec<Tags> = (0..30)
            .map(|v| {
                if v < 15 {
                    Tags::UPPER_LIP
                } else {
                    Tags::LOWER_LIP
                }
            })
            .collect();
        let rim = LipRim::new(&m, &[true; 30], &tags, 7, 22).unwrap();
        assert_eq!(rim.upper.len(), LipRim::PER_SIDE);
        assert!(rim.upper.iter().all(|v| (10..15).contains(v)), "{rim:?}");
        assert!(rim.lower.iter().all(|v| (15..20).contains(v)), "{rim:?}");
        assert!((rim.gap(&m.positions) - 0.02).abs() < 1e-7);
        let mut open = m.positions.clone();
        for p in &mut open[15..] {
            p.y -= 0.01;
        }
        assert!((rim.gap(&open) - 0.03).abs() < 1e-7);
        // No lip tags: no rim.
        assert!(LipRim::new(&m, &[true; 30], &[], 7, 22).is_none());
    }
}
