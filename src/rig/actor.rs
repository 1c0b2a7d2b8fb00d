//! The actor side of the bridge: which marker label drives which feature point, where the
//! performer's feature points sit on a neutral face, and which of them are stable enough to
//! carry the head pose. An [`ActorRig`] needs **no mesh**.
//!
//! Two kinds of file load as an actor ([`ActorRig::load`]), told apart by the `mesh` key:
//!
//! * a **mesh rig** (`configs/rigs/ict.toml`, docs/rigs.md): the actor is that mesh's face; the
//!   neutral positions are its feature-point vertices ([`ActorRig::from_rig`]);
//! * an **actor rig** (no `mesh` key), as `facebridge calibrate` writes it: feature points with
//!   their measured neutral positions in the head frame, the units they are written in, the
//!   marker label map, the stable set and a `[calibration]` table saying where and when it was
//!   measured. Format: docs/rigs.md ("Actor rigs").
//!
//! Set-up only, except [`ActorRig::fp_for_label`] (a hash lookup, no allocation).

use std::collections::{BTreeMap, HashMap};
use std::fmt::Write as _;
use std::path::{Path, PathBuf};

use glam::Vec3;
use serde::Deserialize;

use super::error::{RigError, RigErrorKind};
use super::{Rig, Tags};

/// One feature point of an actor.
#[derive(Debug, Clone, PartialEq)]
pub struct ActorPoint {
    /// Name, the same on every rig for the same anatomical spot (`BrowInnerL`, …).
    pub name: String,
    /// Neutral position, metres, in the actor's head frame (Y up, face toward +Z).
    pub position: Vec3,
    /// Used for head stabilisation.
    pub stable: bool,
    /// How far the marker wandered around `position` during calibration (95th percentile of
    /// its distance after removing the head motion), metres; `None` for a mesh actor.
    pub spread: Option<f32>,
}

/// Where and when an actor was calibrated, and how well ([`crate::calibrate`]).
#[derive(Debug, Clone, PartialEq, Default)]
pub struct Calibration {
    /// What the frames came from: `log PATH`, `natnet ADDR`, `serial DEVICE`, …
    pub source: String,
    /// When, UTC, RFC 3339 (`2026-12-16T15:40:00Z`).
    pub utc: String,
    /// Start of the calibration window: seconds after the first frame of the source.
    pub start_s: f64,
    /// Length of the window actually covered by frames, seconds.
    pub seconds: f64,
    /// Frames used.
    pub frames: usize,
    /// RMS distance of the stable points to their neutral after the rigid head fit, metres:
    /// how rigid the head looked (noise plus skin sliding over bone).
    pub head_rms: f32,
    /// Largest per-marker spread ([`ActorPoint::spread`]), metres.
    pub spread_max: f32,
    /// The rig whose labels, names and stable set were used, and whose head frame the neutral
    /// was aligned to.
    pub template: String,
}

/// A loaded, validated actor (see the module documentation).
#[derive(Debug, Clone, PartialEq)]
pub struct ActorRig {
    /// The rig's `name`.
    pub name: String,
    /// The file it was loaded from (empty for an actor not yet saved).
    pub file: PathBuf,
    /// True when it came from a mesh rig.
    pub from_mesh: bool,
    /// Feature points, in file order.
    pub feature_points: Vec<ActorPoint>,
    /// Mocap marker label → index into `feature_points`.
    pub label_to_fp: HashMap<String, usize>,
    /// Indices of the stable points, ascending.
    pub stable: Vec<usize>,
    /// Region tags per feature point (lip and lid lines for gap filling), file order.
    pub fp_tags: Vec<Tags>,
    /// Unit the positions are written in when saved: metres per unit and its name.
    pub units: Units,
    /// Present on a calibrated actor.
    pub calibration: Option<Calibration>,
}

/// A length unit of a rig file.
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct Units {
    /// `mm`, `cm`, `m`, `inch`.
    pub name: &'static str,
    /// Metres per unit.
    pub metres: f32,
}

