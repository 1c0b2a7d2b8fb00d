//! The loaded [`Rig`] and its TOML loader (format: docs/rigs.md). Set-up only; the per-frame
//! path reads the finished `Rig` (e.g. [`Rig::fp_for_label`], a hash lookup without allocation).

use std::collections::{BTreeMap, HashMap};
use std::path::{Path, PathBuf};

use glam::Vec3;
use serde::Deserialize;

use super::error::{RigError, RigErrorKind};
use super::select::{self, Context, Selector};
use super::{Mesh, Tags};

#[derive(Debug, Deserialize)]
#[serde(deny_unknown_fields)]
struct RigFile {
    name: String,
    mesh: String,
    gltf_mesh: Option<String>,
    units: Option<String>,
    scale: Option<f32>,
    up: Option<String>,
    #[serde(default)]
    stitch_seams: bool,
    feature_points: Vec<FpFile>,
    #[serde(default)]
    markers: BTreeMap<String, String>,
    mask: MaskFile,
    #[serde(default)]
    tags: Vec<TagRule>,
    jaw: Option<JawFile>,
    sockets: Option<SocketsFile>,
}

/// `[sockets]`: how deep the cuts between the lips and between the lids follow their rims
/// (docs/rigs.md).
#[derive(Debug, Deserialize)]
#[serde(deny_unknown_fields)]
struct SocketsFile {
    #[serde(default)]
    mouth: f32,
    #[serde(default)]
    eyes: f32,
    #[serde(default)]
    harmonic: bool,
}

/// `[jaw]`: parts outside the mask that turn with the lower jaw (docs/rigs.md).
#[derive(Debug, Deserialize)]
#[serde(deny_unknown_fields)]
struct JawFile {
    select: Vec<Selector>,
    pivot: [f32; 3],
    axis: [f32; 3],
    drivers: Vec<String>,
    #[serde(default = "one")]
    gain: f32,
    #[serde(default)]
    socket: f32,
}

fn one() -> f32 {
    1.0
}

#[derive(Debug, Deserialize)]
#[serde(deny_unknown_fields)]
struct FpFile {
    name: String,
    vertex: Option<u32>,
    position: Option<[f32; 3]>,
    #[serde(default)]
    tags: Vec<String>,
    #[serde(default)]
    stable: bool,
}

#[derive(Debug, Deserialize)]
#[serde(deny_unknown_fields)]
struct MaskFile {
    include: Vec<Selector>,
    #[serde(default)]
    exclude: Vec<Selector>,
}

#[derive(Debug, Deserialize)]
#[serde(deny_unknown_fields)]
struct TagRule {
    tag: String,
    select: Vec<Selector>,
}

/// One feature point of a rig.
#[derive(Debug, Clone, PartialEq)]
pub struct FeaturePoint {
    /// Name, the same on every rig for the same anatomical spot (`BrowInnerL`, …).
    pub name: String,
    /// The mesh vertex it sits on.
    pub vertex: u32,
    /// Its neutral position: `mesh.positions[vertex]`, metres, Y-up.
    pub position: Vec3,
    /// Its region tags.
    pub tags: Tags,
    /// True for points used for head stabilisation (bone that expressions barely move).
    pub stable: bool,
}

/// A loaded, validated rig: mesh in metres and Y-up, feature points, marker-label map, face mask
/// and region tags. Every index in it is valid for `mesh`.
#[derive(Debug, Clone, PartialEq)]
pub struct Rig {
    /// The rig's `name`.
    pub name: String,
    /// The rig file it was loaded from.
    pub file: PathBuf,
    /// The mesh file (resolved relative to the rig file).
    pub mesh_file: PathBuf,
    /// The mesh, converted to metres and Y-up (face toward +Z on the shipped rigs). Vertex ids
    /// are the mesh file's.
    pub mesh: Mesh,
    /// Metres per unit of the mesh file (0.01 for a centimetre mesh).
    pub metres_per_unit: f32,
    /// The feature points, in file order.
    pub feature_points: Vec<FeaturePoint>,
    /// Mocap marker label → index into `feature_points`.
    pub label_to_fp: HashMap<String, usize>,
    /// Vertices that may move, sorted ascending.
    pub mask: Vec<u32>,
    /// Per vertex: is it in `mask`.
    pub in_mask: Vec<bool>,
    /// Per vertex region tags (`Tags::NONE` outside the mask).
    pub vertex_tags: Vec<Tags>,
    /// Per feature point region tags (same order as `feature_points`).
    pub fp_tags: Vec<Tags>,
    /// Indices into `feature_points` of the stable points, ascending.
    pub stable: Vec<usize>,
    /// The parts that turn with the lower jaw (`[jaw]`; `None`: the avatar has none).
    pub jaw: Option<JawParts>,
    /// How deep the mouth and eye sockets follow the lip and lid rims (`[sockets]`).
    pub sockets: Sockets,
}

