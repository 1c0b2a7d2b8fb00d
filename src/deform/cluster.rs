//! Feature-point clusters: which feature points move which mask vertex, and how much
//! (paper §3.2, §3.4, §4.1, and its future work).
//!
//! The paper's modified k-nearest-neighbour clustering treats the feature points as fixed
//! centroids: every vertex of the face mask is measured against every feature point (Eq. 1,
//! Euclidean distance), assigned to the clusters of its `k` nearest feature points, and weighted
//! by its similarity to each centroid, with `w ∈ [0, 1]`. Choices the paper leaves open, made
//! here and documented in `docs/method.md`:
//!
//! * **Distance** ([`ClusterVariant`]): `Paper` is Euclidean. `Geodesic` is the shortest path
//!   over mesh edges whose two ends are both in the mask (Dijkstra), so a path cannot cut through
//!   the mouth or eye openings: the upper lip is far from the lower lip's feature points.
//!   `GeodesicRegions` additionally forbids a feature point to influence — or to propagate its
//!   distance through — any vertex carrying an opposite region tag ([`Tags::conflicts`]).
//!   The graph is the mask's edges plus their *unfolded diagonals* (each edge's two triangles
//!   laid flat, the straight line between the vertices opposite it where it crosses the edge):
//!   Dijkstra over the edges alone overestimates the surface's distances, by 8 % in some
//!   directions on a regular mesh and unevenly on a coarse one — on Lee Perry-Smith's chin, 5 to
//!   12 mm triangles, a vertex lay 0.05 further out in the falloff's envelope than both of its
//!   neighbours and its triangle folded at jaw-open. With the diagonals the worst case on a
//!   regular mesh is 2.7 %; the shipped rigs' distances within 40 mm of a feature point are
//!   about 5 % shorter than over the edges alone. A diagonal is never taken across an edge
//!   with an end the search may not enter (a region border one vertex wide still stops it).
//! * **Weights** ([`Falloff`]): `Partition` is the paper's Σw = 1 everywhere, as Franke–Little
//!   modified Shepard weights over the k nearest, `w_i ∝ ((R − d_i)/(R d_i))²` with `R` the
//!   distance to the (k+1)-th nearest feature point (continuous where the neighbour set changes;
//!   `w = 1` at a feature point itself). `Compact` gives each feature point a support radius
//!   `R_i = radius_scale ×` (Euclidean distance to its nearest other feature point — a measure of
//!   the local marker density, the same for every variant; measured on ICT-FaceKit, taking it in
//!   the geodesic / region metric instead made an upper-lid marker's support reach the brow, and
//!   a blink scored worse than doing nothing) and the kernel `φ_i(d) = (1 − (d/R_i)²)²` for `d < R_i`, else 0; then
//!   `w_i = (φ_i/d_i²) / Σ_j (φ_j/d_j²) · min(1, Σ_j φ_j)`: Shepard weights (so a feature
//!   point's own vertex follows it exactly) times a coverage envelope that is 1 where the supports
//!   overlap enough (between feature points) and falls smoothly to 0 away from all of them, so a
//!   vertex far from every marker stays still instead of copying the nearest marker's motion.
//!   `NormalisedMean` is the simple reference setting `docs/quality.md` compares against: the
//!   quadratic kernel `φ_i(d) = (1 − d/R)²` over one radius `R = radius_scale ×` the mean
//!   spacing of the feature points, and `w_i = φ_i / Σ_j φ_j` over each vertex's `k` nearest —
//!   weights summing to 1 wherever any support reaches, 0 beyond. `Normalised` is the same over
//!   each feature point's own spacing radius (an earlier reading of the reference's words).
//!   The Shepard power is [`ClusterOptions::shepard_power`] (`φ_i / d_i^p`, default 1.5), and a
//!   feature point's radius is multiplied by its region's [`RegionReach`] (lips ×2.5 so a lip's
//!   inner rim follows the lip's own markers, chin ×4 so its motion fades down the neck instead
//!   of folding the skin under it); the extra reach stops at the mask's outer outline where it
//!   meets mesh that never moves (docs/method.md §3).
//!
//! Vertices outside the mask get no weights and never move. Weights are stored sparse with a
//! fixed `k` per mask vertex in contiguous index / weight arrays (unused slots: index 0, weight
//! 0) so the LBS hot loop has no branches.
//!
//! Set-up only: clustering allocates and runs one search per feature point. With the compact
//! falloff each search stops at the feature point's support radius (a Dijkstra that follows no
//! path beyond it, or a uniform-grid ball query for Euclidean distance) — bit-identical weights,
//! and a 1M-vertex face sets up in seconds instead of visiting every vertex from every feature
//! point; the partition falloff needs every vertex's nearest `k + 1`, so it still visits all.

use std::cmp::Reverse;
use std::collections::BinaryHeap;

use glam::{DMat3, DVec3, Vec3};

use crate::rig::{Mesh, Tags};

/// Which distance the clustering uses (see module docs).
#[derive(Debug, Clone, Copy, PartialEq, Eq, Hash)]
pub enum ClusterVariant {
    /// The paper: Euclidean distance (Eq. 1).
    Paper,
    /// Geodesic distance over the mask's edges.
    Geodesic,
    /// Geodesic distance plus region tags that forbid influence across a tag boundary.
    GeodesicRegions,
}

impl ClusterVariant {
    pub const ALL: [ClusterVariant; 3] = [
        ClusterVariant::Paper,
        ClusterVariant::Geodesic,
        ClusterVariant::GeodesicRegions,
    ];

    /// The name used in configuration files and tables.
    pub fn name(self) -> &'static str {
        match self {
            ClusterVariant::Paper => "paper",
            ClusterVariant::Geodesic => "geodesic",
            ClusterVariant::GeodesicRegions => "geodesic_regions",
        }
    }

    /// Parses [`ClusterVariant::name`].
    pub fn from_name(s: &str) -> Option<ClusterVariant> {
        Self::ALL.into_iter().find(|v| v.name() == s)
    }

    fn geodesic(self) -> bool {
        self != ClusterVariant::Paper
    }
}

/// How a vertex's weight falls off with its distance to a feature point (see module docs).
#[derive(Debug, Clone, Copy, PartialEq)]
pub enum Falloff {
    /// Σw = 1 everywhere (modified Shepard over the k nearest): the paper's partition of unity.
    Partition,
    /// Compact support of `radius_scale ×` the feature point's nearest-neighbour spacing;
    /// normalised only where the kernels sum above 1.
    Compact { radius_scale: f32 },
    /// An earlier reading of the reference's words (session 4): a quadratic falloff
    /// `φ_i = (1 − d_i/R_i)²` over `R_i = radius_scale ×` the feature point's own nearest-marker
    /// spacing, weights
    /// normalised to sum 1 (`w_i = φ_i / Σ_j φ_j`) wherever any `φ > 0`; vertices beyond every
    /// support stay still.
    Normalised { radius_scale: f32 },
    /// The simple reference setting of `docs/quality.md` (issue 10's words as read in session 5,
    /// the reading that reproduces the issue's figures best): one support radius for every
    /// feature point, `R = radius_scale ×` the *mean* nearest-marker spacing of the feature
    /// points; each vertex's `k` nearest feature points with the quadratic `φ_i = (1 − d_i/R)²`,
    /// normalised to sum 1 (`w_i = φ_i / Σ_j φ_j`) wherever any `φ > 0`; vertices farther than
    /// `R` from every feature point stay still.
    NormalisedMean { radius_scale: f32 },
    /// Another reading of the reference's words, kept to compare with it: every mask vertex's
    /// `k` nearest feature points with the quadratic `φ_i = (1 − d_i/R)²` over `R =
    /// radius_scale ×` *the vertex's* distance to its nearest feature point, normalised to sum 1
    /// — a partition of unity (every mask vertex moves), local like the reference.
    Relative { radius_scale: f32 },
}

impl Falloff {
    /// The support radius scale of a compact falloff (`None` for [`Falloff::Partition`]).
    pub fn radius_scale(self) -> Option<f32> {
        match self {
            Falloff::Partition => None,
            Falloff::Compact { radius_scale }
            | Falloff::Normalised { radius_scale }
            | Falloff::NormalisedMean { radius_scale }
            | Falloff::Relative { radius_scale } => Some(radius_scale),
        }
    }

    /// The scale of a support radius each feature point carries (compact and normalised), which
    /// bounds its search; `None` when the weights depend on every vertex's nearest ones.
    fn per_fp_scale(self) -> Option<f32> {
        match self {
            Falloff::Partition | Falloff::Relative { .. } => None,
            Falloff::Compact { radius_scale }
            | Falloff::Normalised { radius_scale }
            | Falloff::NormalisedMean { radius_scale } => Some(radius_scale),
        }
    }
}

/// Per-region reach: multipliers of a feature point's compact support radius by the region its
/// tags name (1 = the plain `radius_scale ×` spacing). See the module docs for why the lips and the
/// chin need more than their marker spacing.
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct RegionReach {
    /// Feature points tagged `upper_lip` or `lower_lip`.
    pub lips: f32,
    /// Feature points tagged `chin`.
    pub chin: f32,
}

impl RegionReach {
    /// Every feature point's radius from its spacing alone (the method before per-region reach).
    pub const UNIFORM: RegionReach = RegionReach {
        lips: 1.0,
        chin: 1.0,
    };

    /// The multiplier of a feature point with these tags (the largest that applies).
    pub fn of(&self, tags: Tags) -> f32 {
        let mut m = 1.0f32;
        if tags.contains(Tags::UPPER_LIP) || tags.contains(Tags::LOWER_LIP) {
            m = m.max(self.lips);
        }
        if tags.contains(Tags::CHIN) {
            m = m.max(self.chin);
        }
        m
    }

    fn valid(&self) -> bool {
        [self.lips, self.chin]
            .iter()
            .all(|x| x.is_finite() && *x > 0.0)
    }
}

impl Default for RegionReach {
    /// Lips ×2.5, chin ×4 (docs/method.md §3, measured in docs/quality.md).
    fn default() -> Self {
        RegionReach {
            lips: 2.5,
            chin: 4.0,
        }
    }
}

/// Clustering parameters.
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct ClusterOptions {
    pub variant: ClusterVariant,
    /// Feature points per vertex (fixed, for the hot path).
    pub k: usize,
    pub falloff: Falloff,
    /// Per-region multipliers of the compact support radius (ignored by `Partition`).
    pub reach: RegionReach,
    /// The power `p` of the compact falloff's Shepard weights `φ_i / d_i^p` (ignored by
    /// `Partition`): 2 is classic Shepard; lower spreads a marker's share more evenly between its
    /// neighbours, which keeps steep weight changes (folds) out of the mouth corners.
    pub shepard_power: f32,
    /// Radius (metres, geodesic over the mask) of the smoothing of the weight field after the
    /// falloff ([`smooth_weights`]); 0 = none. A weight that changes faster than the skin can
    /// stretch folds it over where neighbouring markers move by different amounts (docs/method.md
    /// §3, "Smoothing").
    pub smoothing: f32,
    /// Strength `α` of the first-order correction of the weights (0 = off; docs/method.md §3,
    /// "First order"): the translation-only blend `Σ w_i d_i` misses the rotation and stretch of
    /// the skin between the markers; each feature point's local linear map of the motion,
    /// estimated from its nearest neighbours, adds `α w_i G_i (v₀ − p_i)`. Linear in the
    /// displacements, so it is folded into the weights at set-up (no per-frame cost).
    pub first_order: f32,
    /// The share of their own displacement that the *stable* feature points
    /// ([`ClusterInput::stable`], the head-stabilisation set) pass to the skin: their weights
    /// are multiplied by it, after everything else, and not renormalised (1 = off; docs/method.md
    /// §3, "Stable points"). After the head stabilisation a stable marker's displacement is
    /// what the rigid fit left over — the markers' noise and the fit's error as much as the
    /// skin's motion there — so the skin it owns follows it only in part.
    pub stable_share: f32,
}

impl ClusterOptions {
    /// The method before per-region reach (geodesic + regions, compact ×2, k = 4, every radius
    /// from the marker spacing alone): the default up to session 3, kept for the tables.
    pub const UNIFORM_2: ClusterOptions = ClusterOptions {
        variant: ClusterVariant::GeodesicRegions,
        k: 4,
        falloff: Falloff::Compact { radius_scale: 2.0 },
        reach: RegionReach::UNIFORM,
        shepard_power: 2.0,
        smoothing: 0.0,
        first_order: 0.0,
        stable_share: 1.0,
    };

    /// The default smoothing radius (metres, over the mesh's edges): see
    /// [`ClusterOptions::default`]. 16 mm until session 12, when the falloff's distances took
    /// the unfolded diagonals and the smoothing kept the edges alone: 17 mm then parts ICT's
    /// lips better on the held-out shapes (lip-gap error 0.62 / 1.20 → 0.53 / 1.06 mm) and keeps
    /// MediaPipe's mouth rims within ICT's truth at smile + jaw (docs/quality.md).
    pub const SMOOTHING: f32 = 0.017;

    /// The default compact support, in feature-point spacings (before each region's reach):
    /// 1.5 until the geodesics took the unfolded diagonals (session 12), which shortened the
    /// distances within 40 mm of the feature points by about 5 % on every shipped rig
    /// (docs/quality.md).
    pub const RADIUS_SCALE: f32 = 1.45;

    /// The default strength of the first-order correction: see [`ClusterOptions::default`].
    pub const FIRST_ORDER: f32 = 0.5;

    /// The default share of the stable points' displacement: 1 (off). Session 7 had 0.75 until
    /// the displacements' shrinkage (`RbfOptions::shrink`) did the same job better
    /// (docs/quality.md).
    pub const STABLE_SHARE: f32 = 1.0;
}

impl Default for ClusterOptions {
    /// Geodesic + regions, compact ×1.45 ([`ClusterOptions::RADIUS_SCALE`]) of the feature-point
    /// spacing with the lips' support ×2.5 and the chin's ×4 ([`RegionReach::default`]), k = 4,
    /// the weight field smoothed over 17 mm ([`ClusterOptions::SMOOTHING`]; smoothing took
    /// MediaPipe's folds to none, Lee Perry-Smith's 167 → 7 in session 5, docs/quality.md).
    /// Chosen on held-out expressions
    /// (docs/quality.md): the lips part at jaw-open, the chin's motion fades down the neck instead
    /// of folding the skin under it, and a blink's lid motion stays below the brow.
    fn default() -> Self {
        ClusterOptions {
            variant: ClusterVariant::GeodesicRegions,
            k: 4,
            falloff: Falloff::Compact {
                radius_scale: ClusterOptions::RADIUS_SCALE,
            },
            reach: RegionReach::default(),
            shepard_power: 1.5,
            smoothing: ClusterOptions::SMOOTHING,
            first_order: ClusterOptions::FIRST_ORDER,
            stable_share: ClusterOptions::STABLE_SHARE,
        }
    }
}

