//! Parts outside the mask that move rigidly: the lower jaw's teeth, gums and tongue
//! (docs/method.md §3, "A jaw that turns").
//!
//! A jaw part turns about a hinge (a pivot and an axis, from the rig) by an angle that each frame
//! takes from the turn of the *driver* feature points about the same hinge, times a gain. A
//! rigid turn is not a blend of marker displacements, but it is an affine map, so it is one of
//! three *virtual* feature points: a triangle (the *cage*) in the plane through the pivot normal
//! to the axis, around the parts' projections onto it. Each part vertex gets the barycentric
//! coordinates of its projection as LBS weights on the three cage points (all in `[0, 1]`,
//! summing to 1), and each frame [`JawHinge::drive_into`] writes the cage points' displacements
//! under the turn after the markers' displacements. Since a turn about the axis moves every
//! point of a line parallel to the axis alike and barycentric coordinates reproduce affine
//! maps, the LBS then moves each part vertex exactly as the turn does (up to the weights'
//! 2⁻¹⁵ quantisation: a few µm). So every consumer of the weights — the LBS, the mesh16 sink's
//! [`super::MaskOffsets`], the fold checks — moves the parts with no other change, given the
//! longer displacement array.

use glam::{DVec2, DVec3, Quat, Vec3};

use super::cluster::{with_extra_rows, with_lid_followers, with_skirt, ClusterWeights};
use crate::retarget::LengthMismatch;
use crate::rig::{Mesh, Rig};

/// What moves beside the face mask ([`follow`]; the bridge's `[solver]` `jaw`, `lid_followers`,
/// `skirt_mm` in docs/bridge.md). An avatar without such parts is unchanged by them.
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct Followers {
    /// The rig's `[jaw]` parts (lower teeth, gums, tongue) turn with the jaw
    /// ([`with_jaw`]). On by default.
    pub jaw: bool,
    /// Loose pieces on the eyelids (ICT's lid shells and lashes) follow the lid margin
    /// ([`with_lid_followers`]). Off by default.
    pub lid_followers: bool,
    /// The mouth and eye sockets follow the rims over this depth, metres (0 = off, the default;
    /// [`with_skirt`]).
    pub skirt: f32,
}

impl Followers {
    /// The default: the jaw only.
    pub const DEFAULT: Followers = Followers {
        jaw: true,
        lid_followers: false,
        skirt: 0.0,
    };
    /// Nothing beside the mask (the deformation before session 6).
    pub const NONE: Followers = Followers {
        jaw: false,
        lid_followers: false,
        skirt: 0.0,
    };
}

impl Default for Followers {
    fn default() -> Self {
        Followers::DEFAULT
    }
}

/// Extends an avatar's mask weights (feature point `j` = the avatar's `order[j]`) to what
/// `followers` turns on: the sockets ([`with_skirt`]), the lid pieces
/// ([`with_lid_followers`]), then the rig's `[jaw]` parts ([`with_jaw`]; its drivers that
/// `order` leaves out do not drive it). The hinge comes back when the jaw follows. Set-up only.
pub fn follow(
    avatar: &Rig,
    weights: &ClusterWeights,
    order: &[usize],
    followers: Followers,
) -> Result<(ClusterWeights, Option<JawHinge>), JawError> {
    let mut weights = with_skirt(&avatar.mesh, weights, followers.skirt);
    if followers.lid_followers {
        weights = with_lid_followers(&avatar.mesh, &weights, &avatar.vertex_tags);
    }
    let Some(parts) = avatar.jaw.as_ref().filter(|_| followers.jaw) else {
        return Ok((weights, None));
    };
    let drivers: Vec<u32> = parts
        .drivers
        .iter()
        .filter_map(|d| order.iter().position(|o| o == d).map(|j| j as u32))
        .collect();
    let rest: Vec<Vec3> = order
        .iter()
        .map(|&i| {
            avatar
                .feature_points
                .get(i)
                .map_or(Vec3::NAN, |f| f.position)
        })
        .collect();
    let partial = if parts.socket > 0.0 {
        socket_shares(avatar, &weights, &parts.vertices, f64::from(parts.socket))
    } else {
        Vec::new()
    };
    let input = JawInput {
        vertices: &parts.vertices,
        pivot: parts.pivot,
        axis: parts.axis,
        drivers: &drivers,
        gain: parts.gain,
        partial: &partial,
    };
    let (w, hinge) = with_jaw(&avatar.mesh, &weights, &rest, input)?;
    Ok((w, Some(hinge)))
}

