//! Vertex selectors of rig files (mask and tag rules) and the geodesic Voronoi partition behind
//! `nearest_fp`. Set-up only.

use std::cmp::Ordering;
use std::collections::BinaryHeap;

use glam::Vec3;
use serde::Deserialize;

use super::error::RigErrorKind;

/// One selector as written in a rig file (see docs/rigs.md).
#[derive(Debug, Clone, Deserialize)]
#[serde(rename_all = "snake_case", deny_unknown_fields)]
pub enum Selector {
    Range([u32; 2]),
    List(Vec<u32>),
    Box { min: [f32; 3], max: [f32; 3] },
    HalfSpace(String),
    All(Vec<Selector>),
    NearestFp(NearestFp),
}

/// `{ nearest_fp = { fps = [...], within = d } }`.
#[derive(Debug, Clone, Deserialize)]
#[serde(deny_unknown_fields)]
pub struct NearestFp {
    pub fps: Vec<String>,
    pub within: Option<f32>,
}

/// What a selector is evaluated against: positions in the file's own frame, and (for tags) the
/// geodesic Voronoi labels of the mask.
pub struct Context<'a> {
    pub positions: &'a [Vec3],
    /// Per vertex: (nearest feature point, geodesic distance), `None` outside the mask or
    /// unreachable; `None` altogether while the mask itself is being evaluated.
    pub voronoi: Option<&'a [Option<(usize, f32)>]>,
    /// Feature point names, to resolve `nearest_fp.fps`.
    pub fp_names: &'a [String],
}

/// A failure while evaluating a selector: the key suffix below the selector and the problem.
pub type SelectError = (String, RigErrorKind);

/// Marks in `out` (one bool per vertex) the vertices the selector picks.
pub fn apply(sel: &Selector, cx: &Context<'_>, out: &mut [bool]) -> Result<(), SelectError> {
    let n = cx.positions.len();
    match sel {
        Selector::Range([a, b]) => {
            if a > b {
                return Err((
                    ".range".into(),
                    RigErrorKind::BadRange { start: *a, end: *b },
                ));
            }
            if *b as usize >= n {
                return Err((
                    ".range".into(),
                    RigErrorKind::VertexOutOfRange {
                        index: *b,
                        count: n,
                    },
                ));
            }
            out[*a as usize..=*b as usize].fill(true);
        }
        Selector::List(ids) => {
            for (i, &v) in ids.iter().enumerate() {
                if v as usize >= n {
                    return Err((
                        format!(".list[{i}]"),
                        RigErrorKind::VertexOutOfRange { index: v, count: n },
                    ));
                }
                out[v as usize] = true;
            }
        }
        Selector::Box { min, max } => {
            let (lo, hi) = (Vec3::from_array(*min), Vec3::from_array(*max));
            if !lo.is_finite() || !hi.is_finite() {
                return Err((".box".into(), RigErrorKind::BadNumber));
            }
            for (o, p) in out.iter_mut().zip(cx.positions) {
                if p.cmpge(lo).all() && p.cmple(hi).all() {
                    *o = true;
                }
            }
        }
        Selector::HalfSpace(text) => {
            let (axis, greater, value) = parse_half_space(text).ok_or((
                ".half_space".into(),
                RigErrorKind::BadHalfSpace(text.clone()),
            ))?;
            for (o, p) in out.iter_mut().zip(cx.positions) {
                let c = p[axis];
                if (greater && c > value) || (!greater && c < value) {
                    *o = true;
                }
            }
        }
        Selector::All(parts) => {
            let mut acc = vec![true; n];
            for (i, part) in parts.iter().enumerate() {
                let mut one = vec![false; n];
                apply(part, cx, &mut one).map_err(|(k, e)| (format!(".all[{i}]{k}"), e))?;
                for (a, b) in acc.iter_mut().zip(one) {
                    *a &= b;
                }
            }
            for (o, a) in out.iter_mut().zip(acc) {
                *o |= a;
            }
        }
        Selector::NearestFp(NearestFp { fps, within }) => {
            let voronoi = cx
                .voronoi
                .ok_or((".nearest_fp".into(), RigErrorKind::NearestFpInMask))?;
            let within = match within {
                Some(d) if !(d.is_finite() && *d > 0.0) => {
                    return Err((".nearest_fp.within".into(), RigErrorKind::BadNumber));
                }
                Some(d) => *d,
                None => f32::INFINITY,
            };
            let mut wanted = vec![false; cx.fp_names.len()];
            for (i, name) in fps.iter().enumerate() {
                let fp = cx.fp_names.iter().position(|n| n == name).ok_or((
                    format!(".nearest_fp.fps[{i}]"),
                    RigErrorKind::UnknownFeaturePoint(name.clone()),
                ))?;
                wanted[fp] = true;
            }
            for (o, v) in out.iter_mut().zip(voronoi) {
                if let Some((fp, d)) = v {
                    if wanted[*fp] && *d <= within {
                        *o = true;
                    }
                }
            }
        }
    }
    Ok(())
}

