//! Every rig-file mistake is one `RigError` naming the file, the key and what was expected.

use std::path::{Path, PathBuf};

use facebridge::rig::{MeshErrorKind, Rig, RigError, RigErrorKind, Tags};

/// A 4×4 vertex grid in the z = 0 plane, x and y from 0 to 3 (cm), as quads.
fn grid_obj() -> String {
    let mut s = String::new();
    for y in 0..4 {
        for x in 0..4 {
            s += &format!("v {x} {y} 0\n");
        }
    }
    for y in 0..3 {
        for x in 0..3 {
            let a = y * 4 + x + 1;
            s += &format!("f {} {} {} {}\n", a, a + 1, a + 5, a + 4);
        }
    }
    s
}

const BASE: &str = r#"
name = "grid"
mesh = "grid.obj"
units = "cm"
up = "+z"
feature_points = [
  { name = "A", vertex = 0, stable = true },
  { name = "B", vertex = 3, stable = true, tags = ["left"] },
  { name = "C", vertex = 12, stable = true },
  { name = "D", position = [2.9, 2.9, 0.1], tags = ["upper_lip"] },
]
[markers]
M_A = "A"
M_D = "D"
[mask]
include = [{ range = [0, 15] }]
exclude = [{ list = [5] }]
[[tags]]
tag = "left"
select = [{ half_space = "x > 1.5" }]
[[tags]]
tag = "upper_lip"
select = [{ nearest_fp = { fps = ["D"], within = 1.5 } }]
"#;

struct Dir(tempfile::TempDir);

impl Dir {
    fn new() -> Dir {
        let d = tempfile::tempdir().unwrap();
        std::fs::write(d.path().join("grid.obj"), grid_obj()).unwrap();
        Dir(d)
    }
    fn rig(&self, text: &str) -> PathBuf {
        let p = self.0.path().join("rig.toml");
        std::fs::write(&p, text).unwrap();
        p
    }
}

fn fail(text: &str) -> (PathBuf, RigError) {
    let dir = Dir::new();
    let p = dir.rig(text);
    let e = Rig::load(&p).expect_err("must fail");
    // Keep the directory alive until the error was produced.
    drop(dir);
    (p, e)
}

fn edit(from: &str, to: &str) -> String {
    assert!(BASE.contains(from), "{from}");
    BASE.replacen(from, to, 1)
}

fn check(e: &RigError, file: &Path, key: &str, words: &[&str]) {
    assert_eq!(e.file, file);
    assert_eq!(e.key, key);
    let msg = e.to_string();
    assert!(msg.starts_with(&file.display().to_string()), "{msg}");
    assert!(msg.contains(key), "{msg}");
    for w in words {
        assert!(msg.contains(w), "{msg} lacks {w}");
    }
}

#[test]
fn the_base_rig_loads() {
    let dir = Dir::new();
    let rig = Rig::load(&dir.rig(BASE)).unwrap();
    assert_eq!(rig.mask.len(), 15);
    assert!(!rig.in_mask[5]);
    // `up = "+z"`: (x, y, z) -> (x, z, -y), and cm -> m.
    assert_eq!(rig.mesh.positions[4].to_array(), [0.0, 0.0, -0.01]);
    assert_eq!(rig.feature_points[3].vertex, 15);
    assert_eq!(rig.fp_for_label(b"M_D"), Some(3));
    assert_eq!(rig.fp_for_label(b"M_B"), None);
    assert_eq!(rig.fp_for_label(&[0xff, 0xfe]), None);
    assert_eq!(rig.labels_of(0), vec!["M_A"]);
    assert_eq!(rig.stable, vec![0, 1, 2]);
    assert!(rig.vertex_tags[15].contains(Tags::UPPER_LIP.union(Tags::LEFT)));
    assert_eq!(rig.vertex_tags[0], Tags::NONE);
    assert_eq!(rig.vertex_tags[5], Tags::NONE, "outside the mask: untagged");
    assert_eq!(rig.fp_tags[1], Tags::LEFT);
}