impl Units {
    /// Millimetres (what `facebridge calibrate` writes: easy to read and compare).
    pub const MM: Units = Units {
        name: "mm",
        metres: 0.001,
    };

    /// Metres.
    pub const M: Units = Units {
        name: "m",
        metres: 1.0,
    };

    /// The unit called `name`, if it is one of mm, cm, m, inch (in).
    pub fn from_name(name: &str) -> Option<Units> {
        let (name, metres) = match name {
            "mm" => ("mm", 0.001),
            "cm" => ("cm", 0.01),
            "m" => ("m", 1.0),
            "inch" | "in" => ("inch", 0.0254),
            _ => return None,
        };
        Some(Units { name, metres })
    }
}

#[derive(Debug, Deserialize)]
#[serde(deny_unknown_fields)]
struct ActorFile {
    name: String,
    units: String,
    feature_points: Vec<ActorFpFile>,
    #[serde(default)]
    markers: BTreeMap<String, String>,
    calibration: Option<CalibrationFile>,
}

#[derive(Debug, Deserialize)]
#[serde(deny_unknown_fields)]
struct ActorFpFile {
    name: String,
    position: [f32; 3],
    #[serde(default)]
    stable: bool,
    spread: Option<f32>,
    #[serde(default)]
    tags: Vec<String>,
}

#[derive(Debug, Deserialize)]
#[serde(deny_unknown_fields)]
struct CalibrationFile {
    source: String,
    utc: String,
    start_s: f64,
    seconds: f64,
    frames: usize,
    head_rms: f32,
    spread_max: f32,
    #[serde(default)]
    template: String,
}

impl ActorRig {
    /// The actor a mesh rig describes: its feature-point vertices as the neutral, its labels and
    /// stable set.
    pub fn from_rig(rig: &Rig) -> ActorRig {
        ActorRig {
            name: rig.name.clone(),
            file: rig.file.clone(),
            from_mesh: true,
            feature_points: rig
                .feature_points
                .iter()
                .map(|f| ActorPoint {
                    name: f.name.clone(),
                    position: f.position,
                    stable: f.stable,
                    spread: None,
                })
                .collect(),
            label_to_fp: rig.label_to_fp.clone(),
            stable: rig.stable.clone(),
            fp_tags: rig.fp_tags.clone(),
            units: Units::M,
            calibration: None,
        }
    }