/// Virtual feature points a [`JawHinge`] adds (the cage's corners).
pub const JAW_CAGE: usize = 3;

/// At most this many driver feature points.
pub const MAX_JAW_DRIVERS: usize = 8;

/// The largest turn (radians) the jaw is given: 50°, beyond a human jaw's ~40° opening, so a wild
/// marker cannot spin the teeth round the head.
pub const MAX_JAW_TURN: f32 = 0.872_664_6;

/// The jaw of a rig, for [`with_jaw`] (plain, independent of the rig file).
#[derive(Debug, Clone, Copy)]
pub struct JawInput<'a> {
    /// The vertices that turn with the jaw.
    pub vertices: &'a [u32],
    /// A point of the hinge axis (metres).
    pub pivot: Vec3,
    /// The hinge's direction; a positive (right-handed) turn opens the mouth.
    pub axis: Vec3,
    /// Feature points (indices of the weights) whose turn gives the jaw's.
    pub drivers: &'a [u32],
    /// The jaw turns `gain` times the drivers' turn.
    pub gain: f32,
    /// Vertices that follow the jaw's turn in part, with their share in `(0, 1]` (the mouth
    /// socket's lower half: [`socket_shares`]); the rest of their motion is none.
    pub partial: &'a [(u32, f32)],
}

/// Why a jaw could not be set up.
#[derive(Debug, Clone, Copy, PartialEq)]
pub enum JawError {
    /// No driver, more than [`MAX_JAW_DRIVERS`], or one that is not a feature point.
    Drivers { count: usize },
    /// A driver on the hinge axis (it cannot turn about it) or a non-finite pivot, axis or
    /// gain.
    Degenerate,
    /// A jaw vertex that is not in the mesh.
    VertexOutOfRange { vertex: u32 },
}

impl std::fmt::Display for JawError {
    fn fmt(&self, f: &mut std::fmt::Formatter<'_>) -> std::fmt::Result {
        match *self {
            JawError::Drivers { count } => write!(
                f,
                "the jaw needs 1 to {MAX_JAW_DRIVERS} driver feature points, got {count} (or one that is not a feature point)"
            ),
            JawError::Degenerate => write!(
                f,
                "the jaw's hinge is degenerate (a driver on the axis, or a non-finite pivot, axis or gain)"
            ),
            JawError::VertexOutOfRange { vertex } => {
                write!(f, "jaw vertex {vertex} is not in the mesh")
            }
        }
    }
}

impl std::error::Error for JawError {}

/// The per-frame part of a jaw: the hinge, the drivers and the cage ([`with_jaw`] builds it).
/// Small and `Copy`: the solver and every mesh16 sink hold one.
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct JawHinge {
    /// Index of the first cage point in the displacements (= the markers' feature points).
    first: usize,
    count: usize,
    drivers: [u32; MAX_JAW_DRIVERS],
    /// The drivers' rest positions from the pivot, projected onto the hinge plane.
    rest: [Vec3; MAX_JAW_DRIVERS],
    axis: Vec3,
    gain: f32,
    /// The cage's corners from the pivot, in the hinge plane.
    cage: [Vec3; JAW_CAGE],
}

impl JawHinge {
    /// The displacements' length [`JawHinge::drive_into`] needs: the feature points and the cage.
    pub fn fp_count(&self) -> usize {
        self.first + JAW_CAGE
    }

    /// Index of the first cage point in the displacements (the feature points before it).
    pub fn first(&self) -> usize {
        self.first
    }

