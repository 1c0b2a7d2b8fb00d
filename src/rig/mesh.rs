//! A triangle mesh as the geometry layer sees it: positions and triangles, nothing else — and
//! the loaders that make one from an OBJ or a glTF/GLB file.
//!
//! Set-up only: loading allocates freely and is never on the per-frame path.
//!
//! # Vertex numbering is kept
//!
//! Rig files, ICT-FaceKit's `vertex_indices.json` and MediaPipe's landmark numbering all name
//! vertices by their position in the file (the n-th `v` line of an OBJ, the n-th element of a glTF
//! POSITION accessor). So the loaders keep that numbering exactly: vertex `i` of the [`Mesh`] is the
//! file's vertex `i`, including vertices no face uses. That is why the OBJ reader below reads `v`
//! and `f` lines itself instead of going through `tobj`: `tobj` builds one model per
//! `usemtl`/`g` group and renumbers each model's vertices in order of first use, which would scatter
//! the ICT mesh (13 material groups) and lose every landmark id.

use std::fmt;
use std::path::{Path, PathBuf};

use glam::Vec3;

/// A triangle mesh in the rig's own units (converted to metres by the rig loader).
///
/// Quads and n-gons are triangulated on load, so every consumer (clustering, geodesics, LBS,
/// file sinks) sees triangles only.
#[derive(Debug, Clone, Default, PartialEq)]
pub struct Mesh {
    /// Vertex positions.
    pub positions: Vec<Vec3>,
    /// Triangles as indices into `positions`; every index is `< positions.len()`.
    pub triangles: Vec<[u32; 3]>,
}

impl Mesh {
    /// Number of vertices.
    pub fn vertex_count(&self) -> usize {
        self.positions.len()
    }

    /// Joins vertices that sit at bitwise-identical positions (UV or normal seams: glTF splits a
    /// vertex wherever its texture coordinates differ) by appending one zero-area triangle
    /// `[a, b, b]` per duplicate `b` of a first occurrence `a`. Vertex ids and positions stay as
    /// they are (the renderer addresses them), but every edge-graph consumer (mask geodesics,
    /// clustering) now sees the zero-length edge `a`–`b` and so walks across the seam instead of
    /// treating each UV island as a separate surface. Returns the number of stitches added.
    pub fn stitch_seams(&mut self) -> usize {
        let mut first: std::collections::HashMap<[u32; 3], u32> =
            std::collections::HashMap::with_capacity(self.positions.len());
        let mut added = 0;
        for (v, p) in self.positions.iter().enumerate() {
            let key = p.to_array().map(f32::to_bits);
            match first.get(&key) {
                Some(&a) => {
                    self.triangles.push([a, v as u32, v as u32]);
                    added += 1;
                }
                None => {
                    first.insert(key, v as u32);
                }
            }
        }
        added
    }

    /// Loads an OBJ, GLB or glTF file, chosen by extension (`.obj`, `.glb`, `.gltf`).
    ///
    /// For glTF files `gltf_mesh` names the mesh to take (`None`: the file must hold exactly one
    /// mesh); it is ignored for OBJ.
    pub fn load(path: &Path, gltf_mesh: Option<&str>) -> Result<Mesh, MeshError> {
        let ext = path
            .extension()
            .and_then(|e| e.to_str())
            .map(str::to_ascii_lowercase)
            .unwrap_or_default();
        match ext.as_str() {
            "obj" => Mesh::load_obj(path),
            "glb" | "gltf" => Mesh::load_gltf(path, gltf_mesh),
            _ => Err(MeshError::new(path, MeshErrorKind::UnknownFormat)),
        }
    }

    /// Loads an OBJ file: every `v` line in order (only x, y, z are read), every `f` line
    /// fan-triangulated (`a b c d` → `a b c`, `a c d`). Negative (relative) indices are resolved
    /// as the OBJ format says. Other statements (`vt`, `vn`, `usemtl`, `g`, `o`, `s`, `mtllib`, …)
    /// are ignored.
    pub fn load_obj(path: &Path) -> Result<Mesh, MeshError> {
        let text = std::fs::read_to_string(path)
            .map_err(|e| MeshError::new(path, MeshErrorKind::Io(e.kind())))?;
        Mesh::parse_obj(&text).map_err(|kind| MeshError::new(path, kind))
    }