/// How deep (metres, over the mesh outside the mask) the mesh between the lips and between the
/// lids follows their rims (`[sockets]` in docs/rigs.md; 0 = still): the mouth socket of a rig
/// without `[jaw]` (with one, `[jaw] socket` sets it) and the eye sockets
/// ([`crate::deform::parts::socket`]).
#[derive(Debug, Clone, Copy, PartialEq, Default)]
pub struct Sockets {
    pub mouth: f32,
    pub eyes: f32,
    /// The cuts are filled harmonically from every rim vertex around them
    /// ([`crate::deform::parts::with_harmonic_fill`]) instead of following their nearest upper
    /// and lower rim vertex.
    pub harmonic: bool,
}

/// Parts of the mesh outside the mask that turn rigidly with the lower jaw about a hinge (ICT's
/// lower teeth, lower gums and tongue; docs/rigs.md `[jaw]`).
#[derive(Debug, Clone, PartialEq)]
pub struct JawParts {
    /// The vertices, ascending, none of them in the mask.
    pub vertices: Vec<u32>,
    /// A point on the hinge axis (metres, Y-up).
    pub pivot: Vec3,
    /// The hinge's direction (unit; a positive turn about it, right-handed, opens the mouth).
    pub axis: Vec3,
    /// Indices into `feature_points` whose turn about the hinge gives the jaw's.
    pub drivers: Vec<usize>,
    /// The jaw turns `gain` times the drivers' turn (skin turns less than the bone under it).
    pub gain: f32,
    /// How deep (metres, over the socket) the mouth socket follows the lip rims before its lower
    /// half turns with the jaw and its upper half stays (`socket`, in file units; 0 = the socket
    /// stays still): [`crate::deform::parts::socket`].
    pub socket: f32,
}

