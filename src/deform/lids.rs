//! The lids stop where the avatar's eye closes (docs/method.md §3, "Lids that stop at the
//! closed eye").
//!
//! The RBF maps the actor's lid motion into the avatar's proportions as a whole face: where the
//! avatar's eye is smaller than the actor's relative to the face (MediaPipe's is 6.7 mm open
//! between its lid margins, its upper-lid point one ring above the margin; the ICT performer's
//! upper-lid point travels 9.3 mm on it at a blink), the upper lid passes the lower one and the
//! triangles that close the eye fold. A real lid stops at the other lid.
//!
//! **Set-up** ([`LidStop::new`]): per eye (an `upper_lid` and a `lower_lid` feature point of the
//! same side), the *closing travel* `C`: how far the upper-lid point can move towards the
//! lower-lid point, along the line between them at rest (`e`), before any triangle of the
//! avatar's mesh turns over under the avatar's own deformation (the LBS of these weights and the
//! hinges chained after the feature points, e.g. the upper lashes' turn). It is found by
//! deforming the mesh with that one displacement, in 0.1 mm steps up to twice the points'
//! distance and then by bisection to 1 µm. The first triangle to turn over is the one whose
//! corners on the upper and on the lower lid meet: `C` is where the eye is closed, for whatever
//! mesh the avatar has (MediaPipe's closing triangles, ICT's eye socket lining following its lid
//! rims, Lee Perry-Smith's eye surface). An eye whose lids fold nothing within that range (a mask
//! with a hole and nothing behind it) gets no stop.
//!
//! **Per frame** ([`LidStop::apply`], no allocation): the lids' relative travel towards each
//! other along `e`, `r = (d_u − d_l)·e`; past `C` the excess `r − C` is taken back from the
//! lids in proportion to how far each moved towards the other. Everything else about the
//! displacements is left as it is: a lid that is not closing is never touched, and the other
//! feature points are not read.

use std::collections::HashMap;

use glam::{DVec3, Vec3};

use super::cluster::ClusterWeights;
use super::lbs::Lbs;
use super::parts::JawHinge;
use crate::rig::{Mesh, Tags};

/// One eye's stop: feature-point indices (into the displacements), the closing direction at
/// rest (unit, upper → lower) and the closing travel (metres).
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct LidEye {
    pub upper: usize,
    pub lower: usize,
    pub dir: Vec3,
    pub closing: f32,
    /// The eye's closing triangles in [`LidStop`]'s guard (range into its triangles).
    tris: (u32, u32),
}

/// One vertex of a guarded triangle: rest position and its `k` LBS slots.
#[derive(Debug, Clone, Copy, PartialEq)]
struct GuardVertex {
    rest: Vec3,
    /// First slot in [`LidStop::slots`].
    slots: u32,
}

/// The stops of an avatar's eyes (see the module documentation). Empty: nothing is stopped.
#[derive(Debug, Clone, Default, PartialEq)]
pub struct LidStop {
    eyes: Vec<LidEye>,
    /// The guarded triangles (indices into `vertices`) and their rest normals.
    tris: Vec<([u32; 3], Vec3)>,
    vertices: Vec<GuardVertex>,
    /// `k` (feature point, weight) per guarded vertex.
    slots: Vec<(u32, f32)>,
    k: usize,
}

/// A guarded triangle must keep this share of its rest area (projected on its rest normal):
/// the margin for the f32 blend and the 2⁻¹⁵ quantisation of the LBS weights.
const KEEP: f32 = 0.01;
/// How far past the closing travel the triangles it protects are looked for (metres).
const GUARD_RANGE: f32 = 3e-3;
/// Bisection steps of the per-frame guard.
const GUARD_BISECT: usize = 12;

/// Search step of the closing travel (metres).
const STEP: f32 = 1e-4;
/// Bisection steps after the first fold is bracketed (0.1 mm / 2^7 < 1 µm).
const BISECT: usize = 7;

impl LidStop {
    /// No stop.
    pub fn none() -> LidStop {
        LidStop::default()
    }