    /// The jaw's turn (radians, 0 = rest) for the feature-point displacements `d` (their first
    /// [`JawHinge::first`] entries): the drivers' least-squares turn about the hinge, times the
    /// gain, clamped to `0 ..= MAX_JAW_TURN` (a jaw does not close past its bite). Non-finite
    /// displacements give 0.
    pub fn turn(&self, d: &[Vec3]) -> f32 {
        let (mut s, mut c) = (0f32, 0f32);
        for (&i, &u) in self.drivers[..self.count]
            .iter()
            .zip(&self.rest[..self.count])
        {
            let di = d.get(i as usize).copied().unwrap_or(Vec3::ZERO);
            let v = u + di - self.axis * self.axis.dot(di);
            s += self.axis.dot(u.cross(v));
            c += u.dot(v);
        }
        let t = s.atan2(c) * self.gain;
        if t.is_finite() {
            t.clamp(0.0, MAX_JAW_TURN)
        } else {
            0.0
        }
    }

    /// Writes the cage points' displacements (entries `first .. first + 3` of `d`) for the turn
    /// of the feature points' displacements before them, and returns the turn. Per frame: no
    /// allocation.
    pub fn drive_into(&self, d: &mut [Vec3]) -> Result<f32, LengthMismatch> {
        LengthMismatch::check("jaw displacements", self.fp_count(), d.len())?;
        let t = self.turn(d);
        let q = Quat::from_axis_angle(self.axis, t);
        for (o, &p) in d[self.first..].iter_mut().zip(&self.cage) {
            *o = q * p - p;
        }
        Ok(t)
    }
}

/// The mouth socket's share in the jaw's turn: every vertex outside `weights`' mask and the jaw
/// `parts` reached over the mesh's edges (through such vertices only) within `depth` metres of
/// a lower-lip rim vertex (a mask vertex tagged `lower_lip` with an edge to one of them) gets
/// `d_up / (d_up + d_lo) · (1 − (d_lo/depth)²)²`: 1 at the lower rim, 0 at the upper rim
/// (`d_up`, the same path length from the upper-lip rim; infinite when not reached) and towards
/// `depth`, smooth between. So the socket behind the lower lip turns with the jaw and fades to
/// still behind the upper lip, as ICT's truth does. Set-up only.
pub fn socket_shares(
    avatar: &Rig,
    weights: &ClusterWeights,
    parts: &[u32],
    depth: f64,
) -> Vec<(u32, f32)> {
    use std::cmp::Reverse;
    use std::collections::BinaryHeap;
    let mesh = &avatar.mesh;
    let nv = mesh.positions.len();
    if avatar.vertex_tags.len() != nv || depth.is_nan() || depth <= 0.0 {
        return Vec::new();
    }
    let mut taken = vec![false; nv];
    for &v in weights.mask().iter().chain(parts) {
        if let Some(t) = taken.get_mut(v as usize) {
            *t = true;
        }
    }
    let mut adj: Vec<Vec<u32>> = vec![Vec::new(); nv];
    for t in &mesh.triangles {
        if t.iter().any(|&v| v as usize >= nv) {
            continue;
        }
        for e in 0..3 {
            let (a, b) = (t[e], t[(e + 1) % 3]);
            if a != b {
                adj[a as usize].push(b);
                adj[b as usize].push(a);
            }
        }
    }
    let pos = |v: u32| mesh.positions[v as usize].as_dvec3();
    let reach = |tag: crate::rig::Tags| {
        let mut dist = vec![f64::INFINITY; nv];
        let mut heap = BinaryHeap::new();
        for &s in weights.mask() {
            if !avatar.vertex_tags[s as usize].contains(tag) {
                continue;
            }
            for &w in &adj[s as usize] {
                let d = pos(s).distance(pos(w));
                if !taken[w as usize] && d < dist[w as usize] && d < depth {
                    dist[w as usize] = d;
                    heap.push(Reverse((d.to_bits(), w)));
                }
            }
        }
        while let Some(Reverse((bits, v))) = heap.pop() {
            let d = f64::from_bits(bits);
            if d > dist[v as usize] {
                continue;
            }
            for &w in &adj[v as usize] {
                let nd = d + pos(v).distance(pos(w));
                if !taken[w as usize] && nd < dist[w as usize] && nd < depth {
                    dist[w as usize] = nd;
                    heap.push(Reverse((nd.to_bits(), w)));
                }
            }
        }
        dist
    };
    let lo = reach(crate::rig::Tags::LOWER_LIP);
    let up = reach(crate::rig::Tags::UPPER_LIP);
    (0..nv as u32)
        .filter(|&v| lo[v as usize].is_finite())
        .filter_map(|v| {
            let (l, u) = (lo[v as usize], up[v as usize]);
            let split = if u.is_finite() { u / (u + l) } else { 1.0 };
            let t = 1.0 - (l / depth) * (l / depth);
            let f = (split * t * t) as f32;
            (f > 1e-4).then_some((v, f))
        })
        .collect()
}