    /// Loads an actor from a mesh rig or an actor rig file (see the module documentation).
    /// Every failure is a [`RigError`] naming the file and the key.
    pub fn load(path: &Path) -> Result<ActorRig, RigError> {
        let err = |key: &str, kind| RigError {
            file: path.to_path_buf(),
            key: key.to_string(),
            kind,
        };
        let text =
            std::fs::read_to_string(path).map_err(|e| err("", RigErrorKind::Io(e.kind())))?;
        let table: toml::Table =
            toml::from_str(&text).map_err(|e| err("", RigErrorKind::Toml(e.to_string())))?;
        if table.contains_key("mesh") {
            return Rig::load(path).map(|r| ActorRig::from_rig(&r));
        }
        let file: ActorFile = toml::from_str(&text).map_err(|e| {
            err(
                "",
                RigErrorKind::Toml(format!(
                    "{}\n(read as an actor rig without a mesh; a mesh rig needs `mesh = ...`)",
                    e.to_string().trim_end()
                )),
            )
        })?;
        let units = Units::from_name(&file.units)
            .ok_or_else(|| err("units", RigErrorKind::BadUnits(file.units.clone())))?;
        let mut points: Vec<ActorPoint> = Vec::with_capacity(file.feature_points.len());
        let mut fp_tags = Vec::with_capacity(file.feature_points.len());
        for (i, fp) in file.feature_points.iter().enumerate() {
            if points.iter().any(|p| p.name == fp.name) {
                return Err(err(
                    &format!("feature_points[{i}].name"),
                    RigErrorKind::DuplicateFeaturePoint(fp.name.clone()),
                ));
            }
            let p = Vec3::from_array(fp.position);
            if !p.is_finite() {
                return Err(err(
                    &format!("feature_points[{i}].position"),
                    RigErrorKind::BadNumber,
                ));
            }
            if let Some(s) = fp.spread {
                if !(s.is_finite() && s >= 0.0) {
                    return Err(err(
                        &format!("feature_points[{i}].spread"),
                        RigErrorKind::BadNumber,
                    ));
                }
            }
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
            points.push(ActorPoint {
                name: fp.name.clone(),
                position: p * units.metres,
                stable: fp.stable,
                spread: fp.spread.map(|s| s * units.metres),
            });
        }
        let stable: Vec<usize> = (0..points.len()).filter(|&i| points[i].stable).collect();
        if stable.len() < 3 {
            return Err(err(
                "feature_points",
                RigErrorKind::TooFewStable { got: stable.len() },
            ));
        }
        let mut label_to_fp = HashMap::with_capacity(file.markers.len());
        for (label, fp) in &file.markers {
            let i = points.iter().position(|p| &p.name == fp).ok_or_else(|| {
                err(
                    &format!("markers.{label}"),
                    RigErrorKind::UnknownFeaturePoint(fp.clone()),
                )
            })?;
            label_to_fp.insert(label.clone(), i);
        }
        let calibration = match file.calibration {
            None => None,
            Some(c) => {
                let finite = [
                    c.start_s,
                    c.seconds,
                    f64::from(c.head_rms),
                    f64::from(c.spread_max),
                ];
                if finite.iter().any(|x| !(x.is_finite() && *x >= 0.0)) {
                    return Err(err("calibration", RigErrorKind::BadNumber));
                }
                Some(Calibration {
                    source: c.source,
                    utc: c.utc,
                    start_s: c.start_s,
                    seconds: c.seconds,
                    frames: c.frames,
                    head_rms: c.head_rms * units.metres,
                    spread_max: c.spread_max * units.metres,
                    template: c.template,
                })
            }
        };
        Ok(ActorRig {
            name: file.name,
            file: path.to_path_buf(),
            from_mesh: false,
            feature_points: points,
            label_to_fp,
            stable,
            fp_tags,
            units,
            calibration,
        })
    }

    /// The actor rig file text (docs/rigs.md, "Actor rigs"), positions in [`ActorRig::units`].
    /// [`ActorRig::load`] reads it back to the same values (up to the printed precision, 1 µm).
    pub fn to_toml(&self) -> String {
        let u = self.units.metres;
        let q = |s: &str| toml::Value::String(s.to_string()).to_string();
        let num = |x: f32| {
            let v = f64::from(x) / f64::from(u);
            // 1 µm in any unit, no trailing noise.
            let digits = ((f64::from(u) * 1e6).log10().ceil().max(0.0)) as usize;
            let s = format!("{v:.digits$}");
            if s.contains('.') || s.contains('e') {
                s
            } else {
                format!("{s}.0")
            }
        };
        let mut s = String::new();
        let _ = writeln!(
            s,
            "# facebridge actor rig: a performer's neutral face, no mesh (format: docs/rigs.md)."
        );
        let _ = writeln!(
            s,
            "# Positions: the head frame (Y up, face toward +Z), in `units`."
        );
        let _ = writeln!(s, "name = {}", q(&self.name));
        let _ = writeln!(s, "units = {}", q(self.units.name));
        let _ = writeln!(s);
        let _ = writeln!(s, "feature_points = [");
        for p in &self.feature_points {
            let _ = write!(
                s,
                "  {{ name = {}, position = [{}, {}, {}]",
                q(&p.name),
                num(p.position.x),
                num(p.position.y),
                num(p.position.z)
            );
            if p.stable {
                s.push_str(", stable = true");
            }
            let i = self.fp_index(&p.name).unwrap_or(0);
            let names: Vec<String> = Tags::NAMED
                .iter()
                .filter(|(_, t)| self.fp_tags.get(i).is_some_and(|x| x.union(*t) == *x))
                .map(|(n, _)| q(n))
                .collect();
            if !names.is_empty() {
                let _ = write!(s, ", tags = [{}]", names.join(", "));
            }
            if let Some(sp) = p.spread {
                let _ = write!(s, ", spread = {}", num(sp));
            }
            s.push_str(" },\n");
        }
        s.push_str("]\n");
        if let Some(c) = &self.calibration {
            let _ = writeln!(s);
            let _ = writeln!(s, "[calibration]");
            let _ = writeln!(s, "source = {}", q(&c.source));
            let _ = writeln!(s, "utc = {}", q(&c.utc));
            let _ = writeln!(s, "start_s = {:?}", c.start_s);
            let _ = writeln!(s, "seconds = {:?}", c.seconds);
            let _ = writeln!(s, "frames = {}", c.frames);
            let _ = writeln!(
                s,
                "head_rms = {}     # stable points' RMS distance after the rigid head fit",
                num(c.head_rms)
            );
            let _ = writeln!(
                s,
                "spread_max = {}   # largest marker spread (95th percentile distance to its neutral)",
                num(c.spread_max)
            );
            let _ = writeln!(s, "template = {}", q(&c.template));
        }
        let _ = writeln!(s);
        let _ = writeln!(s, "[markers]");
        let mut labels: Vec<(&String, &usize)> = self.label_to_fp.iter().collect();
        labels.sort_by_key(|&(l, &i)| (i, l.clone()));
        for (label, &i) in labels {
            let _ = writeln!(
                s,
                "{} = {}",
                toml_key(label),
                q(&self.feature_points[i].name)
            );
        }
        s
    }