/// Why clustering failed. Indices are vertex ids in the mesh or positions in the input slices.
#[derive(Debug, Clone, Copy, PartialEq)]
pub enum ClusterError {
    /// No feature points.
    NoFeaturePoints,
    /// `k` is 0 or larger than the number of feature points.
    BadK { k: usize, feature_points: usize },
    /// The compact radius scale or a region's reach is not a positive finite number, or the
    /// Shepard power or the smoothing radius is negative or not finite, the first-order
    /// strength is outside `0..=`[`FIRST_ORDER_MAX`], or the stable points' share outside
    /// `0..=1`.
    BadRadiusScale,
    /// Feature point `fp` names vertex `vertex`, which the mesh does not have.
    FeaturePointOutOfRange { fp: usize, vertex: u32 },
    /// Two feature points sit on the same vertex.
    DuplicateFeaturePoint { a: usize, b: usize },
    /// A geodesic variant needs every feature point's vertex inside the mask.
    FeaturePointNotInMask { fp: usize, vertex: u32 },
    /// Mask entry `at` is out of range of the mesh.
    MaskOutOfRange { at: usize, vertex: u32 },
    /// The mask is not strictly increasing at entry `at`.
    MaskNotSorted { at: usize },
    /// A triangle index is out of range of the mesh.
    TriangleOutOfRange { triangle: usize },
    /// A position is not finite.
    NonFinite { vertex: u32 },
    /// A tag slice is neither empty nor as long as expected.
    TagCount {
        per_vertex: bool,
        expected: usize,
        got: usize,
    },
}

impl std::fmt::Display for ClusterError {
    fn fmt(&self, f: &mut std::fmt::Formatter<'_>) -> std::fmt::Result {
        match *self {
            ClusterError::NoFeaturePoints => write!(f, "clustering needs at least one feature point"),
            ClusterError::BadK { k, feature_points } => write!(
                f,
                "cluster k = {k} must be between 1 and the number of feature points ({feature_points})"
            ),
            ClusterError::BadRadiusScale => {
                write!(
                    f,
                    "cluster radius_scale and region reach must be positive finite numbers, shepard_power finite and >= 0, first_order from 0 to 2, stable_share from 0 to 1"
                )
            }
            ClusterError::FeaturePointOutOfRange { fp, vertex } => write!(
                f,
                "feature point {fp} names vertex {vertex}, which is not in the mesh"
            ),
            ClusterError::DuplicateFeaturePoint { a, b } => {
                write!(f, "feature points {a} and {b} sit on the same vertex")
            }
            ClusterError::FeaturePointNotInMask { fp, vertex } => write!(
                f,
                "feature point {fp} (vertex {vertex}) is outside the face mask; geodesic clustering needs it inside"
            ),
            ClusterError::MaskOutOfRange { at, vertex } => {
                write!(f, "mask entry {at} names vertex {vertex}, which is not in the mesh")
            }
            ClusterError::MaskNotSorted { at } => write!(
                f,
                "mask must be strictly increasing vertex ids; entry {at} is not"
            ),
            ClusterError::TriangleOutOfRange { triangle } => {
                write!(f, "triangle {triangle} has a vertex index out of range")
            }
            ClusterError::NonFinite { vertex } => {
                write!(f, "vertex {vertex} has a non-finite position")
            }
            ClusterError::TagCount {
                per_vertex,
                expected,
                got,
            } => write!(
                f,
                "{} tags: expected none or {expected}, got {got}",
                if per_vertex { "vertex" } else { "feature point" }
            ),
        }
    }
}

impl std::error::Error for ClusterError {}

/// The inputs of [`cluster`], plain so they do not depend on the rig file format.
#[derive(Debug, Clone, Copy)]
pub struct ClusterInput<'a> {
    /// The avatar's neutral mesh.
    pub mesh: &'a Mesh,
    /// The vertex each feature point sits on.
    pub fp_vertices: &'a [u32],
    /// The face mask: strictly increasing vertex ids.
    pub mask: &'a [u32],
    /// Region tags per mesh vertex (empty = untagged). Used by `GeodesicRegions` only.
    pub vertex_tags: &'a [Tags],
    /// Region tags per feature point (empty = untagged). Used by `GeodesicRegions` only.
    pub fp_tags: &'a [Tags],
    /// The stable feature points (indices into `fp_vertices`: the head-stabilisation set), whose
    /// weights [`ClusterOptions::stable_share`] scales. Empty = none.
    pub stable: &'a [usize],
}

/// Sparse per-vertex weights: fixed `k` slots per mask vertex, contiguous.
#[derive(Debug, Clone, PartialEq)]
pub struct ClusterWeights {
    vertex_count: usize,
    fp_count: usize,
    k: usize,
    mask: Vec<u32>,
    indices: Vec<u32>,
    weights: Vec<f32>,
    radii: Vec<f32>,
}

impl ClusterWeights {
    /// These rows scaled to the weight sums of `other`'s (same mask and `k`; set-up only): the
    /// shares of one clustering with the envelope of another ([`cluster`]). Rows that are all 0
    /// stay 0.
    fn with_row_sums_of(mut self, other: &ClusterWeights) -> ClusterWeights {
        let k = self.k;
        if other.k != k || other.mask != self.mask {
            return self;
        }
        let rows = self
            .weights
            .chunks_exact_mut(k)
            .zip(other.weights.chunks_exact(k));
        for (row, theirs) in rows {
            let (sum, target) = (row.iter().sum::<f32>(), theirs.iter().sum::<f32>());
            if sum > 0.0 {
                row.iter_mut().for_each(|w| *w *= target / sum);
            }
        }
        self
    }

    /// Builds weights from raw arrays (synthetic rigs, benchmarks, tests). Validates shapes,
    /// ranges and `w ∈ [0, 1]`.
    pub fn from_parts(
        vertex_count: usize,
        fp_count: usize,
        k: usize,
        mask: Vec<u32>,
        indices: Vec<u32>,
        weights: Vec<f32>,
    ) -> Result<ClusterWeights, WeightsError> {
        if k == 0 || indices.len() != mask.len() * k || weights.len() != mask.len() * k {
            return Err(WeightsError::Shape {
                k,
                mask: mask.len(),
                indices: indices.len(),
                weights: weights.len(),
            });
        }
        for (at, w) in mask.windows(2).enumerate() {
            if w[0] >= w[1] {
                return Err(WeightsError::MaskNotSorted { at: at + 1 });
            }
        }
        if let Some(at) = mask.iter().position(|&v| v as usize >= vertex_count) {
            return Err(WeightsError::MaskOutOfRange { at });
        }
        if let Some(at) = indices.iter().position(|&i| i as usize >= fp_count) {
            return Err(WeightsError::IndexOutOfRange { at });
        }
        if let Some(at) = weights
            .iter()
            .position(|w| !(w.is_finite() && (0.0..=1.0).contains(w)))
        {
            return Err(WeightsError::BadWeight { at });
        }
        Ok(ClusterWeights {
            vertex_count,
            fp_count,
            k,
            mask,
            indices,
            weights,
            radii: Vec::new(),
        })
    }

    /// Vertices of the whole mesh.
    pub fn vertex_count(&self) -> usize {
        self.vertex_count
    }
    /// Feature points.
    pub fn fp_count(&self) -> usize {
        self.fp_count
    }
    /// Slots per mask vertex.
    pub fn k(&self) -> usize {
        self.k
    }
    /// The mask vertex ids (strictly increasing).
    pub fn mask(&self) -> &[u32] {
        &self.mask
    }
    /// Feature point indices, `k` per mask vertex, in mask order.
    pub fn indices(&self) -> &[u32] {
        &self.indices
    }
    /// Weights, `k` per mask vertex, in mask order.
    pub fn weights(&self) -> &[f32] {
        &self.weights
    }
    /// The compact support radius of each feature point (empty for `Partition` or `from_parts`).
    pub fn radii(&self) -> &[f32] {
        &self.radii
    }
    /// The `(feature point, weight)` slots of a mesh vertex, or `None` outside the mask.
    pub fn of_vertex(&self, vertex: u32) -> Option<(&[u32], &[f32])> {
        let at = self.mask.binary_search(&vertex).ok()?;
        let r = at * self.k..(at + 1) * self.k;
        Some((&self.indices[r.clone()], &self.weights[r]))
    }
}

/// Why raw weights were rejected by [`ClusterWeights::from_parts`].
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
pub enum WeightsError {
    Shape {
        k: usize,
        mask: usize,
        indices: usize,
        weights: usize,
    },
    MaskNotSorted {
        at: usize,
    },
    MaskOutOfRange {
        at: usize,
    },
    IndexOutOfRange {
        at: usize,
    },
    BadWeight {
        at: usize,
    },
}

impl std::fmt::Display for WeightsError {
    fn fmt(&self, f: &mut std::fmt::Formatter<'_>) -> std::fmt::Result {
        match *self {
            WeightsError::Shape {
                k,
                mask,
                indices,
                weights,
            } => write!(
                f,
                "weights need k >= 1 and k × mask = {k} × {mask} indices and weights, got {indices} and {weights}"
            ),
            WeightsError::MaskNotSorted { at } => {
                write!(f, "weight mask is not strictly increasing at entry {at}")
            }
            WeightsError::MaskOutOfRange { at } => {
                write!(f, "weight mask entry {at} is out of range of the mesh")
            }
            WeightsError::IndexOutOfRange { at } => {
                write!(f, "weight slot {at} names a feature point that does not exist")
            }
            WeightsError::BadWeight { at } => {
                write!(f, "weight slot {at} is not a number in [0, 1]")
            }
        }
    }
}

impl std::error::Error for WeightsError {}

/// One candidate feature point of a vertex.
#[derive(Debug, Clone, Copy)]
struct Cand {
    fp: u32,
    dist: f64,
    /// Ranking key: `dist` (Partition) or `dist / R_fp` (Compact).
    key: f64,
}

/// Clusters the mask vertices around the feature points (see module docs).
///
/// Cost: with a compact falloff each feature point only visits the vertices inside its
/// support (a bounded Dijkstra, or a uniform grid for Euclidean distance), so a 1M-vertex mesh
/// sets up in seconds; with the partition falloff every feature point reaches every mask vertex
/// (`O(fp × mask)` distances, or `fp` full Dijkstras), still linear in the vertex count.
pub fn cluster(
    input: ClusterInput<'_>,
    opts: ClusterOptions,
) -> Result<ClusterWeights, ClusterError> {
    let chin = input.fp_tags.iter().any(|t| t.contains(Tags::CHIN));
    if opts.variant != ClusterVariant::GeodesicRegions || !chin {
        return cluster_with(input, opts, Search::Bounded, Jaw::Free);
    }
    if !stable_share_ok(opts.stable_share) {
        return Err(ClusterError::BadRadiusScale);
    }
    // The shares with the chin on the jaw's side, the envelope as if it were not; the stable
    // points' share after both (it scales weights, not rows).
    let whole = ClusterOptions {
        stable_share: 1.0,
        ..opts
    };
    // The envelope run without the smoothing and the first-order weights: both keep every
    // row's sum (to 2e-7 on the shipped rigs), and the smoothing is most of the set-up.
    let envelope = ClusterOptions {
        smoothing: 0.0,
        first_order: 0.0,
        ..whole
    };
    // The two runs side by side.
    let (shares, cover) = std::thread::scope(|s| {
        let cover = s.spawn(|| cluster_with(input, envelope, Search::Bounded, Jaw::Free));
        let shares = cluster_with(input, whole, Search::Bounded, Jaw::ChinOffUpperLip);
        (shares, cover.join())
    });
    let cover = match cover {
        Ok(c) => c?,
        Err(panic) => std::panic::resume_unwind(panic),
    };
    let shares = shares?;
    let mut w = shares.with_row_sums_of(&cover);
    share_stable(&mut w, input.stable, opts.stable_share);
    Ok(w)
}

/// Whether the regions metric keeps the chin off the upper lip ([`cluster`]): the chin, like the
/// lower lip, is on the jaw, and its long reach (×4) gave the upper lip's inner rim 0.08–0.13 of
/// its motion (the rim dropped 6 mm at ICT's jaw-open where the truth's drops 2.5).
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
enum Jaw {
    /// Tags as the rig gives them.
    Free,
    /// Feature points tagged `chin` count as `lower_lip` too, so upper-lip vertices get no
    /// share of them (their envelope is restored from a [`Jaw::Free`] run by [`cluster`]).
    ChinOffUpperLip,
}

/// Whether a compact support bounds each feature point's search (the unbounded search is the
/// reference the bounded one is tested against).
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
enum Search {
    Bounded,
    #[cfg_attr(not(test), allow(dead_code))]
    Unbounded,
}