#[test]
fn out_of_range_vertex() {
    let (p, e) = fail(&edit(
        r#"name = "B", vertex = 3"#,
        r#"name = "B", vertex = 16"#,
    ));
    assert_eq!(
        e.kind,
        RigErrorKind::VertexOutOfRange {
            index: 16,
            count: 16
        }
    );
    check(&e, &p, "feature_points[1].vertex", &["16 vertices"]);
    let (p, e) = fail(&edit("range = [0, 15]", "range = [0, 99]"));
    check(&e, &p, "mask.include[0].range", &["out of range"]);
}

#[test]
fn label_mapped_twice() {
    let (p, e) = fail(&edit(r#"M_D = "D""#, "M_D = \"D\"\nM_A = \"B\""));
    assert!(matches!(e.kind, RigErrorKind::Toml(_)));
    check(&e, &p, "", &["duplicate key", "M_A"]);
}

#[test]
fn label_to_unknown_feature_point() {
    let (p, e) = fail(&edit(r#"M_D = "D""#, r#"M_D = "Nope""#));
    assert_eq!(e.kind, RigErrorKind::UnknownFeaturePoint("Nope".into()));
    check(&e, &p, "markers.M_D", &["Nope"]);
}

#[test]
fn feature_point_outside_the_mask() {
    let (p, e) = fail(&edit(
        r#"name = "B", vertex = 3"#,
        r#"name = "B", vertex = 5"#,
    ));
    assert_eq!(
        e.kind,
        RigErrorKind::FeaturePointOutsideMask {
            name: "B".into(),
            vertex: 5
        }
    );
    check(
        &e,
        &p,
        "feature_points[1].vertex",
        &["outside the face mask"],
    );
}

#[test]
fn unknown_tag() {
    let (p, e) = fail(&edit(r#"tags = ["left"]"#, r#"tags = ["nostril"]"#));
    assert_eq!(e.kind, RigErrorKind::UnknownTag("nostril".into()));
    check(&e, &p, "feature_points[1].tags[0]", &["upper_lip", "right"]);
    let (p, e) = fail(&edit(r#"tag = "left""#, r#"tag = "forehead""#));
    check(&e, &p, "tags[0].tag", &["unknown tag `forehead`"]);
}

#[test]
fn missing_mesh_file() {
    let (p, e) = fail(&edit(r#"mesh = "grid.obj""#, r#"mesh = "nothere.obj""#));
    match &e.kind {
        RigErrorKind::Mesh(m) => {
            assert!(m.path.ends_with("nothere.obj"));
            assert_eq!(m.kind, MeshErrorKind::Io(std::io::ErrorKind::NotFound));
        }
        other => panic!("{other:?}"),
    }
    check(&e, &p, "mesh", &["nothere.obj"]);
}

#[test]
fn duplicate_feature_point_and_shared_vertex() {
    let (p, e) = fail(&edit(r#"name = "C""#, r#"name = "A""#));
    assert_eq!(e.kind, RigErrorKind::DuplicateFeaturePoint("A".into()));
    check(&e, &p, "feature_points[2].name", &["defined twice"]);
    let (p, e) = fail(&edit("vertex = 12", "vertex = 0"));
    check(
        &e,
        &p,
        "feature_points[2].vertex",
        &["already another feature point"],
    );
}

#[test]
fn vertex_and_position_are_exclusive() {
    let (p, e) = fail(&edit("vertex = 12,", "vertex = 12, position = [0, 0, 0],"));
    assert_eq!(e.kind, RigErrorKind::VertexOrPosition);
    check(&e, &p, "feature_points[2].vertex", &["exactly one of"]);
}

#[test]
fn units_up_and_half_space() {
    let (p, e) = fail(&edit(r#"units = "cm""#, r#"units = "furlong""#));
    check(&e, &p, "units", &["furlong", "mm"]);
    let (p, e) = fail(&edit(r#"units = "cm""#, "scale = -1.0"));
    check(&e, &p, "scale", &["positive"]);
    let (p, e) = fail(&edit(r#"up = "+z""#, r#"up = "-x""#));
    check(&e, &p, "up", &["+y"]);
    let (p, e) = fail(&edit(r#""x > 1.5""#, r#""x >= 1.5""#));
    check(&e, &p, "tags[0].select[0].half_space", &["x >= 1.5"]);
}

#[test]
fn nearest_fp_only_in_tags_and_names_must_exist() {
    let (p, e) = fail(&edit(
        "exclude = [{ list = [5] }]",
        r#"exclude = [{ nearest_fp = { fps = ["A"] } }]"#,
    ));
    check(&e, &p, "mask.exclude[0].nearest_fp", &["only"]);
    let (p, e) = fail(&edit(r#"fps = ["D"]"#, r#"fps = ["D", "Q"]"#));
    check(&e, &p, "tags[1].select[0].nearest_fp.fps[1]", &["`Q`"]);
}

#[test]
fn unknown_keys_and_too_few_stable_points() {
    let (p, e) = fail(&edit(r#"name = "grid""#, "name = \"grid\"\ncolour = 3"));
    check(&e, &p, "", &["unknown field `colour`"]);
    let (p, e) = fail(&edit(
        r#"name = "C", vertex = 12, stable = true"#,
        r#"name = "C", vertex = 12"#,
    ));
    assert_eq!(e.kind, RigErrorKind::TooFewStable { got: 2 });
    check(&e, &p, "feature_points", &["at least 3"]);
    let (p, e) = fail(&edit(
        "exclude = [{ list = [5] }]",
        "exclude = [{ range = [0, 15] }]",
    ));
    check(&e, &p, "mask", &["no vertex"]);
}

#[test]
fn unreadable_rig_file() {
    let e = Rig::load(Path::new("/nonexistent/rig.toml")).unwrap_err();
    assert_eq!(e.kind, RigErrorKind::Io(std::io::ErrorKind::NotFound));
    assert!(e
        .to_string()
        .starts_with("/nonexistent/rig.toml: cannot read"));
}

#[test]
fn sockets_depths() {
    let dir = Dir::new();
    let rig = Rig::load(&dir.rig(&format!("{BASE}[sockets]\nmouth = 2\neyes = 0.5\n"))).unwrap();
    assert!((rig.sockets.mouth - 0.02).abs() < 1e-7 && (rig.sockets.eyes - 0.005).abs() < 1e-7);
    assert_eq!(Rig::load(&dir.rig(BASE)).unwrap().sockets.mouth, 0.0);
    let (p, e) = fail(&format!("{BASE}[sockets]\neyes = -1\n"));
    assert_eq!(e.kind, RigErrorKind::BadNumber);
    check(&e, &p, "sockets.eyes", &["finite"]);
    let (p, e) = fail(&format!("{BASE}[sockets]\nmouth = nan\n"));
    check(&e, &p, "sockets.mouth", &["finite"]);
    let (p, e) = fail(&format!("{BASE}[sockets]\nnose = 1\n"));
    check(&e, &p, "", &["unknown field `nose`"]);
    // With a [jaw], its `socket` key sets the mouth socket.
    let jaw = "[jaw]\nselect = [{ list = [5] }]\npivot = [0, 0, 0]\naxis = [1, 0, 0]\ndrivers = [\"A\"]\n";
    let (p, e) = fail(&format!("{BASE}{jaw}[sockets]\nmouth = 1\n"));
    assert_eq!(e.kind, RigErrorKind::SocketWithJaw);
    check(&e, &p, "sockets.mouth", &["[jaw] socket"]);
    assert!(Rig::load(&dir.rig(&format!("{BASE}{jaw}[sockets]\neyes = 1\n"))).is_ok());
}
