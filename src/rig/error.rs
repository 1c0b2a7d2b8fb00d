//! The one error type of rig loading: which rig file, which key, what was expected.

use std::fmt;
use std::path::PathBuf;

use super::MeshError;

/// A rig file that could not be loaded. `Display` reads `file: key: problem`, e.g.
/// `configs/rigs/ict.toml: feature_points[3].vertex: vertex 30000 is out of range (the mesh has 26719 vertices)`.
#[derive(Debug, Clone, PartialEq)]
pub struct RigError {
    /// The rig file.
    pub file: PathBuf,
    /// The key in the rig file, as a TOML path (`feature_points[3].vertex`, `markers.Face_Chin`);
    /// empty when the problem is the whole file (unreadable, not TOML).
    pub key: String,
    /// What was wrong.
    pub kind: RigErrorKind,
}

/// What was wrong in a rig file.
#[derive(Debug, Clone, PartialEq)]
pub enum RigErrorKind {
    /// The rig file could not be read.
    Io(std::io::ErrorKind),
    /// Not valid TOML or not the rig schema (a missing or unknown key, a wrong type, a duplicate
    /// key such as a marker label mapped twice); the message is the TOML parser's, with line and
    /// column.
    Toml(String),
    /// The mesh file named by `mesh` could not be loaded (missing file, bad contents).
    Mesh(MeshError),
    /// A vertex index that is not below the mesh's vertex count.
    VertexOutOfRange { index: u32, count: usize },
    /// A range selector whose start is after its end.
    BadRange { start: u32, end: u32 },
    /// A feature point name that no `feature_points` entry has.
    UnknownFeaturePoint(String),
    /// Two `feature_points` entries with the same name.
    DuplicateFeaturePoint(String),
    /// A feature point whose vertex is not in the face mask.
    FeaturePointOutsideMask { name: String, vertex: u32 },
    /// Two feature points on the same vertex.
    SharedVertex { vertex: u32 },
    /// A feature point with both or neither of `vertex` and `position`.
    VertexOrPosition,
    /// A tag name that is not one of `rig::Tags::NAMED`.
    UnknownTag(String),
    /// `units` is not one of mm, cm, m, inch (or `scale` is not a positive number, or both given).
    BadUnits(String),
    /// `up` is not `+y` or `+z`.
    BadUp(String),
    /// A half-space that does not read `x|y|z >|< number`.
    BadHalfSpace(String),
    /// A number that must be finite (and, for distances, positive).
    BadNumber,
    /// `nearest_fp` used in the mask (it needs the mask to be known first).
    NearestFpInMask,
    /// The mask selects no vertex.
    EmptyMask,
    /// Fewer than 3 stable feature points: head stabilisation needs a rigid frame.
    TooFewStable { got: usize },
    /// A `[jaw]` vertex that is also in the mask (the jaw's parts are outside it).
    JawInMask { vertex: u32 },
    /// `[jaw]` names no driver feature point.
    NoJawDrivers,
    /// `[sockets] mouth` in a rig with `[jaw]` (whose `socket` key sets the mouth socket).
    SocketWithJaw,
}

impl fmt::Display for RigErrorKind {
    fn fmt(&self, f: &mut fmt::Formatter<'_>) -> fmt::Result {
        match self {
            RigErrorKind::Io(k) => match k {
                std::io::ErrorKind::NotFound => write!(f, "cannot read the rig file: no such file"),
                std::io::ErrorKind::PermissionDenied => {
                    write!(f, "cannot read the rig file: permission denied")
                }
                k => write!(f, "cannot read the rig file ({k})"),
            },
            RigErrorKind::Toml(m) => write!(f, "{}", m.trim_end()),
            RigErrorKind::Mesh(e) => write!(f, "cannot load the mesh: {e}"),
            RigErrorKind::VertexOutOfRange { index, count } => write!(
                f,
                "vertex {index} is out of range (the mesh has {count} vertices)"
            ),
            RigErrorKind::BadRange { start, end } => {
                write!(f, "range [{start}, {end}]: expected start <= end")
            }
            RigErrorKind::UnknownFeaturePoint(n) => {
                write!(f, "unknown feature point `{n}` (not in feature_points)")
            }
            RigErrorKind::DuplicateFeaturePoint(n) => {
                write!(f, "feature point `{n}` is defined twice")
            }
            RigErrorKind::FeaturePointOutsideMask { name, vertex } => write!(
                f,
                "feature point `{name}` (vertex {vertex}) is outside the face mask"
            ),
            RigErrorKind::SharedVertex { vertex } => {
                write!(f, "vertex {vertex} is already another feature point")
            }
            RigErrorKind::VertexOrPosition => {
                write!(f, "expected exactly one of `vertex` or `position`")
            }
            RigErrorKind::UnknownTag(t) => {
                let names: Vec<&str> = super::Tags::NAMED.iter().map(|(n, _)| *n).collect();
                write!(f, "unknown tag `{t}` (expected one of {})", names.join(", "))
            }
            RigErrorKind::BadUnits(u) => write!(
                f,
                "bad units `{u}`: expected units = \"mm\" | \"cm\" | \"m\" | \"inch\", or scale = <positive metres per unit>, not both"
            ),
            RigErrorKind::BadUp(u) => write!(f, "bad up axis `{u}`: expected \"+y\" or \"+z\""),
            RigErrorKind::BadHalfSpace(s) => write!(
                f,
                "bad half-space `{s}`: expected `x|y|z > number` or `x|y|z < number`"
            ),
            RigErrorKind::BadNumber => write!(f, "expected a finite (positive) number"),
            RigErrorKind::NearestFpInMask => {
                write!(f, "nearest_fp may only be used in [[tags]], not in the mask")
            }
            RigErrorKind::EmptyMask => write!(f, "the mask selects no vertex"),
            RigErrorKind::TooFewStable { got } => write!(
                f,
                "{got} stable feature points: expected at least 3 (stable = true) for head stabilisation"
            ),
            RigErrorKind::JawInMask { vertex } => write!(
                f,
                "vertex {vertex} is in the mask: the jaw's parts must be outside it"
            ),
            RigErrorKind::NoJawDrivers => {
                write!(f, "expected at least one driver feature point")
            }
            RigErrorKind::SocketWithJaw => write!(
                f,
                "the rig has a [jaw]: set its mouth socket's depth with `[jaw] socket`, not here"
            ),
        }
    }
}

impl fmt::Display for RigError {
    fn fmt(&self, f: &mut fmt::Formatter<'_>) -> fmt::Result {
        if self.key.is_empty() {
            write!(f, "{}: {}", self.file.display(), self.kind)
        } else {
            write!(f, "{}: {}: {}", self.file.display(), self.key, self.kind)
        }
    }
}

impl std::error::Error for RigError {}