fn cluster_with(
    input: ClusterInput<'_>,
    opts: ClusterOptions,
    search: Search,
    jaw: Jaw,
) -> Result<ClusterWeights, ClusterError> {
    let mesh = input.mesh;
    let nv = mesh.positions.len();
    let nfp = input.fp_vertices.len();
    if nfp == 0 {
        return Err(ClusterError::NoFeaturePoints);
    }
    if opts.k == 0 || opts.k > nfp {
        return Err(ClusterError::BadK {
            k: opts.k,
            feature_points: nfp,
        });
    }
    if !(opts.smoothing.is_finite() && opts.smoothing >= 0.0) {
        return Err(ClusterError::BadRadiusScale);
    }
    if !(opts.first_order.is_finite() && (0.0..=FIRST_ORDER_MAX).contains(&opts.first_order)) {
        return Err(ClusterError::BadRadiusScale);
    }
    if !stable_share_ok(opts.stable_share) {
        return Err(ClusterError::BadRadiusScale);
    }
    if let Some(radius_scale) = opts.falloff.radius_scale() {
        let p = opts.shepard_power;
        if !(radius_scale.is_finite()
            && radius_scale > 0.0
            && opts.reach.valid()
            && p.is_finite()
            && p >= 0.0)
        {
            return Err(ClusterError::BadRadiusScale);
        }
    }
    for (at, &v) in input.mask.iter().enumerate() {
        if v as usize >= nv {
            return Err(ClusterError::MaskOutOfRange { at, vertex: v });
        }
        if at > 0 && input.mask[at - 1] >= v {
            return Err(ClusterError::MaskNotSorted { at });
        }
        if !mesh.positions[v as usize].is_finite() {
            return Err(ClusterError::NonFinite { vertex: v });
        }
    }
    let mut fp_at = vec![u32::MAX; nv];
    for (fp, &v) in input.fp_vertices.iter().enumerate() {
        if v as usize >= nv {
            return Err(ClusterError::FeaturePointOutOfRange { fp, vertex: v });
        }
        if fp_at[v as usize] != u32::MAX {
            return Err(ClusterError::DuplicateFeaturePoint {
                a: fp_at[v as usize] as usize,
                b: fp,
            });
        }
        fp_at[v as usize] = fp as u32;
        if !mesh.positions[v as usize].is_finite() {
            return Err(ClusterError::NonFinite { vertex: v });
        }
    }
    if !input.vertex_tags.is_empty() && input.vertex_tags.len() != nv {
        return Err(ClusterError::TagCount {
            per_vertex: true,
            expected: nv,
            got: input.vertex_tags.len(),
        });
    }
    if !input.fp_tags.is_empty() && input.fp_tags.len() != nfp {
        return Err(ClusterError::TagCount {
            per_vertex: false,
            expected: nfp,
            got: input.fp_tags.len(),
        });
    }
    let regions = opts.variant == ClusterVariant::GeodesicRegions;
    let vtag = |v: usize| input.vertex_tags.get(v).copied().unwrap_or(Tags::NONE);
    let ftag = |f: usize| {
        let t = input.fp_tags.get(f).copied().unwrap_or(Tags::NONE);
        match jaw {
            Jaw::ChinOffUpperLip if t.contains(Tags::CHIN) => t.union(Tags::LOWER_LIP),
            _ => t,
        }
    };

    // Local (mask) numbering.
    let nm = input.mask.len();
    let mut local = vec![u32::MAX; nv];
    for (i, &v) in input.mask.iter().enumerate() {
        local[v as usize] = i as u32;
    }
    let mask_pos: Vec<Vec3> = input
        .mask
        .iter()
        .map(|&v| mesh.positions[v as usize])
        .collect();
    let adjacency = if opts.variant.geodesic() {
        for (fp, &v) in input.fp_vertices.iter().enumerate() {
            if local[v as usize] == u32::MAX {
                return Err(ClusterError::FeaturePointNotInMask { fp, vertex: v });
            }
        }
        Some(MaskGraph::new(mesh, &local, &mask_pos)?)
    } else {
        None
    };

    // Each feature point's nearest-neighbour spacing first, because it bounds the search below:
    // the Euclidean distance to the nearest other feature point, whatever the metric (see module
    // docs: it measures marker density, and an upper lid's radius must stay as small as its
    // distance to the lower lid even though regions forbid that influence).
    let mut spacing: Vec<f64> = (0..nfp)
        .map(|fp| {
            let src = mesh.positions[input.fp_vertices[fp] as usize].as_dvec3();
            input
                .fp_vertices
                .iter()
                .enumerate()
                .filter(|&(o, _)| o != fp)
                .map(|(_, &v)| mesh.positions[v as usize].as_dvec3().distance(src))
                .fold(f64::INFINITY, f64::min)
        })
        .collect();

    // Each feature point's support radius: `radius_scale ×` its spacing, times its region's reach
    // — but the extra reach stops at the mask's outer outline (the face's edge, which never
    // moves): a chin marker's motion fades down the neck as far as the mask goes and no further,
    // so on a mask that ends right under the chin the falloff stays as it was.
    let outer = outer_outline(mesh, input.mask, &local);
    let mut radius = vec![f64::INFINITY; nfp];
    let mut scratch = vec![f64::INFINITY; nm];
    let mut scratch_reached: Vec<u32> = Vec::new();
    let mut heap = BinaryHeap::new();
    // Region reach is part of the compact falloff only (the reference `Normalised` keeps the
    // plain radii it is defined with).
    let reach_of = |fp: usize| match opts.falloff {
        Falloff::Compact { .. } => opts.reach.of(ftag(fp)) as f64,
        _ => 1.0,
    };
    if let Falloff::NormalisedMean { radius_scale } = opts.falloff {
        // One radius for all: the mean spacing of the feature points that have a neighbour.
        let finite: Vec<f64> = spacing.iter().copied().filter(|s| s.is_finite()).collect();
        if !finite.is_empty() {
            let r = radius_scale as f64 * finite.iter().sum::<f64>() / finite.len() as f64;
            radius.iter_mut().for_each(|x| *x = r);
        }
    } else if let Some(radius_scale) = opts.falloff.per_fp_scale() {
        for fp in 0..nfp {
            if !spacing[fp].is_finite() {
                continue;
            }
            let base = spacing[fp] * radius_scale as f64;
            let reach = reach_of(fp);
            radius[fp] = if reach > 1.0 && !outer.is_empty() {
                let src = input.fp_vertices[fp];
                let to_outline = match &adjacency {
                    None => outer
                        .iter()
                        .map(|&l| {
                            mask_pos[l as usize]
                                .as_dvec3()
                                .distance(mesh.positions[src as usize].as_dvec3())
                        })
                        .fold(f64::INFINITY, f64::min),
                    Some(g) => {
                        for &i in &scratch_reached {
                            scratch[i as usize] = f64::INFINITY;
                        }
                        scratch_reached.clear();
                        let blocked = |l: u32| {
                            regions && ftag(fp).conflicts(vtag(input.mask[l as usize] as usize))
                        };
                        g.dijkstra(
                            local[src as usize],
                            None,
                            &mut scratch,
                            &mut scratch_reached,
                            &mut heap,
                            blocked,
                            |_, _| false,
                        );
                        outer
                            .iter()
                            .map(|&l| scratch[l as usize])
                            .fold(f64::INFINITY, f64::min)
                    }
                };
                base.max((base * reach).min(to_outline))
            } else {
                base * reach
            };
        }
    }

    // Distances from each feature point over the mask, ranked into each vertex's row.
    let slots = opts.k + 1;
    let mut best: Vec<Cand> = vec![
        Cand {
            fp: 0,
            dist: f64::INFINITY,
            key: f64::INFINITY,
        };
        nm * slots
    ];
    let mut dist = vec![f64::INFINITY; nm];
    // The vertices whose `dist` the current feature point set (all others are infinite).
    let mut reached: Vec<u32> = Vec::new();
    let mut radii = vec![0f32; nfp];
    let compact = opts.falloff.per_fp_scale().is_some();
    let grid =
        (search == Search::Bounded && compact && adjacency.is_none()).then(|| Grid::new(&mask_pos));
    for fp in 0..nfp {
        let src = mesh.positions[input.fp_vertices[fp] as usize];
        let blocked = |v: usize| regions && ftag(fp).conflicts(vtag(v));
        // A compact support ends at R: no vertex at `d / R ≥ 1` can get a weight from this feature
        // point (`compact_weights` skips it, and it can only displace other such candidates
        // from a row), so with a finite spacing the search stops there. The weights are
        // identical to the unbounded search's (`tests::bounded_search_is_exact`).
        let limit = match opts.falloff.per_fp_scale() {
            Some(_) if search == Search::Bounded && spacing[fp].is_finite() => Some(radius[fp]),
            _ => None,
        };
        for &i in &reached {
            dist[i as usize] = f64::INFINITY;
        }
        reached.clear();
        match (&adjacency, &grid, limit) {
            (None, Some(grid), Some(r)) => {
                let s = src.as_dvec3();
                grid.ball(s, r, |i| {
                    let d = mask_pos[i as usize].as_dvec3().distance(s);
                    if d / r < 1.0 {
                        dist[i as usize] = d;
                        reached.push(i);
                    }
                });
            }
            (None, _, _) => {
                for (i, p) in mask_pos.iter().enumerate() {
                    dist[i] = p.as_dvec3().distance(src.as_dvec3());
                    reached.push(i as u32);
                }
            }
            (Some(g), _, _) => {
                let start = local[input.fp_vertices[fp] as usize];
                g.dijkstra(
                    start,
                    limit,
                    &mut dist,
                    &mut reached,
                    &mut heap,
                    |l| blocked(input.mask[l as usize] as usize),
                    |_, _| false,
                );
            }
        }
        if regions {
            for &i in &reached {
                if blocked(input.mask[i as usize] as usize) {
                    dist[i as usize] = f64::INFINITY;
                }
            }
        }
        if !spacing[fp].is_finite() {
            // A lone feature point (the search was unbounded): the farthest mask vertex it
            // reaches.
            spacing[fp] = reached
                .iter()
                .map(|&i| dist[i as usize])
                .filter(|d| d.is_finite())
                .fold(0.0, f64::max)
                .max(f64::MIN_POSITIVE);
        }
        let r = match opts.falloff.per_fp_scale() {
            None => 1.0,
            Some(radius_scale) => {
                let r = if radius[fp].is_finite() {
                    radius[fp]
                } else {
                    // A lone feature point: its spacing was only found by the search above.
                    spacing[fp] * radius_scale as f64 * reach_of(fp)
                };
                radii[fp] = r as f32;
                r
            }
        };
        for &i in &reached {
            let i = i as usize;
            let d = dist[i];
            if !d.is_finite() {
                continue;
            }
            let key = d / r;
            let row = &mut best[i * slots..(i + 1) * slots];
            if key < row[slots - 1].key {
                // Insertion into the sorted row.
                let mut j = slots - 1;
                while j > 0 && row[j - 1].key > key {
                    row[j] = row[j - 1];
                    j -= 1;
                }
                row[j] = Cand {
                    fp: fp as u32,
                    dist: d,
                    key,
                };
            }
        }
    }

    let k = opts.k;
    let mut indices = vec![0u32; nm * k];
    let mut weights = vec![0f32; nm * k];
    let mut w = vec![0f64; k];
    for i in 0..nm {
        let row = &best[i * slots..(i + 1) * slots];
        let n = row[..k].iter().filter(|c| c.dist.is_finite()).count();
        w.iter_mut().for_each(|x| *x = 0.0);
        match opts.falloff {
            Falloff::Partition => partition_weights(row, k, n, &mut w),
            Falloff::Compact { .. } => {
                compact_weights(&row[..n], opts.shepard_power as f64, &mut w)
            }
            Falloff::Normalised { .. } | Falloff::NormalisedMean { .. } => {
                normalised_weights(&row[..n], &mut w)
            }
            Falloff::Relative { radius_scale } => {
                relative_weights(&row[..n], radius_scale as f64, &mut w)
            }
        }
        for j in 0..k {
            if j < n && w[j] > 0.0 {
                indices[i * k + j] = row[j].fp;
                weights[i * k + j] = (w[j] as f32).clamp(0.0, 1.0);
            }
        }
    }
    let mut graph = adjacency;
    if opts.smoothing > 0.0 {
        let g = match graph.take() {
            Some(g) => g,
            None => MaskGraph::new(mesh, &local, &mask_pos)?,
        };
        let conflicts = |f: usize, v: usize| regions && ftag(f).conflicts(vtag(v));
        let smooth = Smoothing {
            mesh,
            mask: input.mask,
            local: &local,
            graph: &g,
            k,
            fp_count: nfp,
            radius: opts.smoothing as f64,
        };
        (indices, weights) = smooth.run(&indices, &weights, conflicts);
        graph = Some(g);
    }
    if opts.first_order > 0.0 {
        let g = match graph.take() {
            Some(g) => g,
            None => MaskGraph::new(mesh, &local, &mask_pos)?,
        };
        let first = FirstOrder {
            graph: &g,
            mask: input.mask,
            mask_pos: &mask_pos,
            fp_pos: &input
                .fp_vertices
                .iter()
                .map(|&v| mesh.positions[v as usize].as_dvec3())
                .collect::<Vec<_>>(),
            fp_local: &input
                .fp_vertices
                .iter()
                .map(|&v| local[v as usize])
                .collect::<Vec<_>>(),
            k,
            alpha: opts.first_order as f64,
        };
        let nb = first.neighbours(
            |f, v| ftag(f).conflicts(vtag(v)),
            |f, o| ftag(f).conflicts(ftag(o)),
        );
        (indices, weights) = first.run(&nb, &indices, &weights, |f, v| ftag(f).conflicts(vtag(v)));
    }
    let mut w = ClusterWeights {
        vertex_count: nv,
        fp_count: nfp,
        k,
        mask: input.mask.to_vec(),
        indices,
        weights,
        radii,
    };
    share_stable(&mut w, input.stable, opts.stable_share);
    Ok(w)
}

/// Whether `share` is a [`ClusterOptions::stable_share`] the clustering takes (0 to 1).
fn stable_share_ok(share: f32) -> bool {
    share.is_finite() && (0.0..=1.0).contains(&share)
}

/// Scales the weights of the `stable` feature points by `share` ([`ClusterOptions::stable_share`];
/// 1: unchanged).
fn share_stable(w: &mut ClusterWeights, stable: &[usize], share: f32) {
    if share < 1.0 {
        let mut is_stable = vec![false; w.fp_count];
        for &f in stable {
            if let Some(s) = is_stable.get_mut(f) {
                *s = true;
            }
        }
        for (x, &i) in w.weights.iter_mut().zip(&w.indices) {
            if is_stable.get(i as usize).copied().unwrap_or(false) {
                *x *= share;
            }
        }
    }
}

/// Keeps the `k` largest of `slots` (feature point, weight; weight descending, ties by the lower
/// feature point), each less the `(k+1)`-th largest, so a row changes continuously where its set
/// of `k` changes (a plain cut jumps by the dropped weight); drops those left at 0 and returns
/// the sum kept. The weights must be positive and finite. Set-up only: the smoothing, the
/// first-order weights and the harmonic fill ([`crate::deform::parts::with_harmonic_fill`])
/// keep their rows this way.
pub(crate) fn keep_k_largest<W>(slots: &mut Vec<(u32, W)>, k: usize) -> W
where
    W: Copy + PartialOrd + Default + std::ops::SubAssign + std::iter::Sum<W>,
{
    slots.sort_by(|a, b| {
        b.1.partial_cmp(&a.1)
            .unwrap_or(std::cmp::Ordering::Equal)
            .then(a.0.cmp(&b.0))
    });
    if slots.len() > k {
        let next = slots[k].1;
        for s in &mut slots[..k] {
            s.1 -= next;
        }
    }
    slots.truncate(k);
    slots.retain(|s| s.1 > W::default());
    slots.iter().map(|s| s.1).sum()
}

