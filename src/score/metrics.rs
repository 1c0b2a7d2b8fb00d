//! What a person sees at the lips and the eyelids, as numbers: the inner-lip gap at jaw-open
//! frames (do the lips part, or are they glued?) and the eyelid error during blinks.
//!
//! The pooled vertex error hides both: the lips' inner rims and the lids are a few hundred of
//! ICT's 9409 mask vertices. [`FaceRegions::find`] locates them once on the avatar from its
//! mask, triangles and region tags; the per-frame functions take mask-ordered positions (what
//! [`crate::deform::Lbs::deform_mask_into`] writes) and allocate nothing.
//!
//! # Definitions
//! * **Lip contact line** (what a viewer sees part): the pairs of an upper-lip vertex and its
//!   nearest lower-lip vertex (mask vertices tagged `upper_lip` but not `lower_lip`, and the
//!   reverse) that touch at the neutral — closer than [`CONTACT`] (1.5 mm) — in the central half
//!   of the mouth's width (the corners stay closed in every expression). On ICT the lips meet in
//!   front of the mask's inner rims, which sit 11 mm apart behind them.
//! * **Lip gap**: the mean distance over the contact pairs; **opening**: the gap minus the
//!   neutral's (a few tenths of a millimetre).
//! * **Clearance**: how close the upper lip comes to the lower lip — the smallest distance
//!   from a vertex of the upper lip to one of the lower lip, over the lips' tagged mask vertices
//!   (tagged `upper_lip` and not `lower_lip`, or the reverse) in the central half of their width.
//!   About 0.6 mm at ICT's neutral (the lips touch).
//! * **Jaw-open frame**: the truth's clearance exceeds [`JAW_OPEN_GAP`] (5 mm): the lips have
//!   parted all along the middle of the mouth.
//! * **Glued**: at a jaw-open frame, the deformed lips still touch somewhere in the middle of the
//!   mouth: their clearance is below [`GLUED_GAP`] (2 mm). This is what a person sees as lips
//!   that stay together — the inner rims drawn down onto the lower lip, or the lower lip left
//!   behind. (Before session 4 the score called a frame glued when the *inner rims' centroids*
//!   opened less than 30 % as far as the truth's: that counted a setting whose rims do not move
//!   at all — the reference: they are outside every support and stay 11 mm apart as at rest,
//!   while the lips in front of them part — as glued on 100 % of the frames.)
//! * **Lip-gap error**: `|opening_deformed − opening_truth|` at jaw-open frames, on the contact
//!   line (front) and on the inner rims (the mask's boundary loop around the mouth, split at its
//!   corners into upper and lower, central half; ICT's inner rims roll inward and spike when
//!   they lag behind the lips).
//! * **Eyelid vertices**: mask vertices tagged `upper_lid` or `lower_lid`. **Blink frame**: the
//!   truth moves them by more than [`BLINK_MOTION`] (1 mm) on average from the neutral.
//!   **Blink ratio**: the lid vertices' mean error over blink frames divided by their mean error
//!   when not moving at all (the neutral); ≥ 1 is no better than leaving the eyes open.

use glam::Vec3;

use crate::rig::{Mesh, Tags};

