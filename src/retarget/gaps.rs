//! Gap filling: estimates for occluded feature points, with a per-point confidence.
//!
//! Works on *stabilised* feature points (the head's rigid motion already removed by
//! [`super::Stabilizer`], fitted on the stable set): a point estimated here in the neutral head
//! frame follows the head when the pipeline maps it back, so the rigid part of an occluded
//! marker's motion comes from the stable set and only its expression part has to be estimated.
//!
//! # The estimate ([`GapMode::Fill`], the default)
//! At set-up ([`GapFiller::new`], may allocate) every point `j` gets its `K` nearest neighbours on
//! the actor's neutral face, with Shepard (inverse-square-distance) weights `w_jk = 1 / (|S0_j −
//! S0_k|² + ε)` — a normalised radial basis over the neutral points that needs no per-frame
//! linear solve. Neighbours across a lip or lid line (region tags `upper_lip`/`lower_lip`,
//! `upper_lid`/`lower_lid`) are skipped: an upper lid does not follow the lower one. With
//! [`GapOptions::mirror`], a point off the midline also gets its **mirror partner** (the point
//! nearest its reflection across the neutral face's midplane `x = mean x`, X being the actor's
//! left–right axis, if within 1 cm), whose motion counts reflected (`x` negated) with the weight of
//! the whole neighbourhood: faces move mostly symmetrically, and for a blinking upper lid the other
//! upper lid is the only point that moves alike. While `j` is seen, its value `h_j` and its
//! neighbours' values `n_jk` are kept.
//! When `j` is occluded, its estimate is its last value moved by the weighted mean of what its
//! *visible* neighbours did since:
//!
//! `ŝ_j = h_j + Σ_k∈V w_jk (s_k − n_jk) / Σ_k∈V w_jk`
//!
//! so the estimate starts where the marker was (no jump) and opens with the jaw, rises with the
//! brow… With no neighbour visible it is `h_j` (holding). [`GapMode::Hold`] always holds (the
//! previous behaviour, kept as the baseline of `facebridge score --occlusion`).
//!
//! # Confidence and loss
//! A visible point has confidence 1. An occluded one has `c = coverage · (1 − age / lost_after)`,
//! `coverage = Σ_k∈V w_jk / Σ_k w_jk` (how much of its neighbourhood is seen; 1 when holding),
//! `age` the occlusion's length in seconds. Past `lost_after` the point is **lost**: confidence 0,
//! and its value eases back to the neutral S0 over `ease` seconds (smoothstep), so a marker that
//! fell off does not freeze an expression on the face. A point never seen is neutral and lost.
//!
//! # Per frame ([`GapFiller::fill_into`])
//! No allocation, no lock, no system call: fixed-size arrays allocated at set-up.

use glam::Vec3;

use super::LengthMismatch;
use crate::rig::Tags;

/// Neighbours used per point (fewer when the rig has fewer points).
pub const NEIGHBOURS: usize = 6;

/// How occluded points are filled.
#[derive(Debug, Clone, Copy, PartialEq, Eq, Default)]
pub enum GapMode {
    /// Last value moved by the visible neighbours' displacements (see module docs).
    #[default]
    Fill,
    /// Last value held.
    Hold,
}

impl GapMode {
    /// The config/flag name.
    pub fn name(self) -> &'static str {
        match self {
            GapMode::Fill => "fill",
            GapMode::Hold => "hold",
        }
    }

    /// Parses a config/flag name.
    pub fn from_name(s: &str) -> Option<GapMode> {
        match s {
            "fill" => Some(GapMode::Fill),
            "hold" => Some(GapMode::Hold),
            _ => None,
        }
    }
}

/// Options of the gap policy.
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct GapOptions {
    /// Fill or hold.
    pub mode: GapMode,
    /// Seconds of occlusion after which a point is lost (confidence 0, eases to neutral).
    /// `f32::INFINITY`: never.
    pub lost_after_s: f32,
    /// Seconds a lost point takes to ease back to neutral.
    pub ease_s: f32,
    /// Also use each point's mirror partner (see module docs).
    pub mirror: bool,
}

impl GapOptions {
    /// The shipped defaults: fill, lost after 0.5 s, eased back over 0.3 s. The simulator's
    /// dropouts (and most real ones: a hand passing, a head turn) last under 0.2 s.
    pub const DEFAULT: GapOptions = GapOptions {
        mode: GapMode::Fill,
        lost_after_s: 0.5,
        ease_s: 0.3,
        mirror: true,
    };

    /// The behaviour before gap filling: hold forever, never lost.
    pub const HOLD_FOREVER: GapOptions = GapOptions {
        mode: GapMode::Hold,
        lost_after_s: f32::INFINITY,
        ease_s: 0.3,
        mirror: false,
    };
}