    /// Finds each eye's closing travel on `mesh` deformed by `lbs` (and `hinge`, whose points
    /// come after the feature points). `fp_tags` and `rest` are the feature points' tags and
    /// neutral positions in the displacements' order. Set-up only: allocates, and deforms the
    /// mesh a few hundred times per eye (tens of milliseconds on ICT).
    pub fn new(
        mesh: &Mesh,
        weights: &ClusterWeights,
        lbs: &Lbs,
        hinge: Option<&JawHinge>,
        fp_tags: &[Tags],
        rest: &[Vec3],
    ) -> LidStop {
        let mut stop = LidStop {
            k: weights.k(),
            ..LidStop::default()
        };
        let mut local: HashMap<u32, u32> = HashMap::new();
        // A vertex outside the weights stays still: no slot moves it.
        let still = (vec![0u32; weights.k()], vec![0f32; weights.k()]);
        let side = |t: Tags| t.0 & (Tags::LEFT.0 | Tags::RIGHT.0);
        for (u, tu) in fp_tags.iter().enumerate() {
            if !tu.contains(Tags::UPPER_LID) || u >= rest.len() {
                continue;
            }
            // The nearest lower-lid point of the same side.
            let lower = fp_tags
                .iter()
                .enumerate()
                .filter(|(l, tl)| {
                    *l < rest.len() && tl.contains(Tags::LOWER_LID) && side(**tl) == side(*tu)
                })
                .map(|(l, _)| l)
                .min_by(|&a, &b| {
                    let da = rest[a].distance_squared(rest[u]);
                    let db = rest[b].distance_squared(rest[u]);
                    da.total_cmp(&db)
                });
            let Some(l) = lower else { continue };
            let gap = rest[l] - rest[u];
            if gap.length() <= 0.0 || !gap.is_finite() {
                continue;
            }
            let dir = gap.normalize();
            let Some((closing, folding)) =
                closing_travel(mesh, lbs, hinge, u, dir, 2.0 * gap.length())
            else {
                continue;
            };
            // The guard: the triangles that fold first past the closing travel, when every
            // corner moves with feature points only (the LBS rows of the mask and what copies
            // them; a hinge's turned pieces cannot fold).
            let first = stop.tris.len() as u32;
            for t in folding {
                let tri = mesh.triangles[t];
                let rows: Vec<(&[u32], &[f32])> = tri
                    .iter()
                    .map(|&v| {
                        weights
                            .of_vertex(v)
                            .unwrap_or((still.0.as_slice(), still.1.as_slice()))
                    })
                    .collect();
                if rows
                    .iter()
                    .any(|(idx, _)| idx.iter().any(|&i| i as usize >= rest.len()))
                {
                    continue;
                }
                let mut corner = [0u32; 3];
                for (c, (&v, (idx, w))) in corner.iter_mut().zip(tri.iter().zip(&rows)) {
                    *c = *local.entry(v).or_insert_with(|| {
                        let at = stop.vertices.len() as u32;
                        stop.vertices.push(GuardVertex {
                            rest: mesh.positions[v as usize],
                            slots: stop.slots.len() as u32,
                        });
                        stop.slots
                            .extend(idx.iter().copied().zip(w.iter().copied()));
                        at
                    });
                }
                let p = tri.map(|v| mesh.positions[v as usize]);
                stop.tris.push((corner, (p[1] - p[0]).cross(p[2] - p[0])));
            }
            stop.eyes.push(LidEye {
                upper: u,
                lower: l,
                dir,
                closing,
                tris: (first, stop.tris.len() as u32),
            });
        }
        stop
    }

    /// Whether any of `eye`'s guarded triangles keeps less than [`KEEP`] of its rest area
    /// under the displacements `d`.
    fn folds(&self, eye: &LidEye, d: &[Vec3]) -> bool {
        let pos = |c: u32| {
            let v = &self.vertices[c as usize];
            let s = v.slots as usize;
            let mut p = v.rest;
            for &(i, w) in &self.slots[s..s + self.k] {
                p += d.get(i as usize).copied().unwrap_or(Vec3::ZERO) * w;
            }
            p
        };
        self.tris[eye.tris.0 as usize..eye.tris.1 as usize]
            .iter()
            .any(|(t, n0)| {
                let [a, b, c] = t.map(pos);
                (b - a).cross(c - a).dot(*n0) <= KEEP * n0.length_squared()
            })
    }

