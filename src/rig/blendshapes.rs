//! Sparse expression blendshapes: per-vertex deltas of the vertices a shape moves, and their
//! linear blend `p_v = n_v + Σ_s w_s · d_{s,v}` (the standard delta blendshape model, as in
//! ICT-FaceKit's `face_model.py`).
//!
//! Loading allocates (set-up). [`Blendshapes::blend_into`] and [`Blendshapes::sample_into`] are
//! per-frame paths: they write into caller buffers and **allocate nothing, lock nothing and make no
//! system call** (pinned by `tests/rig_blendshapes_alloc.rs` with a counting allocator).
//!
//! # File format (`.fbbs`, version 1)
//!
//! All integers and floats little-endian, no padding:
//!
//! | bytes | field |
//! |---|---|
//! | 4 | magic `FBBS` |
//! | u32 | version = 1 |
//! | u32 | vertex count of the mesh the shapes belong to |
//! | f32 | metres per file unit (0.01 for ICT-FaceKit's centimetres) |
//! | u32 | shape count |
//! | per shape: u16 | name length in bytes, then that many bytes of UTF-8 name |
//! | per shape: u32 | number of moving vertices `k` |
//! | per shape: `k` × (u32, f32, f32, f32) | vertex index (strictly increasing, `<` vertex count), dx, dy, dz |
//!
//! Nothing may follow the last shape. A vertex is stored when any coordinate of the expression
//! differs *bitwise* from the neutral (as parsed to f32), so no moving vertex is ever dropped, and
//! the delta is the f32 that makes `neutral + delta` (f32 addition, weight 1) reproduce the
//! expression's f32. That is bitwise exact for all but the coordinates near a zero crossing, where
//! no f32 delta can be exact (the exact difference needs more mantissa bits than an f32 has);
//! those land on the f32 grid of the neutral coordinate, within its ulp (ICT: 339 of 395 400
//! moving coordinates, at most 1.2e-7 cm off). `examples/derive_ict_blendshapes.rs` checks that
//! bound when it writes the file.

use std::fmt;
use std::path::{Path, PathBuf};

use glam::Vec3;

use super::Mesh;

/// File magic of the sparse blendshape format.
pub const MAGIC: [u8; 4] = *b"FBBS";
/// The format version this code reads and writes.
pub const VERSION: u32 = 1;

/// One blendshape: the vertices it moves (sorted, unique) and their deltas in file units.
#[derive(Debug, Clone, PartialEq)]
pub struct Shape {
    pub name: String,
    pub indices: Vec<u32>,
    pub deltas: Vec<Vec3>,
}

impl Shape {
    /// The delta of vertex `v` (zero when the shape does not move it). Binary search: O(log k).
    pub fn delta(&self, v: u32) -> Vec3 {
        match self.indices.binary_search(&v) {
            Ok(i) => self.deltas[i],
            Err(_) => Vec3::ZERO,
        }
    }
}

/// A set of sparse blendshapes over one mesh.
#[derive(Debug, Clone, PartialEq)]
pub struct Blendshapes {
    vertex_count: usize,
    metres_per_unit: f32,
    shapes: Vec<Shape>,
}

impl Blendshapes {
    /// Builds the sparse set from a neutral mesh and full expression meshes of the same vertex
    /// count (set-up / tooling): a vertex is stored when any coordinate differs bitwise, with
    /// the f32 delta that makes `neutral + delta` closest to the expression (see `best_delta`).
    /// Returns the index of the first expression whose vertex count differs as `Err`.
    pub fn from_meshes(
        neutral: &[Vec3],
        expressions: &[(String, Vec<Vec3>)],
        metres_per_unit: f32,
    ) -> Result<Blendshapes, usize> {
        let mut shapes = Vec::with_capacity(expressions.len());
        for (s, (name, pos)) in expressions.iter().enumerate() {
            if pos.len() != neutral.len() {
                return Err(s);
            }
            let mut indices = Vec::new();
            let mut deltas = Vec::new();
            for (v, (n, e)) in neutral.iter().zip(pos).enumerate() {
                if n.to_array().map(f32::to_bits) == e.to_array().map(f32::to_bits) {
                    continue;
                }
                let mut d = [0.0f32; 3];
                for c in 0..3 {
                    d[c] = best_delta(n[c], e[c]);
                }
                indices.push(v as u32);
                deltas.push(Vec3::from_array(d));
            }
            shapes.push(Shape {
                name: name.clone(),
                indices,
                deltas,
            });
        }
        Ok(Blendshapes {
            vertex_count: neutral.len(),
            metres_per_unit,
            shapes,
        })
    }

