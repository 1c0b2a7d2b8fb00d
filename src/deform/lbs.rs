//! Linear blend skinning of the feature-point displacements over the mesh (paper §3.4, §4.3).
//!
//! Paper Eq. 5: `v_f = v_0 + Σ_i w_i · d_if`, summed over the sparse cluster weights of each mask
//! vertex ([`super::cluster`]). Only mask vertices move; every other vertex keeps its neutral
//! position.
//!
//! # Real-time contract
//! [`Lbs::deform_into`] and [`Lbs::deform_mask_into`] run per frame: no allocation, no lock, no
//! system call.
//!
//! # Memory layout (why it is linear in the vertex count)
//! Past ~100k vertices the per-frame working set leaves L2 and the loop runs at the speed the
//! memory streams, so the bytes per vertex are the cost. Each mask vertex is three contiguous
//! streams walked in step, nothing else:
//!
//! * its neutral position in a 16-byte lane (`Vec3A`): one aligned load, added in place;
//! * `k` feature-point indices as `u8` when there are at most 256 feature points (k B), else as
//!   `u16` (2k B, up to 65,536);
//! * `k` weights quantised to `u16` in units of [`WEIGHT_ONE`]⁻¹ = 2⁻¹⁵; on the common path
//!   (k = 4, `u8` indices) the same values as four exact `f32` in one 16-byte lane, so the loop
//!   loads them once and broadcasts each instead of converting four integers (x86-64 baseline:
//!   no packed conversion the compiler would pick here).
//!
//! With k = 4 and `u8` indices that is **36 B read and 12 B written per mask vertex** and 31
//! instructions (callgrind, ICT's 13,303 mask vertices: 417k a frame); the compact layout of
//! session 4 read 24 B with 43 instructions (577k), i.e. the loop trades 12 B a vertex for 28 %
//! fewer instructions: at the avatar sizes the bridge runs (≤ ~30k mask vertices, in L2) it is
//! compute-bound (docs/latency.md, "What limits LBS"). Unused slots carry weight 0, so the loop
//! has no branches. The displacements are the only gathered data: with `u8` indices they are
//! copied per frame into a 256-entry table of 16-byte lanes on the stack (4 kB, L1), indexed
//! without bounds checks; with `u16` indices they are read in place (`fp_count × 12 B`). [`Lbs::deform_into`] writes the whole mesh as maximal runs of
//! consecutive vertex ids: runs outside the mask are one `copy_from_slice` of the neutral mesh,
//! runs inside are blended in place, so its output is written once, in order, with no scatter.
//!
//! # Weight quantisation
//! Each vertex's weights `w_j ∈ [0, 1]` become integers `q_j ∈ [0, 32768]` by largest-remainder
//! rounding: `q_j = ⌊32768 w_j⌋`, then the slots with the largest fractional parts get `+1` until
//! `Σ q_j = round(32768 Σ w_j)`. So a partition of unity stays *exactly* one (a rigid translation
//! of every feature point translates the vertex exactly), a zero weight stays zero (compact
//! supports end exactly where they did) and a weight of 1 stays exactly 1 (a feature point's own
//! vertex follows it bit for bit, as `32768 · d · 2⁻¹⁵` is exact in f32). Every weight moves by
//! less than 2⁻¹⁵ ≈ 3.1e-5, so a vertex moves by less than `k · 2⁻¹⁵ · max‖d‖` from the f32
//! blend: at k = 4 and a 2 cm displacement, 2.4 µm.
//!
//! A non-finite displacement (an occluded marker the pipeline did not fill) moves the vertices it
//! influences to NaN — visible, never a panic; the pipeline is expected to hold or fill gaps.

use glam::{Vec3, Vec3A, Vec4, Vec4Swizzles};

use super::cluster::ClusterWeights;
use crate::retarget::LengthMismatch;

/// The quantised weight that stands for 1.0 (2¹⁵, so the scale back is an exact power of two).
pub const WEIGHT_ONE: u16 = 1 << 15;

const WEIGHT_SCALE: f32 = 1.0 / WEIGHT_ONE as f32;

/// Why a deformer could not be built.
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
pub enum LbsError {
    /// The neutral mesh has a different vertex count than the weights were computed for.
    VertexCount { weights: usize, mesh: usize },
    /// A neutral position is not finite.
    NonFinite { vertex: usize },
    /// More feature points than a `u16` index can name.
    TooManyFeaturePoints { count: usize },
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
            LbsError::TooManyFeaturePoints { count } => write!(
                f,
                "LBS supports at most 65536 feature points, the weights name {count}"
            ),
        }
    }
}

impl std::error::Error for LbsError {}

/// A run of consecutive mesh vertex ids that are all in the mask.
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
struct Run {
    /// First mesh vertex id of the run.
    vertex: u32,
    /// Its position in the mask arrays.
    at: u32,
    len: u32,
}

/// Feature-point indices: one byte when there are at most 256 feature points (every shipped rig
/// has 33), else two.
#[derive(Debug, Clone, PartialEq)]
enum Indices {
    Small(Vec<u8>),
    Wide(Vec<u16>),
}

/// A set-up LBS deformer: neutral mesh plus sparse, quantised weights.
#[derive(Debug, Clone, PartialEq)]
pub struct Lbs {
    neutral: Vec<Vec3>,
    mask: Vec<u32>,
    runs: Vec<Run>,
    /// The mask vertices' neutral positions in 16-byte lanes: one aligned load a vertex.
    mask_neutral: Vec<Vec3A>,
    k: usize,
    indices: Indices,
    weights: Vec<u16>,
    /// `weights` as `f32` (exact: a `u16` fits) in 16-byte lanes, for the k = 4 `u8`-index
    /// path: one aligned load and four broadcasts a vertex instead of four integer loads and
    /// scalar conversions; empty for other layouts. Set-up only, 16 B a vertex.
    weights4: Vec<Vec4>,
    fp_count: usize,
}