    /// The eyes that have a stop.
    pub fn eyes(&self) -> &[LidEye] {
        &self.eyes
    }

    /// How many triangles the per-frame guard watches, over all eyes.
    pub fn guarded(&self) -> usize {
        self.tris.len()
    }

    /// Whether no eye has a stop.
    pub fn is_empty(&self) -> bool {
        self.eyes.is_empty()
    }

    /// Stops the lids of `d` (feature-point displacements, the indices of [`LidStop::new`]) at
    /// the closed eye. Returns how many eyes were stopped. Non-finite displacements are left
    /// alone. No allocation.
    pub fn apply(&self, d: &mut [Vec3]) -> usize {
        let mut stopped = 0;
        for eye in &self.eyes {
            let (Some(&du), Some(&dl)) = (d.get(eye.upper), d.get(eye.lower)) else {
                continue;
            };
            let (a_u, a_l) = (du.dot(eye.dir), -dl.dot(eye.dir));
            if !(a_u + a_l).is_finite() {
                continue;
            }
            let excess = a_u + a_l - eye.closing;
            if excess > 0.0 {
                let (a_u, a_l) = (a_u.max(0.0), a_l.max(0.0));
                let share = if a_u + a_l > 0.0 {
                    a_u / (a_u + a_l)
                } else {
                    1.0
                };
                d[eye.upper] = du - eye.dir * (excess * share);
                d[eye.lower] = dl + eye.dir * (excess * (1.0 - share));
                stopped += 1;
            }
            // The guard: the lids' other motion (the lower lid slides towards the nose in a
            // blink) can fold the thin closing triangles before the travel is reached; then
            // the lids' closing is taken back until none folds (bisection on the share of it
            // taken back; left as it is if even none of it would unfold them).
            if !self.folds(eye, d) {
                continue;
            }
            let (du, dl) = (d[eye.upper], d[eye.lower]);
            let pull_u = eye.dir * du.dot(eye.dir).max(0.0);
            let pull_l = eye.dir * (-dl.dot(eye.dir)).max(0.0);
            let set = |d: &mut [Vec3], x: f32| {
                d[eye.upper] = du - pull_u * x;
                d[eye.lower] = dl + pull_l * x;
            };
            set(d, 1.0);
            if self.folds(eye, d) {
                set(d, 0.0);
                continue;
            }
            let (mut lo, mut hi) = (0.0f32, 1.0f32);
            for _ in 0..GUARD_BISECT {
                let mid = 0.5 * (lo + hi);
                set(d, mid);
                if self.folds(eye, d) {
                    lo = mid;
                } else {
                    hi = mid;
                }
            }
            set(d, hi);
            if excess <= 0.0 {
                stopped += 1;
            }
        }
        stopped
    }

    /// [`LidStop::apply`] on mapped feature points: `points[i] = t + d` for the stopped lids,
    /// and `displacements[i]` recomputed from the point (`points[i] − t`), as
    /// [`crate::retarget::Rbf::shrink_points_into`] leaves them, so a consumer blending
    /// `points − t` itself gets the same bits. No allocation.
    pub fn apply_points(
        &self,
        points: &mut [Vec3],
        neutral_target: &[Vec3],
        displacements: &mut [Vec3],
    ) -> usize {
        let stopped = self.apply(displacements);
        if stopped == 0 {
            return 0;
        }
        for eye in &self.eyes {
            for i in [eye.upper, eye.lower] {
                if let (Some(p), Some(&t), Some(d)) = (
                    points.get_mut(i),
                    neutral_target.get(i),
                    displacements.get_mut(i),
                ) {
                    *p = t + *d;
                    *d = *p - t;
                }
            }
        }
        stopped
    }
}

