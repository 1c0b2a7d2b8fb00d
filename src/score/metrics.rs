//! What a person sees at the lips and the eyelids, as numbers: the inner-lip gap at jaw-open
//! frames (do the lips part, or are they glued?) and the eyelid error during blinks.
//!
//! The pooled vertex error hides both: the lips' inner rims and the lids are a few hundred of
//! ICT's 9409 mask vertices. [`FaceRegions::find`] locates them once on the avatar from its
//! mask, triangles and region tags; the per-frame functions take mask-ordered positions (what
//! [`crate::deform::Lbs::deform_mask_into`] writes) and allocate nothing.
//!
//! # Definitions
//! * **Inner-lip rim**: the mouth opening's boundary loop in the mask (the boundary component —
//!   edges of exactly one triangle whose three vertices are all in the mask — with the most
//!   `upper_lip` / `lower_lip`-tagged vertices), split at its leftmost and rightmost vertex (the
//!   corners) into an upper and a lower rim. Only the central half of the mouth's width counts
//!   (the corners stay closed in every expression).
//! * **Lip gap**: the distance between the centroid of the central upper rim and that of the
//!   central lower rim. **Opening**: the gap minus the neutral mesh's (ICT's inner rims are
//!   11 mm apart at the neutral although the lips meet in front of them).
//! * **Jaw-open frame**: the truth's opening exceeds [`JAW_OPEN_GAP`] (5 mm).
//! * **Glued**: at a jaw-open frame, the deformed opening is below [`GLUED_FRACTION`] (30 %) of
//!   the truth's.
//! * **Lip-gap error**: `|opening_deformed − opening_truth|` at jaw-open frames.
//! * **Eyelid vertices**: mask vertices tagged `upper_lid` or `lower_lid`. **Blink frame**: the
//!   truth moves them by more than [`BLINK_MOTION`] (1 mm) on average from the neutral.
//!   **Blink ratio**: the lid vertices' mean error over blink frames divided by their mean error
//!   when not moving at all (the neutral); ≥ 1 is no better than leaving the eyes open.

use glam::Vec3;

use crate::rig::{Mesh, Tags};

/// A frame is jaw-open when the truth's lips are open this far beyond the neutral (metres).
pub const JAW_OPEN_GAP: f64 = 5e-3;
/// At a jaw-open frame the lips are glued when the deformed opening is below this share of the
/// truth's.
pub const GLUED_FRACTION: f64 = 0.3;
/// A frame is a blink frame when the truth moves the eyelid vertices this far on average
/// (metres).
pub const BLINK_MOTION: f64 = 1e-3;

/// The lip rims and eyelids of an avatar, as indices into its mask.
#[derive(Debug, Clone, PartialEq, Default)]
pub struct FaceRegions {
    /// Central upper inner-lip rim (mask positions).
    pub upper_rim: Vec<u32>,
    /// Central lower inner-lip rim (mask positions).
    pub lower_rim: Vec<u32>,
    /// Eyelid vertices (mask positions).
    pub lids: Vec<u32>,
    /// The rims' distance on the neutral mesh (metres): ICT's neutral mouth is slightly open
    /// at the inner rim (11 mm) although the lips meet in front of it.
    pub neutral_gap: f64,
}

impl FaceRegions {
    /// Finds the regions on a mesh with a mask (strictly increasing vertex ids) and per-vertex
    /// tags (empty: no regions, every metric is then unavailable).
    pub fn find(mesh: &Mesh, mask: &[u32], vertex_tags: &[Tags]) -> FaceRegions {
        let nv = mesh.positions.len();
        let mut local = vec![u32::MAX; nv];
        for (i, &v) in mask.iter().enumerate() {
            if let Some(l) = local.get_mut(v as usize) {
                *l = i as u32;
            }
        }
        let tag = |v: u32| vertex_tags.get(v as usize).copied().unwrap_or(Tags::NONE);
        let lids: Vec<u32> = mask
            .iter()
            .copied()
            .filter(|&v| tag(v).contains(Tags::UPPER_LID) || tag(v).contains(Tags::LOWER_LID))
            .map(|v| local[v as usize])
            .collect();
        let lips = mouth_rims(mesh, &local, &tag).unwrap_or_default();
        let (upper_rim, lower_rim): (Vec<u32>, Vec<u32>) = (
            lips.0.iter().map(|&v| local[v as usize]).collect(),
            lips.1.iter().map(|&v| local[v as usize]).collect(),
        );
        let mut r = FaceRegions {
            upper_rim,
            lower_rim,
            lids,
            neutral_gap: 0.0,
        };
        let neutral: Vec<Vec3> = mask.iter().map(|&v| mesh.positions[v as usize]).collect();
        r.neutral_gap = r.lip_gap(&neutral).unwrap_or(0.0);
        r
    }