    /// Parses OBJ text (see [`Mesh::load_obj`]).
    pub fn parse_obj(text: &str) -> Result<Mesh, MeshErrorKind> {
        let mut positions = Vec::new();
        let mut faces: Vec<(usize, Vec<i64>)> = Vec::new();
        for (n, line) in text.lines().enumerate() {
            let line_no = n + 1;
            let mut it = line.split_ascii_whitespace();
            match it.next() {
                Some("v") => {
                    let mut xyz = [0.0f32; 3];
                    for c in &mut xyz {
                        let s = it
                            .next()
                            .ok_or(MeshErrorKind::BadVertex { line: line_no })?;
                        *c = s
                            .parse::<f32>()
                            .ok()
                            .filter(|v| v.is_finite())
                            .ok_or(MeshErrorKind::BadVertex { line: line_no })?;
                    }
                    positions.push(Vec3::from_array(xyz));
                }
                Some("f") => {
                    let mut idx = Vec::with_capacity(4);
                    for corner in it {
                        let v = corner.split('/').next().unwrap_or("");
                        let v: i64 = v
                            .parse()
                            .map_err(|_| MeshErrorKind::BadFace { line: line_no })?;
                        idx.push(v);
                    }
                    if idx.len() < 3 {
                        return Err(MeshErrorKind::BadFace { line: line_no });
                    }
                    // Relative indices refer to the vertices read so far.
                    faces.push((line_no, resolve_relative(idx, positions.len())));
                }
                _ => {}
            }
        }
        let count = positions.len();
        let mut triangles = Vec::with_capacity(faces.len() * 2);
        for (line, idx) in faces {
            let mut zero_based = Vec::with_capacity(idx.len());
            for v in idx {
                if v < 1 || v as u64 > count as u64 {
                    return Err(MeshErrorKind::FaceIndexOutOfRange { line, index: v });
                }
                zero_based.push((v - 1) as u32);
            }
            for k in 1..zero_based.len() - 1 {
                triangles.push([zero_based[0], zero_based[k], zero_based[k + 1]]);
            }
        }
        if count == 0 {
            return Err(MeshErrorKind::Empty);
        }
        Ok(Mesh {
            positions,
            triangles,
        })
    }

    /// Loads the named mesh of a GLB (or a glTF whose buffers are embedded or in a `.bin`
    /// beside it): all primitives of that mesh merged into one vertex list (primitive after
    /// primitive, each primitive's POSITION accessor in order), triangles only (a primitive with
    /// another mode is an error). **Node transforms are not applied**: the mesh comes out in its
    /// own mesh space, which is what a renderer deforming that mesh by vertex index expects; a rig
    /// file corrects units and axes with `units`/`up`.
    pub fn load_gltf(path: &Path, mesh_name: Option<&str>) -> Result<Mesh, MeshError> {
        let err = |kind| MeshError::new(path, kind);
        let bytes =
            std::fs::read(path).map_err(|e| MeshError::new(path, MeshErrorKind::Io(e.kind())))?;
        let gltf = gltf::Gltf::from_slice(&bytes).map_err(|_| err(MeshErrorKind::BadGltf))?;
        let mut buffers: Vec<Vec<u8>> = Vec::new();
        for buffer in gltf.buffers() {
            let data = match buffer.source() {
                gltf::buffer::Source::Bin => {
                    gltf.blob.clone().ok_or(err(MeshErrorKind::MissingBuffer))?
                }
                gltf::buffer::Source::Uri(uri) => {
                    if uri.starts_with("data:") {
                        return Err(err(MeshErrorKind::MissingBuffer));
                    }
                    let p = path.parent().unwrap_or(Path::new(".")).join(uri);
                    std::fs::read(&p).map_err(|_| err(MeshErrorKind::MissingBuffer))?
                }
            };
            if data.len() < buffer.length() {
                return Err(err(MeshErrorKind::MissingBuffer));
            }
            buffers.push(data);
        }
        let meshes: Vec<gltf::Mesh> = gltf.meshes().collect();
        let mesh = match mesh_name {
            Some(name) => meshes
                .iter()
                .find(|m| m.name() == Some(name))
                .ok_or(err(MeshErrorKind::NoSuchMesh))?,
            None if meshes.len() == 1 => &meshes[0],
            None => return Err(err(MeshErrorKind::NoSuchMesh)),
        };
        let mut out = Mesh::default();
        for prim in mesh.primitives() {
            if prim.mode() != gltf::mesh::Mode::Triangles {
                return Err(err(MeshErrorKind::NotTriangles));
            }
            let reader = prim.reader(|b| buffers.get(b.index()).map(|d| d.as_slice()));
            let base = out.positions.len() as u32;
            let positions = reader
                .read_positions()
                .ok_or(err(MeshErrorKind::MissingBuffer))?;
            out.positions.extend(positions.map(Vec3::from_array));
            let count = out.positions.len() as u32 - base;
            match reader.read_indices() {
                Some(ind) => {
                    let ind: Vec<u32> = ind.into_u32().collect();
                    if ind.len() % 3 != 0 {
                        return Err(err(MeshErrorKind::NotTriangles));
                    }
                    for t in ind.chunks_exact(3) {
                        if t.iter().any(|&i| i >= count) {
                            return Err(err(MeshErrorKind::FaceIndexOutOfRange {
                                line: 0,
                                index: i64::from(t.iter().copied().max().unwrap_or(0)),
                            }));
                        }
                        out.triangles.push([base + t[0], base + t[1], base + t[2]]);
                    }
                }
                None => {
                    for k in (0..count / 3 * 3).step_by(3) {
                        out.triangles.push([base + k, base + k + 1, base + k + 2]);
                    }
                }
            }
        }
        if out.positions.is_empty() {
            return Err(err(MeshErrorKind::Empty));
        }
        if out.positions.iter().any(|p| !p.is_finite()) {
            return Err(err(MeshErrorKind::BadGltf));
        }
        Ok(out)
    }
}