    /// Reads and parses a `.fbbs` file.
    pub fn load(path: &Path) -> Result<Blendshapes, BlendshapeLoadError> {
        let bytes = std::fs::read(path).map_err(|e| BlendshapeLoadError {
            path: path.to_path_buf(),
            kind: LoadErrorKind::Io(e.kind()),
        })?;
        Blendshapes::parse(&bytes).map_err(|e| BlendshapeLoadError {
            path: path.to_path_buf(),
            kind: LoadErrorKind::Format(e),
        })
    }

    /// Parses the bytes of a `.fbbs` file. Every count is checked against the bytes left before
    /// anything is allocated for it, so no input can make this panic or over-allocate.
    pub fn parse(bytes: &[u8]) -> Result<Blendshapes, FormatError> {
        let mut r = Reader { bytes, at: 0 };
        if r.take(4)? != MAGIC {
            return Err(FormatError::BadMagic);
        }
        let version = r.u32()?;
        if version != VERSION {
            return Err(FormatError::UnsupportedVersion(version));
        }
        let vertex_count = r.u32()?;
        let metres_per_unit = r.f32()?;
        if !(metres_per_unit.is_finite() && metres_per_unit > 0.0) {
            return Err(FormatError::BadScale { offset: r.at - 4 });
        }
        let shape_count = r.u32()? as usize;
        // Each shape needs at least 6 bytes (name length + count).
        if shape_count > r.left() / 6 {
            return Err(FormatError::Truncated { offset: r.at });
        }
        let mut shapes = Vec::with_capacity(shape_count);
        for shape in 0..shape_count {
            let name_len = r.u16()? as usize;
            let name_at = r.at;
            let name = std::str::from_utf8(r.take(name_len)?)
                .map_err(|_| FormatError::BadName { offset: name_at })?
                .to_owned();
            let k = r.u32()? as usize;
            if k > r.left() / 16 {
                return Err(FormatError::Truncated { offset: r.at });
            }
            let mut indices = Vec::with_capacity(k);
            let mut deltas = Vec::with_capacity(k);
            for _ in 0..k {
                let at = r.at;
                let v = r.u32()?;
                if v >= vertex_count {
                    return Err(FormatError::IndexOutOfRange { shape, offset: at });
                }
                if indices.last().is_some_and(|&last| v <= last) {
                    return Err(FormatError::IndicesNotIncreasing { shape, offset: at });
                }
                let d = Vec3::new(r.f32()?, r.f32()?, r.f32()?);
                if !d.is_finite() {
                    return Err(FormatError::NonFinite { shape, offset: at });
                }
                indices.push(v);
                deltas.push(d);
            }
            shapes.push(Shape {
                name,
                indices,
                deltas,
            });
        }
        if r.left() != 0 {
            return Err(FormatError::TrailingBytes { offset: r.at });
        }
        Ok(Blendshapes {
            vertex_count: vertex_count as usize,
            metres_per_unit,
            shapes,
        })
    }

    /// Serialises to the `.fbbs` format (the exact inverse of [`Blendshapes::parse`]).
    pub fn to_bytes(&self) -> Vec<u8> {
        let mut out = Vec::new();
        out.extend_from_slice(&MAGIC);
        out.extend_from_slice(&VERSION.to_le_bytes());
        out.extend_from_slice(&(self.vertex_count as u32).to_le_bytes());
        out.extend_from_slice(&self.metres_per_unit.to_le_bytes());
        out.extend_from_slice(&(self.shapes.len() as u32).to_le_bytes());
        for s in &self.shapes {
            out.extend_from_slice(&(s.name.len() as u16).to_le_bytes());
            out.extend_from_slice(s.name.as_bytes());
            out.extend_from_slice(&(s.indices.len() as u32).to_le_bytes());
            for (v, d) in s.indices.iter().zip(&s.deltas) {
                out.extend_from_slice(&v.to_le_bytes());
                for c in d.to_array() {
                    out.extend_from_slice(&c.to_le_bytes());
                }
            }
        }
        out
    }