/// The displacements of a frame for the `u8`-index path: padded to 16-byte SIMD lanes, scaled
/// by 2⁻¹⁵ (exact: a power of two) and on the stack (4 kB, in L1), so the per-vertex gathers are
/// single aligned loads with no bounds check (a `u8` cannot leave a 256-entry table) and a
/// weight of [`WEIGHT_ONE`] reproduces the displacement bit for bit.
type Table = [Vec3A; 256];

fn table(d: &[Vec3]) -> Table {
    let mut t = [Vec3A::ZERO; 256];
    for (t, &d) in t.iter_mut().zip(d) {
        *t = Vec3A::from(d) * WEIGHT_SCALE;
    }
    t
}

impl Lbs {
    /// Builds the deformer from the neutral positions of every mesh vertex and the weights
    /// (quantised here, see the module docs).
    pub fn new(neutral: &[Vec3], weights: &ClusterWeights) -> Result<Lbs, LbsError> {
        if neutral.len() != weights.vertex_count() {
            return Err(LbsError::VertexCount {
                weights: weights.vertex_count(),
                mesh: neutral.len(),
            });
        }
        check(neutral, weights.fp_count())?;
        let k = weights.k();
        let mask = weights.mask();
        let mut runs: Vec<Run> = Vec::new();
        for (at, &v) in mask.iter().enumerate() {
            match runs.last_mut() {
                Some(r) if r.vertex + r.len == v => r.len += 1,
                _ => runs.push(Run {
                    vertex: v,
                    at: at as u32,
                    len: 1,
                }),
            }
        }
        let mut q = Vec::with_capacity(weights.weights().len());
        let mut row = vec![0u16; k];
        for w in weights.weights().chunks_exact(k) {
            quantise(w, &mut row);
            q.extend_from_slice(&row);
        }
        // Every index is < fp_count (ClusterWeights checks it), and fp_count fits the width.
        let indices = if weights.fp_count() <= 256 {
            Indices::Small(weights.indices().iter().map(|&i| i as u8).collect())
        } else {
            Indices::Wide(weights.indices().iter().map(|&i| i as u16).collect())
        };
        let weights4 = match (&indices, k) {
            (Indices::Small(_), 4) => q
                .chunks_exact(4)
                .map(|w| Vec4::from_array([w[0], w[1], w[2], w[3]].map(f32::from)))
                .collect(),
            _ => Vec::new(),
        };
        Ok(Lbs {
            neutral: neutral.to_vec(),
            mask: mask.to_vec(),
            runs,
            mask_neutral: mask.iter().map(|&v| neutral[v as usize].into()).collect(),
            k,
            indices,
            weights: q,
            weights4,
            fp_count: weights.fp_count(),
        })
    }