/// The most mask vertices one vertex's smoothing averages over (the nearest by path length;
/// ICT's 17 mm ball holds a few hundred).
const SMOOTHING_BALL: usize = 1024;

/// Masks from this many vertices smooth their two halves on two threads ([`Smoothing`]).
const SMOOTHING_SPLIT: usize = 2048;

/// A test's override of [`SMOOTHING_SPLIT`] (0: none).
#[cfg(test)]
static SMOOTHING_SPLIT_TEST: std::sync::atomic::AtomicUsize =
    std::sync::atomic::AtomicUsize::new(0);

/// The mask size from which the smoothing splits ([`SMOOTHING_SPLIT`]).
fn smoothing_split() -> usize {
    #[cfg(test)]
    {
        let o = SMOOTHING_SPLIT_TEST.load(std::sync::atomic::Ordering::Relaxed);
        if o != 0 {
            return o;
        }
    }
    SMOOTHING_SPLIT
}

/// The set-up budget of the smoothing, in vertices visited over the whole mask: a mask of `n`
/// vertices averages each vertex over at most `SMOOTHING_WORK / n` (clamped to 32 ..=
/// [`SMOOTHING_BALL`]) nearest vertices, so on meshes much denser than the shipped ones (above
/// ~16k mask vertices) the smoothing covers less than its radius and the set-up stays at about a
/// second (docs/method.md §3). Every shipped rig is below the budget.
const SMOOTHING_WORK: usize = 16_000_000;

/// The weight-field smoothing of [`ClusterOptions::smoothing`] (docs/method.md §3): every mask
/// vertex's weights become the area-weighted average of the weights within `radius` (path length
/// over the mask's edges, so openings are not crossed), with the kernel `(1 − (d/r)²)²`, per
/// feature point; a feature point's share is tapered to 0 towards the vertices whose tags forbid
/// it (`smoothstep(d_forbidden / r)`, so it does not jump to 0 at a region border); then the `k`
/// largest are kept, less the (k+1)-th (continuous where the set of the k largest changes), and
/// scaled to the vertex's weight sum before smoothing (a partition of unity stays one, the
/// falloff's envelope to still skin stays as it was).
struct Smoothing<'a> {
    mesh: &'a Mesh,
    mask: &'a [u32],
    local: &'a [u32],
    graph: &'a MaskGraph,
    k: usize,
    fp_count: usize,
    radius: f64,
}

impl Smoothing<'_> {
    fn run(
        &self,
        indices: &[u32],
        weights: &[f32],
        conflicts: impl Fn(usize, usize) -> bool,
    ) -> (Vec<u32>, Vec<f32>) {
        let (k, nfp, r) = (self.k, self.fp_count, self.radius);
        let nm = self.mask.len();
        // A third of each incident triangle's area per mask vertex.
        let mut area = vec![0f64; nm];
        for t in &self.mesh.triangles {
            let p = t.map(|v| self.mesh.positions[v as usize].as_dvec3());
            let a = (p[1] - p[0]).cross(p[2] - p[0]).length() / 6.0;
            for &v in t {
                if let Some(&l) = self.local.get(v as usize) {
                    if l != u32::MAX {
                        area[l as usize] += a;
                    }
                }
            }
        }
        // The feature points each vertex's tags forbid, per distinct tag set.
        let mut forbid_of: Vec<u32> = vec![0; nm];
        let mut forbid: Vec<Vec<u32>> = vec![Vec::new()];
        let mut seen: Vec<(Vec<u32>, u32)> = vec![(Vec::new(), 0)];
        for (l, &v) in self.mask.iter().enumerate() {
            let list: Vec<u32> = (0..nfp)
                .filter(|&f| conflicts(f, v as usize))
                .map(|f| f as u32)
                .collect();
            let id = match seen.iter().find(|(s, _)| *s == list) {
                Some(&(_, id)) => id,
                None => {
                    let id = forbid.len() as u32;
                    forbid.push(list.clone());
                    seen.push((list, id));
                    id
                }
            };
            forbid_of[l] = id;
        }
        let ball = (SMOOTHING_WORK / nm.max(1)).clamp(32, SMOOTHING_BALL);
        // The rows of mask vertices `first..` into `out_i` / `out_w` (each vertex's row depends
        // only on the input weights: the halves on two threads give the same bits).
        let rows = |first: usize, out_i: &mut [u32], out_w: &mut [f32]| {
            let mut dist = vec![f64::INFINITY; nm];
            let mut reached: Vec<u32> = Vec::new();
            let mut dirty: Vec<u32> = Vec::new();
            let mut heap: BinaryHeap<Reverse<(u64, u32)>> = BinaryHeap::new();
            let mut acc = vec![0f64; nfp];
            let mut blocked_at = vec![f64::INFINITY; nfp];
            let mut touched: Vec<u32> = Vec::new();
            let mut top: Vec<(u32, f64)> = Vec::new();
            for v in first..first + out_w.len() / k {
                let o = v - first;
                for &i in &dirty {
                    dist[i as usize] = f64::INFINITY;
                }
                dirty.clear();
                reached.clear();
                heap.clear();
                dist[v] = 0.0;
                dirty.push(v as u32);
                heap.push(Reverse((0f64.to_bits(), v as u32)));
                // Dijkstra within `r`: the settled vertices, nearest first, at most `ball`.
                while let Some(Reverse((bits, u))) = heap.pop() {
                    let d = f64::from_bits(bits);
                    if d > dist[u as usize] {
                        continue;
                    }
                    if reached.len() == ball {
                        break;
                    }
                    reached.push(u);
                    let g = self.graph;
                    let (s, e) = (
                        g.start[u as usize] as usize,
                        g.start[u as usize + 1] as usize,
                    );
                    // Over the mesh's edges only: the unfolded diagonals shorten paths by ~5 %,
                    // which widened every ball (ICT's lower inner lip rim then parted 0.2 mm
                    // less well at jaw-open; docs/quality.md, session 12), and they are half
                    // the entries to walk.
                    let e = e.min(g.diagonals[u as usize] as usize);
                    for (&x, &len) in g.to[s..e].iter().zip(&g.len[s..e]) {
                        let nd = d + len;
                        if nd < r && nd < dist[x as usize] {
                            if dist[x as usize] == f64::INFINITY {
                                dirty.push(x);
                            }
                            dist[x as usize] = nd;
                            heap.push(Reverse((nd.to_bits(), x)));
                        }
                    }
                }
                let mut total = 0.0;
                for &u in &reached {
                    let u = u as usize;
                    let q = dist[u] / r;
                    let t = 1.0 - q * q;
                    let phi = t * t * area[u].max(f64::MIN_POSITIVE);
                    total += phi;
                    for j in 0..k {
                        let w = weights[u * k + j];
                        if w > 0.0 {
                            let f = indices[u * k + j] as usize;
                            if acc[f] == 0.0 {
                                touched.push(f as u32);
                            }
                            acc[f] += phi * w as f64;
                        }
                    }
                    for &f in &forbid[forbid_of[u] as usize] {
                        let b = &mut blocked_at[f as usize];
                        *b = b.min(dist[u]);
                    }
                }
                let sum: f64 = weights[v * k..(v + 1) * k].iter().map(|&w| w as f64).sum();
                top.clear();
                for &f in &touched {
                    let f = f as usize;
                    let x = (blocked_at[f] / r).min(1.0);
                    let w = acc[f] / total * x * x * (3.0 - 2.0 * x);
                    if w > 0.0 {
                        top.push((f as u32, w));
                    }
                }
                for &f in &touched {
                    acc[f as usize] = 0.0;
                }
                touched.clear();
                // A handful of distinct tag sets: resetting every list is cheap.
                for &f in forbid.iter().flatten() {
                    blocked_at[f as usize] = f64::INFINITY;
                }
                let kept = keep_k_largest(&mut top, k);
                if kept > 0.0 && sum > 0.0 {
                    let scale = sum / kept;
                    for (j, &(f, x)) in top.iter().enumerate() {
                        let w = (x * scale) as f32;
                        if w > 0.0 {
                            out_i[o * k + j] = f;
                            out_w[o * k + j] = w.clamp(0.0, 1.0);
                        }
                    }
                }
            }
        };
        let mut out_i = vec![0u32; nm * k];
        let mut out_w = vec![0f32; nm * k];
        // Two threads where the mask is large enough to pay for one (ICT: 9,409 vertices).
        let half = if nm >= smoothing_split() { nm / 2 } else { nm };
        let (i0, i1) = out_i.split_at_mut(half * k);
        let (w0, w1) = out_w.split_at_mut(half * k);
        if i1.is_empty() {
            rows(0, i0, w0);
        } else {
            std::thread::scope(|s| {
                s.spawn(|| rows(half, i1, w1));
                rows(0, i0, w0);
            });
        }
        (out_i, out_w)
    }
}

/// Compact falloff: Shepard weights `φ_i / d_i^p` (normalised, so `w = 1` at a feature point's
/// own vertex) scaled by the coverage `min(1, Σ φ_j)`, which falls to 0 away from all supports.
fn compact_weights(row: &[Cand], p: f64, w: &mut [f64]) {
    let mut coverage = 0.0;
    let mut total = 0.0;
    for (j, c) in row.iter().enumerate() {
        let u = c.key;
        if u < 1.0 {
            let t = 1.0 - u * u;
            let phi = t * t;
            coverage += phi;
            if c.dist == 0.0 {
                w.iter_mut().for_each(|x| *x = 0.0);
                w[j] = 1.0;
                return;
            }
            w[j] = phi
                / if p == 2.0 {
                    c.dist * c.dist
                } else {
                    c.dist.powf(p)
                };
            total += w[j];
        }
    }
    if total > 0.0 {
        let scale = coverage.min(1.0) / total;
        w.iter_mut().for_each(|x| *x *= scale);
    }
}

/// The reference falloff: `φ = (1 − d/R)²`, normalised to sum 1 where any `φ > 0`.
fn normalised_weights(row: &[Cand], w: &mut [f64]) {
    let mut total = 0.0;
    for (j, c) in row.iter().enumerate() {
        if c.key < 1.0 {
            let t = 1.0 - c.key;
            w[j] = t * t;
            total += w[j];
        }
    }
    if total > 0.0 {
        w.iter_mut().for_each(|x| *x /= total);
    }
}

/// The per-vertex reading of the reference: `φ = (1 − d/R)²` with `R = scale ×` the nearest
/// candidate's distance, normalised to sum 1 (`row` sorted by distance).
fn relative_weights(row: &[Cand], scale: f64, w: &mut [f64]) {
    let Some(first) = row.first() else {
        return;
    };
    if first.dist == 0.0 {
        w[0] = 1.0;
        return;
    }
    let r = scale * first.dist;
    let mut total = 0.0;
    for (j, c) in row.iter().enumerate() {
        if c.dist < r {
            let t = 1.0 - c.dist / r;
            w[j] = t * t;
            total += w[j];
        }
    }
    if total > 0.0 {
        w.iter_mut().for_each(|x| *x /= total);
    }
}

/// Franke–Little modified Shepard weights over the `n ≤ k` finite nearest candidates.
fn partition_weights(row: &[Cand], k: usize, n: usize, w: &mut [f64]) {
    if n == 0 {
        return;
    }
    if let Some(j) = row[..n].iter().position(|c| c.dist == 0.0) {
        w[j] = 1.0;
        return;
    }
    // R: the (k+1)-th nearest, or twice the farthest used one when there is none.
    let r = if n == k && row[k].dist.is_finite() {
        row[k].dist
    } else {
        2.0 * row[n - 1].dist
    };
    let mut sum = 0.0;
    for j in 0..n {
        let d = row[j].dist;
        let s = ((r - d).max(0.0) / (r * d)).powi(2);
        w[j] = s;
        sum += s;
    }
    if sum > 0.0 {
        w[..n].iter_mut().for_each(|x| *x /= sum);
    } else {
        // All k tie with the (k+1)-th: equal shares.
        w[..n].iter_mut().for_each(|x| *x = 1.0 / n as f64);
    }
}

/// Extends `weights` beyond the mask where the mask meets the mesh at its *inner* openings — the
/// lip rims against the mouth socket, the lid rims against the eye sockets — so the mesh behind
/// an opening follows the rim instead of being torn from it (the mask border of ICT stretched
/// 27× at jaw-open). Every vertex outside the mask reachable from such a rim over the mesh's
/// edges (through vertices outside the mask only) within `depth` metres gets the weights of its
/// nearest rim vertex (by that path) times the smooth falloff `(1 − (d/depth)²)²`, so the socket
/// follows the rim and fades to still at `depth`. The mask's outer outline (where the face meets
/// the head that never moves) is not extended. Vertices in other connected pieces of the mesh
/// (teeth, tongue, eyeballs, lashes) are not reached. `depth ≤ 0` returns the weights unchanged.
///
/// Set-up only (allocates). The result's [`ClusterWeights::mask`] is the mask plus the reached
/// vertices (sorted), so the LBS deforms them too.
pub fn with_skirt(mesh: &Mesh, weights: &ClusterWeights, depth: f32) -> ClusterWeights {
    let nv = mesh.positions.len();
    if depth.is_nan() || depth <= 0.0 || weights.vertex_count != nv {
        return weights.clone();
    }
    let local = local_rows(weights, nv);
    let mut outer = vec![false; weights.mask.len()];
    for l in outer_outline(mesh, &weights.mask, &local) {
        outer[l as usize] = true;
    }
    skirt_from(mesh, weights, depth, &local, |l| !outer[l])
}

/// The eye sockets follow the lid rims (docs/method.md §3, "Eye sockets that follow"): as
/// [`with_skirt`] over `depth` metres, but only from the openings of the mask whose rim holds a
/// vertex tagged `upper_lid` or `lower_lid` (the chains of mask boundary edges through such a
/// vertex; the mouth and the outer outline are left alone). On ICT each eye's socket lining
/// (384 vertices, the lid rims' inner surface running back round the eyeball) takes its nearest
/// lid-rim vertex's weights times `(1 − (d/depth)²)²`; eyeballs, lashes and lid shells are other
/// pieces and are not reached. A mesh whose eye openings have nothing behind them (MediaPipe) is
/// unchanged. `depth ≤ 0` or no tags: unchanged. Set-up only (allocates).
pub fn with_eye_sockets(
    mesh: &Mesh,
    weights: &ClusterWeights,
    vertex_tags: &[Tags],
    depth: f32,
) -> ClusterWeights {
    let nv = mesh.positions.len();
    if depth.is_nan() || depth <= 0.0 || weights.vertex_count != nv || vertex_tags.len() != nv {
        return weights.clone();
    }
    let local = local_rows(weights, nv);
    let lid = Tags::UPPER_LID.union(Tags::LOWER_LID);
    let chain = boundary_chains(mesh, &weights.mask, &local);
    let mut eye = vec![false; weights.mask.len()];
    for (l, &v) in weights.mask.iter().enumerate() {
        if vertex_tags[v as usize].0 & lid.0 != 0 && chain[l] != u32::MAX {
            eye[chain[l] as usize] = true;
        }
    }
    if !eye.iter().any(|&e| e) {
        return weights.clone();
    }
    skirt_from(mesh, weights, depth, &local, |l| {
        chain[l] != u32::MAX && eye[chain[l] as usize]
    })
}