fn resolve_relative(idx: Vec<i64>, read_so_far: usize) -> Vec<i64> {
    idx.into_iter()
        .map(|v| if v < 0 { read_so_far as i64 + 1 + v } else { v })
        .collect()
}

/// A mesh file that could not be loaded: which file, and what was wrong.
#[derive(Debug, Clone, PartialEq, Eq)]
pub struct MeshError {
    pub path: PathBuf,
    pub kind: MeshErrorKind,
}

impl MeshError {
    fn new(path: &Path, kind: MeshErrorKind) -> MeshError {
        MeshError {
            path: path.to_path_buf(),
            kind,
        }
    }
}

/// What was wrong with a mesh file.
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
pub enum MeshErrorKind {
    /// The file could not be read.
    Io(std::io::ErrorKind),
    /// The extension is none of `.obj`, `.glb`, `.gltf`.
    UnknownFormat,
    /// An OBJ `v` line without three finite numbers.
    BadVertex { line: usize },
    /// An OBJ `f` line with fewer than three corners or a corner that is not an integer.
    BadFace { line: usize },
    /// A face corner that names no vertex (`line` is 0 for glTF).
    FaceIndexOutOfRange { line: usize, index: i64 },
    /// No vertices at all.
    Empty,
    /// The glTF/GLB container or JSON is malformed.
    BadGltf,
    /// A glTF buffer (GLB BIN chunk or `.bin` file) is missing or shorter than declared.
    MissingBuffer,
    /// The named glTF mesh does not exist (or no name was given and the file has several).
    NoSuchMesh,
    /// A glTF primitive that is not a triangle list.
    NotTriangles,
}

impl fmt::Display for MeshErrorKind {
    fn fmt(&self, f: &mut fmt::Formatter<'_>) -> fmt::Result {
        match self {
            MeshErrorKind::Io(k) => write!(f, "cannot read the file ({k})"),
            MeshErrorKind::UnknownFormat => {
                write!(
                    f,
                    "unknown mesh format: expected a .obj, .glb or .gltf file"
                )
            }
            MeshErrorKind::BadVertex { line } => {
                write!(
                    f,
                    "line {line}: expected `v x y z` with three finite numbers"
                )
            }
            MeshErrorKind::BadFace { line } => {
                write!(
                    f,
                    "line {line}: expected `f` with at least three vertex indices"
                )
            }
            MeshErrorKind::FaceIndexOutOfRange { line, index } => {
                write!(f, "line {line}: face index {index} names no vertex")
            }
            MeshErrorKind::Empty => write!(f, "the file holds no vertices"),
            MeshErrorKind::BadGltf => write!(f, "malformed glTF/GLB"),
            MeshErrorKind::MissingBuffer => write!(f, "a glTF buffer is missing or too short"),
            MeshErrorKind::NoSuchMesh => write!(f, "no such glTF mesh"),
            MeshErrorKind::NotTriangles => write!(f, "a glTF primitive is not a triangle list"),
        }
    }
}

impl fmt::Display for MeshError {
    fn fmt(&self, f: &mut fmt::Formatter<'_>) -> fmt::Result {
        write!(f, "{}: {}", self.path.display(), self.kind)
    }
}

impl std::error::Error for MeshError {}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn obj_keeps_vertex_numbering_and_triangulates_quads() {
        let text = "v 0 0 0\nv 1 0 0\nv 1 1 0\nv 0 1 0\nv 9 9 9\nusemtl a\nf 4/1 3/2 2/3 1/4\nf -3 -2 -1\n";
        let m = Mesh::parse_obj(text).unwrap();
        assert_eq!(m.vertex_count(), 5);
        assert_eq!(m.positions[4], Vec3::splat(9.0));
        assert_eq!(m.triangles, vec![[3, 2, 1], [3, 1, 0], [2, 3, 4]]);
    }

    #[test]
    fn seams_are_stitched_with_zero_area_triangles() {
        let text = "v 0 0 0\nv 1 0 0\nv 0 1 0\nv 1 0 0\nv 1 1 0\nf 1 2 3\nf 4 5 3\n";
        let mut m = Mesh::parse_obj(text).unwrap();
        assert_eq!(m.stitch_seams(), 1);
        assert_eq!(m.triangles.last(), Some(&[1, 3, 3]));
        assert_eq!(m.vertex_count(), 5);
    }

    #[test]
    fn obj_errors_say_the_line() {
        assert_eq!(
            Mesh::parse_obj("v 0 0\n"),
            Err(MeshErrorKind::BadVertex { line: 1 })
        );
        assert_eq!(
            Mesh::parse_obj("v 0 0 0\nf 1 2\n"),
            Err(MeshErrorKind::BadFace { line: 2 })
        );
        assert_eq!(
            Mesh::parse_obj("v 0 0 0\n\nf 1 1 7\n"),
            Err(MeshErrorKind::FaceIndexOutOfRange { line: 3, index: 7 })
        );
        assert_eq!(Mesh::parse_obj("# nothing\n"), Err(MeshErrorKind::Empty));
    }
}