/// Extends `weights` with a jaw: the parts' vertices (those not already in the mask) get the
/// barycentric weights of the cage (module docs), on [`JAW_CAGE`] feature points numbered after
/// the weights' own. `fp_rest` are the weights' feature points at rest (for the drivers).
/// Set-up only (allocates).
pub fn with_jaw(
    mesh: &Mesh,
    weights: &ClusterWeights,
    fp_rest: &[Vec3],
    jaw: JawInput<'_>,
) -> Result<(ClusterWeights, JawHinge), JawError> {
    let n = weights.fp_count();
    let count = jaw.drivers.len();
    if count == 0
        || count > MAX_JAW_DRIVERS
        || fp_rest.len() != n
        || jaw.drivers.iter().any(|&i| i as usize >= n)
    {
        return Err(JawError::Drivers { count });
    }
    if !(jaw.pivot.is_finite()
        && jaw.axis.is_finite()
        && jaw.axis.length() > 1e-6
        && jaw.gain.is_finite()
        && jaw.gain > 0.0)
    {
        return Err(JawError::Degenerate);
    }
    if let Some(&vertex) = jaw
        .vertices
        .iter()
        .find(|&&v| v as usize >= mesh.positions.len())
    {
        return Err(JawError::VertexOutOfRange { vertex });
    }
    let axis = jaw.axis.as_dvec3().normalize();
    let pivot = jaw.pivot.as_dvec3();
    let e1 = axis.any_orthonormal_vector();
    let e2 = axis.cross(e1);
    let plane = |p: DVec3| DVec2::new((p - pivot).dot(e1), (p - pivot).dot(e2));
    let mut drivers = [0u32; MAX_JAW_DRIVERS];
    let mut rest = [Vec3::ZERO; MAX_JAW_DRIVERS];
    for (j, &i) in jaw.drivers.iter().enumerate() {
        let u = plane(fp_rest[i as usize].as_dvec3());
        if !(u.is_finite() && u.length() > 1e-4) {
            return Err(JawError::Degenerate);
        }
        drivers[j] = i;
        rest[j] = (e1 * u.x + e2 * u.y).as_vec3();
    }
    let mut vertices: Vec<u32> = jaw
        .vertices
        .iter()
        .copied()
        .filter(|&v| weights.of_vertex(v).is_none())
        .collect();
    vertices.sort_unstable();
    vertices.dedup();
    let mut share = vec![1f32; vertices.len()];
    let mut partial: Vec<(u32, f32)> = jaw
        .partial
        .iter()
        .copied()
        .filter(|&(v, f)| {
            (v as usize) < mesh.positions.len()
                && weights.of_vertex(v).is_none()
                && vertices.binary_search(&v).is_err()
                && f > 0.0
        })
        .collect();
    partial.sort_unstable_by_key(|p| p.0);
    partial.dedup_by_key(|p| p.0);
    for (v, f) in partial {
        let at = vertices.partition_point(|&u| u < v);
        vertices.insert(at, v);
        share.insert(at, f.min(1.0));
    }
    // The cage: a triangle around the parts' projections with 1 cm to spare: base below the box
    // reaching half its width past either side, apex twice its height above the base.
    let (mut lo, mut hi) = (DVec2::splat(f64::INFINITY), DVec2::splat(f64::NEG_INFINITY));
    for &v in &vertices {
        let p = plane(mesh.positions[v as usize].as_dvec3());
        lo = lo.min(p);
        hi = hi.max(p);
    }
    if vertices.is_empty() {
        (lo, hi) = (DVec2::ZERO, DVec2::ZERO);
    }
    let (lo, hi) = (lo - 0.01, hi + 0.01);
    let (w, h) = (hi.x - lo.x, hi.y - lo.y);
    let corners = [
        DVec2::new(lo.x - 0.5 * w, lo.y),
        DVec2::new(hi.x + 0.5 * w, lo.y),
        DVec2::new(0.5 * (lo.x + hi.x), lo.y + 2.0 * h),
    ];
    let [a, b, c] = corners;
    let area = (b - a).perp_dot(c - a);
    let first = n as u32;
    let rows: Vec<(u32, Vec<(u32, f32)>)> = vertices
        .iter()
        .zip(&share)
        .map(|(&v, &f)| {
            let p = plane(mesh.positions[v as usize].as_dvec3());
            let la = (b - p).perp_dot(c - p) / area;
            let lb = (c - p).perp_dot(a - p) / area;
            let lc = 1.0 - la - lb;
            let slots = [la, lb, lc]
                .iter()
                .enumerate()
                .map(|(j, &l)| (first + j as u32, f * l.clamp(0.0, 1.0) as f32))
                .collect();
            (v, slots)
        })
        .collect();
    let hinge = JawHinge {
        first: n,
        count,
        drivers,
        rest,
        axis: axis.as_vec3(),
        gain: jaw.gain,
        cage: corners.map(|q| (e1 * q.x + e2 * q.y).as_vec3()),
    };
    Ok((with_extra_rows(weights, JAW_CAGE, &rows), hinge))
}