    /// Vertex count of the mesh these shapes belong to.
    pub fn vertex_count(&self) -> usize {
        self.vertex_count
    }

    /// Metres per unit of the stored deltas (0.01: centimetres).
    pub fn metres_per_unit(&self) -> f32 {
        self.metres_per_unit
    }

    /// The shapes, in file order (weights are given in this order).
    pub fn shapes(&self) -> &[Shape] {
        &self.shapes
    }

    /// Number of shapes.
    pub fn len(&self) -> usize {
        self.shapes.len()
    }

    /// True when there are no shapes.
    pub fn is_empty(&self) -> bool {
        self.shapes.is_empty()
    }

    /// Shape names in order.
    pub fn names(&self) -> impl Iterator<Item = &str> {
        self.shapes.iter().map(|s| s.name.as_str())
    }

    /// The position of the shape called `name`.
    pub fn index_of(&self, name: &str) -> Option<usize> {
        self.shapes.iter().position(|s| s.name == name)
    }

    /// The same shapes with every delta multiplied by `factor` (and metres-per-unit divided by
    /// it), for blending onto a mesh that was scaled by the same factor (set-up, allocates).
    pub fn scaled(&self, factor: f32) -> Blendshapes {
        let mut out = self.clone();
        for s in &mut out.shapes {
            for d in &mut s.deltas {
                *d *= factor;
            }
        }
        out.metres_per_unit = self.metres_per_unit / factor;
        out
    }

    /// The same shapes with deltas in metres (to blend onto a rig's mesh, which is in metres).
    pub fn to_metres(&self) -> Blendshapes {
        self.scaled(self.metres_per_unit)
    }

    fn check(&self, weights: &[f32], neutral: &[Vec3]) -> Result<(), BlendError> {
        if weights.len() != self.shapes.len() {
            return Err(BlendError::WeightCount {
                expected: self.shapes.len(),
                got: weights.len(),
            });
        }
        if neutral.len() != self.vertex_count {
            return Err(BlendError::NeutralLength {
                expected: self.vertex_count,
                got: neutral.len(),
            });
        }
        Ok(())
    }

    /// Writes the blended mesh `out[v] = neutral[v] + Σ_s weights[s] · d_{s,v}` for every vertex.
    /// A zero weight skips its shape, so a single weight of 1 reproduces that expression bitwise.
    /// Per-frame: no allocation; O(vertices + moving vertices of the non-zero shapes).
    pub fn blend_into(
        &self,
        weights: &[f32],
        neutral: &[Vec3],
        out: &mut [Vec3],
    ) -> Result<(), BlendError> {
        self.check(weights, neutral)?;
        if out.len() != self.vertex_count {
            return Err(BlendError::OutLength {
                expected: self.vertex_count,
                got: out.len(),
            });
        }
        out.copy_from_slice(neutral);
        for (s, &w) in self.shapes.iter().zip(weights) {
            if w == 0.0 {
                continue;
            }
            for (&v, &d) in s.indices.iter().zip(&s.deltas) {
                out[v as usize] += w * d;
            }
        }
        Ok(())
    }

    /// Writes the blended positions of the chosen vertices only: `out[i]` is vertex
    /// `vertex_ids[i]` of what [`Blendshapes::blend_into`] would produce (bitwise the same: the
    /// shapes are added in the same order). The simulator uses this to sample its 33 marker
    /// vertices per frame. Per-frame: no allocation; O(ids × non-zero shapes × log k).
    pub fn sample_into(
        &self,
        weights: &[f32],
        vertex_ids: &[u32],
        neutral: &[Vec3],
        out: &mut [Vec3],
    ) -> Result<(), BlendError> {
        self.check(weights, neutral)?;
        if out.len() != vertex_ids.len() {
            return Err(BlendError::OutLength {
                expected: vertex_ids.len(),
                got: out.len(),
            });
        }
        for (o, &v) in out.iter_mut().zip(vertex_ids) {
            let Some(&n) = neutral.get(v as usize) else {
                return Err(BlendError::VertexOutOfRange { vertex: v });
            };
            let mut p = n;
            for (s, &w) in self.shapes.iter().zip(weights) {
                if w == 0.0 {
                    continue;
                }
                if let Ok(i) = s.indices.binary_search(&v) {
                    p += w * s.deltas[i];
                }
            }
            *o = p;
        }
        Ok(())
    }