/// A frame is jaw-open when the truth's lips' clearance exceeds this (metres).
pub const JAW_OPEN_GAP: f64 = 5e-3;
/// At a jaw-open frame the lips are glued when the deformed lips' clearance is below this
/// (metres): they still touch.
pub const GLUED_GAP: f64 = 2e-3;
/// Upper and lower lip vertices closer than this at the neutral touch (metres).
pub const CONTACT: f32 = 1.5e-3;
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
    /// The lip contact line: pairs (upper, lower) of mask positions that touch at the neutral.
    pub contact: Vec<(u32, u32)>,
    /// The contact pairs' mean distance on the neutral mesh (metres).
    pub neutral_contact: f64,
    /// The central upper and lower lip vertices the clearance is measured between (mask
    /// positions).
    pub upper_lip: Vec<u32>,
    pub lower_lip: Vec<u32>,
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
        let contact = contact_pairs(mesh, mask, &tag);
        let (upper_lip, lower_lip) = central_lips(mesh, mask, &tag);
        let mut r = FaceRegions {
            upper_lip,
            lower_lip,
            upper_rim,
            lower_rim,
            lids,
            neutral_gap: 0.0,
            contact,
            neutral_contact: 0.0,
        };
        let neutral: Vec<Vec3> = mask.iter().map(|&v| mesh.positions[v as usize]).collect();
        r.neutral_gap = r.lip_gap(&neutral).unwrap_or(0.0);
        r.neutral_contact = r.contact_gap(&neutral).unwrap_or(0.0);
        r
    }

    /// The lips' clearance of mask-ordered positions (metres, see module docs); `None` without
    /// lip vertices or when a position is missing. No allocation.
    pub fn clearance(&self, mask_positions: &[Vec3]) -> Option<f64> {
        if self.upper_lip.is_empty() || self.lower_lip.is_empty() {
            return None;
        }
        let mut best = f32::INFINITY;
        for &u in &self.upper_lip {
            let p = *mask_positions.get(u as usize)?;
            for &l in &self.lower_lip {
                best = best.min(p.distance_squared(*mask_positions.get(l as usize)?));
            }
        }
        Some(f64::from(best).sqrt())
    }

    /// Whether the lips' contact line was found.
    pub fn has_contact(&self) -> bool {
        !self.contact.is_empty()
    }

    /// The mean distance over the contact pairs of mask-ordered positions (metres); `None`
    /// without a contact line or when a position is missing. No allocation.
    pub fn contact_gap(&self, mask_positions: &[Vec3]) -> Option<f64> {
        if self.contact.is_empty() {
            return None;
        }
        let mut sum = 0.0;
        for &(u, l) in &self.contact {
            sum += mask_positions
                .get(u as usize)?
                .as_dvec3()
                .distance(mask_positions.get(l as usize)?.as_dvec3());
        }
        Some(sum / self.contact.len() as f64)
    }

    /// How far the visible lips are open beyond the neutral: [`FaceRegions::contact_gap`]
    /// minus [`FaceRegions::neutral_contact`] (metres).
    pub fn front_opening(&self, mask_positions: &[Vec3]) -> Option<f64> {
        Some(self.contact_gap(mask_positions)? - self.neutral_contact)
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

/// The lip contact line (see module docs), as mask positions: each upper-lip vertex with its
/// nearest lower-lip vertex when they are closer than [`CONTACT`], in the central half of the
/// lips' width.
fn contact_pairs(mesh: &Mesh, mask: &[u32], tag: &dyn Fn(u32) -> Tags) -> Vec<(u32, u32)> {
    let (upper, lower) = lip_sides(mesh, mask, tag);
    let (mid, quarter) = central_band(&upper, &lower);
    upper
        .iter()
        .filter(|(_, p)| (p.x - mid).abs() <= quarter)
        .filter_map(|&(u, p)| {
            let (d, l) = lower
                .iter()
                .map(|&(l, q)| (p.distance(q), l))
                .min_by(|a, b| a.0.total_cmp(&b.0))?;
            (d < CONTACT).then_some((u, l))
        })
        .collect()
}

/// The mask vertices (mask position, rest position) of the upper lip only and of the lower lip
/// only.
type LipSide = Vec<(u32, Vec3)>;
fn lip_sides(mesh: &Mesh, mask: &[u32], tag: &dyn Fn(u32) -> Tags) -> (LipSide, LipSide) {
    let only = |v: u32, a: Tags, b: Tags| tag(v).contains(a) && !tag(v).contains(b);
    let side = |a: Tags, b: Tags| -> LipSide {
        mask.iter()
            .enumerate()
            .filter(|&(_, &v)| only(v, a, b))
            .map(|(i, &v)| (i as u32, mesh.positions[v as usize]))
            .collect()
    };
    (
        side(Tags::UPPER_LIP, Tags::LOWER_LIP),
        side(Tags::LOWER_LIP, Tags::UPPER_LIP),
    )
}

/// The centre and a quarter of the lips' width (x).
fn central_band(upper: &LipSide, lower: &LipSide) -> (f32, f32) {
    let (lo, hi) = upper
        .iter()
        .chain(lower)
        .fold((f32::INFINITY, f32::NEG_INFINITY), |(lo, hi), (_, p)| {
            (lo.min(p.x), hi.max(p.x))
        });
    ((lo + hi) / 2.0, (hi - lo) / 4.0)
}

/// The upper and lower lips' vertices in the central half of their width (mask positions).
fn central_lips(mesh: &Mesh, mask: &[u32], tag: &dyn Fn(u32) -> Tags) -> (Vec<u32>, Vec<u32>) {
    let (upper, lower) = lip_sides(mesh, mask, tag);
    let (mid, quarter) = central_band(&upper, &lower);
    let central = |s: &LipSide| -> Vec<u32> {
        s.iter()
            .filter(|(_, p)| (p.x - mid).abs() <= quarter)
            .map(|&(i, _)| i)
            .collect()
    };
    (central(&upper), central(&lower))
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
    // The mask's boundary edges (one routine with the clustering's outer outline).
    let mut next: std::collections::HashMap<u32, Vec<u32>> = std::collections::HashMap::new();
    for [a, b] in crate::deform::cluster::boundary_edges(mesh, in_mask) {
        next.entry(a).or_default().push(b);
        next.entry(b).or_default().push(a);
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
    /// The truth's opening of the lip contact line (gap beyond the neutral's).
    pub truth_gap: Option<f64>,
    /// The deformed mesh's opening of the lip contact line.
    pub gap: Option<f64>,
    /// The truth's inner-rim opening.
    pub truth_rim: Option<f64>,
    /// The deformed mesh's inner-rim opening.
    pub rim: Option<f64>,
    /// The truth's lip clearance.
    pub truth_clearance: Option<f64>,
    /// The deformed mesh's lip clearance.
    pub clearance: Option<f64>,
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
            truth_gap: regions.front_opening(truth),
            gap: regions.front_opening(deformed),
            truth_rim: regions.lip_opening(truth),
            rim: regions.lip_opening(deformed),
            truth_clearance: regions.clearance(truth),
            clearance: regions.clearance(deformed),
            lid_nothing: regions.lid_distance(truth, neutral),
            lid_error: regions.lid_distance(truth, deformed),
        }
    }

    /// A jaw-open frame (see module docs).
    pub fn jaw_open(&self) -> bool {
        self.truth_clearance.is_some_and(|g| g > JAW_OPEN_GAP)
    }

    /// Lips glued at a jaw-open frame (see module docs).
    pub fn glued(&self) -> bool {
        self.jaw_open() && self.clearance.is_some_and(|c| c < GLUED_GAP)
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
    /// Mean `|gap − truth gap|` of the contact line over jaw-open frames (metres; NaN without
    /// any).
    pub gap_error: f64,
    /// Mean `|rim − truth rim|` of the inner rims over jaw-open frames (metres; NaN without
    /// any).
    pub rim_error: f64,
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
        let (mut rim_err, mut rims, mut fronts) = (0.0, 0, 0);
        for f in frames {
            if f.jaw_open() {
                s.jaw_open += 1;
                s.glued += usize::from(f.glued());
                if let (Some(t), Some(g)) = (f.truth_gap, f.gap) {
                    fronts += 1;
                    gap_err += (g - t).abs();
                    gap_ratio += g / t;
                }
                if let (Some(t), Some(g)) = (f.truth_rim, f.rim) {
                    rims += 1;
                    rim_err += (g - t).abs();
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
        s.gap_error = div(gap_err, fronts);
        s.rim_error = div(rim_err, rims);
        s.gap_ratio = div(gap_ratio, fronts);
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
        // The contact line: row 2's central vertices over row 3's, 1 mm apart at rest, 4 mm
        // once the jaw opened.
        let row = |v: u32| v / 9;
        assert_eq!(r.contact.len(), 3, "{:?}", r.contact);
        assert!(r
            .contact
            .iter()
            .all(|&(u, l)| row(u) == 2 && row(l) == 3 && u % 9 == l % 9));
        assert!(
            (r.neutral_contact - 1e-3).abs() < 1e-6,
            "{}",
            r.neutral_contact
        );
        let f = r.front_opening(&open).unwrap();
        assert!((f - 3e-3).abs() < 1e-6, "{f}");
        // Clearance: the closest central upper-lip vertex (row 2) to a lower one (row 3).
        let c0 = r.clearance(&mesh.positions).unwrap();
        assert!((c0 - 1e-3).abs() < 1e-6, "{c0}");
        let c1 = r.clearance(&open).unwrap();
        assert!((c1 - 4e-3).abs() < 1e-6, "{c1}");
        // No tags: no lips, no lids.
        let none = FaceRegions::find(&mesh, &mask, &[]);
        assert!(!none.has_lips() && none.lids.is_empty() && !none.has_contact());
        assert_eq!(none.lip_gap(&mesh.positions), None);
    }

    #[test]
    fn glued_jaw_open_and_blink_frames_follow_the_definitions() {
        let f = |t: f64, g: f64| LipLidFrame {
            truth_gap: Some(t),
            gap: Some(g),
            truth_rim: Some(t),
            rim: Some(g / 2.0),
            truth_clearance: Some(t),
            clearance: Some(g),
            lid_nothing: Some(2e-3),
            lid_error: Some(1e-3),
        };
        // Glued: the lips still touch (< 2 mm apart) while the truth's parted > 5 mm.
        assert!(f(0.02, 0.0015).glued());
        assert!(!f(0.02, 0.003).glued());
        assert!(f(0.006, 0.001).glued());
        assert!(!f(0.004, 0.0).glued() && !f(0.004, 0.0).jaw_open());
        let s = LipLidStats::of(&[f(0.02, 0.001), f(0.02, 0.02), f(0.003, 0.0)]);
        assert_eq!((s.jaw_open, s.glued, s.blinks), (2, 1, 3));
        assert!((s.gap_error - 0.0095).abs() < 1e-12, "{}", s.gap_error);
        assert!((s.rim_error - 0.01475).abs() < 1e-12, "{}", s.rim_error);
        assert!((s.glued_share() - 0.5).abs() < 1e-12);
        assert!((s.blink_ratio - 0.5).abs() < 1e-12);
        let empty = LipLidStats::of(&[]);
        assert!(empty.gap_error.is_nan() && empty.blink_ratio.is_nan());
    }
}