#[cfg(test)]
mod tests {
    use super::*;
    use crate::deform::Lbs;

    /// A box of points behind two "skin" feature points, turned by the hinge: the LBS over the
    /// cage moves every part vertex as the rotation does.
    #[test]
    fn the_cage_turns_the_parts_rigidly() {
        let mut positions = vec![Vec3::new(0.0, -0.05, 0.1), Vec3::new(0.0, 0.05, 0.1)];
        for i in 0..50 {
            let f = i as f32;
            positions.push(Vec3::new(
                0.03 * (f * 0.37).sin(),
                -0.04 + 0.001 * f,
                0.05 + 0.02 * (f * 0.11).cos(),
            ));
        }
        let mesh = Mesh {
            positions,
            triangles: vec![],
        };
        let weights =
            ClusterWeights::from_parts(52, 2, 4, vec![0, 1], vec![0; 8], vec![0.0; 8]).unwrap();
        let parts: Vec<u32> = (2..52).collect();
        let pivot = Vec3::new(0.0, 0.0, 0.01);
        let (w, hinge) = with_jaw(
            &mesh,
            &weights,
            &mesh.positions[..2],
            JawInput {
                vertices: &parts,
                pivot,
                axis: Vec3::X,
                drivers: &[0],
                gain: 1.0,
                partial: &[],
            },
        )
        .unwrap();
        assert_eq!(w.fp_count(), 2 + JAW_CAGE);
        assert_eq!(w.mask().len(), 52);
        assert!(w.weights().iter().all(|&x| (0.0..=1.0).contains(&x)));
        let lbs = Lbs::new(&mesh.positions, &w).unwrap();
        // The chin (feature point 0) turns 20° about +X through the pivot: down and back.
        let turn = 20f32.to_radians();
        let q = Quat::from_axis_angle(Vec3::X, turn);
        let chin = mesh.positions[0];
        let mut d = vec![Vec3::ZERO; hinge.fp_count()];
        d[0] = q * (chin - pivot) + pivot - chin;
        assert!(d[0].y < 0.0 && d[0].z < 0.0, "{:?}", d[0]);
        let got = hinge.drive_into(&mut d).unwrap();
        assert!((got - turn).abs() < 1e-5, "{got}");
        let mut out = vec![Vec3::ZERO; 52];
        lbs.deform_into(&d, &mut out).unwrap();
        for (v, (o, &p)) in out.iter().zip(&mesh.positions).enumerate().skip(2) {
            let want = q * (p - pivot) + pivot;
            assert!(o.distance(want) < 5e-6, "{v}: {o:?} {want:?}");
        }
        // Closing past the bite is clamped to rest, and garbage gives rest.
        d[0] = -d[0];
        assert_eq!(hinge.drive_into(&mut d).unwrap(), 0.0);
        d[0] = Vec3::NAN;
        assert_eq!(hinge.drive_into(&mut d).unwrap(), 0.0);
        assert!(d[2..].iter().all(|x| *x == Vec3::ZERO));
        assert!(hinge.drive_into(&mut d[..3]).is_err());
    }
}