    /// Writes [`ActorRig::to_toml`] to `path` atomically (a temporary file in the same folder,
    /// then a rename): a failed write leaves no half-written rig behind.
    pub fn save(&self, path: &Path) -> std::io::Result<()> {
        let dir = match path.parent() {
            Some(d) if !d.as_os_str().is_empty() => d.to_path_buf(),
            _ => PathBuf::from("."),
        };
        let name = path
            .file_name()
            .map(|n| n.to_string_lossy().into_owned())
            .unwrap_or_else(|| "actor.toml".into());
        let tmp = dir.join(format!(".{name}.{}.tmp", std::process::id()));
        std::fs::write(&tmp, self.to_toml())?;
        std::fs::rename(&tmp, path).inspect_err(|_| {
            let _ = std::fs::remove_file(&tmp);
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

    /// Neutral positions (metres), in feature point order.
    pub fn fp_positions(&self) -> Vec<Vec3> {
        self.feature_points.iter().map(|f| f.position).collect()
    }

    /// The feature point a mocap marker label drives. No allocation: per-frame safe.
    pub fn fp_for_label(&self, label: &[u8]) -> Option<usize> {
        std::str::from_utf8(label)
            .ok()
            .and_then(|s| self.label_to_fp.get(s).copied())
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

    /// How feature point `fp` is called in messages: its first marker label, else its name.
    pub fn display_name(&self, fp: usize) -> String {
        match self.labels_of(fp).first() {
            Some(l) => (*l).to_string(),
            None => self.feature_points[fp].name.clone(),
        }
    }
}

/// A TOML key: bare when it may be, else quoted.
fn toml_key(k: &str) -> String {
    if !k.is_empty()
        && k.chars()
            .all(|c| c.is_ascii_alphanumeric() || c == '_' || c == '-')
    {
        k.to_string()
    } else {
        toml::Value::String(k.to_string()).to_string()
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    fn ict() -> Rig {
        Rig::load(&Path::new(env!("CARGO_MANIFEST_DIR")).join("configs/rigs/ict.toml")).unwrap()
    }

    #[test]
    fn a_mesh_rig_loads_as_an_actor() {
        let rig = ict();
        let a = ActorRig::load(&rig.file).unwrap();
        assert!(a.from_mesh);
        assert_eq!(a.fp_count(), 33);
        assert_eq!(a.stable, rig.stable);
        assert_eq!(a.fp_positions(), rig.fp_positions());
        assert_eq!(a.label_to_fp, rig.label_to_fp);
        assert_eq!(a.fp_for_label(b"Face_Chin"), rig.fp_index("Chin"));
    }

    #[test]
    fn an_actor_rig_round_trips_through_its_file() {
        let mut a = ActorRig::from_rig(&ict());
        a.from_mesh = false;
        a.units = Units::MM;
        a.name = "performer \"A\"".into();
        a.feature_points[3].spread = Some(0.00031);
        a.label_to_fp.insert("Face Chin (2)".into(), 32);
        a.calibration = Some(Calibration {
            source: "log take.pcapng".into(),
            utc: "2026-12-16T15:40:00Z".into(),
            start_s: 0.25,
            seconds: 2.0,
            frames: 240,
            head_rms: 0.00012,
            spread_max: 0.0004,
            template: "configs/rigs/ict.toml".into(),
        });
        let dir = tempfile::tempdir().unwrap();
        let p = dir.path().join("actor.toml");
        a.save(&p).unwrap();
        let text = std::fs::read_to_string(&p).unwrap();
        assert!(!text.lines().any(|l| l.starts_with("mesh")), "{text}");
        let b = ActorRig::load(&p).unwrap();
        assert!(!b.from_mesh);
        assert_eq!(b.name, a.name);
        assert_eq!(b.label_to_fp, a.label_to_fp);
        assert_eq!(b.stable, a.stable);
        for (x, y) in a.feature_points.iter().zip(&b.feature_points) {
            assert_eq!(x.name, y.name);
            assert!(x.position.distance(y.position) < 1e-6, "{x:?} {y:?}");
            assert_eq!(x.spread.is_some(), y.spread.is_some());
        }
        let (ca, cb) = (a.calibration.unwrap(), b.calibration.unwrap());
        assert_eq!(
            (ca.frames, &ca.source, &ca.utc),
            (cb.frames, &cb.source, &cb.utc)
        );
        assert!((ca.head_rms - cb.head_rms).abs() < 1e-6);
        // No temporary file left.
        assert_eq!(std::fs::read_dir(dir.path()).unwrap().count(), 1);
    }

    #[test]
    fn actor_file_errors_name_the_key() {
        let dir = tempfile::tempdir().unwrap();
        let p = dir.path().join("a.toml");
        let load = |text: &str| {
            std::fs::write(&p, text).unwrap();
            ActorRig::load(&p).unwrap_err().to_string()
        };
        let fps = "feature_points = [\n{ name = \"A\", position = [0, 0, 0], stable = true },\n{ name = \"B\", position = [1, 0, 0], stable = true },\n{ name = \"C\", position = [0, 1, 0], stable = true },\n]\n";
        let e = load(&format!("name = \"x\"\nunits = \"furlong\"\n{fps}"));
        assert!(e.contains("a.toml: units: bad units `furlong`"), "{e}");
        let e = load(&format!(
            "name = \"x\"\nunits = \"mm\"\n{fps}[markers]\nFace_X = \"Nope\"\n"
        ));
        assert!(
            e.contains("markers.Face_X: unknown feature point `Nope`"),
            "{e}"
        );
        let e = load("name = \"x\"\nunits = \"mm\"\nfeature_points = [{ name = \"A\", position = [0, 0, 0], stable = true }]\n");
        assert!(e.contains("feature_points: 1 stable feature points"), "{e}");
        let e = load("name = \"x\"\nunits = \"mm\"\nfeature_points = []\nmesh_file = \"y\"\n");
        assert!(
            e.contains("mesh_file") && e.contains("a mesh rig needs"),
            "{e}"
        );
        let e = load(&format!(
            "name = \"x\"\nunits = \"mm\"\n{}",
            fps.replace("[1, 0, 0]", "[1, nan, 0]")
        ));
        assert!(
            e.contains("feature_points[1].position: expected a finite"),
            "{e}"
        );
    }
}