impl Rig {
    /// Loads and validates a rig file. See docs/rigs.md for the format; every failure is a
    /// [`RigError`] naming the file and the key.
    pub fn load(path: &Path) -> Result<Rig, RigError> {
        let err = |key: &str, kind| RigError {
            file: path.to_path_buf(),
            key: key.to_string(),
            kind,
        };
        let text =
            std::fs::read_to_string(path).map_err(|e| err("", RigErrorKind::Io(e.kind())))?;
        let file: RigFile =
            toml::from_str(&text).map_err(|e| err("", RigErrorKind::Toml(e.to_string())))?;

        // Units and axes first: cheap to check before loading a large mesh.
        let metres_per_unit = match (&file.units, file.scale) {
            (Some(u), None) => match u.as_str() {
                "mm" => 0.001,
                "cm" => 0.01,
                "m" => 1.0,
                "inch" | "in" => 0.0254,
                _ => return Err(err("units", RigErrorKind::BadUnits(u.clone()))),
            },
            (None, Some(s)) if s.is_finite() && s > 0.0 => s,
            (None, Some(s)) => return Err(err("scale", RigErrorKind::BadUnits(s.to_string()))),
            (Some(_), Some(_)) => {
                return Err(err(
                    "scale",
                    RigErrorKind::BadUnits("units and scale".into()),
                ))
            }
            (None, None) => return Err(err("units", RigErrorKind::BadUnits(String::new()))),
        };
        let z_up = match file.up.as_deref().unwrap_or("+y") {
            "+y" | "y" => false,
            "+z" | "z" => true,
            other => return Err(err("up", RigErrorKind::BadUp(other.to_string()))),
        };

        let mesh_file = path.parent().unwrap_or(Path::new(".")).join(&file.mesh);
        let mut raw = Mesh::load(&mesh_file, file.gltf_mesh.as_deref())
            .map_err(|e| err("mesh", RigErrorKind::Mesh(e)))?;
        if file.stitch_seams {
            raw.stitch_seams();
        }
        let n = raw.vertex_count();

        // Feature point names first: selectors may refer to them.
        let mut fp_names: Vec<String> = Vec::with_capacity(file.feature_points.len());
        for (i, fp) in file.feature_points.iter().enumerate() {
            if fp_names.contains(&fp.name) {
                return Err(err(
                    &format!("feature_points[{i}].name"),
                    RigErrorKind::DuplicateFeaturePoint(fp.name.clone()),
                ));
            }
            fp_names.push(fp.name.clone());
        }

        // Mask = union(include) − union(exclude), in the file's frame.
        let cx = Context {
            positions: &raw.positions,
            voronoi: None,
            fp_names: &fp_names,
        };
        let mut in_mask = vec![false; n];
        for (i, s) in file.mask.include.iter().enumerate() {
            select::apply(s, &cx, &mut in_mask)
                .map_err(|(k, e)| err(&format!("mask.include[{i}]{k}"), e))?;
        }
        let mut excluded = vec![false; n];
        for (i, s) in file.mask.exclude.iter().enumerate() {
            select::apply(s, &cx, &mut excluded)
                .map_err(|(k, e)| err(&format!("mask.exclude[{i}]{k}"), e))?;
        }
        for (m, x) in in_mask.iter_mut().zip(&excluded) {
            *m &= !x;
        }
        let mask: Vec<u32> = (0..n as u32).filter(|&v| in_mask[v as usize]).collect();
        if mask.is_empty() {
            return Err(err("mask", RigErrorKind::EmptyMask));
        }

        // Feature points: vertex or snapped position, inside the mask, distinct vertices.
        let mut fp_vertices: Vec<u32> = Vec::with_capacity(fp_names.len());
        let mut fp_tags = Vec::with_capacity(fp_names.len());
        for (i, fp) in file.feature_points.iter().enumerate() {
            let key = |k: &str| format!("feature_points[{i}].{k}");
            let vertex = match (fp.vertex, fp.position) {
                (Some(v), None) => {
                    if v as usize >= n {
                        return Err(err(
                            &key("vertex"),
                            RigErrorKind::VertexOutOfRange { index: v, count: n },
                        ));
                    }
                    if !in_mask[v as usize] {
                        return Err(err(
                            &key("vertex"),
                            RigErrorKind::FeaturePointOutsideMask {
                                name: fp.name.clone(),
                                vertex: v,
                            },
                        ));
                    }
                    v
                }
                (None, Some(p)) => {
                    let p = Vec3::from_array(p);
                    if !p.is_finite() {
                        return Err(err(&key("position"), RigErrorKind::BadNumber));
                    }
                    // Snapped to the nearest mask vertex, so it is inside the mask by construction.
                    *mask
                        .iter()
                        .min_by(|&&a, &&b| {
                            raw.positions[a as usize]
                                .distance_squared(p)
                                .total_cmp(&raw.positions[b as usize].distance_squared(p))
                        })
                        .expect("mask is not empty")
                }
                _ => return Err(err(&key("vertex"), RigErrorKind::VertexOrPosition)),
            };
            if fp_vertices.contains(&vertex) {
                return Err(err(&key("vertex"), RigErrorKind::SharedVertex { vertex }));
            }
            fp_vertices.push(vertex);
            let mut tags = Tags::NONE;
            for (j, t) in fp.tags.iter().enumerate() {
                let tag = Tags::from_name(t).ok_or_else(|| {
                    err(
                        &format!("feature_points[{i}].tags[{j}]"),
                        RigErrorKind::UnknownTag(t.clone()),
                    )
                })?;
                tags = tags.union(tag);
            }
            fp_tags.push(tags);
        }
        let stable: Vec<usize> = (0..fp_names.len())
            .filter(|&i| file.feature_points[i].stable)
            .collect();
        if stable.len() < 3 {
            return Err(err(
                "feature_points",
                RigErrorKind::TooFewStable { got: stable.len() },
            ));
        }

        // Marker labels (a label mapped twice is a duplicate TOML key, reported by the parser).
        let mut label_to_fp = HashMap::with_capacity(file.markers.len());
        for (label, fp) in &file.markers {
            let i = fp_names.iter().position(|n| n == fp).ok_or_else(|| {
                err(
                    &format!("markers.{label}"),
                    RigErrorKind::UnknownFeaturePoint(fp.clone()),
                )
            })?;
            label_to_fp.insert(label.clone(), i);
        }

        // Vertex tags: each rule's selectors, restricted to the mask.
        let voronoi =
            select::geodesic_voronoi(&raw.positions, &raw.triangles, &in_mask, &fp_vertices);
        let cx = Context {
            positions: &raw.positions,
            voronoi: Some(&voronoi),
            fp_names: &fp_names,
        };
        let mut vertex_tags = vec![Tags::NONE; n];
        for (i, rule) in file.tags.iter().enumerate() {
            let tag = Tags::from_name(&rule.tag).ok_or_else(|| {
                err(
                    &format!("tags[{i}].tag"),
                    RigErrorKind::UnknownTag(rule.tag.clone()),
                )
            })?;
            let mut picked = vec![false; n];
            for (j, s) in rule.select.iter().enumerate() {
                select::apply(s, &cx, &mut picked)
                    .map_err(|(k, e)| err(&format!("tags[{i}].select[{j}]{k}"), e))?;
            }
            for v in 0..n {
                if picked[v] && in_mask[v] {
                    vertex_tags[v] = vertex_tags[v].union(tag);
                }
            }
        }

        // Finally: metres, Y-up.
        let convert = |p: Vec3| {
            let p = if z_up { Vec3::new(p.x, p.z, -p.y) } else { p };
            p * metres_per_unit
        };
        let mesh = Mesh {
            positions: raw.positions.iter().map(|&p| convert(p)).collect(),
            triangles: raw.triangles,
        };
        let jaw = match &file.jaw {
            None => None,
            Some(j) => Some(
                jaw_parts(
                    j,
                    &raw.positions,
                    &in_mask,
                    &fp_names,
                    &convert,
                    z_up,
                    metres_per_unit,
                )
                .map_err(|(k, e)| err(&format!("jaw.{k}"), e))?,
            ),
        };
        let sockets = match &file.sockets {
            None => Sockets::default(),
            Some(s) => {
                for (key, x) in [("mouth", s.mouth), ("eyes", s.eyes)] {
                    if !(x.is_finite() && x >= 0.0) {
                        return Err(err(&format!("sockets.{key}"), RigErrorKind::BadNumber));
                    }
                }
                if s.mouth > 0.0 && jaw.is_some() {
                    return Err(err("sockets.mouth", RigErrorKind::SocketWithJaw));
                }
                Sockets {
                    mouth: s.mouth * metres_per_unit,
                    eyes: s.eyes * metres_per_unit,
                    harmonic: s.harmonic,
                }
            }
        };
        let feature_points = fp_names
            .into_iter()
            .zip(&fp_vertices)
            .zip(&fp_tags)
            .enumerate()
            .map(|(i, ((name, &vertex), &tags))| FeaturePoint {
                name,
                vertex,
                position: mesh.positions[vertex as usize],
                tags,
                stable: file.feature_points[i].stable,
            })
            .collect();
        Ok(Rig {
            jaw,
            sockets,
            name: file.name,
            file: path.to_path_buf(),
            mesh_file,
            mesh,
            metres_per_unit,
            feature_points,
            label_to_fp,
            mask,
            in_mask,
            vertex_tags,
            fp_tags,
            stable,
        })
    }