    /// Convenience for set-up and tests: blends onto `neutral`'s positions into a new mesh.
    pub fn blended_mesh(&self, weights: &[f32], neutral: &Mesh) -> Result<Mesh, BlendError> {
        let mut out = neutral.clone();
        self.blend_into(weights, &neutral.positions, &mut out.positions)?;
        Ok(out)
    }
}

/// The f32 `d` for which `n + d` (in f32) comes closest to `e`: the rounded difference when
/// that reproduces `e` bitwise (the common case), else the best of its neighbours. An exact `d`
/// does not always exist: when a coordinate crosses zero (ICT: 108 of the 57 618 moving
/// coordinates of jawOpen), `e - n` needs more mantissa bits than an f32 has, and `n + d` can
/// only land on the f32 grid of the larger operand. Then the result is within one ulp of `n`.
fn best_delta(n: f32, e: f32) -> f32 {
    let d0 = e - n;
    let err = |d: f32| ((n + d) as f64 - e as f64).abs();
    if err(d0) == 0.0 {
        return d0;
    }
    let mut best = d0;
    let (mut lo, mut hi) = (d0, d0);
    for _ in 0..4 {
        lo = step(lo, -1);
        hi = step(hi, 1);
        for d in [lo, hi] {
            if err(d) < err(best) {
                best = d;
            }
        }
    }
    best
}

/// The f32 one ulp towards +∞ (`dir > 0`) or −∞ from a finite `x` (what `f32::next_up` does,
/// which needs a newer Rust than the crate's MSRV).
fn step(x: f32, dir: i32) -> f32 {
    if x == 0.0 {
        let tiny = f32::from_bits(1);
        return if dir > 0 { tiny } else { -tiny };
    }
    let bits = x.to_bits();
    let away_from_zero = (x > 0.0) == (dir > 0);
    f32::from_bits(if away_from_zero { bits + 1 } else { bits - 1 })
}

struct Reader<'a> {
    bytes: &'a [u8],
    at: usize,
}

impl<'a> Reader<'a> {
    fn left(&self) -> usize {
        self.bytes.len() - self.at
    }
    fn take(&mut self, n: usize) -> Result<&'a [u8], FormatError> {
        if n > self.left() {
            return Err(FormatError::Truncated { offset: self.at });
        }
        let s = &self.bytes[self.at..self.at + n];
        self.at += n;
        Ok(s)
    }
    fn u16(&mut self) -> Result<u16, FormatError> {
        let b = self.take(2)?;
        Ok(u16::from_le_bytes([b[0], b[1]]))
    }
    fn u32(&mut self) -> Result<u32, FormatError> {
        let b = self.take(4)?;
        Ok(u32::from_le_bytes([b[0], b[1], b[2], b[3]]))
    }
    fn f32(&mut self) -> Result<f32, FormatError> {
        self.u32().map(f32::from_bits)
    }
}

/// What is wrong with a `.fbbs` byte stream, and at which byte offset.
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
pub enum FormatError {
    /// The stream ends before a field that starts at `offset` (or a count promises more records
    /// than the bytes left can hold).
    Truncated { offset: usize },
    /// The first four bytes are not `FBBS`.
    BadMagic,
    /// A version this code does not read.
    UnsupportedVersion(u32),
    /// The metres-per-unit field is not a positive finite number.
    BadScale { offset: usize },
    /// A shape name that is not UTF-8.
    BadName { offset: usize },
    /// A vertex index `>=` the vertex count.
    IndexOutOfRange { shape: usize, offset: usize },
    /// Vertex indices of a shape that are not strictly increasing.
    IndicesNotIncreasing { shape: usize, offset: usize },
    /// A delta that is NaN or infinite.
    NonFinite { shape: usize, offset: usize },
    /// Bytes after the last shape.
    TrailingBytes { offset: usize },
}