    /// Whether both lip rims were found.
    pub fn has_lips(&self) -> bool {
        !self.upper_rim.is_empty() && !self.lower_rim.is_empty()
    }

    /// The inner-lip gap of mask-ordered positions (metres); `None` without lip rims or when a
    /// position is missing. No allocation.
    pub fn lip_gap(&self, mask_positions: &[Vec3]) -> Option<f64> {
        if !self.has_lips() {
            return None;
        }
        let centroid = |rim: &[u32]| -> Option<glam::DVec3> {
            let mut sum = glam::DVec3::ZERO;
            for &i in rim {
                sum += mask_positions.get(i as usize)?.as_dvec3();
            }
            Some(sum / rim.len() as f64)
        };
        Some(centroid(&self.upper_rim)?.distance(centroid(&self.lower_rim)?))
    }

    /// How far the lips are open beyond the neutral: [`FaceRegions::lip_gap`] minus
    /// [`FaceRegions::neutral_gap`] (metres).
    pub fn lip_opening(&self, mask_positions: &[Vec3]) -> Option<f64> {
        Some(self.lip_gap(mask_positions)? - self.neutral_gap)
    }

    /// Mean distance over the eyelid vertices between two mask-ordered position sets (metres);
    /// `None` without eyelid vertices or when a position is missing. No allocation.
    pub fn lid_distance(&self, a: &[Vec3], b: &[Vec3]) -> Option<f64> {
        if self.lids.is_empty() {
            return None;
        }
        let mut sum = 0.0;
        for &i in &self.lids {
            sum += a
                .get(i as usize)?
                .as_dvec3()
                .distance(b.get(i as usize)?.as_dvec3());
        }
        Some(sum / self.lids.len() as f64)
    }
}

/// The mouth opening's boundary loop of the mask split at its corners (leftmost and rightmost
/// vertex) into the upper and the lower rim, each cut to the central half of the mouth's width
/// (mesh vertex ids). The loop is the boundary component with the most lip-tagged vertices;
/// `None` when there is none or it is not a simple loop.
fn mouth_rims(
    mesh: &Mesh,
    local: &[u32],
    tag: &dyn Fn(u32) -> Tags,
) -> Option<(Vec<u32>, Vec<u32>)> {
    let in_mask = |v: u32| local.get(v as usize).is_some_and(|&l| l != u32::MAX);
    let mut edges: Vec<(u32, u32)> = Vec::new();
    for t in &mesh.triangles {
        if !t.iter().all(|&v| in_mask(v)) {
            continue;
        }
        for (a, b) in [(t[0], t[1]), (t[1], t[2]), (t[2], t[0])] {
            if a != b {
                edges.push((a.min(b), a.max(b)));
            }
        }
    }
    edges.sort_unstable();
    // Boundary edges: used by exactly one triangle.
    let mut next: std::collections::HashMap<u32, Vec<u32>> = std::collections::HashMap::new();
    let mut i = 0;
    while i < edges.len() {
        let mut j = i + 1;
        while j < edges.len() && edges[j] == edges[i] {
            j += 1;
        }
        if j - i == 1 {
            let (a, b) = edges[i];
            next.entry(a).or_default().push(b);
            next.entry(b).or_default().push(a);
        }
        i = j;
    }
    // Connected components of the boundary; keep the one with the most lip-tagged vertices.
    let lip = |v: u32| tag(v).contains(Tags::UPPER_LIP) || tag(v).contains(Tags::LOWER_LIP);
    let mut seen = std::collections::HashSet::new();
    let mut best: Option<(usize, Vec<u32>)> = None;
    let mut starts: Vec<u32> = next.keys().copied().collect();
    starts.sort_unstable();
    for s in starts {
        if !seen.insert(s) {
            continue;
        }
        let mut comp = vec![s];
        let mut stack = vec![s];
        while let Some(v) = stack.pop() {
            for &w in &next[&v] {
                if seen.insert(w) {
                    comp.push(w);
                    stack.push(w);
                }
            }
        }
        let lips = comp.iter().filter(|&&v| lip(v)).count();
        if lips > 0 && best.as_ref().is_none_or(|(n, _)| lips > *n) {
            best = Some((lips, comp));
        }
    }
    let (_, comp) = best?;
    if comp.iter().any(|v| next[v].len() != 2) {
        return None;
    }
    let x = |v: u32| mesh.positions[v as usize].x;
    let by_x = |a: &&u32, b: &&u32| x(**a).total_cmp(&x(**b));
    let left = *comp.iter().min_by(by_x)?;
    let right = *comp.iter().max_by(by_x)?;
    // The two paths from the left corner to the right one.
    let walk = |first: u32| -> Option<Vec<u32>> {
        let (mut prev, mut cur) = (left, first);
        let mut path = vec![left];
        while cur != right {
            path.push(cur);
            if path.len() > comp.len() {
                return None;
            }
            let n = &next[&cur];
            let step = if n[0] == prev { n[1] } else { n[0] };
            prev = cur;
            cur = step;
        }
        path.push(right);
        Some(path)
    };
    let (a, b) = (walk(next[&left][0])?, walk(next[&left][1])?);
    let mean_y =
        |p: &[u32]| p.iter().map(|&v| mesh.positions[v as usize].y).sum::<f32>() / p.len() as f32;
    let (upper, lower) = if mean_y(&a) >= mean_y(&b) {
        (a, b)
    } else {
        (b, a)
    };
    let (mid, quarter) = ((x(left) + x(right)) / 2.0, (x(right) - x(left)) / 4.0);
    let central = |p: Vec<u32>| -> Vec<u32> {
        p.into_iter()
            .filter(|&v| (x(v) - mid).abs() <= quarter)
            .collect()
    };
    let (upper, lower) = (central(upper), central(lower));
    (!upper.is_empty() && !lower.is_empty()).then_some((upper, lower))
}