    /// Number of feature points.
    pub fn fp_count(&self) -> usize {
        self.feature_points.len()
    }

    /// Index of the feature point called `name`.
    pub fn fp_index(&self, name: &str) -> Option<usize> {
        self.feature_points.iter().position(|f| f.name == name)
    }

    /// The feature point a mocap marker label drives (a label as received, e.g. from a NatNet
    /// marker set description). No allocation: safe on the per-frame path.
    pub fn fp_for_label(&self, label: &[u8]) -> Option<usize> {
        std::str::from_utf8(label)
            .ok()
            .and_then(|s| self.label_to_fp.get(s).copied())
    }

    /// The feature point a label drives, for `&str` labels.
    pub fn fp_for_label_str(&self, label: &str) -> Option<usize> {
        self.label_to_fp.get(label).copied()
    }

    /// The label(s) of feature point `fp`, sorted (set-up helper, allocates).
    pub fn labels_of(&self, fp: usize) -> Vec<&str> {
        let mut l: Vec<&str> = self
            .label_to_fp
            .iter()
            .filter(|&(_, &i)| i == fp)
            .map(|(k, _)| k.as_str())
            .collect();
        l.sort_unstable();
        l
    }

    /// Feature point vertex ids, in feature point order (the plain input of the retarget and
    /// deform layers).
    pub fn fp_vertices(&self) -> Vec<u32> {
        self.feature_points.iter().map(|f| f.vertex).collect()
    }