impl Default for GapOptions {
    fn default() -> Self {
        GapOptions::DEFAULT
    }
}

/// What one [`GapFiller::fill_into`] did.
#[derive(Debug, Clone, Copy, PartialEq, Eq, Default)]
pub struct FillCounts {
    /// Points estimated (filled or held) this frame.
    pub filled: u32,
    /// Points lost (past the limit or never seen) this frame.
    pub lost: u32,
}

/// Per-point gap state (see module docs).
#[derive(Debug, Clone)]
pub struct GapFiller {
    opts: GapOptions,
    neutral: Vec<Vec3>,
    /// `n × k` neighbour indices and weights (slot `k − 1` holds the mirror partner, weight 0
    /// when there is none; a reflected slot's motion has its `x` negated).
    nbr: Vec<usize>,
    weight: Vec<f32>,
    k: usize,
    /// Last value while seen (`h_j`).
    held: Vec<Vec3>,
    /// Neighbours' values at the last frame `j` was seen (`n_jk`), `n × k`.
    snap: Vec<Vec3>,
    /// Output of the last frame (for the ease-back start).
    last_out: Vec<Vec3>,
    /// Value at the moment a point was lost (ease-back start).
    lost_from: Vec<Vec3>,
    /// Occlusion length, seconds (0 while seen).
    age: Vec<f32>,
    seen: Vec<bool>,
}

impl GapFiller {
    /// Set-up over the actor's neutral feature points and their region tags (empty: none;
    /// allocates).
    pub fn new(neutral: &[Vec3], tags: &[Tags], opts: GapOptions) -> GapFiller {
        let n = neutral.len();
        let tag = |i: usize| tags.get(i).copied().unwrap_or(Tags::NONE);
        let across = |a: Tags, b: Tags| {
            let pair = |u: Tags, l: Tags| {
                (a.contains(u) && b.contains(l)) || (a.contains(l) && b.contains(u))
            };
            pair(Tags::UPPER_LIP, Tags::LOWER_LIP) || pair(Tags::UPPER_LID, Tags::LOWER_LID)
        };
        let near = NEIGHBOURS.min(n.saturating_sub(1));
        // One more slot for the mirror partner.
        let k = near + 1;
        let mid = neutral.iter().map(|p| p.x).sum::<f32>() / n.max(1) as f32;
        let mut nbr = Vec::with_capacity(n * k);
        let mut weight = Vec::with_capacity(n * k);
        let mut order: Vec<(f32, usize)> = Vec::with_capacity(n);
        for (j, pj) in neutral.iter().enumerate() {
            order.clear();
            order.extend(
                neutral
                    .iter()
                    .enumerate()
                    .filter(|&(i, _)| i != j && !across(tag(i), tag(j)))
                    .map(|(i, pi)| (pj.distance_squared(*pi), i)),
            );
            order.sort_by(|a, b| a.0.total_cmp(&b.0).then(a.1.cmp(&b.1)));
            let mut wsum = 0.0;
            for m in 0..near {
                match order.get(m) {
                    Some(&(d2, i)) => {
                        nbr.push(i);
                        // ε = (1 mm)²: two markers on one spot do not get an infinite weight.
                        let w = 1.0 / (d2 + 1e-6);
                        let w = if w.is_finite() { w } else { 0.0 };
                        wsum += w;
                        weight.push(w);
                    }
                    None => {
                        nbr.push(j);
                        weight.push(0.0);
                    }
                }
            }
            // The mirror partner: nearest to the reflection, off the midline, within 1 cm.
            let reflected = Vec3::new(2.0 * mid - pj.x, pj.y, pj.z);
            let partner = neutral
                .iter()
                .enumerate()
                .filter(|&(i, _)| i != j && !across(tag(i), tag(j)))
                .map(|(i, pi)| (pi.distance(reflected), i))
                .min_by(|a, b| a.0.total_cmp(&b.0));
            match partner {
                Some((d, i)) if opts.mirror && d < 0.01 && (pj.x - mid).abs() > 0.005 => {
                    nbr.push(i);
                    weight.push(wsum);
                }
                _ => {
                    nbr.push(j);
                    weight.push(0.0);
                }
            }
        }
        GapFiller {
            opts,
            neutral: neutral.to_vec(),
            nbr,
            weight,
            k,
            held: neutral.to_vec(),
            snap: vec![Vec3::ZERO; n * k],
            last_out: neutral.to_vec(),
            lost_from: neutral.to_vec(),
            age: vec![0.0; n],
            seen: vec![false; n],
        }
    }