/// The largest travel of feature point `u` along `dir` (up to `max`) that folds no triangle of
/// `mesh` under `lbs` (see the module documentation), and the triangles that fold within
/// [`GUARD_RANGE`] past it; `None` when nothing folds within `max`.
fn closing_travel(
    mesh: &Mesh,
    lbs: &Lbs,
    hinge: Option<&JawHinge>,
    u: usize,
    dir: Vec3,
    max: f32,
) -> Option<(f32, Vec<usize>)> {
    let n = lbs.fp_count();
    let rest = lbs.neutral();
    if u >= n || rest.len() != mesh.positions.len() {
        return None;
    }
    let mut d = vec![Vec3::ZERO; n];
    let mut out = rest.to_vec();
    let mut at = |s: f32, out: &mut Vec<Vec3>| -> bool {
        d.fill(Vec3::ZERO);
        d[u] = dir * s;
        if let Some(h) = hinge {
            if h.drive_into(&mut d).is_err() {
                return false;
            }
        }
        lbs.deform_into(&d, out).is_ok()
    };
    // The triangles this point moves (1 mm of travel), with their rest normals.
    if !at(1e-3, &mut out) {
        return None;
    }
    let normal = |t: &[u32; 3], p: &[Vec3]| {
        let [a, b, c] = t.map(|v| p[v as usize].as_dvec3());
        (b - a).cross(c - a)
    };
    let tris: Vec<(usize, DVec3)> = mesh
        .triangles
        .iter()
        .enumerate()
        .filter(|(_, t)| t.iter().any(|&v| out[v as usize] != rest[v as usize]))
        .map(|(i, t)| (i, normal(t, rest)))
        .filter(|(_, n0)| n0.length() * 0.5 > 1e-14)
        .collect();
    let folded = |p: &[Vec3], keep: f64| -> Vec<usize> {
        tris.iter()
            .filter(|(t, n0)| n0.dot(normal(&mesh.triangles[*t], p)) <= keep * n0.length_squared())
            .map(|(t, _)| *t)
            .collect()
    };
    let folds = |p: &[Vec3]| {
        tris.iter()
            .any(|(t, n0)| n0.dot(normal(&mesh.triangles[*t], p)) <= 0.0)
    };
    let mut s = STEP;
    while s <= max {
        if !at(s, &mut out) {
            return None;
        }
        if folds(&out) {
            let (mut lo, mut hi) = (s - STEP, s);
            for _ in 0..BISECT {
                let mid = 0.5 * (lo + hi);
                at(mid, &mut out);
                if folds(&out) {
                    hi = mid;
                } else {
                    lo = mid;
                }
            }
            let mut guard: Vec<usize> = Vec::new();
            let mut x = lo;
            while x <= lo + GUARD_RANGE {
                at(x, &mut out);
                guard.extend(folded(&out, f64::from(KEEP)));
                x += 0.5 * STEP;
            }
            guard.sort_unstable();
            guard.dedup();
            return Some((lo, guard));
        }
        s += STEP;
    }
    None
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn the_excess_is_taken_back_in_proportion_to_each_lids_travel() {
        let stop = LidStop {
            eyes: vec![LidEye {
                upper: 0,
                lower: 1,
                dir: Vec3::NEG_Y,
                closing: 0.006,
                tris: (0, 0),
            }],
            ..LidStop::default()
        };
        // Upper down 9 mm, lower up 3 mm: 12 mm of closing, 6 mm too many, 3:1.
        let mut d = [Vec3::new(0.001, -0.009, 0.0), Vec3::new(0.0, 0.003, 0.0)];
        assert_eq!(stop.apply(&mut d), 1);
        assert!(
            (d[0] - Vec3::new(0.001, -0.0045, 0.0)).length() < 1e-7,
            "{d:?}"
        );
        assert!(
            (d[1] - Vec3::new(0.0, 0.0015, 0.0)).length() < 1e-7,
            "{d:?}"
        );
        // Within the travel, or opening: untouched.
        let mut open = [Vec3::new(0.0, -0.005, 0.0), Vec3::new(0.0, -0.002, 0.0)];
        let before = open;
        assert_eq!(stop.apply(&mut open), 0);
        assert_eq!(open, before);
        let mut nan = [Vec3::NAN, Vec3::ZERO];
        assert_eq!(stop.apply(&mut nan), 0);
    }
}