/// Mesh vertex → its row in `weights` (`u32::MAX` outside the mask).
fn local_rows(weights: &ClusterWeights, nv: usize) -> Vec<u32> {
    let mut local = vec![u32::MAX; nv];
    for (i, &v) in weights.mask.iter().enumerate() {
        if let Some(l) = local.get_mut(v as usize) {
            *l = i as u32;
        }
    }
    local
}

/// [`with_skirt`]'s search and rows from the mask vertices (rows `l`) for which `seed(l)`.
fn skirt_from(
    mesh: &Mesh,
    weights: &ClusterWeights,
    depth: f32,
    local: &[u32],
    seed: impl Fn(usize) -> bool,
) -> ClusterWeights {
    let nv = mesh.positions.len();
    let depth = f64::from(depth);
    let inside = |v: u32| local[v as usize] != u32::MAX;
    // The mesh's edges, both ways, in compressed rows.
    let mut pairs: Vec<(u32, u32)> = Vec::with_capacity(mesh.triangles.len() * 6);
    for t in &mesh.triangles {
        for e in 0..3 {
            let (a, b) = (t[e], t[(e + 1) % 3]);
            if a != b && (a as usize) < nv && (b as usize) < nv {
                pairs.push((a, b));
                pairs.push((b, a));
            }
        }
    }
    pairs.sort_unstable();
    pairs.dedup();
    let mut start = vec![0u32; nv + 1];
    for &(a, _) in &pairs {
        start[a as usize + 1] += 1;
    }
    for i in 0..nv {
        start[i + 1] += start[i];
    }
    let pos = |v: u32| mesh.positions[v as usize].as_dvec3();
    // Multi-source Dijkstra from the inner rims into the mesh outside the mask.
    let mut dist = vec![f64::INFINITY; nv];
    let mut src = vec![u32::MAX; nv];
    let mut heap: BinaryHeap<Reverse<(u64, u32)>> = BinaryHeap::new();
    for (l, &s) in weights.mask.iter().enumerate() {
        if !seed(l) {
            continue;
        }
        for &(_, w) in &pairs[start[s as usize] as usize..start[s as usize + 1] as usize] {
            if inside(w) {
                continue;
            }
            let d = pos(s).distance(pos(w));
            if d < dist[w as usize] && d < depth {
                dist[w as usize] = d;
                src[w as usize] = l as u32;
                heap.push(Reverse((d.to_bits(), w)));
            }
        }
    }
    while let Some(Reverse((bits, v))) = heap.pop() {
        let d = f64::from_bits(bits);
        if d > dist[v as usize] {
            continue;
        }
        for &(_, w) in &pairs[start[v as usize] as usize..start[v as usize + 1] as usize] {
            if inside(w) {
                continue;
            }
            let nd = d + pos(v).distance(pos(w));
            if nd < dist[w as usize] && nd < depth {
                dist[w as usize] = nd;
                src[w as usize] = src[v as usize];
                heap.push(Reverse((nd.to_bits(), w)));
            }
        }
    }
    extend_rows(weights, nv, |v| {
        let v = v as u32;
        if inside(v) {
            Some((local[v as usize] as usize, 1.0))
        } else if src[v as usize] != u32::MAX {
            let u = dist[v as usize] / depth;
            let t = 1.0 - u * u;
            Some((src[v as usize] as usize, (t * t) as f32))
        } else {
            None
        }
    })
}

/// The weights of [`with_skirt`] and [`with_lid_followers`]: for each mesh vertex `v` in order,
/// `row_of(v)` names the row of `weights` it takes and a factor on that row's weights (clamped
/// to 0..=1), or `None` to leave `v` out; the mask is the vertices taken.
fn extend_rows(
    weights: &ClusterWeights,
    nv: usize,
    row_of: impl Fn(usize) -> Option<(usize, f32)>,
) -> ClusterWeights {
    let k = weights.k;
    let mut mask = Vec::with_capacity(weights.mask.len());
    let mut indices = Vec::with_capacity(weights.indices.len());
    let mut out = Vec::with_capacity(weights.weights.len());
    for v in 0..nv {
        let Some((row, scale)) = row_of(v) else {
            continue;
        };
        mask.push(v as u32);
        indices.extend_from_slice(&weights.indices[row * k..(row + 1) * k]);
        out.extend(
            weights.weights[row * k..(row + 1) * k]
                .iter()
                .map(|&w| (w * scale).clamp(0.0, 1.0)),
        );
    }
    ClusterWeights {
        vertex_count: nv,
        fp_count: weights.fp_count,
        k,
        mask,
        indices,
        weights: out,
        radii: weights.radii.clone(),
    }
}

/// `weights` with `extra_fp` more feature points (numbered after its own) and the rows `extra`
/// (mesh vertex, `(feature point, weight)` slots; vertices not in `weights`' mask, each once),
/// merged in vertex order; every row gets `max(k, longest extra row)` slots, padded with zero
/// weights. For followers whose motion is not a blend of the markers' ([`super::parts`]).
pub(crate) fn with_extra_rows(
    weights: &ClusterWeights,
    extra_fp: usize,
    extra: &[(u32, Vec<(u32, f32)>)],
) -> ClusterWeights {
    let k = extra
        .iter()
        .map(|(_, r)| r.len())
        .fold(weights.k, usize::max);
    let n = weights.mask.len() + extra.len();
    let (mut mask, mut indices, mut out) = (
        Vec::with_capacity(n),
        Vec::with_capacity(n * k),
        Vec::with_capacity(n * k),
    );
    let mut push = |v: u32, slots: &mut dyn Iterator<Item = (u32, f32)>| {
        mask.push(v);
        let mut taken = 0;
        for (i, w) in slots.take(k) {
            indices.push(i);
            out.push(w.clamp(0.0, 1.0));
            taken += 1;
        }
        for _ in taken..k {
            indices.push(0);
            out.push(0.0);
        }
    };
    let (mut a, mut b) = (0, 0);
    let old = |j: usize| {
        weights.indices[j * weights.k..(j + 1) * weights.k]
            .iter()
            .copied()
            .zip(
                weights.weights[j * weights.k..(j + 1) * weights.k]
                    .iter()
                    .copied(),
            )
    };
    while a < weights.mask.len() || b < extra.len() {
        let take_old = b == extra.len() || (a < weights.mask.len() && weights.mask[a] < extra[b].0);
        if take_old {
            push(weights.mask[a], &mut old(a));
            a += 1;
        } else {
            push(extra[b].0, &mut extra[b].1.iter().copied());
            b += 1;
        }
    }
    let mut radii = weights.radii.clone();
    if !radii.is_empty() {
        radii.resize(weights.fp_count + extra_fp, 0.0);
    }
    ClusterWeights {
        vertex_count: weights.vertex_count,
        fp_count: weights.fp_count + extra_fp,
        k,
        mask,
        indices,
        weights: out,
        radii,
    }
}

/// How close (metres) a loose piece of the mesh must come to an eyelid vertex of the mask to
/// follow it ([`with_lid_followers`]).
pub const LID_TOUCH: f32 = 0.0005;

/// Extends `weights` to the loose geometry that closes the eye: every connected piece of the mesh
/// that has no weighted vertex, is open (has boundary edges — eyeballs are closed and stay
/// still) and comes within [`LID_TOUCH`] of a mask vertex tagged `upper_lid` or `lower_lid`
/// (ICT's eye-occlusion and tear-line shells and its lashes) follows the lids: each of its
/// vertices takes the weights of the nearest lid vertex the piece touches, so the piece moves
/// with the lid margin it sits on. `vertex_tags` are the rig's per-vertex tags (empty: nothing
/// follows). On a mesh without such pieces (MediaPipe, Lee Perry-Smith) the weights are
/// unchanged.
///
/// Set-up only (allocates). The result's [`ClusterWeights::mask`] is the mask plus the
/// followers (sorted), so the LBS moves them too.
pub fn with_lid_followers(
    mesh: &Mesh,
    weights: &ClusterWeights,
    vertex_tags: &[Tags],
) -> ClusterWeights {
    let nv = mesh.positions.len();
    if weights.vertex_count != nv || vertex_tags.len() != nv {
        return weights.clone();
    }
    let mut row = vec![u32::MAX; nv];
    for (i, &v) in weights.mask.iter().enumerate() {
        row[v as usize] = i as u32;
    }
    let lid = Tags::UPPER_LID.union(Tags::LOWER_LID);
    let lids: Vec<u32> = weights
        .mask
        .iter()
        .copied()
        .filter(|&v| vertex_tags[v as usize].0 & lid.0 != 0)
        .collect();
    if lids.is_empty() {
        return weights.clone();
    }
    let pos = |v: u32| mesh.positions[v as usize];
    let mut source = vec![u32::MAX; nv];
    for group in loose_pieces(mesh, weights).iter().filter(|p| p.open) {
        let contact: Vec<u32> = lids
            .iter()
            .copied()
            .filter(|&l| {
                group
                    .vertices
                    .iter()
                    .any(|&v| pos(v).distance(pos(l)) <= LID_TOUCH)
            })
            .collect();
        if contact.is_empty() {
            continue;
        }
        for &v in &group.vertices {
            let nearest = contact
                .iter()
                .copied()
                .min_by(|&a, &b| {
                    pos(v)
                        .distance_squared(pos(a))
                        .total_cmp(&pos(v).distance_squared(pos(b)))
                })
                .unwrap_or(contact[0]);
            source[v as usize] = row[nearest as usize];
        }
    }
    extend_rows(weights, nv, |v| {
        let r = if row[v] != u32::MAX {
            row[v]
        } else {
            source[v]
        };
        (r != u32::MAX).then_some((r as usize, 1.0))
    })
}

/// A connected piece of a mesh with no weighted vertex ([`loose_pieces`]).
#[derive(Debug, Clone, PartialEq)]
pub(crate) struct LoosePiece {
    /// Its vertices, ascending.
    pub vertices: Vec<u32>,
    /// It has boundary edges (ICT's lashes and lid shells; its eyeballs are closed).
    pub open: bool,
}

/// The connected pieces of `mesh` (over the triangles' edges) that have no vertex in `weights`'
/// mask, by their smallest vertex. Set-up only.
pub(crate) fn loose_pieces(mesh: &Mesh, weights: &ClusterWeights) -> Vec<LoosePiece> {
    let nv = mesh.positions.len();
    let mut parent: Vec<u32> = (0..nv as u32).collect();
    fn find(p: &mut [u32], mut x: u32) -> u32 {
        while p[x as usize] != x {
            p[x as usize] = p[p[x as usize] as usize];
            x = p[x as usize];
        }
        x
    }
    let valid = |t: &[u32; 3]| t.iter().all(|&v| (v as usize) < nv);
    for t in mesh.triangles.iter().filter(|t| valid(t)) {
        for e in 0..3 {
            let (a, b) = (find(&mut parent, t[e]), find(&mut parent, t[(e + 1) % 3]));
            if a != b {
                parent[a as usize] = b;
            }
        }
    }
    let piece: Vec<u32> = (0..nv as u32).map(|v| find(&mut parent, v)).collect();
    let mut weighted = vec![false; nv];
    for &v in weights.mask().iter().filter(|&&v| (v as usize) < nv) {
        weighted[piece[v as usize] as usize] = true;
    }
    let mut open = vec![false; nv];
    let all = |v: u32| (v as usize) < nv;
    for [a, _] in boundary_edges(mesh, all) {
        open[piece[a as usize] as usize] = true;
    }
    let mut members: Vec<(u32, u32)> = (0..nv as u32)
        .filter(|&v| !weighted[piece[v as usize] as usize])
        .map(|v| (piece[v as usize], v))
        .collect();
    members.sort_unstable();
    let mut out: Vec<LoosePiece> = members
        .chunk_by(|a, b| a.0 == b.0)
        .map(|g| LoosePiece {
            vertices: g.iter().map(|&(_, v)| v).collect(),
            open: open[g[0].0 as usize],
        })
        .collect();
    out.sort_unstable_by_key(|p| p.vertices[0]);
    out
}

/// Where the mask's outer outline meets mesh that never moves, in local (mask) numbering: the
/// vertices of the largest connected chain of mask boundary edges (edges of exactly one triangle
/// whose three vertices are all in the mask) that have an edge to a vertex outside the mask. The
/// mouth and eye openings are boundary chains too, but shorter than the face's edge on every
/// shipped rig; an outline that is the mesh's own edge (MediaPipe's face ends there) touches
/// nothing still and is left out. Empty when there is no such outline.
fn outer_outline(mesh: &Mesh, mask: &[u32], local: &[u32]) -> Vec<u32> {
    let inside = |v: u32| local.get(v as usize).is_some_and(|&l| l != u32::MAX);
    let chain = boundary_chains(mesh, mask, local);
    let mut size = vec![0u32; mask.len()];
    for &c in chain.iter().filter(|&&c| c != u32::MAX) {
        size[c as usize] += 1;
    }
    let Some(root) = (0..mask.len() as u32)
        .filter(|&r| size[r as usize] > 0)
        .max_by_key(|&r| (size[r as usize], u32::MAX - r))
    else {
        return Vec::new();
    };
    // Mask vertices with an edge to a vertex outside the mask.
    let mut touches = vec![false; mask.len()];
    for t in &mesh.triangles {
        for e in 0..3 {
            let (a, b) = (t[e], t[(e + 1) % 3]);
            match (inside(a), inside(b)) {
                (true, false) => touches[local[a as usize] as usize] = true,
                (false, true) => touches[local[b as usize] as usize] = true,
                _ => {}
            }
        }
    }
    (0..mask.len() as u32)
        .filter(|&v| chain[v as usize] == root && touches[v as usize])
        .collect()
}