    /// The options in use.
    pub fn options(&self) -> GapOptions {
        self.opts
    }

    /// Neighbours of point `j` (actor order), nearest first, without the mirror partner.
    pub fn neighbours(&self, j: usize) -> &[usize] {
        self.nbr
            .get(j * self.k..(j + 1) * self.k - 1)
            .unwrap_or(&[])
    }

    /// The mirror partner of point `j`, if it has one.
    pub fn mirror_partner(&self, j: usize) -> Option<usize> {
        let m = (j + 1) * self.k - 1;
        (self.weight.get(m).copied().unwrap_or(0.0) > 0.0).then(|| self.nbr[m])
    }

    /// Forgets everything seen (points start neutral and lost again).
    pub fn reset(&mut self) {
        self.held.copy_from_slice(&self.neutral);
        self.last_out.copy_from_slice(&self.neutral);
        self.lost_from.copy_from_slice(&self.neutral);
        self.age.fill(0.0);
        self.seen.fill(false);
    }

    /// Fills the non-finite entries of `points` (stabilised, NaN = not seen this frame) and writes
    /// every point's confidence in `[0, 1]`. `dt_s` is the time since the previous frame (the
    /// caller clamps it; 0 is allowed). No allocation.
    pub fn fill_into(
        &mut self,
        points: &mut [Vec3],
        dt_s: f32,
        confidence: &mut [f32],
    ) -> Result<FillCounts, LengthMismatch> {
        let n = self.neutral.len();
        LengthMismatch::check("gap filler points", n, points.len())?;
        LengthMismatch::check("gap filler confidence", n, confidence.len())?;
        let dt = if dt_s.is_finite() { dt_s.max(0.0) } else { 0.0 };
        let k = self.k;
        let mut counts = FillCounts::default();
        // Pass 1: estimates from this frame's *measured* neighbours only (filled ones are not
        // evidence), so the order of the points does not matter.
        for j in 0..n {
            if points[j].is_finite() {
                continue;
            }
            counts.filled += 1;
            if !self.seen[j] {
                counts.lost += 1;
                confidence[j] = 0.0;
                self.last_out[j] = self.neutral[j];
                continue;
            }
            let was_lost = self.age[j] > self.opts.lost_after_s;
            self.age[j] += dt;
            let age = self.age[j];
            let mut est = self.held[j];
            let mut coverage = 1.0;
            if self.opts.mode == GapMode::Fill && k > 0 {
                let (mut acc, mut wsum, mut wall) = (Vec3::ZERO, 0.0f32, 0.0f32);
                for m in 0..k {
                    let i = self.nbr[j * k + m];
                    let w = self.weight[j * k + m];
                    wall += w;
                    let s = points[i];
                    if w > 0.0 && s.is_finite() {
                        let mut d = s - self.snap[j * k + m];
                        if m == k - 1 {
                            d.x = -d.x;
                        }
                        acc += w * d;
                        wsum += w;
                    }
                }
                if wsum > 0.0 {
                    est += acc / wsum;
                }
                coverage = if wall > 0.0 { wsum / wall } else { 0.0 };
            }
            let limit = self.opts.lost_after_s;
            if age > limit {
                if !was_lost {
                    self.lost_from[j] = self.last_out[j];
                }
                counts.lost += 1;
                confidence[j] = 0.0;
                let u = if self.opts.ease_s > 0.0 {
                    ((age - limit) / self.opts.ease_s).clamp(0.0, 1.0)
                } else {
                    1.0
                };
                let keep = 1.0 - u * u * (3.0 - 2.0 * u);
                // Ease from where the point was when lost toward neutral.
                est = self.neutral[j] + (self.lost_from[j] - self.neutral[j]) * keep;
            } else {
                let decay = if limit.is_finite() && limit > 0.0 {
                    1.0 - age / limit
                } else {
                    1.0
                };
                confidence[j] = (coverage * decay).clamp(0.0, 1.0);
            }
            self.last_out[j] = est;
        }
        // Pass 2: seen points update their state; then every point takes its final value.
        for j in 0..n {
            if points[j].is_finite() {
                self.seen[j] = true;
                self.age[j] = 0.0;
                self.held[j] = points[j];
                self.last_out[j] = points[j];
                confidence[j] = 1.0;
            }
        }
        points.copy_from_slice(&self.last_out);
        // The neighbours' values at the last frame each point was seen.
        for j in 0..n {
            if self.age[j] == 0.0 && self.seen[j] {
                for m in 0..k {
                    self.snap[j * k + m] = points[self.nbr[j * k + m]];
                }
            }
        }
        Ok(counts)
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    fn grid() -> Vec<Vec3> {
        (0..9)
            .map(|i| Vec3::new((i % 3) as f32 * 0.01, (i / 3) as f32 * 0.01, 0.0))
            .collect()
    }

    #[test]
    fn an_occluded_point_follows_its_neighbours_and_confidence_decays() {
        let s0 = grid();
        let mut g = GapFiller::new(&s0, &[], GapOptions::DEFAULT);
        let mut c = vec![0.0; 9];
        let mut p = s0.clone();
        g.fill_into(&mut p, 0.01, &mut c).unwrap();
        assert!(c.iter().all(|&c| c == 1.0));
        // Everything moves 5 mm down, the centre is occluded.
        let down = Vec3::new(0.0, -0.005, 0.0);
        let mut p: Vec<Vec3> = s0.iter().map(|&q| q + down).collect();
        p[4] = Vec3::NAN;
        let counts = g.fill_into(&mut p, 0.1, &mut c).unwrap();
        assert_eq!(counts, FillCounts { filled: 1, lost: 0 });
        assert!((p[4] - (s0[4] + down)).length() < 1e-6, "{}", p[4]);
        assert!((c[4] - 0.8).abs() < 1e-5, "{}", c[4]);
        // Holding would have left it where it was.
        let mut h = GapFiller::new(&s0, &[], GapOptions::HOLD_FOREVER);
        let mut q = s0.clone();
        h.fill_into(&mut q, 0.01, &mut c).unwrap();
        let mut q: Vec<Vec3> = s0.iter().map(|&x| x + down).collect();
        q[4] = Vec3::NAN;
        h.fill_into(&mut q, 0.1, &mut c).unwrap();
        assert_eq!(q[4], s0[4]);
        assert_eq!(c[4], 1.0);
    }

    #[test]
    fn coverage_lowers_confidence_and_loss_eases_to_neutral() {
        let s0 = grid();
        let mut g = GapFiller::new(&s0, &[], GapOptions::DEFAULT);
        let mut c = vec![0.0; 9];
        let up = Vec3::new(0.0, 0.004, 0.0);
        let mut p: Vec<Vec3> = s0.iter().map(|&q| q + up).collect();
        g.fill_into(&mut p, 0.01, &mut c).unwrap();
        // Occlude 4 and two of its neighbours: coverage < 1.
        let gone = [4usize, g.neighbours(4)[0], g.neighbours(4)[1]];
        let frame = |g: &mut GapFiller, dt: f32, c: &mut [f32]| {
            let mut p: Vec<Vec3> = s0.iter().map(|&q| q + up).collect();
            for &i in &gone {
                p[i] = Vec3::NAN;
            }
            g.fill_into(&mut p, dt, c).unwrap();
            p
        };
        let p = frame(&mut g, 0.05, &mut c);
        assert!(c[4] > 0.0 && c[4] < 0.9 * (1.0 - 0.05 / 0.5), "{}", c[4]);
        assert!((p[4] - (s0[4] + up)).length() < 1e-6);
        // 0.5 s later: lost, confidence 0, still where it was (ease just starting).
        let mut p = Vec::new();
        for _ in 0..10 {
            p = frame(&mut g, 0.05, &mut c);
        }
        assert_eq!(c[4], 0.0);
        assert!((p[4] - s0[4]).length() > 0.003);
        // After the ease: neutral.
        for _ in 0..7 {
            p = frame(&mut g, 0.05, &mut c);
        }
        assert!((p[4] - s0[4]).length() < 1e-7, "{}", p[4]);
        // Seen again: measured, confidence 1.
        let mut p: Vec<Vec3> = s0.iter().map(|&q| q + up).collect();
        g.fill_into(&mut p, 0.01, &mut c).unwrap();
        assert_eq!(c[4], 1.0);
        assert_eq!(p[4], s0[4] + up);
    }

    #[test]
    fn never_seen_is_neutral_and_lost_and_lengths_are_checked() {
        let s0 = grid();
        let mut g = GapFiller::new(&s0, &[], GapOptions::DEFAULT);
        let mut c = vec![0.5; 9];
        let mut p = vec![Vec3::NAN; 9];
        p[0] = s0[0] + Vec3::X;
        let counts = g.fill_into(&mut p, 0.01, &mut c).unwrap();
        assert_eq!(counts, FillCounts { filled: 8, lost: 8 });
        assert_eq!(p[5], s0[5]);
        assert_eq!(c[5], 0.0);
        assert_eq!(c[0], 1.0);
        assert!(g.fill_into(&mut p[..3], 0.01, &mut c).is_err());
        assert!(g.fill_into(&mut p, 0.01, &mut c[..3]).is_err());
    }
}