    /// Feature point neutral positions (metres), in feature point order.
    pub fn fp_positions(&self) -> Vec<Vec3> {
        self.feature_points.iter().map(|f| f.position).collect()
    }

    /// Feature point names, in order.
    pub fn fp_names(&self) -> Vec<&str> {
        self.feature_points
            .iter()
            .map(|f| f.name.as_str())
            .collect()
    }
}

/// Validates `[jaw]` (positions in the file's frame; `convert` takes a point to metres, Y-up).
fn jaw_parts(
    j: &JawFile,
    positions: &[Vec3],
    in_mask: &[bool],
    fp_names: &[String],
    convert: &impl Fn(Vec3) -> Vec3,
    z_up: bool,
    metres_per_unit: f32,
) -> Result<JawParts, (String, RigErrorKind)> {
    let cx = Context {
        positions,
        voronoi: None,
        fp_names,
    };
    let mut picked = vec![false; positions.len()];
    for (i, s) in j.select.iter().enumerate() {
        select::apply(s, &cx, &mut picked).map_err(|(k, e)| (format!("select[{i}]{k}"), e))?;
    }
    if let Some(v) = (0..positions.len()).find(|&v| picked[v] && in_mask[v]) {
        return Err((
            "select".into(),
            RigErrorKind::JawInMask { vertex: v as u32 },
        ));
    }
    let vertices: Vec<u32> = (0..positions.len() as u32)
        .filter(|&v| picked[v as usize])
        .collect();
    let pivot = Vec3::from_array(j.pivot);
    if !pivot.is_finite() {
        return Err(("pivot".into(), RigErrorKind::BadNumber));
    }
    let a = Vec3::from_array(j.axis);
    let a = if z_up { Vec3::new(a.x, a.z, -a.y) } else { a };
    if !(a.is_finite() && a.length() > 1e-6) {
        return Err(("axis".into(), RigErrorKind::BadNumber));
    }
    if !(j.gain.is_finite() && j.gain > 0.0) {
        return Err(("gain".into(), RigErrorKind::BadNumber));
    }
    if !(j.socket.is_finite() && j.socket >= 0.0) {
        return Err(("socket".into(), RigErrorKind::BadNumber));
    }
    let mut drivers = Vec::with_capacity(j.drivers.len());
    for (i, d) in j.drivers.iter().enumerate() {
        let f = fp_names.iter().position(|n| n == d).ok_or_else(|| {
            (
                format!("drivers[{i}]"),
                RigErrorKind::UnknownFeaturePoint(d.clone()),
            )
        })?;
        if !drivers.contains(&f) {
            drivers.push(f);
        }
    }
    if drivers.is_empty() {
        return Err(("drivers".into(), RigErrorKind::NoJawDrivers));
    }
    Ok(JawParts {
        vertices,
        pivot: convert(pivot),
        axis: a.normalize(),
        drivers,
        gain: j.gain,
        socket: j.socket * metres_per_unit,
    })
}