/// Per mask row: the chain of mask boundary edges (edges of exactly one triangle whose three
/// vertices are in the mask) it lies on, named by one of its rows (`u32::MAX`: not on the
/// boundary). The mouth, the eyes and the outer outline are each one chain on the shipped rigs.
fn boundary_chains(mesh: &Mesh, mask: &[u32], local: &[u32]) -> Vec<u32> {
    let inside = |v: u32| local.get(v as usize).is_some_and(|&l| l != u32::MAX);
    let boundary: Vec<(u32, u32)> = boundary_edges(mesh, inside)
        .into_iter()
        .map(|[a, b]| (local[a as usize], local[b as usize]))
        .collect();
    let mut parent: Vec<u32> = (0..mask.len() as u32).collect();
    fn find(p: &mut [u32], mut x: u32) -> u32 {
        while p[x as usize] != x {
            p[x as usize] = p[p[x as usize] as usize];
            x = p[x as usize];
        }
        x
    }
    for &(a, b) in &boundary {
        let (ra, rb) = (find(&mut parent, a), find(&mut parent, b));
        if ra != rb {
            parent[ra as usize] = rb;
        }
    }
    let mut out = vec![u32::MAX; mask.len()];
    for &(a, b) in &boundary {
        for x in [a, b] {
            out[x as usize] = find(&mut parent, x);
        }
    }
    out
}

/// The boundary edges of the triangles whose three vertices are `inside`: the edges exactly one of
/// them uses (mesh vertex ids, ends ascending, sorted).
pub(crate) fn boundary_edges(mesh: &Mesh, inside: impl Fn(u32) -> bool) -> Vec<[u32; 2]> {
    let mut edges: Vec<[u32; 2]> = mesh
        .triangles
        .iter()
        .filter(|t| t.iter().all(|&v| inside(v)))
        .flat_map(|t| [[t[0], t[1]], [t[1], t[2]], [t[2], t[0]]])
        .filter(|e| e[0] != e[1])
        .map(|[a, b]| [a.min(b), a.max(b)])
        .collect();
    edges.sort_unstable();
    let mut out = Vec::new();
    let mut i = 0;
    while i < edges.len() {
        let mut j = i + 1;
        while j < edges.len() && edges[j] == edges[i] {
            j += 1;
        }
        if j - i == 1 {
            out.push(edges[i]);
        }
        i = j;
    }
    out
}

/// Feature-point neighbours of the first-order correction ([`ClusterOptions::first_order`]).
const FIRST_ORDER_NEIGHBOURS: usize = 3;
/// The largest [`ClusterOptions::first_order`] accepted.
pub const FIRST_ORDER_MAX: f32 = 2.0;
/// Its ridge, relative to the mean eigenvalue of the neighbours' second moment (docs/method.md §3).
const FIRST_ORDER_RIDGE: f64 = 0.3;

/// The first-order correction of the weights ([`ClusterOptions::first_order`], docs/method.md
/// §3). Per feature point `i`, the local linear map of the displacement field is estimated from
/// its [`FIRST_ORDER_NEIGHBOURS`] nearest neighbours `j` (geodesic over the mask, never through a
/// vertex or to a feature point whose tags it conflicts with, so it does not span the mouth or an
/// eye): `G_i = Σ_j (d_j − d_i) c_ijᵀ` with `c_ij = ω_ij (M_i + λ_i I)⁻¹ (p_j − p_i)`, `M_i =
/// Σ_j ω_ij (p_j − p_i)(p_j − p_i)ᵀ`, `ω_ij = 1/g_ij²` (`g`: the geodesic distance), `λ_i` =
/// [`FIRST_ORDER_RIDGE`] × `trace(M_i)/3` (a ridge towards `G = 0`, relative to `M_i`'s mean
/// eigenvalue: the normal direction, which the neighbours do not span, gets none). First-order LBS `v = v₀ + Σ_i w_i (d_i + α G_i (v₀ − p_i))`
/// is then linear in the displacements: `v = v₀ + Σ_j W_j d_j` with one scalar per feature point,
/// `W_j = w_j + α Σ_i w_i (c_ij · (v₀ − p_i) − δ_ij Σ_l c_il · (v₀ − p_i))`, so it is applied
/// here, once, to the weights: each vertex's `W` is clamped at 0, its `k` largest kept (ties by
/// the lower feature point) less the `(k+1)`-th largest — so a row changes continuously where its
/// set of `k` changes, as the smoothing's does: a plain cut jumped by the dropped weight between
/// neighbours 1 mm apart (0.05–0.09 of the Chin, a lower-lip or a nostril point on ICT's upper-lip
/// rim, 2–3 mm at jaw-open) and folded the rim in 3 of the score's 40 random combinations — and
/// scaled back to the vertex's weight sum before the correction; a neighbour whose
/// tags conflict with the vertex's is left out of its correction (a partition of unity
/// stays one, a vertex beyond every support stays still). The LBS, `mesh16`'s offsets, the
/// followers and the points-mode skin see ordinary weights.
struct FirstOrder<'a> {
    graph: &'a MaskGraph,
    mask: &'a [u32],
    mask_pos: &'a [Vec3],
    fp_pos: &'a [DVec3],
    /// Each feature point's mask position (`u32::MAX` outside the mask: no correction).
    fp_local: &'a [u32],
    k: usize,
    alpha: f64,
}

impl FirstOrder<'_> {
    /// Per feature point: `(j, c_ij)` over its neighbours (see the type's docs). `blocked(f, v)`:
    /// feature point `f`'s path may not enter mesh vertex `v`; `excluded(f, o)`: `o` is never a
    /// neighbour of `f`.
    fn neighbours(
        &self,
        blocked: impl Fn(usize, usize) -> bool,
        excluded: impl Fn(usize, usize) -> bool,
    ) -> Vec<Vec<(u32, DVec3)>> {
        let nfp = self.fp_pos.len();
        let nm = self.mask.len();
        let mut fp_at: Vec<u32> = vec![u32::MAX; nm];
        for (f, &l) in self.fp_local.iter().enumerate() {
            if l != u32::MAX {
                fp_at[l as usize] = f as u32;
            }
        }
        let mut dist = vec![f64::INFINITY; nm];
        let mut dirty: Vec<u32> = Vec::new();
        let mut heap: BinaryHeap<Reverse<(u64, u32)>> = BinaryHeap::new();
        let mut out = Vec::with_capacity(nfp);
        for i in 0..nfp {
            let src = self.fp_local[i];
            let mut found: Vec<(u32, f64)> = Vec::new();
            if src != u32::MAX {
                for &x in &dirty {
                    dist[x as usize] = f64::INFINITY;
                }
                dirty.clear();
                // Until the nearest allowed neighbours are settled.
                self.graph.dijkstra(
                    src,
                    None,
                    &mut dist,
                    &mut dirty,
                    &mut heap,
                    |x| blocked(i, self.mask[x as usize] as usize),
                    |u, d| {
                        let f = fp_at[u as usize];
                        if f != u32::MAX && f as usize != i && !excluded(i, f as usize) {
                            found.push((f, d));
                        }
                        found.len() == FIRST_ORDER_NEIGHBOURS
                    },
                );
            }
            let pi = self.fp_pos[i];
            let mut m = DMat3::ZERO;
            let mut spread = 0.0;
            let mut rows: Vec<(u32, f64, DVec3)> = Vec::with_capacity(found.len());
            for &(j, g) in &found {
                let dp = self.fp_pos[j as usize] - pi;
                let omega = 1.0 / (g * g).max(f64::MIN_POSITIVE);
                m += DMat3::from_cols(dp * dp.x, dp * dp.y, dp * dp.z) * omega;
                spread += omega * dp.length_squared();
                rows.push((j, omega, dp));
            }
            let lambda = FIRST_ORDER_RIDGE * spread / 3.0;
            let m = m + DMat3::IDENTITY * lambda;
            let row = if rows.is_empty() || m.determinant().abs() <= f64::MIN_POSITIVE {
                Vec::new()
            } else {
                let inv = m.inverse();
                rows.iter()
                    .map(|&(j, omega, dp)| (j, inv * dp * omega))
                    .filter(|(_, c)| c.is_finite())
                    .collect()
            };
            out.push(row);
        }
        out
    }

    /// The corrected weights (see the type's docs), `k` per mask vertex.
    fn run(
        &self,
        nb: &[Vec<(u32, DVec3)>],
        indices: &[u32],
        weights: &[f32],
        conflicts: impl Fn(usize, usize) -> bool,
    ) -> (Vec<u32>, Vec<f32>) {
        let k = self.k;
        let nm = self.mask.len();
        let mut out_i = vec![0u32; nm * k];
        let mut out_w = vec![0f32; nm * k];
        let mut acc: Vec<(u32, f64)> = Vec::new();
        for l in 0..nm {
            let v0 = self.mask_pos[l].as_dvec3();
            let (ids, ws) = (&indices[l * k..(l + 1) * k], &weights[l * k..(l + 1) * k]);
            acc.clear();
            let add = |acc: &mut Vec<(u32, f64)>, f: u32, x: f64| match acc
                .iter_mut()
                .find(|(g, _)| *g == f)
            {
                Some((_, y)) => *y += x,
                None => acc.push((f, x)),
            };
            let mut total = 0.0;
            for (&i, &w) in ids.iter().zip(ws) {
                if w <= 0.0 {
                    continue;
                }
                let w = f64::from(w);
                total += w;
                add(&mut acc, i, w);
                let e = v0 - self.fp_pos[i as usize];
                for &(j, c) in &nb[i as usize] {
                    // A neighbour whose tags the vertex forbids (the other lip or lid) does
                    // not move it: the term `(d_j − d_i)` is left out.
                    if conflicts(j as usize, self.mask[l] as usize) {
                        continue;
                    }
                    let s = self.alpha * w * c.dot(e);
                    add(&mut acc, j, s);
                    add(&mut acc, i, -s);
                }
            }
            acc.retain(|&(_, x)| x > 0.0);
            let kept = keep_k_largest(&mut acc, k);
            if kept <= 0.0 {
                continue;
            }
            let scale = total / kept;
            for (slot, &(f, x)) in acc.iter().enumerate() {
                out_i[l * k + slot] = f;
                out_w[l * k + slot] = ((x * scale) as f32).clamp(0.0, 1.0);
            }
        }
        (out_i, out_w)
    }
}

/// The mask's edge graph in compressed sparse rows (local vertex numbering), with the
/// unfolded diagonals of its edges ([`unfolded_diagonals`]): an entry whose `via` is not
/// `[NO_VIA; 2]` is the straight path over the two triangles of edge `via` to the vertex
/// opposite it. Each vertex's mesh edges come first, its diagonals from `diagonals[v]` on.
struct MaskGraph {
    start: Vec<u32>,
    diagonals: Vec<u32>,
    to: Vec<u32>,
    len: Vec<f64>,
    via: Vec<[u32; 2]>,
}

/// The `via` of a mesh edge's entry in [`MaskGraph`].
const NO_VIA: u32 = u32::MAX;

impl MaskGraph {
    fn new(mesh: &Mesh, local: &[u32], pos: &[Vec3]) -> Result<MaskGraph, ClusterError> {
        let nv = mesh.positions.len();
        // (from, to, length, via)
        let mut edges: Vec<(u32, u32, f64, [u32; 2])> = Vec::new();
        for (t, tri) in mesh.triangles.iter().enumerate() {
            if tri.iter().any(|&v| v as usize >= nv) {
                return Err(ClusterError::TriangleOutOfRange { triangle: t });
            }
            for e in 0..3 {
                let (a, b) = (local[tri[e] as usize], local[tri[(e + 1) % 3] as usize]);
                if a != u32::MAX && b != u32::MAX && a != b {
                    let l = pos[a as usize]
                        .as_dvec3()
                        .distance(pos[b as usize].as_dvec3());
                    edges.push((a, b, l, [NO_VIA; 2]));
                    edges.push((b, a, l, [NO_VIA; 2]));
                }
            }
        }
        for (c, d, l, via) in unfolded_diagonals(mesh, local, pos) {
            edges.push((c, d, l, via));
            edges.push((d, c, l, via));
        }
        // Per (from, to) the shortest entry; a mesh edge before a diagonal of the same length.
        edges.sort_unstable_by(|x, y| {
            (x.0, x.1)
                .cmp(&(y.0, y.1))
                .then(x.2.total_cmp(&y.2))
                .then((x.3[0] != NO_VIA).cmp(&(y.3[0] != NO_VIA)))
        });
        edges.dedup_by(|next, kept| (next.0, next.1) == (kept.0, kept.1));
        // Per vertex its mesh edges first (in the order of their far ends), then its diagonals.
        edges.sort_by_key(|e| (e.0, e.3[0] != NO_VIA));
        let n = pos.len();
        let mut start = vec![0u32; n + 1];
        let mut diagonals = vec![0u32; n];
        for e in &edges {
            start[e.0 as usize + 1] += 1;
            if e.3[0] == NO_VIA {
                diagonals[e.0 as usize] += 1;
            }
        }
        for i in 0..n {
            diagonals[i] += start[i];
            start[i + 1] += start[i];
        }
        Ok(MaskGraph {
            start,
            diagonals,
            to: edges.iter().map(|e| e.1).collect(),
            len: edges.iter().map(|e| e.2).collect(),
            via: edges.iter().map(|e| e.3).collect(),
        })
    }

    /// Single-source shortest paths; `blocked` vertices are never entered, and with a `limit`
    /// no path is followed to `d / limit ≥ 1` (so every vertex below the limit gets exactly the
    /// distance of the unbounded search: its shortest path only passes nearer vertices). `dist`
    /// must be all infinite on entry (the caller resets the previous search's `reached`); every
    /// vertex given a finite distance is appended to `reached`. `settled(v, d)` sees each vertex
    /// when its distance is final, nearest first; returning true ends the search there.
    #[allow(clippy::too_many_arguments)]
    fn dijkstra(
        &self,
        source: u32,
        limit: Option<f64>,
        dist: &mut [f64],
        reached: &mut Vec<u32>,
        heap: &mut BinaryHeap<Reverse<(u64, u32)>>,
        blocked: impl Fn(u32) -> bool,
        mut settled: impl FnMut(u32, f64) -> bool,
    ) {
        heap.clear();
        dist[source as usize] = 0.0;
        reached.push(source);
        // Non-negative f64 order like their bit patterns.
        heap.push(Reverse((0f64.to_bits(), source)));
        while let Some(Reverse((bits, v))) = heap.pop() {
            let d = f64::from_bits(bits);
            if d > dist[v as usize] {
                continue;
            }
            if settled(v, d) {
                break;
            }
            let (s, e) = (
                self.start[v as usize] as usize,
                self.start[v as usize + 1] as usize,
            );
            for ((&u, &l), via) in self.to[s..e]
                .iter()
                .zip(&self.len[s..e])
                .zip(&self.via[s..e])
            {
                let nd = d + l;
                if limit.is_some_and(|r| nd / r >= 1.0) {
                    continue;
                }
                // A diagonal passes between the ends of the edge it crosses: never across an
                // edge with an end the search may not enter (a one-vertex-wide border holds).
                let crosses_blocked = via[0] != NO_VIA && (blocked(via[0]) || blocked(via[1]));
                if nd < dist[u as usize] && !blocked(u) && !crosses_blocked {
                    if dist[u as usize] == f64::INFINITY {
                        reached.push(u);
                    }
                    dist[u as usize] = nd;
                    heap.push(Reverse((nd.to_bits(), u)));
                }
            }
        }
    }
}