/// Parses `x > 0.5`, `z<-2`, `y < 1e-3` into (axis, greater-than, value).
fn parse_half_space(text: &str) -> Option<(usize, bool, f32)> {
    let t = text.trim();
    let axis = match t.chars().next()? {
        'x' | 'X' => 0,
        'y' | 'Y' => 1,
        'z' | 'Z' => 2,
        _ => return None,
    };
    let rest = t[1..].trim_start();
    let greater = match rest.chars().next()? {
        '>' => true,
        '<' => false,
        _ => return None,
    };
    let value: f32 = rest[1..].trim().parse().ok()?;
    value.is_finite().then_some((axis, greater, value))
}

#[derive(PartialEq)]
struct Item(f32, u32);
impl Eq for Item {}
impl Ord for Item {
    fn cmp(&self, other: &Self) -> Ordering {
        // Min-heap on distance; ties by vertex id keep the result deterministic.
        other
            .0
            .total_cmp(&self.0)
            .then_with(|| other.1.cmp(&self.1))
    }
}
impl PartialOrd for Item {
    fn partial_cmp(&self, other: &Self) -> Option<Ordering> {
        Some(self.cmp(other))
    }
}

/// Multi-source Dijkstra over the mesh edges whose both ends are in the mask: for every mask
/// vertex, the nearest source (feature point index) and its edge-path distance. Edge paths
/// overestimate true geodesics by a few per cent on a regular mesh, which is harmless for a
/// partition; what matters is that paths stay on the masked skin and so never cross an opening.
pub fn geodesic_voronoi(
    positions: &[Vec3],
    triangles: &[[u32; 3]],
    in_mask: &[bool],
    sources: &[u32],
) -> Vec<Option<(usize, f32)>> {
    let n = positions.len();
    let mut adj: Vec<Vec<u32>> = vec![Vec::new(); n];
    for t in triangles {
        for k in 0..3 {
            let (a, b) = (t[k], t[(k + 1) % 3]);
            if in_mask[a as usize] && in_mask[b as usize] {
                adj[a as usize].push(b);
                adj[b as usize].push(a);
            }
        }
    }
    let mut best: Vec<Option<(usize, f32)>> = vec![None; n];
    let mut heap = BinaryHeap::new();
    for (fp, &v) in sources.iter().enumerate() {
        if in_mask[v as usize] {
            best[v as usize] = Some((fp, 0.0));
            heap.push(Item(0.0, v));
        }
    }
    while let Some(Item(d, v)) = heap.pop() {
        let Some((fp, dv)) = best[v as usize] else {
            continue;
        };
        if d > dv {
            continue;
        }
        for &w in &adj[v as usize] {
            let nd = d + positions[v as usize].distance(positions[w as usize]);
            if best[w as usize].is_none_or(|(_, dw)| nd < dw) {
                best[w as usize] = Some((fp, nd));
                heap.push(Item(nd, w));
            }
        }
    }
    best
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn half_spaces_parse() {
        assert_eq!(parse_half_space("x > 0"), Some((0, true, 0.0)));
        assert_eq!(parse_half_space(" z<-2.5 "), Some((2, false, -2.5)));
        assert_eq!(parse_half_space("w > 1"), None);
        assert_eq!(parse_half_space("x = 1"), None);
        assert_eq!(parse_half_space("x > nan"), None);
        assert_eq!(parse_half_space(""), None);
    }

    #[test]
    fn voronoi_does_not_cross_a_gap_in_the_mask() {
        // A strip 0-1-2-3-4 along x; vertex 2 is outside the mask, so 3 and 4 can only be
        // reached from the source at 4, even though 0's source is nearer to 3 in space.
        let positions: Vec<Vec3> = (0..5).map(|i| Vec3::new(i as f32, 0.0, 0.0)).collect();
        let triangles = vec![[0, 1, 1], [1, 2, 2], [2, 3, 3], [3, 4, 4]];
        let in_mask = [true, true, false, true, true];
        let v = geodesic_voronoi(&positions, &triangles, &in_mask, &[0, 4]);
        assert_eq!(v[1], Some((0, 1.0)));
        assert_eq!(v[2], None);
        assert_eq!(v[3], Some((1, 1.0)));
    }
}