    /// A deformer with an empty mask over `neutral` (nothing moves; no weights to compute),
    /// taking `fp_count` displacements: for a solver whose outputs read no vertices.
    pub fn rest(neutral: &[Vec3], fp_count: usize) -> Result<Lbs, LbsError> {
        check(neutral, fp_count)?;
        Ok(Lbs {
            neutral: neutral.to_vec(),
            mask: Vec::new(),
            runs: Vec::new(),
            mask_neutral: Vec::new(),
            k: 1,
            indices: Indices::Small(Vec::new()),
            weights: Vec::new(),
            weights4: Vec::new(),
            fp_count,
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

    /// Slots per mask vertex.
    pub fn k(&self) -> usize {
        self.k
    }

    /// The neutral positions of every vertex.
    pub fn neutral(&self) -> &[Vec3] {
        &self.neutral
    }

    /// The quantised weights, `k` per mask vertex in mask order; divide by [`WEIGHT_ONE`].
    pub fn quantised_weights(&self) -> &[u16] {
        &self.weights
    }

    /// Bytes the per-frame loop reads and writes per mask vertex (the figure that bounds it
    /// once the mesh leaves the caches): `(read, written)`.
    pub fn bytes_per_mask_vertex(&self) -> (usize, usize) {
        let index = match self.indices {
            Indices::Small(_) => 1,
            Indices::Wide(_) => 2,
        };
        let weight = if self.weights4.is_empty() {
            std::mem::size_of::<u16>()
        } else {
            std::mem::size_of::<f32>()
        };
        (
            std::mem::size_of::<Vec3A>() + self.k * (index + weight),
            std::mem::size_of::<Vec3>(),
        )
    }

    /// Deforms the whole mesh: `out` holds every vertex, non-mask ones at their neutral position.
    pub fn deform_into(
        &self,
        displacements: &[Vec3],
        out: &mut [Vec3],
    ) -> Result<(), LengthMismatch> {
        LengthMismatch::check("LBS displacements", self.fp_count, displacements.len())?;
        LengthMismatch::check("LBS output mesh", self.neutral.len(), out.len())?;
        match &self.indices {
            Indices::Small(idx) => {
                let t = table(displacements);
                self.runs_into(out, |at, o| self.blend_small(idx, &t, at, o));
            }
            Indices::Wide(idx) => {
                self.runs_into(out, |at, o| self.blend_wide(idx, displacements, at, o));
            }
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
        match &self.indices {
            Indices::Small(idx) => self.blend_small(idx, &table(displacements), 0, out),
            Indices::Wide(idx) => self.blend_wide(idx, displacements, 0, out),
        }
        Ok(())
    }

    /// Writes the whole mesh in vertex order: neutral copies between the mask runs, `blend` for
    /// each run (given its position in the mask arrays and its output span).
    #[inline]
    fn runs_into(&self, out: &mut [Vec3], mut blend: impl FnMut(usize, &mut [Vec3])) {
        let mut next = 0usize;
        for r in &self.runs {
            let (v, at, len) = (r.vertex as usize, r.at as usize, r.len as usize);
            out[next..v].copy_from_slice(&self.neutral[next..v]);
            blend(at, &mut out[v..v + len]);
            next = v + len;
        }
        out[next..].copy_from_slice(&self.neutral[next..]);
    }

    /// Eq. 5 for the mask vertices `at .. at + out.len()`, `u8` indices into the scaled table.
    #[inline]
    fn blend_small(&self, idx: &[u8], t: &Table, at: usize, out: &mut [Vec3]) {
        let k = self.k;
        let n = out.len();
        let p0 = &self.mask_neutral[at..at + n];
        let idx = &idx[at * k..(at + n) * k];
        let w = &self.weights[at * k..(at + n) * k];
        match k {
            // The common k gets a fixed-size body the compiler unrolls, on the `f32` weights.
            4 if self.weights4.len() == self.mask.len() => {
                let w4 = &self.weights4[at..at + n];
                for (((o, &p0), i), &w) in out.iter_mut().zip(p0).zip(idx.chunks_exact(4)).zip(w4) {
                    *o = Vec3::from(blend4(t, i, w, p0));
                }
            }
            _ => {
                for (((o, &p0), i), w) in out
                    .iter_mut()
                    .zip(p0)
                    .zip(idx.chunks_exact(k))
                    .zip(w.chunks_exact(k))
                {
                    let mut s = Vec3A::ZERO;
                    for (&i, &w) in i.iter().zip(w) {
                        s += t[i as usize] * w as f32;
                    }
                    *o = Vec3::from(p0 + s);
                }
            }
        }
    }

    /// Eq. 5 for the mask vertices `at .. at + out.len()`, `u16` indices (more than 256
    /// feature points), gathered from the displacements directly.
    #[inline]
    fn blend_wide(&self, idx: &[u16], d: &[Vec3], at: usize, out: &mut [Vec3]) {
        let k = self.k;
        let n = out.len();
        let p0 = &self.mask_neutral[at..at + n];
        let idx = &idx[at * k..(at + n) * k];
        let w = &self.weights[at * k..(at + n) * k];
        for (((o, &p0), i), w) in out
            .iter_mut()
            .zip(p0)
            .zip(idx.chunks_exact(k))
            .zip(w.chunks_exact(k))
        {
            let mut s = Vec3::ZERO;
            for (&i, &w) in i.iter().zip(w) {
                // Indices were validated against fp_count at set-up and `d` has that length
                // (checked per call), so this cannot miss; `get` keeps it panic-free regardless.
                s += d.get(i as usize).copied().unwrap_or(Vec3::ZERO) * w as f32;
            }
            *o = Vec3::from(p0) + s * WEIGHT_SCALE;
        }
    }
}

/// Eq. 5 for one vertex of the k = 4 `u8`-index path: the products and sums (and their order)
/// of the `u16` loop of [`Lbs::blend_small`] with k = 4, so the same bits
/// (`k4_path_is_the_u16_blend_bit_for_bit`). Shared by [`Lbs::deform_mask_into`] and
/// [`MaskBlend::write_le`], so both write the same bits.
#[inline(always)]
fn blend4(t: &Table, i: &[u8], w: Vec4, p0: Vec3A) -> Vec3A {
    let g = |j: usize, w: Vec4| t[i[j] as usize] * Vec3A::from_vec4(w);
    let s = (g(0, w.xxxx()) + g(1, w.yyyy())) + (g(2, w.zzzz()) + g(3, w.wwww()));
    p0 + s
}

/// Writes `v` as little-endian `f32` x, y, z: 12 bytes, the OSC `mesh` blob layout.
#[inline(always)]
fn put_le(o: &mut [u8], v: Vec3A) {
    o[0..4].copy_from_slice(&v.x.to_le_bytes());
    o[4..8].copy_from_slice(&v.y.to_le_bytes());
    o[8..12].copy_from_slice(&v.z.to_le_bytes());
}

/// One frame's displacements made ready to deform any range of the mask straight into wire
/// bytes ([`Lbs::with_frame`], [`MaskBlend::write_le`]): for an encoder that sends the deformed
/// vertices (OSC `mesh`) and would otherwise copy [`Lbs::deform_mask_into`]'s output once more.
/// The table lives on the caller's stack (4 kB); nothing is allocated.
pub struct MaskBlend<'a> {
    lbs: &'a Lbs,
    table: &'a Table,
    displacements: &'a [Vec3],
}

impl Lbs {
    /// Runs `f` with this frame's displacements prepared for [`MaskBlend::write_le`] (the
    /// `u8`-index table built once, as [`Lbs::deform_mask_into`] builds it). Per frame: no
    /// allocation, no lock, no system call.
    #[inline]
    pub fn with_frame<R>(
        &self,
        displacements: &[Vec3],
        f: impl FnOnce(&MaskBlend<'_>) -> R,
    ) -> Result<R, LengthMismatch> {
        LengthMismatch::check("LBS displacements", self.fp_count, displacements.len())?;
        let t = match self.indices {
            Indices::Small(_) => table(displacements),
            Indices::Wide(_) => [Vec3A::ZERO; 256],
        };
        Ok(f(&MaskBlend {
            lbs: self,
            table: &t,
            displacements,
        }))
    }
}

impl MaskBlend<'_> {
    /// Deforms the mask vertices `at …` (as many as `out` has room for, 12 bytes each, and no
    /// further than the mask's end) into `out` as little-endian `f32` x, y, z — the bits of
    /// [`Lbs::deform_mask_into`]'s `out[at …]`, byte for byte (same weights, table, products
    /// and order of additions); returns how many vertices it wrote. Bytes past them are left
    /// alone.
    #[inline]
    pub fn write_le(&self, at: usize, out: &mut [u8]) -> usize {
        let lbs = self.lbs;
        let n = (out.len() / 12).min(lbs.mask.len().saturating_sub(at));
        let out = &mut out[..12 * n];
        match &lbs.indices {
            Indices::Small(idx) if lbs.k == 4 && lbs.weights4.len() == lbs.mask.len() => {
                let p0 = &lbs.mask_neutral[at..at + n];
                let i = &idx[4 * at..4 * (at + n)];
                let w4 = &lbs.weights4[at..at + n];
                let rows = out
                    .chunks_exact_mut(12)
                    .zip(p0)
                    .zip(i.chunks_exact(4))
                    .zip(w4);
                for (((o, &p0), i), &w) in rows {
                    put_le(o, blend4(self.table, i, w, p0));
                }
            }
            indices => {
                // Other layouts: the general loops over a small stack buffer (same bits).
                const STEP: usize = 64;
                let mut buf = [Vec3::ZERO; STEP];
                for (c, o) in out.chunks_mut(12 * STEP).enumerate() {
                    let s = &mut buf[..o.len() / 12];
                    match indices {
                        Indices::Small(idx) => lbs.blend_small(idx, self.table, at + STEP * c, s),
                        Indices::Wide(idx) => {
                            lbs.blend_wide(idx, self.displacements, at + STEP * c, s)
                        }
                    }
                    for (o, &v) in o.chunks_exact_mut(12).zip(s.iter()) {
                        put_le(o, v.into());
                    }
                }
            }
        }
        n
    }
}

/// The displacements `Σ wᵢ dᵢ` of a subset of mask vertices from their neutral positions (paper
/// Eq. 5 without the `v₀`), for an encoder that sends offsets from rest (OSC `mesh16`): it
/// needs neither the neutral positions nor the deformed ones, so it reads 24 B per vertex
/// (k = 4: `u16` indices, `f32` weights) instead of the 36 B of [`Lbs::deform_mask_into`] plus
/// the 12 B written and read back, and a frame's offsets are computed where they are encoded. Built once from an
/// [`Lbs`] ([`Lbs::offsets`]); [`MaskOffsets::for_each_block`] runs per frame with no
/// allocation, no lock, no system call.
///
/// Each offset is exactly the sum [`Lbs::deform_mask_into`] adds to the neutral position (same
/// weights, table and order of additions), so `neutral + offset` is that function's output bit
/// for bit; the offset itself is free of the rounding of adding and then subtracting `v₀`.
#[derive(Debug, Clone, PartialEq)]
pub struct MaskOffsets {
    /// Mask positions of the vertices, strictly increasing.
    select: Vec<u32>,
    k: usize,
    /// `k` feature-point indices per selected vertex (`u16` for every width: the table path
    /// below is taken when they are all < 256).
    indices: Vec<u16>,
    weights: Vec<u16>,
    /// `weights` as `f32` (exact: a `u16` fits), four per vertex, for the k = 4 table path:
    /// no integer load, conversion and broadcast per weight on the frame's path (callgrind,
    /// ICT's 8,808 moving vertices: 307k → 241k instructions a frame, the same sums); empty
    /// for other k. 16 B a vertex more, set-up only.
    weights4: Vec<[f32; 4]>,
    fp_count: usize,
}

impl Lbs {
    /// Mask positions of the vertices with at least one non-zero weight: the only ones that
    /// ever move (the others stay at their neutral position in every frame).
    pub fn moving(&self) -> Vec<u32> {
        (0..self.mask.len() as u32)
            .filter(|&j| {
                let j = j as usize;
                self.weights[j * self.k..(j + 1) * self.k]
                    .iter()
                    .any(|&w| w != 0)
            })
            .collect()
    }

    /// The offset computation for the mask positions `select` (e.g. [`Lbs::moving`]); positions
    /// past the mask or out of order are left out.
    pub fn offsets(&self, select: &[u32]) -> MaskOffsets {
        let mut kept = Vec::with_capacity(select.len());
        for &j in select {
            if (j as usize) < self.mask.len() && kept.last().is_none_or(|&l| j > l) {
                kept.push(j);
            }
        }
        let k = self.k;
        let mut indices = Vec::with_capacity(kept.len() * k);
        let mut weights = Vec::with_capacity(kept.len() * k);
        for &j in &kept {
            let r = j as usize * k..(j as usize + 1) * k;
            match &self.indices {
                Indices::Small(i) => indices.extend(i[r.clone()].iter().map(|&i| u16::from(i))),
                Indices::Wide(i) => indices.extend_from_slice(&i[r.clone()]),
            }
            weights.extend_from_slice(&self.weights[r]);
        }
        let weights4 = match k {
            4 => weights
                .chunks_exact(4)
                .map(|w| [w[0], w[1], w[2], w[3]].map(f32::from))
                .collect(),
            _ => Vec::new(),
        };
        MaskOffsets {
            select: kept,
            k,
            indices,
            weights,
            weights4,
            fp_count: self.fp_count,
        }
    }
}

impl MaskOffsets {
    /// Mask positions of the vertices, in the order of the offsets.
    pub fn select(&self) -> &[u32] {
        &self.select
    }

    /// Number of vertices.
    pub fn len(&self) -> usize {
        self.select.len()
    }

    /// `true` without vertices.
    pub fn is_empty(&self) -> bool {
        self.select.is_empty()
    }

    /// Feature points the weights refer to (the length `displacements` must have).
    pub fn fp_count(&self) -> usize {
        self.fp_count
    }

    /// Computes the offsets four vertices at a time and calls `f(b, xyz)` for block `b`
    /// (vertices `4b … 4b+3`) with their 12 coordinates `x₀ y₀ z₀ x₁ …`; the last block is padded
    /// with zeros past [`MaskOffsets::len`]. Four vertices are twelve independent coordinates,
    /// which lets the caller's per-coordinate work (quantisation) vectorise.
    #[inline]
    pub fn for_each_block(
        &self,
        displacements: &[Vec3],
        mut f: impl FnMut(usize, &[f32; 12]),
    ) -> Result<(), LengthMismatch> {
        LengthMismatch::check("LBS displacements", self.fp_count, displacements.len())?;
        let k = self.k;
        let n = self.select.len();
        let mut block = [0f32; 12];
        if self.fp_count <= 256 && k == 4 && self.weights4.len() == n {
            let t = table(displacements);
            // Indices < fp_count ≤ 256 (checked at set-up): `& 255` only spares the bounds check.
            // The same products and sums as `Lbs::blend_small` (`f32::from(u16)` is exact).
            let g = |i: u16, w: f32| t[usize::from(i) & 255] * w;
            let blend = |i: &[u16], w: &[f32; 4]| {
                ((g(i[0], w[0]) + g(i[1], w[1])) + (g(i[2], w[2]) + g(i[3], w[3]))).to_array()
            };
            let quads = self
                .indices
                .chunks_exact(16)
                .zip(self.weights4.chunks_exact(4));
            for (b, (i, w)) in quads.enumerate() {
                let (a, c) = (blend(&i[0..4], &w[0]), blend(&i[4..8], &w[1]));
                let (e, h) = (blend(&i[8..12], &w[2]), blend(&i[12..16], &w[3]));
                let xyz = [
                    a[0], a[1], a[2], c[0], c[1], c[2], e[0], e[1], e[2], h[0], h[1], h[2],
                ];
                f(b, &xyz);
            }
            let done = n - n % 4;
            let rest = self.indices[4 * done..]
                .chunks_exact(4)
                .zip(&self.weights4[done..]);
            for (v, (i, w)) in rest.enumerate() {
                block[3 * v..3 * v + 3].copy_from_slice(&blend(i, w));
            }
        } else if self.fp_count <= 256 {
            let t = table(displacements);
            let rows = self
                .indices
                .chunks_exact(k)
                .zip(self.weights.chunks_exact(k));
            for (v, (i, w)) in rows.enumerate() {
                let mut s = Vec3A::ZERO;
                for (&i, &w) in i.iter().zip(w) {
                    s += t[usize::from(i) & 255] * f32::from(w);
                }
                let at = 3 * (v % 4);
                block[at..at + 3].copy_from_slice(&s.to_array());
                if v % 4 == 3 {
                    f(v / 4, &block);
                }
            }
        } else {
            let rows = self
                .indices
                .chunks_exact(k)
                .zip(self.weights.chunks_exact(k));
            for (v, (i, w)) in rows.enumerate() {
                let mut s = Vec3::ZERO;
                for (&i, &w) in i.iter().zip(w) {
                    // As in `Lbs::blend_wide`: indices were checked against fp_count at set-up.
                    s += displacements
                        .get(usize::from(i))
                        .copied()
                        .unwrap_or(Vec3::ZERO)
                        * f32::from(w);
                }
                let at = 3 * (v % 4);
                block[at..at + 3].copy_from_slice(&(s * WEIGHT_SCALE).to_array());
                if v % 4 == 3 {
                    f(v / 4, &block);
                }
            }
        }
        if n % 4 != 0 {
            block[3 * (n % 4)..].fill(0.0);
            f(n / 4, &block);
        }
        Ok(())
    }

    /// [`MaskOffsets::for_each_block`]'s blocks, the same values in the same order, handed to
    /// `f(first, blocks)` [`OFFSET_BATCH`] at a time (the last batch shorter) from a buffer on
    /// the stack: a caller whose per-block work is large (the `mesh16` quantisation) then runs
    /// it in a loop of its own, which the compiler keeps tight and vectorised, instead of
    /// as a call from each step of the blend's loop (measured in docs/latency.md, session 9).
    #[inline]
    pub fn for_each_batch(
        &self,
        displacements: &[Vec3],
        mut f: impl FnMut(usize, &[[f32; 12]]),
    ) -> Result<(), LengthMismatch> {
        let mut batch = [[0f32; 12]; OFFSET_BATCH];
        let (mut first, mut n) = (0usize, 0usize);
        self.for_each_block(displacements, |_, xyz| {
            batch[n] = *xyz;
            n += 1;
            if n == OFFSET_BATCH {
                f(first, &batch);
                first += OFFSET_BATCH;
                n = 0;
            }
        })?;
        if n > 0 {
            f(first, &batch[..n]);
        }
        Ok(())
    }
}

/// Blocks of four vertices a [`MaskOffsets::for_each_batch`] call hands over at once (3 KiB).
pub const OFFSET_BATCH: usize = 64;

/// What every deformer needs of its neutral mesh and feature-point count.
fn check(neutral: &[Vec3], fp_count: usize) -> Result<(), LbsError> {
    if fp_count > u16::MAX as usize + 1 {
        return Err(LbsError::TooManyFeaturePoints { count: fp_count });
    }
    match neutral.iter().position(|p| !p.is_finite()) {
        Some(vertex) => Err(LbsError::NonFinite { vertex }),
        None => Ok(()),
    }
}

/// Largest-remainder quantisation of one vertex's weights to units of 2⁻¹⁵ (module docs):
/// `Σ out = round(2¹⁵ Σ w)`, zeros stay zero, every `|out_j − 2¹⁵ w_j| < 1`.
fn quantise(w: &[f32], out: &mut [u16]) {
    let one = WEIGHT_ONE as f64;
    let mut floor_sum = 0u32;
    let mut total = 0f64;
    for (o, &x) in out.iter_mut().zip(w) {
        // Weights are in [0, 1] (ClusterWeights guarantees it), so this fits in u16.
        let s = x as f64 * one;
        *o = s.floor() as u16;
        floor_sum += *o as u32;
        total += s;
    }
    // round(Σ) ≥ Σ⌊⌋ and, as every fractional part is < 1, exceeds it by at most the number of
    // slots with a fractional part; capped at 2¹⁵ for weights that sum a rounding above 1.
    let target = (total.round() as u32).min(WEIGHT_ONE as u32);
    for _ in floor_sum..target {
        let mut best: Option<(usize, f64)> = None;
        for (j, (&o, &x)) in out.iter().zip(w).enumerate() {
            let frac = x as f64 * one - o as f64;
            // Only slots still below their exact value (fraction in (0, 1)) may be raised.
            if frac > 0.0 && best.is_none_or(|(_, b)| frac > b) {
                best = Some((j, frac));
            }
        }
        match best {
            Some((j, _)) => out[j] += 1,
            None => break,
        }
    }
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

    /// [`MaskBlend::write_le`] writes the bytes of [`Lbs::deform_mask_into`]'s output as
    /// little-endian `f32`, for any range, on every layout: k = 4 with `u8` indices (the fast
    /// path), another k, and `u16` indices (more than 256 feature points).
    #[test]
    fn write_le_is_deform_mask_into_byte_for_byte() {
        let mut rng = Lcg(11);
        for (k, fps) in [(4usize, 33usize), (3, 33), (4, 300), (2, 300)] {
            let n = 700usize;
            let neutral: Vec<Vec3> = (0..n)
                .map(|_| Vec3::new(rng.next() as f32, rng.next() as f32, rng.next() as f32))
                .collect();
            let mask: Vec<u32> = (0..n as u32).filter(|v| v % 3 != 0).collect();
            let m = mask.len();
            let idx: Vec<u32> = (0..m * k)
                .map(|_| (rng.next() * fps as f64) as u32)
                .collect();
            let mut wts = Vec::new();
            for _ in 0..m {
                let row: Vec<f32> = (0..k).map(|_| rng.next() as f32).collect();
                let sum: f32 = row.iter().sum::<f32>().max(1e-3);
                wts.extend(row.iter().map(|x| x / sum));
            }
            let w = ClusterWeights::from_parts(n, fps, k, mask, idx, wts).unwrap();
            let lbs = Lbs::new(&neutral, &w).unwrap();
            let mut d: Vec<Vec3> = (0..fps)
                .map(|_| (Vec3::new(rng.next() as f32, 1.0, rng.next() as f32) - 0.5) * 0.05)
                .collect();
            d[1] = Vec3::NAN;
            let mut want = vec![Vec3::ZERO; m];
            lbs.deform_mask_into(&d, &mut want).unwrap();
            let want: Vec<u8> = want
                .iter()
                .flat_map(|v| v.to_array().map(f32::to_le_bytes))
                .flatten()
                .collect();
            for (at, len) in [(0, m), (5, 130), (m - 7, 20), (m, 3)] {
                let mut got = vec![0xAAu8; 12 * len + 5];
                let wrote = lbs.with_frame(&d, |b| b.write_le(at, &mut got)).unwrap();
                let fits = len.min(m - at);
                assert_eq!(wrote, fits, "k {k} fps {fps} at {at}");
                assert_eq!(&got[..12 * fits], &want[12 * at..12 * (at + fits)]);
                assert!(got[12 * fits..].iter().all(|&b| b == 0xAA), "left alone");
            }
            assert!(lbs.with_frame(&d[1..], |_| ()).is_err());
        }
    }

    /// The k = 4 path on `f32` weights gives the bits of the per-slot `u16` conversion
    /// (`t[i] · f32(q)`, summed `(s₀ + s₁) + (s₂ + s₃)`, plus the neutral position).
    #[test]
    fn k4_path_is_the_u16_blend_bit_for_bit() {
        let mut rng = Lcg(5);
        let (n, fps) = (997usize, 36usize);
        let neutral: Vec<Vec3> = (0..n)
            .map(|_| Vec3::new(rng.next() as f32, rng.next() as f32, rng.next() as f32) * 0.3)
            .collect();
        let mask: Vec<u32> = (0..n as u32).filter(|v| v % 5 != 1).collect();
        let m = mask.len();
        let idx: Vec<u32> = (0..m * 4)
            .map(|_| (rng.next() * fps as f64) as u32)
            .collect();
        let mut wts = Vec::new();
        for j in 0..m {
            let row: Vec<f32> = (0..4)
                .map(|s| {
                    if (j + s) % 7 == 0 {
                        0.0
                    } else {
                        rng.next() as f32
                    }
                })
                .collect();
            let sum: f32 = row.iter().sum::<f32>().max(1e-3);
            wts.extend(row.iter().map(|x| x / sum));
        }
        let w = ClusterWeights::from_parts(n, fps, 4, mask, idx.clone(), wts).unwrap();
        let lbs = Lbs::new(&neutral, &w).unwrap();
        assert_eq!(lbs.weights4.len(), m, "the f32 path is taken");
        let d: Vec<Vec3> = (0..fps)
            .map(|_| {
                (Vec3::new(rng.next() as f32, rng.next() as f32, rng.next() as f32) - 0.5) * 0.05
            })
            .collect();
        let mut out = vec![Vec3::NAN; m];
        lbs.deform_mask_into(&d, &mut out).unwrap();
        let t = table(&d);
        let q = lbs.quantised_weights();
        for (j, &v) in lbs.mask().iter().enumerate() {
            let g = |s: usize| t[idx[4 * j + s] as usize] * q[4 * j + s] as f32;
            let want = Vec3A::from(neutral[v as usize]) + ((g(0) + g(1)) + (g(2) + g(3)));
            assert_eq!(
                out[j].to_array().map(f32::to_bits),
                want.to_array().map(f32::to_bits)
            );
        }
    }

    /// The offsets of the moving vertices plus their neutral positions are
    /// `deform_mask_into`'s output bit for bit (k = 4 and another k, `u8` and `u16` indices),
    /// and a vertex whose weights are all zero is not among the moving ones.
    #[test]
    fn offsets_are_the_blend_without_the_neutral() {
        for (k, fps) in [(4usize, 5usize), (3, 5), (4, 300)] {
            // More moving vertices than one batch holds (checked below).
            let n = 700;
            let neutral: Vec<Vec3> = (0..n)
                .map(|i| Vec3::new(i as f32 * 0.013, 1.6 - i as f32 * 0.007, 0.1))
                .collect();
            let mask: Vec<u32> = (0..n as u32).filter(|i| i % 3 != 1).collect();
            let m = mask.len();
            let idx: Vec<u32> = (0..m * k).map(|i| (i * 7 % fps) as u32).collect();
            // Every fifth mask vertex has only zero weights: it never moves.
            let wts: Vec<f32> = (0..m * k)
                .map(|i| {
                    if (i / k) % 5 == 2 {
                        0.0
                    } else {
                        (i % 4) as f32 * 0.1 + 0.05
                    }
                })
                .collect();
            let w = ClusterWeights::from_parts(n, fps, k, mask, idx, wts).unwrap();
            let lbs = Lbs::new(&neutral, &w).unwrap();
            let d: Vec<Vec3> = (0..fps)
                .map(|i| Vec3::new(i as f32 * 1e-3, 2e-3, -(i as f32) * 7e-4))
                .collect();
            let mut deformed = vec![Vec3::ZERO; m];
            lbs.deform_mask_into(&d, &mut deformed).unwrap();
            let moving = lbs.moving();
            assert_eq!(moving.len(), m - (0..m).filter(|j| j % 5 == 2).count());
            assert!(moving.iter().all(|&j| j % 5 != 2));
            let o = lbs.offsets(&moving);
            assert_eq!(o.select(), &moving[..]);
            let mut got = Vec::new();
            o.for_each_block(&d, |b, xyz| {
                assert_eq!(b, got.len() / 4);
                got.extend(xyz.chunks_exact(3).map(|c| Vec3::new(c[0], c[1], c[2])));
            })
            .unwrap();
            assert_eq!(got.len(), moving.len().div_ceil(4) * 4);
            assert!(
                got[moving.len()..].iter().all(|&v| v == Vec3::ZERO),
                "padding"
            );
            for (&j, off) in moving.iter().zip(&got) {
                let j = j as usize;
                let v0 = neutral[lbs.mask()[j] as usize];
                assert_eq!(
                    Vec3::from(Vec3A::from(v0) + Vec3A::from(*off)),
                    deformed[j],
                    "k={k}"
                );
            }
            assert!(moving.len() > 4 * OFFSET_BATCH, "{} moving", moving.len());
            let mut batched = Vec::new();
            o.for_each_batch(&d, |first, blocks| {
                assert_eq!(first, batched.len() / 4);
                assert!(blocks.len() <= OFFSET_BATCH && !blocks.is_empty());
                for xyz in blocks {
                    batched.extend(xyz.chunks_exact(3).map(|c| Vec3::new(c[0], c[1], c[2])));
                }
            })
            .unwrap();
            assert_eq!(batched, got, "batches: the blocks, bit for bit");
            assert!(o.for_each_block(&d[..fps - 1], |_, _| {}).is_err());
            assert!(o.for_each_batch(&d[..fps - 1], |_, _| {}).is_err());
            assert_eq!(lbs.offsets(&[3, 2, 9999]).select(), &[3]);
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
    /// A deterministic generator for the property-style tests below.
    struct Lcg(u64);
    impl Lcg {
        fn next(&mut self) -> f64 {
            self.0 = self
                .0
                .wrapping_mul(6364136223846793005)
                .wrapping_add(1442695040888963407);
            (self.0 >> 11) as f64 / (1u64 << 53) as f64
        }
    }

    #[test]
    fn quantised_weights_sum_exactly_and_stay_within_one_unit() {
        let mut rng = Lcg(7);
        let mut q = [0u16; 4];
        for row in 0..20_000 {
            // Alternate partitions of unity, compact rows (Σ < 1) and rows with zeros.
            let mut w = [0f32; 4];
            for x in &mut w {
                *x = if rng.next() < 0.2 {
                    0.0
                } else {
                    rng.next() as f32
                };
            }
            let s: f32 = w.iter().sum();
            if row % 2 == 0 && s > 0.0 {
                w.iter_mut().for_each(|x| *x /= s);
            } else if s > 1.0 {
                w.iter_mut().for_each(|x| *x /= s * 1.5);
            }
            quantise(&w, &mut q);
            let exact: f64 = w.iter().map(|&x| x as f64 * WEIGHT_ONE as f64).sum();
            let total: u32 = q.iter().map(|&x| x as u32).sum();
            assert_eq!(
                total,
                (exact.round() as u32).min(WEIGHT_ONE as u32),
                "{w:?}"
            );
            if row % 2 == 0 && s > 0.0 {
                assert_eq!(total, WEIGHT_ONE as u32, "partition of unity {w:?}");
            }
            for (&qj, &wj) in q.iter().zip(&w) {
                assert!((qj as f64 - wj as f64 * WEIGHT_ONE as f64).abs() < 1.0);
                if wj == 0.0 {
                    assert_eq!(qj, 0, "a zero weight stays zero");
                }
            }
        }
        quantise(&[1.0, 0.0, 0.0, 0.0], &mut q);
        assert_eq!(q, [WEIGHT_ONE, 0, 0, 0]);
    }

    #[test]
    fn quantised_blend_is_within_the_documented_bound() {
        // u8 indices (k = 4 fast path and generic k) and u16 indices.
        for (fp, k) in [(40, 4), (40, 3), (300, 4), (300, 6)] {
            quantised_blend_bound(fp, k);
        }
    }

    fn quantised_blend_bound(fp: usize, k: usize) {
        let mut rng = Lcg(11);
        let n = 2_000usize;
        let neutral: Vec<Vec3> = (0..n)
            .map(|_| Vec3::new(rng.next() as f32, rng.next() as f32, rng.next() as f32) * 0.2)
            .collect();
        let mask: Vec<u32> = (0..n as u32).filter(|v| v % 7 != 3).collect();
        let idx: Vec<u32> = (0..mask.len() * k)
            .map(|_| (rng.next() * fp as f64) as u32)
            .collect();
        let mut wts = Vec::new();
        for _ in 0..mask.len() {
            let row: Vec<f32> = (0..k).map(|_| rng.next() as f32).collect();
            let s: f32 = row.iter().sum();
            wts.extend(row.iter().map(|x| x / s));
        }
        let w = ClusterWeights::from_parts(n, fp, k, mask, idx, wts).unwrap();
        let lbs = Lbs::new(&neutral, &w).unwrap();
        let d: Vec<Vec3> = (0..fp)
            .map(|_| {
                (Vec3::new(rng.next() as f32, rng.next() as f32, rng.next() as f32) - 0.5) * 0.04
            })
            .collect();
        let dmax = d.iter().map(|v| v.length()).fold(0.0, f32::max) as f64;
        let mut out = vec![Vec3::ZERO; lbs.mask().len()];
        lbs.deform_mask_into(&d, &mut out).unwrap();
        // k · 2⁻¹⁵ · max‖d‖ plus f32 rounding of a ~0.2 m position.
        let bound = k as f64 / WEIGHT_ONE as f64 * dmax + 1e-6;
        let mut worst = 0f64;
        for (j, &v) in lbs.mask().iter().enumerate() {
            let (ids, ws) = w.of_vertex(v).unwrap();
            let mut p = neutral[v as usize].as_dvec3();
            for (&i, &x) in ids.iter().zip(ws) {
                p += d[i as usize].as_dvec3() * x as f64;
            }
            worst = worst.max((out[j].as_dvec3() - p).length());
        }
        assert!(
            worst < bound,
            "fp {fp} k {k}: worst {worst} m, bound {bound} m"
        );
        let mut full = vec![Vec3::ZERO; n];
        lbs.deform_into(&d, &mut full).unwrap();
        for (j, &v) in lbs.mask().iter().enumerate() {
            assert_eq!(full[v as usize], out[j]);
        }
        assert!(
            worst > 0.0,
            "quantisation should be visible at f64 precision"
        );
    }

    #[test]
    fn full_mesh_runs_match_the_mask_output() {
        let n = 40;
        let neutral: Vec<Vec3> = (0..n).map(|i| Vec3::new(i as f32, 0.5, -1.0)).collect();
        // Runs at the start, the end, single vertices and gaps of one and several.
        let mask: Vec<u32> = vec![0, 1, 2, 4, 9, 10, 11, 12, 14, 20, 37, 38, 39];
        let k = 2;
        let idx: Vec<u32> = (0..mask.len() * k).map(|i| (i % 3) as u32).collect();
        let wts: Vec<f32> = (0..mask.len() * k)
            .map(|i| if i % 2 == 0 { 0.5 } else { 0.25 })
            .collect();
        let w = ClusterWeights::from_parts(n, 3, k, mask.clone(), idx, wts).unwrap();
        let lbs = Lbs::new(&neutral, &w).unwrap();
        let d = [Vec3::X, Vec3::Y * 2.0, Vec3::Z * 4.0];
        let mut full = vec![Vec3::NAN; n];
        let mut m = vec![Vec3::NAN; mask.len()];
        lbs.deform_into(&d, &mut full).unwrap();
        lbs.deform_mask_into(&d, &mut m).unwrap();
        for v in 0..n {
            match mask.iter().position(|&x| x as usize == v) {
                Some(j) => assert_eq!(full[v], m[j]),
                None => assert_eq!(full[v], neutral[v]),
            }
        }
        assert_ne!(m[0], neutral[0]);
        // An empty mask copies the neutral mesh.
        let empty = ClusterWeights::from_parts(n, 3, k, vec![], vec![], vec![]).unwrap();
        let lbs = Lbs::new(&neutral, &empty).unwrap();
        lbs.deform_into(&d, &mut full).unwrap();
        assert_eq!(full, neutral);
    }

    #[test]
    fn full_weight_follows_the_feature_point_exactly() {
        let neutral = [Vec3::new(0.0123, -0.0456, 0.0789), Vec3::ZERO];
        let w = ClusterWeights::from_parts(
            2,
            2,
            4,
            vec![0],
            vec![1, 0, 0, 0],
            vec![1.0, 0.0, 0.0, 0.0],
        )
        .unwrap();
        let lbs = Lbs::new(&neutral, &w).unwrap();
        let d = [Vec3::splat(9.0), Vec3::new(0.00317, -0.0211, 0.0005)];
        let mut out = [Vec3::ZERO];
        lbs.deform_mask_into(&d, &mut out).unwrap();
        assert_eq!(out[0], neutral[0] + d[1]);
    }

    #[test]
    fn too_many_feature_points_are_rejected() {
        let w = ClusterWeights::from_parts(1, 70_000, 1, vec![0], vec![69_999], vec![1.0]).unwrap();
        assert_eq!(
            Lbs::new(&[Vec3::ZERO], &w).unwrap_err(),
            LbsError::TooManyFeaturePoints { count: 70_000 }
        );
        let w = ClusterWeights::from_parts(1, 65_536, 1, vec![0], vec![65_535], vec![1.0]).unwrap();
        let lbs = Lbs::new(&[Vec3::ZERO], &w).unwrap();
        let mut d = vec![Vec3::ZERO; 65_536];
        d[65_535] = Vec3::ONE;
        let mut out = [Vec3::ZERO];
        lbs.deform_mask_into(&d, &mut out).unwrap();
        assert_eq!(out[0], Vec3::ONE);
        assert_eq!(lbs.bytes_per_mask_vertex(), (20, 12));
        let w = ClusterWeights::from_parts(1, 33, 4, vec![0], vec![0; 4], vec![0.25; 4]).unwrap();
        assert_eq!(
            Lbs::new(&[Vec3::ZERO], &w).unwrap().bytes_per_mask_vertex(),
            (36, 12)
        );
    }
}