/// The unfolded diagonals of the mask's edges (local numbering): for every edge `(a, b)` of two
/// mask triangles `(a, b, c)` and `(b, a, d)`, the two triangles laid flat side by side, and,
/// where the straight line from `c` to `d` crosses the edge between its ends, that line — the
/// geodesic over the two triangles, which the edge path `c → a → d` or `c → b → d` overestimates.
/// Returned as `(c, d, length, [a, b])`.
fn unfolded_diagonals(mesh: &Mesh, local: &[u32], pos: &[Vec3]) -> Vec<(u32, u32, f64, [u32; 2])> {
    let mut opposite: Vec<([u32; 2], u32)> = Vec::new();
    for tri in &mesh.triangles {
        let l = tri.map(|v| local.get(v as usize).copied().unwrap_or(u32::MAX));
        if l.contains(&u32::MAX) || l[0] == l[1] || l[1] == l[2] || l[0] == l[2] {
            continue;
        }
        for e in 0..3 {
            let (a, b) = (l[e], l[(e + 1) % 3]);
            opposite.push(([a.min(b), a.max(b)], l[(e + 2) % 3]));
        }
    }
    opposite.sort_unstable();
    let mut out = Vec::new();
    let p = |v: u32| pos[v as usize].as_dvec3();
    for group in opposite.chunk_by(|x, y| x.0 == y.0) {
        let [a, b] = group[0].0;
        let ab = p(b) - p(a);
        let len = ab.length();
        if len == 0.0 {
            continue;
        }
        let axis = ab / len;
        // Each opposite vertex in the edge's frame: along it, and its distance off it.
        let flat = |c: u32| {
            let ac = p(c) - p(a);
            let x = ac.dot(axis);
            (x, (ac - x * axis).length())
        };
        for (i, &(_, c)) in group.iter().enumerate() {
            for &(_, d) in &group[i + 1..] {
                if c == d {
                    continue;
                }
                let ((cx, cy), (dx, dy)) = (flat(c), flat(d));
                if cy <= 0.0 || dy <= 0.0 {
                    continue;
                }
                let x = cx + (dx - cx) * cy / (cy + dy);
                if x > 0.0 && x < len {
                    let l = ((dx - cx).powi(2) + (cy + dy).powi(2)).sqrt();
                    out.push((c, d, l, [a, b]));
                }
            }
        }
    }
    out
}

/// A uniform grid over the mask positions (compressed rows of vertex ids per cell), for the
/// Euclidean ball queries of the compact falloff.
struct Grid {
    origin: DVec3,
    cell: f64,
    dims: [usize; 3],
    start: Vec<u32>,
    ids: Vec<u32>,
}

impl Grid {
    fn new(pos: &[Vec3]) -> Grid {
        let (mut lo, mut hi) = (DVec3::splat(f64::INFINITY), DVec3::splat(f64::NEG_INFINITY));
        for p in pos {
            lo = lo.min(p.as_dvec3());
            hi = hi.max(p.as_dvec3());
        }
        if pos.is_empty() {
            (lo, hi) = (DVec3::ZERO, DVec3::ZERO);
        }
        // About one cell per vertex along the longest side's cube root: a few vertices per
        // occupied cell on a surface, at most 1024 cells per axis.
        let extent = (hi - lo).max_element();
        let per_axis = (pos.len() as f64).cbrt().clamp(1.0, 1024.0);
        let cell = (extent / per_axis).max(f64::MIN_POSITIVE);
        let dims = [0, 1, 2].map(|a| (((hi[a] - lo[a]) / cell) as usize + 1).min(1024));
        let grid = |p: DVec3| -> usize {
            let c = [0, 1, 2].map(|a| (((p[a] - lo[a]) / cell) as usize).min(dims[a] - 1));
            (c[2] * dims[1] + c[1]) * dims[0] + c[0]
        };
        let cells = dims[0] * dims[1] * dims[2];
        let mut start = vec![0u32; cells + 1];
        let of: Vec<usize> = pos.iter().map(|p| grid(p.as_dvec3())).collect();
        for &c in &of {
            start[c + 1] += 1;
        }
        for c in 0..cells {
            start[c + 1] += start[c];
        }
        let mut fill = start.clone();
        let mut ids = vec![0u32; pos.len()];
        for (i, &c) in of.iter().enumerate() {
            ids[fill[c] as usize] = i as u32;
            fill[c] += 1;
        }
        Grid {
            origin: lo,
            cell,
            dims,
            start,
            ids,
        }
    }

    /// Calls `f` for every vertex that may lie within `r` of `c` (a superset: the cells the
    /// ball's box touches, widened by one cell against rounding).
    fn ball(&self, c: DVec3, r: f64, mut f: impl FnMut(u32)) {
        let range = |a: usize| {
            let at = |x: f64| ((x - self.origin[a]) / self.cell).floor();
            let lo = (at(c[a] - r) - 1.0).max(0.0) as usize;
            let hi = (at(c[a] + r) + 1.0).max(0.0) as usize;
            lo..=hi.min(self.dims[a] - 1)
        };
        for z in range(2) {
            for y in range(1) {
                let row = (z * self.dims[1] + y) * self.dims[0];
                let xs = range(0);
                if xs.is_empty() {
                    continue;
                }
                let (s, e) = (
                    self.start[row + xs.start()] as usize,
                    self.start[row + xs.end() + 1] as usize,
                );
                self.ids[s..e].iter().for_each(|&i| f(i));
            }
        }
    }
}

#[cfg(test)]
mod tests {
    use super::*;
    use crate::rig::Rig;

    /// The clustering input of a rig (the whole mask and its tags).
    fn ict_input<'a>(rig: &'a Rig, fpv: &'a [u32]) -> ClusterInput<'a> {
        ClusterInput {
            mesh: &rig.mesh,
            fp_vertices: fpv,
            mask: &rig.mask,
            vertex_tags: &rig.vertex_tags,
            fp_tags: &rig.fp_tags,
            stable: &[],
        }
    }

    /// The regions clustering gives the upper lip no share of the chin (on ICT's default, the
    /// upper lip's inner rim held up to 0.13 of it), while every row keeps the weight sum it has
    /// with the chin free (its envelope), and the other metrics are as they were.
    #[test]
    fn the_chin_gives_the_upper_lip_no_share_and_keeps_its_envelope() {
        let rig = Rig::load(&crate::bridge::config::shipped_rig("ict")).unwrap();
        let fpv = rig.fp_vertices();
        let input = ict_input(&rig, &fpv);
        let chin = rig.fp_index("Chin").unwrap() as u32;
        let opts = ClusterOptions::default();
        let w = cluster(input, opts).unwrap();
        let free = cluster_with(input, opts, Search::Bounded, Jaw::Free).unwrap();
        let share = |w: &ClusterWeights, v: u32| {
            let (i, x) = w.of_vertex(v).unwrap();
            i.iter()
                .zip(x)
                .filter(|p| *p.0 == chin)
                .map(|p| *p.1)
                .sum::<f32>()
        };
        let (mut upper, mut most_before) = (0, 0f32);
        for &v in &rig.mask {
            let sum = |w: &ClusterWeights| w.of_vertex(v).unwrap().1.iter().sum::<f32>();
            assert!((sum(&w) - sum(&free)).abs() < 1e-5, "{v}");
            if rig.vertex_tags[v as usize].contains(Tags::UPPER_LIP) {
                upper += 1;
                assert_eq!(share(&w, v), 0.0, "{v}");
                most_before = most_before.max(share(&free, v));
            }
        }
        assert!(upper > 300 && most_before > 0.1, "{upper} {most_before}");
        let geodesic = ClusterOptions {
            variant: ClusterVariant::Geodesic,
            ..opts
        };
        assert_eq!(
            cluster(input, geodesic).unwrap(),
            cluster_with(input, geodesic, Search::Bounded, Jaw::Free).unwrap()
        );
    }

    /// The bounded searches (grid ball queries, Dijkstra stopped at the support radius) must give
    /// bit-identical weights to visiting every mask vertex from every feature point.
    #[test]
    fn bounded_search_is_exact() {
        let rig = Rig::load(&crate::bridge::config::shipped_rig("ict")).unwrap();
        let fpv = rig.fp_vertices();
        let input = ict_input(&rig, &fpv);
        for variant in ClusterVariant::ALL {
            for falloff in [
                Falloff::Compact { radius_scale: 1.0 },
                Falloff::Compact { radius_scale: 2.0 },
                Falloff::Compact { radius_scale: 5.0 },
                Falloff::Normalised { radius_scale: 1.5 },
                Falloff::NormalisedMean { radius_scale: 1.5 },
                Falloff::Partition,
            ] {
                for k in [1, 4] {
                    let opts = ClusterOptions {
                        variant,
                        k,
                        falloff,
                        smoothing: 0.0,
                        first_order: 0.0,
                        stable_share: 1.0,
                        ..ClusterOptions::default()
                    };
                    let a = cluster_with(input, opts, Search::Bounded, Jaw::Free).unwrap();
                    let b = cluster_with(input, opts, Search::Unbounded, Jaw::Free).unwrap();
                    assert!(a == b, "{opts:?}");
                    assert!(a.weights().iter().filter(|&&w| w > 0.0).count() > 1000);
                }
            }
        }
        // A lone feature point has no spacing: its search is unbounded either way.
        let one = ClusterInput {
            fp_vertices: &fpv[..1],
            fp_tags: &rig.fp_tags[..1],
            stable: &[],
            ..input
        };
        for variant in ClusterVariant::ALL {
            let opts = ClusterOptions {
                variant,
                k: 1,
                falloff: Falloff::Compact { radius_scale: 2.0 },
                smoothing: 0.0,
                first_order: 0.0,
                stable_share: 1.0,
                ..ClusterOptions::default()
            };
            let a = cluster_with(one, opts, Search::Bounded, Jaw::Free).unwrap();
            assert_eq!(
                a,
                cluster_with(one, opts, Search::Unbounded, Jaw::Free).unwrap()
            );
            assert!(a.weights().iter().filter(|&&w| w > 0.0).count() > 1000);
        }
    }

    /// The per-vertex reading of the reference is a partition of unity: every mask vertex's
    /// weights sum to 1 and a feature point's own vertex follows it alone.
    #[test]
    fn relative_falloff_moves_every_mask_vertex() {
        let rig = Rig::load(&crate::bridge::config::shipped_rig("ict")).unwrap();
        let fpv = rig.fp_vertices();
        let input = ict_input(&rig, &fpv);
        let opts = ClusterOptions {
            variant: ClusterVariant::Geodesic,
            falloff: Falloff::Relative { radius_scale: 1.5 },
            smoothing: 0.0,
            first_order: 0.0,
            stable_share: 1.0,
            ..ClusterOptions::default()
        };
        let w = cluster(input, opts).unwrap();
        let k = w.k();
        for (i, row) in w.weights().chunks(k).enumerate() {
            let sum: f32 = row.iter().sum();
            assert!((sum - 1.0).abs() < 1e-5, "vertex {}: {row:?}", w.mask()[i]);
        }
        for (fp, &v) in fpv.iter().enumerate() {
            let (idx, wt) = w.of_vertex(v).unwrap();
            assert_eq!((idx[0], wt[0]), (fp as u32, 1.0), "feature point {fp}");
        }
    }

    /// The default smoothing keeps each vertex's weight sum (a partition of unity stays one),
    /// never gives a vertex the weight of a feature point its tags forbid, and flattens the
    /// steepest weight change across a mask edge.
    #[test]
    fn smoothing_keeps_sums_and_regions_and_flattens_the_weights() {
        let rig = Rig::load(&crate::bridge::config::shipped_rig("ict")).unwrap();
        let fpv = rig.fp_vertices();
        let input = ClusterInput {
            mesh: &rig.mesh,
            fp_vertices: &fpv,
            mask: &rig.mask,
            vertex_tags: &rig.vertex_tags,
            fp_tags: &rig.fp_tags,
            stable: &[],
        };
        let smooth = cluster(
            input,
            ClusterOptions {
                first_order: 0.0,
                stable_share: 1.0,
                ..ClusterOptions::default()
            },
        )
        .unwrap();
        let raw = cluster(
            input,
            ClusterOptions {
                smoothing: 0.0,
                first_order: 0.0,
                stable_share: 1.0,
                ..ClusterOptions::default()
            },
        )
        .unwrap();
        assert_ne!(smooth, raw);
        let k = raw.k();
        let dense = |w: &ClusterWeights, v: u32| {
            let mut d = vec![0f32; w.fp_count()];
            let (i, x) = w.of_vertex(v).unwrap();
            for (&i, &x) in i.iter().zip(x) {
                d[i as usize] += x;
            }
            d
        };
        for (j, &v) in raw.mask().iter().enumerate() {
            let s0: f32 = raw.weights()[j * k..(j + 1) * k].iter().sum();
            let s1: f32 = smooth.weights()[j * k..(j + 1) * k].iter().sum();
            assert!((s0 - s1).abs() < 1e-5, "vertex {v}: {s0} vs {s1}");
            for (f, &x) in dense(&smooth, v).iter().enumerate() {
                if rig.fp_tags[f].conflicts(rig.vertex_tags[v as usize]) {
                    assert_eq!(x, 0.0, "vertex {v} has forbidden feature point {f}");
                }
            }
        }
        // The mask edges along which some weight changes by more than `per_m` per metre.
        let steep = |w: &ClusterWeights, per_m: f32| {
            let mut n = 0usize;
            for t in &rig.mesh.triangles {
                for e in 0..3 {
                    let (a, b) = (t[e], t[(e + 1) % 3]);
                    if !(rig.in_mask[a as usize] && rig.in_mask[b as usize]) {
                        continue;
                    }
                    let len =
                        rig.mesh.positions[a as usize].distance(rig.mesh.positions[b as usize]);
                    if len < 1e-4 {
                        continue;
                    }
                    let (da, db) = (dense(w, a), dense(w, b));
                    if da.iter().zip(&db).any(|(x, y)| (x - y).abs() / len > per_m) {
                        n += 1;
                    }
                }
            }
            n
        };
        // ICT: 354 (smoothed) vs 1466 (raw) at 1 per cm; 5516 vs 8520 at 1 per 2 cm.
        let (s, r) = (steep(&smooth, 100.0), steep(&raw, 100.0));
        assert!(
            s * 3 < r,
            "edges steeper than 1 per cm: smoothed {s}, raw {r}"
        );
        let (s, r) = (steep(&smooth, 50.0), steep(&raw, 50.0));
        assert!(
            s * 3 < r * 2,
            "edges steeper than 1 per 2 cm: smoothed {s}, raw {r}"
        );
    }