/// One frame's lip and lid measurements (metres), for [`LipLidStats::of`].
#[derive(Debug, Clone, Copy, PartialEq, Default)]
pub struct LipLidFrame {
    /// The truth's lip opening (gap beyond the neutral's).
    pub truth_gap: Option<f64>,
    /// The deformed mesh's lip opening.
    pub gap: Option<f64>,
    /// Mean eyelid-vertex motion of the truth from the neutral (= the error of not moving).
    pub lid_nothing: Option<f64>,
    /// Mean eyelid-vertex error of the deformed mesh.
    pub lid_error: Option<f64>,
}

impl LipLidFrame {
    /// Measures one frame: `neutral`, `truth` and `deformed` are mask-ordered positions.
    pub fn measure(
        regions: &FaceRegions,
        neutral: &[Vec3],
        truth: &[Vec3],
        deformed: &[Vec3],
    ) -> LipLidFrame {
        LipLidFrame {
            truth_gap: regions.lip_opening(truth),
            gap: regions.lip_opening(deformed),
            lid_nothing: regions.lid_distance(truth, neutral),
            lid_error: regions.lid_distance(truth, deformed),
        }
    }

    /// A jaw-open frame (see module docs).
    pub fn jaw_open(&self) -> bool {
        self.truth_gap.is_some_and(|g| g > JAW_OPEN_GAP)
    }

    /// Lips glued at a jaw-open frame (see module docs).
    pub fn glued(&self) -> bool {
        match (self.truth_gap, self.gap) {
            (Some(t), Some(g)) => t > JAW_OPEN_GAP && g < GLUED_FRACTION * t,
            _ => false,
        }
    }

    /// A blink frame (see module docs).
    pub fn blink(&self) -> bool {
        self.lid_nothing.is_some_and(|m| m > BLINK_MOTION)
    }
}

/// Lip and lid statistics over a set of frames.
#[derive(Debug, Clone, Copy, PartialEq, Default)]
pub struct LipLidStats {
    /// Jaw-open frames.
    pub jaw_open: usize,
    /// Of those, frames with the lips glued.
    pub glued: usize,
    /// Mean `|gap − truth gap|` over jaw-open frames (metres; NaN without any).
    pub gap_error: f64,
    /// Mean deformed gap / truth gap over jaw-open frames (NaN without any).
    pub gap_ratio: f64,
    /// Blink frames.
    pub blinks: usize,
    /// Eyelid error over blink frames / eyelid error of not moving (NaN without any).
    pub blink_ratio: f64,
}