impl fmt::Display for FormatError {
    fn fmt(&self, f: &mut fmt::Formatter<'_>) -> fmt::Result {
        match self {
            FormatError::Truncated { offset } => write!(f, "truncated at byte {offset}"),
            FormatError::BadMagic => write!(f, "expected magic `FBBS`"),
            FormatError::UnsupportedVersion(v) => {
                write!(f, "version {v} is not supported (expected {VERSION})")
            }
            FormatError::BadScale { offset } => write!(
                f,
                "byte {offset}: expected a positive finite metres-per-unit"
            ),
            FormatError::BadName { offset } => {
                write!(f, "byte {offset}: shape name is not UTF-8")
            }
            FormatError::IndexOutOfRange { shape, offset } => write!(
                f,
                "shape {shape}, byte {offset}: vertex index beyond the vertex count"
            ),
            FormatError::IndicesNotIncreasing { shape, offset } => write!(
                f,
                "shape {shape}, byte {offset}: vertex indices must be strictly increasing"
            ),
            FormatError::NonFinite { shape, offset } => {
                write!(f, "shape {shape}, byte {offset}: delta is not finite")
            }
            FormatError::TrailingBytes { offset } => {
                write!(f, "unexpected bytes after the last shape at byte {offset}")
            }
        }
    }
}

/// Why a `.fbbs` file could not be loaded.
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
pub enum LoadErrorKind {
    Io(std::io::ErrorKind),
    Format(FormatError),
}

/// A `.fbbs` file that could not be loaded: which file and why.
#[derive(Debug, Clone, PartialEq, Eq)]
pub struct BlendshapeLoadError {
    pub path: PathBuf,
    pub kind: LoadErrorKind,
}

impl fmt::Display for BlendshapeLoadError {
    fn fmt(&self, f: &mut fmt::Formatter<'_>) -> fmt::Result {
        match &self.kind {
            LoadErrorKind::Io(k) => {
                write!(f, "{}: cannot read the file ({k})", self.path.display())
            }
            LoadErrorKind::Format(e) => write!(f, "{}: {e}", self.path.display()),
        }
    }
}

impl std::error::Error for BlendshapeLoadError {}

/// A per-frame call with buffers of the wrong size.
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
pub enum BlendError {
    /// `weights` must have one entry per shape.
    WeightCount { expected: usize, got: usize },
    /// `neutral` must have one position per mesh vertex.
    NeutralLength { expected: usize, got: usize },
    /// `out` must match the mesh (`blend_into`) or `vertex_ids` (`sample_into`).
    OutLength { expected: usize, got: usize },
    /// A requested vertex id beyond the mesh.
    VertexOutOfRange { vertex: u32 },
}

impl fmt::Display for BlendError {
    fn fmt(&self, f: &mut fmt::Formatter<'_>) -> fmt::Result {
        match self {
            BlendError::WeightCount { expected, got } => {
                write!(f, "expected {expected} weights, got {got}")
            }
            BlendError::NeutralLength { expected, got } => {
                write!(f, "expected {expected} neutral positions, got {got}")
            }
            BlendError::OutLength { expected, got } => {
                write!(f, "expected an output buffer of {expected}, got {got}")
            }
            BlendError::VertexOutOfRange { vertex } => {
                write!(f, "vertex {vertex} is beyond the mesh")
            }
        }
    }
}

impl std::error::Error for BlendError {}

#[cfg(test)]
mod tests {
    use super::*;

    fn small() -> (Vec<Vec3>, Blendshapes) {
        let neutral = vec![Vec3::ZERO, Vec3::ONE, Vec3::new(10.0, -3.0, 0.125)];
        let a = vec![
            Vec3::ZERO,
            Vec3::new(1.0, 2.0, 1.0),
            Vec3::new(10.1, -3.0, 0.1),
        ];
        let b = vec![
            Vec3::new(0.0, 0.0, -1.0),
            Vec3::ONE,
            Vec3::new(10.0, -3.0, 0.125),
        ];
        let bs =
            Blendshapes::from_meshes(&neutral, &[("a".into(), a), ("b".into(), b)], 0.01).unwrap();
        (neutral, bs)
    }