    /// The first-order correction (the default) keeps each vertex's weight sum, never gives a
    /// vertex the weight of a feature point its tags forbid, and follows a linear motion of the
    /// feature points between them better than the translation-only weights (ICT).
    #[test]
    fn first_order_keeps_sums_and_regions_and_follows_a_linear_motion() {
        let rig = Rig::load(&crate::bridge::config::shipped_rig("ict")).unwrap();
        let fpv = rig.fp_vertices();
        let input = ict_input(&rig, &fpv);
        let first = cluster(input, ClusterOptions::default()).unwrap();
        let plain = cluster(
            input,
            ClusterOptions {
                first_order: 0.0,
                stable_share: 1.0,
                ..ClusterOptions::default()
            },
        )
        .unwrap();
        assert_ne!(first, plain);
        let k = first.k();
        for (j, &v) in plain.mask().iter().enumerate() {
            let s0: f32 = plain.weights()[j * k..(j + 1) * k].iter().sum();
            let s1: f32 = first.weights()[j * k..(j + 1) * k].iter().sum();
            assert!((s0 - s1).abs() < 1e-5, "vertex {v}: {s0} vs {s1}");
            let (idx, w) = first.of_vertex(v).unwrap();
            for (&f, &x) in idx.iter().zip(w) {
                assert!((0.0..=1.0).contains(&x));
                if x > 0.0 {
                    assert!(
                        !rig.fp_tags[f as usize].conflicts(rig.vertex_tags[v as usize]),
                        "vertex {v} has forbidden feature point {f}"
                    );
                }
            }
        }
        // A linear motion of the feature points (a 10 % vertical stretch about the nose and a
        // 5° turn about the left-right axis), and the error of each blend against the same
        // motion of the vertices, where the weights sum to 1.
        let c = rig.mesh.positions[fpv[6] as usize];
        let a = glam::Mat3::from_rotation_x(5f32.to_radians())
            * glam::Mat3::from_diagonal(Vec3::new(1.0, 1.1, 1.0))
            - glam::Mat3::IDENTITY;
        let d: Vec<Vec3> = fpv
            .iter()
            .map(|&v| a * (rig.mesh.positions[v as usize] - c))
            .collect();
        let error = |w: &ClusterWeights| {
            let (mut sum, mut n) = (0f64, 0usize);
            for (j, &v) in w.mask().iter().enumerate() {
                let (idx, x) = (
                    &w.indices()[j * k..(j + 1) * k],
                    &w.weights()[j * k..(j + 1) * k],
                );
                if x.iter().sum::<f32>() < 0.999 {
                    continue;
                }
                let p = rig.mesh.positions[v as usize];
                let moved: Vec3 = idx.iter().zip(x).map(|(&i, &x)| d[i as usize] * x).sum();
                sum += f64::from((moved - a * (p - c)).length());
                n += 1;
            }
            sum / n as f64
        };
        // Measured: 0.562 mm vs 0.614 mm (α = 0.5, clamped at 0 and cut to k = 4).
        let (e1, e0) = (error(&first), error(&plain));
        assert!(
            e1 < 0.95 * e0,
            "first order {e1} m, translation only {e0} m"
        );
    }

    /// The stable points' weights are the same weights times `stable_share`, every other weight
    /// is unchanged (no renormalisation), and a share out of `0..=1` is refused.
    #[test]
    fn stable_points_pass_their_share_of_the_motion() {
        let rig = Rig::load(&crate::bridge::config::shipped_rig("ict")).unwrap();
        let fpv = rig.fp_vertices();
        let input = ClusterInput {
            stable: &rig.stable,
            ..ict_input(&rig, &fpv)
        };
        let full = cluster(
            input,
            ClusterOptions {
                stable_share: 1.0,
                ..ClusterOptions::default()
            },
        )
        .unwrap();
        let beta = 0.75;
        let with = |stable_share| ClusterOptions {
            stable_share,
            ..ClusterOptions::default()
        };
        let shared = cluster(input, with(beta)).unwrap();
        assert_eq!(full.indices(), shared.indices());
        let mut scaled = 0;
        for ((&i, &a), &b) in full
            .indices()
            .iter()
            .zip(full.weights())
            .zip(shared.weights())
        {
            if rig.stable.contains(&(i as usize)) {
                assert!((b - a * beta).abs() < 1e-6, "{i}: {a} → {b}");
                scaled += usize::from(a > 0.0);
            } else {
                assert_eq!(a, b);
            }
        }
        assert!(scaled > 1000, "{scaled} stable slots");
        // Without stable points nothing changes.
        assert_eq!(
            cluster(ict_input(&rig, &fpv), with(beta))
                .unwrap()
                .weights(),
            full.weights()
        );
        for bad in [-0.1, 1.5, f32::NAN] {
            let opts = ClusterOptions {
                stable_share: bad,
                ..ClusterOptions::default()
            };
            assert_eq!(cluster(input, opts), Err(ClusterError::BadRadiusScale));
        }
    }

    /// The reference's falloff gives every feature point one radius, 1.5× the mean of their
    /// nearest-neighbour spacings, and each vertex within it of its nearest feature point moves
    /// fully (Σw = 1); beyond every support nothing moves.
    #[test]
    fn normalised_mean_has_one_radius_from_the_mean_spacing() {
        let rig = Rig::load(&crate::bridge::config::shipped_rig("ict")).unwrap();
        let fpv = rig.fp_vertices();
        let input = ict_input(&rig, &fpv);
        let p = |v: u32| rig.mesh.positions[v as usize];
        let mean = fpv
            .iter()
            .map(|&a| {
                fpv.iter()
                    .filter(|&&b| b != a)
                    .map(|&b| p(a).distance(p(b)))
                    .fold(f32::INFINITY, f32::min)
            })
            .sum::<f32>()
            / fpv.len() as f32;
        let opts = ClusterOptions {
            variant: ClusterVariant::Geodesic,
            falloff: Falloff::NormalisedMean { radius_scale: 1.5 },
            reach: RegionReach::UNIFORM,
            smoothing: 0.0,
            first_order: 0.0,
            stable_share: 1.0,
            ..ClusterOptions::default()
        };
        let w = cluster(input, opts).unwrap();
        assert_eq!(w.radii().len(), fpv.len());
        for &r in w.radii() {
            assert!((r - 1.5 * mean).abs() < 1e-6, "{r} vs {}", 1.5 * mean);
        }
        let (mut moved, mut still) = (0, 0);
        for (i, row) in w.weights().chunks(w.k()).enumerate() {
            let sum: f32 = row.iter().sum();
            let v = w.mask()[i];
            let near = fpv
                .iter()
                .map(|&f| p(f).distance(p(v)))
                .fold(f32::INFINITY, f32::min);
            if sum > 0.0 {
                assert!((sum - 1.0).abs() < 1e-5, "vertex {v}: {row:?}");
                moved += 1;
            } else {
                // Geodesic distance is at least the Euclidean one.
                assert!(near > 0.0 && sum == 0.0);
                still += 1;
            }
            if near < 0.2 * mean {
                assert!(
                    sum > 0.0,
                    "vertex {v} next to a feature point does not move"
                );
            }
        }
        // On ICT 6607 of the 9409 mask vertices are within 35 mm of a feature point.
        assert!(
            moved > 2 * still && still > 0,
            "{moved} moved, {still} still"
        );
    }

    #[test]
    fn grid_ball_covers_the_ball() {
        let pos: Vec<Vec3> = (0..2000)
            .map(|i| {
                let t = i as f32 * 0.37;
                Vec3::new(
                    t.sin() * 0.1,
                    (t * 1.3).cos() * 0.05,
                    (i % 7) as f32 * 0.001,
                )
            })
            .collect();
        let grid = Grid::new(&pos);
        for (c, r) in [
            (DVec3::ZERO, 0.02),
            (DVec3::new(0.1, 0.05, 0.0), 0.03),
            (DVec3::new(-0.3, 0.0, 0.0), 0.25),
            (DVec3::new(5.0, 5.0, 5.0), 0.1),
            (DVec3::ZERO, 10.0),
        ] {
            let mut got = vec![false; pos.len()];
            grid.ball(c, r, |i| {
                assert!(!got[i as usize], "vertex {i} visited twice");
                got[i as usize] = true;
            });
            for (i, p) in pos.iter().enumerate() {
                if p.as_dvec3().distance(c) < r {
                    assert!(got[i], "vertex {i} inside the ball was not visited");
                }
            }
        }
        // Empty and single-point grids.
        Grid::new(&[]).ball(DVec3::ZERO, 1.0, |_| panic!("empty grid"));
        let mut n = 0;
        Grid::new(&[Vec3::ONE]).ball(DVec3::ONE, 0.5, |_| n += 1);
        assert_eq!(n, 1);
    }

    /// A flat `n × n` sheet of unit squares, each cut along one diagonal (every vertex in the
    /// mask): the true geodesic is the straight line.
    fn sheet(n: u32) -> (Mesh, Vec<u32>, Vec<Vec3>) {
        let id = |x: u32, y: u32| y * n + x;
        let positions: Vec<Vec3> = (0..n * n)
            .map(|i| Vec3::new((i % n) as f32, (i / n) as f32, 0.0))
            .collect();
        let mut triangles = Vec::new();
        for y in 0..n - 1 {
            for x in 0..n - 1 {
                triangles.push([id(x, y), id(x + 1, y), id(x + 1, y + 1)]);
                triangles.push([id(x, y), id(x + 1, y + 1), id(x, y + 1)]);
            }
        }
        let local: Vec<u32> = (0..n * n).collect();
        let mesh = Mesh {
            positions: positions.clone(),
            triangles,
        };
        (mesh, local, positions)
    }

    /// Shortest paths from vertex `source` over `g` (`blocked` never entered).
    fn paths(g: &MaskGraph, source: u32, blocked: impl Fn(u32) -> bool) -> Vec<f64> {
        let mut dist = vec![f64::INFINITY; g.start.len() - 1];
        let (mut reached, mut heap) = (Vec::new(), BinaryHeap::new());
        g.dijkstra(
            source,
            None,
            &mut dist,
            &mut reached,
            &mut heap,
            blocked,
            |_, _| false,
        );
        dist
    }

    /// The unfolded diagonals bring the graph's distances to the surface's: on a flat sheet of
    /// cut squares the edge path overestimates the straight line by up to 8 % (a knight's move,
    /// 1 + √2 for √5); with them by under 3 %, and never below it.
    #[test]
    fn unfolded_diagonals_bring_graph_distances_to_the_surface() {
        let n = 24;
        let (mesh, local, pos) = sheet(n);
        let g = MaskGraph::new(&mesh, &local, &pos).unwrap();
        // The same graph without its diagonals: the mesh's edges alone.
        let mut edges_only = MaskGraph {
            start: vec![0],
            diagonals: Vec::new(),
            to: Vec::new(),
            len: Vec::new(),
            via: Vec::new(),
        };
        for v in 0..g.start.len() - 1 {
            for e in g.start[v] as usize..g.start[v + 1] as usize {
                if g.via[e][0] == NO_VIA {
                    edges_only.to.push(g.to[e]);
                    edges_only.len.push(g.len[e]);
                    edges_only.via.push(g.via[e]);
                }
            }
            edges_only.start.push(edges_only.to.len() as u32);
            edges_only.diagonals.push(edges_only.to.len() as u32);
        }
        assert!(edges_only.to.len() < g.to.len());
        let worst = |g: &MaskGraph| {
            let d = paths(g, 0, |_| false);
            d.iter()
                .zip(&pos)
                .skip(1)
                .map(|(d, p)| d / f64::from(p.length()))
                .fold((f64::INFINITY, 0f64), |(lo, hi), r| (lo.min(r), hi.max(r)))
        };
        let (lo_edges, hi_edges) = worst(&edges_only);
        let (lo, hi) = worst(&g);
        eprintln!("edges alone {lo_edges:.4}..{hi_edges:.4}, with the diagonals {lo:.4}..{hi:.4}");
        assert!(
            hi_edges > 1.07 && lo_edges > 1.0 - 1e-6,
            "{lo_edges} {hi_edges}"
        );
        assert!(hi < 1.03 && lo > 1.0 - 1e-6, "{lo} {hi}");
    }

    /// A diagonal never crosses an edge with an end the search may not enter: a line of blocked
    /// vertices one vertex wide still cuts the sheet in two.
    #[test]
    fn unfolded_diagonals_do_not_cross_a_blocked_line() {
        let n = 12;
        let (mesh, local, pos) = sheet(n);
        let g = MaskGraph::new(&mesh, &local, &pos).unwrap();
        let d = paths(&g, 0, |v| v % n == 5);
        for (v, d) in d.iter().enumerate() {
            let x = v as u32 % n;
            assert_eq!(d.is_finite(), x < 5, "vertex {v} at x = {x}: {d}");
        }
    }

    /// The smoothing's two halves on two threads give the same bits as one thread.
    #[test]
    fn smoothing_on_two_threads_is_bit_identical() {
        let rig = Rig::load(&crate::bridge::config::shipped_rig("ict")).unwrap();
        let fpv = rig.fp_vertices();
        let input = ict_input(&rig, &fpv);
        assert!(rig.mask.len() >= SMOOTHING_SPLIT);
        let opts = ClusterOptions::default();
        let two = cluster_with(input, opts, Search::Bounded, Jaw::Free).unwrap();
        SMOOTHING_SPLIT_TEST.store(usize::MAX, std::sync::atomic::Ordering::Relaxed);
        let one = cluster_with(input, opts, Search::Bounded, Jaw::Free);
        SMOOTHING_SPLIT_TEST.store(0, std::sync::atomic::Ordering::Relaxed);
        assert_eq!(one.unwrap(), two);
    }
}