impl LipLidStats {
    /// Aggregates frames.
    pub fn of<'a>(frames: impl IntoIterator<Item = &'a LipLidFrame>) -> LipLidStats {
        let mut s = LipLidStats::default();
        let (mut gap_err, mut gap_ratio, mut lid_err, mut lid_nothing) = (0.0, 0.0, 0.0, 0.0);
        for f in frames {
            if f.jaw_open() {
                if let (Some(t), Some(g)) = (f.truth_gap, f.gap) {
                    s.jaw_open += 1;
                    s.glued += usize::from(f.glued());
                    gap_err += (g - t).abs();
                    gap_ratio += g / t;
                }
            }
            if f.blink() {
                if let (Some(n), Some(e)) = (f.lid_nothing, f.lid_error) {
                    s.blinks += 1;
                    lid_err += e;
                    lid_nothing += n;
                }
            }
        }
        let div = |a: f64, n: usize| if n > 0 { a / n as f64 } else { f64::NAN };
        s.gap_error = div(gap_err, s.jaw_open);
        s.gap_ratio = div(gap_ratio, s.jaw_open);
        s.blink_ratio = if s.blinks > 0 && lid_nothing > 0.0 {
            lid_err / lid_nothing
        } else {
            f64::NAN
        };
        s
    }

    /// Share of jaw-open frames with glued lips (NaN without any).
    pub fn glued_share(&self) -> f64 {
        if self.jaw_open > 0 {
            self.glued as f64 / self.jaw_open as f64
        } else {
            f64::NAN
        }
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    /// A 5 × 9 grid (1 mm spacing, rows slightly sheared) with a mouth: the triangles around
    /// row 2's vertices 3–5 removed, so the opening's loop runs from corner (2, 2) over row 1
    /// (upper rim) and row 3 (lower rim) to corner (2, 6). Rows 1–3 near it are lip-tagged.
    fn mouth() -> (Mesh, Vec<Tags>) {
        let cols = 9;
        let id = |r: usize, c: usize| (r * cols + c) as u32;
        let mut positions = Vec::new();
        let mut tags = Vec::new();
        for r in 0..5 {
            for c in 0..cols {
                positions.push(Vec3::new(c as f32 + 0.01 * r as f32, 2.0 - r as f32, 0.0) * 1e-3);
                let near = (1..=3).contains(&r) && (2..=6).contains(&c);
                tags.push(match (near, r) {
                    (false, _) => Tags::NONE,
                    (true, 1 | 2) => Tags::UPPER_LIP,
                    (true, _) => Tags::LOWER_LIP,
                });
            }
        }
        let hole = [id(2, 3), id(2, 4), id(2, 5)];
        let mut triangles = Vec::new();
        for r in 0..4 {
            for c in 0..cols - 1 {
                for t in [
                    [id(r, c), id(r + 1, c), id(r, c + 1)],
                    [id(r, c + 1), id(r + 1, c), id(r + 1, c + 1)],
                ] {
                    if !t.iter().any(|v| hole.contains(v)) {
                        triangles.push(t);
                    }
                }
            }
        }
        (
            Mesh {
                positions,
                triangles,
            },
            tags,
        )
    }

    #[test]
    fn finds_the_inner_rims_and_measures_the_opening() {
        let (mesh, tags) = mouth();
        let mask: Vec<u32> = (0..mesh.positions.len() as u32).collect();
        let r = FaceRegions::find(&mesh, &mask, &tags);
        assert!(r.has_lips(), "{r:?}");
        // Central half of x ∈ [2.02, 6.02]: row 1's vertices 4, 5 and row 3's 3, 4.
        assert_eq!(r.upper_rim, vec![13, 14]);
        assert_eq!(r.lower_rim, vec![30, 31]);
        assert!(
            r.neutral_gap > 2e-3 && r.neutral_gap < 2.5e-3,
            "{}",
            r.neutral_gap
        );
        assert!(r.lip_opening(&mesh.positions).unwrap().abs() < 1e-12);
        // Open the jaw by 3 mm: rows 3 and 4 move down.
        let open: Vec<Vec3> = mesh
            .positions
            .iter()
            .enumerate()
            .map(|(v, p)| if v >= 27 { *p - Vec3::Y * 3e-3 } else { *p })
            .collect();
        let o = r.lip_opening(&open).unwrap();
        assert!(o > 2.5e-3 && o < 3e-3, "{o}");
        // No tags: no lips, no lids.
        let none = FaceRegions::find(&mesh, &mask, &[]);
        assert!(!none.has_lips() && none.lids.is_empty());
        assert_eq!(none.lip_gap(&mesh.positions), None);
    }

    #[test]
    fn glued_jaw_open_and_blink_frames_follow_the_definitions() {
        let f = |t: f64, g: f64| LipLidFrame {
            truth_gap: Some(t),
            gap: Some(g),
            lid_nothing: Some(2e-3),
            lid_error: Some(1e-3),
        };
        assert!(f(0.02, 0.005).glued());
        assert!(!f(0.02, 0.007).glued());
        assert!(!f(0.004, 0.0).glued() && !f(0.004, 0.0).jaw_open());
        let s = LipLidStats::of(&[f(0.02, 0.005), f(0.02, 0.02), f(0.003, 0.0)]);
        assert_eq!((s.jaw_open, s.glued, s.blinks), (2, 1, 3));
        assert!((s.gap_error - 0.0075).abs() < 1e-12, "{}", s.gap_error);
        assert!((s.glued_share() - 0.5).abs() < 1e-12);
        assert!((s.blink_ratio - 0.5).abs() < 1e-12);
        let empty = LipLidStats::of(&[]);
        assert!(empty.gap_error.is_nan() && empty.blink_ratio.is_nan());
    }
}