    #[test]
    fn round_trips_and_blends() {
        let (neutral, bs) = small();
        assert_eq!(bs.shapes()[0].indices, vec![1, 2]);
        assert_eq!(bs.shapes()[1].indices, vec![0]);
        let bytes = bs.to_bytes();
        assert_eq!(Blendshapes::parse(&bytes).unwrap(), bs);
        let mut out = vec![Vec3::ZERO; 3];
        bs.blend_into(&[1.0, 0.0], &neutral, &mut out).unwrap();
        assert_eq!(out[2], Vec3::new(10.1, -3.0, 0.1));
        bs.blend_into(&[0.5, 2.0], &neutral, &mut out).unwrap();
        assert_eq!(out[0], Vec3::new(0.0, 0.0, -2.0));
        assert_eq!(out[1], Vec3::new(1.0, 1.5, 1.0));
        let mut s = [Vec3::ZERO; 2];
        bs.sample_into(&[0.5, 2.0], &[1, 0], &neutral, &mut s)
            .unwrap();
        assert_eq!(s, [out[1], out[0]]);
    }

    #[test]
    fn every_truncation_is_an_error_not_a_panic() {
        let (_, bs) = small();
        let bytes = bs.to_bytes();
        for n in 0..bytes.len() {
            assert!(Blendshapes::parse(&bytes[..n]).is_err(), "prefix {n}");
        }
        let mut long = bytes.clone();
        long.push(0);
        assert_eq!(
            Blendshapes::parse(&long),
            Err(FormatError::TrailingBytes {
                offset: bytes.len()
            })
        );
    }

    #[test]
    fn header_and_record_errors_name_the_offset() {
        let (_, bs) = small();
        let bytes = bs.to_bytes();
        let mut bad = bytes.clone();
        bad[0] = b'X';
        assert_eq!(Blendshapes::parse(&bad), Err(FormatError::BadMagic));
        let mut bad = bytes.clone();
        bad[4] = 2;
        assert_eq!(
            Blendshapes::parse(&bad),
            Err(FormatError::UnsupportedVersion(2))
        );
        // Header 20 bytes, then name len 2 + "a" (1) + count 4: first index at 27.
        let mut bad = bytes.clone();
        bad[27..31].copy_from_slice(&7u32.to_le_bytes());
        assert_eq!(
            Blendshapes::parse(&bad),
            Err(FormatError::IndexOutOfRange {
                shape: 0,
                offset: 27
            })
        );
        let mut bad = bytes.clone();
        bad[43..47].copy_from_slice(&1u32.to_le_bytes());
        assert_eq!(
            Blendshapes::parse(&bad),
            Err(FormatError::IndicesNotIncreasing {
                shape: 0,
                offset: 43
            })
        );
        let mut bad = bytes.clone();
        bad[16..20].copy_from_slice(&u32::MAX.to_le_bytes());
        assert_eq!(
            Blendshapes::parse(&bad),
            Err(FormatError::Truncated { offset: 20 })
        );
    }

    #[test]
    fn wrong_buffer_sizes_are_errors() {
        let (neutral, bs) = small();
        let mut out = vec![Vec3::ZERO; 3];
        assert_eq!(
            bs.blend_into(&[1.0], &neutral, &mut out),
            Err(BlendError::WeightCount {
                expected: 2,
                got: 1
            })
        );
        assert_eq!(
            bs.blend_into(&[1.0, 0.0], &neutral, &mut out[..2]),
            Err(BlendError::OutLength {
                expected: 3,
                got: 2
            })
        );
        let mut s = [Vec3::ZERO; 1];
        assert_eq!(
            bs.sample_into(&[1.0, 0.0], &[3], &neutral, &mut s),
            Err(BlendError::VertexOutOfRange { vertex: 3 })
        );
    }

    #[test]
    fn best_delta_is_exact_where_possible_and_one_ulp_off_otherwise() {
        for (n, e) in [
            (10.0f32, 10.1f32),
            (0.3, -7.25),
            (1e-3, 12.5),
            (-4.2, -4.2000003),
        ] {
            let d = best_delta(n, e);
            assert_eq!((n + d).to_bits(), e.to_bits());
        }
        // ICT browDown_L vertex 5310, y: crosses zero; no f32 delta reproduces it exactly.
        let (n, e) = (-0.000201692f32, 0.000461309f32);
        let d = best_delta(n, e);
        assert!(((n + d).to_bits() as i64 - e.to_bits() as i64).abs() <= 1);
    }
}
