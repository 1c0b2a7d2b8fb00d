//! `facebridge export`: the skinned glTF reproduces the bridge. The file is read back with the
//! `gltf` crate and skinned the way the glTF spec says (joint matrix = joint's global transform
//! × inverse bind matrix, weighted sum), with joint translations set to a replayed frame's
//! feature points (`jsonl:` sink): that must give the bridge's OBJ of the same frame. The Khronos
//! glTF validator (npm `gltf-validator`, installed by `.ci/run`) must find no error and no
//! warning in the shipped rigs' exports.

mod common;

use std::collections::HashMap;
use std::path::PathBuf;

use facebridge::cli::export::{export_bytes, ExportArgs};
use facebridge::cli::replay::{replay, ReplayArgs};
use facebridge::cli::run::RunArgs;
use facebridge::io::glb::ROOT_JOINT;
use glam::{Mat4, Vec3, Vec4};

use common::jsonl::{json_vec3, read_jsonl};
use common::obj::read_frame_obj;
use common::sim_log::{replay_max, sim_take};

fn export(rig: &str) -> Vec<u8> {
    let config = ExportArgs {
        avatar: rig.into(),
        out: "unused.glb".into(),
        config: None,
    }
    .into_config()
    .unwrap();
    let (bytes, summary) = export_bytes(&config).unwrap();
    // The shipped rigs use every vertex in a triangle, so Blender's importer keeps the
    // numbering mesh mode relies on (renderers/blender).
    assert_eq!(summary.unused_vertices, 0, "{rig}");
    bytes
}

/// A skinned avatar read back from the file.
struct Skinned {
    positions: Vec<Vec3>,
    /// (joint, weight) per vertex, over every JOINTS_n/WEIGHTS_n set.
    influences: Vec<Vec<(usize, f32)>>,
    joint_names: Vec<String>,
    /// Rest translation of each joint's node (all joints are children of the root, at the origin).
    rest: Vec<Vec3>,
    inverse_bind: Vec<Mat4>,
    triangles: usize,
}

fn load(bytes: &[u8]) -> Skinned {
    let glb = gltf::Gltf::from_slice(bytes).unwrap();
    let blob = glb.blob.clone().unwrap();
    let doc = &glb.document;
    let mesh = doc.meshes().next().unwrap();
    assert_eq!(doc.meshes().count(), 1);
    let prim = mesh.primitives().next().unwrap();
    let reader = prim.reader(|_| Some(&blob[..]));
    let positions: Vec<Vec3> = reader
        .read_positions()
        .unwrap()
        .map(Vec3::from_array)
        .collect();
    let mut influences = vec![Vec::new(); positions.len()];
    let mut set = 0;
    while let (Some(j), Some(w)) = (reader.read_joints(set), reader.read_weights(set)) {
        for ((row, j), w) in influences.iter_mut().zip(j.into_u16()).zip(w.into_f32()) {
            for s in 0..4 {
                row.push((j[s] as usize, w[s]));
            }
        }
        set += 1;
    }
    assert!(set >= 1);
    let skin = doc.skins().next().unwrap();
    let joints: Vec<gltf::Node> = skin.joints().collect();
    let root = &joints[0];
    assert_eq!(root.name(), Some(ROOT_JOINT));
    assert_eq!(root.children().count(), joints.len() - 1);
    assert_eq!(root.transform().matrix(), Mat4::IDENTITY.to_cols_array_2d());
    let inverse_bind: Vec<Mat4> = skin
        .reader(|_| Some(&blob[..]))
        .read_inverse_bind_matrices()
        .unwrap()
        .map(|m| Mat4::from_cols_array_2d(&m))
        .collect();
    let triangles = reader.read_indices().unwrap().into_u32().count() / 3;
    Skinned {
        positions,
        influences,
        joint_names: joints
            .iter()
            .map(|n| n.name().unwrap().to_string())
            .collect(),
        rest: joints
            .iter()
            .map(|n| Vec3::from_array(n.transform().decomposed().0))
            .collect(),
        inverse_bind,
        triangles,
    }
}

/// glTF skinning with joint `name` translated to `points[name]` (the root stays at the origin).
fn skin(s: &Skinned, points: &HashMap<String, Vec3>) -> Vec<Vec3> {
    let joint: Vec<Mat4> = s
        .joint_names
        .iter()
        .zip(&s.inverse_bind)
        .map(|(n, ibm)| {
            let t = if n == ROOT_JOINT {
                Vec3::ZERO
            } else {
                points[n]
            };
            Mat4::from_translation(t) * *ibm
        })
        .collect();
    s.positions
        .iter()
        .zip(&s.influences)
        .map(|(&p, row)| {
            let mut v = Vec4::ZERO;
            for &(j, w) in row {
                v += joint[j] * p.extend(1.0) * w;
            }
            v.truncate()
        })
        .collect()
}

#[test]
fn skinning_the_export_with_a_frames_points_gives_the_bridges_obj() {
    let dir = tempfile::tempdir().unwrap();
    let log = dir.path().join("take.pcapng");
    sim_take(&log, 40);
    let jsonl = dir.path().join("frames.jsonl");
    let obj = dir.path().join("obj");
    let config = ReplayArgs {
        fixed_clock: true,
        ..replay_max(
            &log,
            RunArgs {
                out: vec![
                    format!("jsonl:{}", jsonl.display()),
                    format!("obj:{}", obj.display()),
                ],
                ..RunArgs::default()
            },
        )
    }
    .into_config()
    .unwrap();
    let stats = replay(&config, true, &|| false).unwrap().stats;
    assert!(stats.emitted >= 30, "{stats}");

    let s = load(&export("ict"));
    // Every vertex's weights sum to 1 (exactly: multiples of 2⁻¹⁵) and name valid joints.
    for row in &s.influences {
        let sum: f32 = row.iter().map(|r| r.1).sum();
        assert_eq!(sum, 1.0);
        assert!(row.iter().all(|&(j, _)| j < s.joint_names.len()));
    }
    // Joints sit at the feature points: inverse bind = translate(−rest).
    for (r, ibm) in s.rest.iter().zip(&s.inverse_bind) {
        assert_eq!(*ibm, Mat4::from_translation(-*r));
    }
    let ict = facebridge::rig::Rig::load(&facebridge::bridge::config::shipped_rig("ict")).unwrap();
    let frames = read_jsonl(&jsonl);
    let mut worst_frame_motion = 0f32;
    let mut checked = 0;
    for (&n, f) in frames.iter().step_by(7) {
        let points: HashMap<String, Vec3> = f["points"]
            .as_object()
            .unwrap()
            .iter()
            .map(|(k, v)| (k.clone(), json_vec3(v)))
            .collect();
        let want = read_frame_obj(&obj, n);
        let got = skin(&s, &points);
        assert_eq!(got.len(), want.len());
        let mut worst = 0f32;
        for (v, (g, w)) in got.iter().zip(&want).enumerate() {
            // The export skins the mask only: ICT's jaw parts (lower teeth, gums, tongue) and
            // mouth socket stay at rest, which the bridge moves by default (a skin's joints
            // follow the points and cannot turn them).
            if ict.in_mask[v] {
                worst = worst.max((*g - *w).length());
            }
        }
        // f32 rounding of a blend of ≤ 5 terms of positions ~0.1 m: well under a micrometre.
        assert!(
            worst < 1e-6,
            "frame {n}: skinned export is {worst} m off the OBJ"
        );
        let motion = want
            .iter()
            .zip(&s.positions)
            .map(|(w, p)| (*w - *p).length())
            .fold(0f32, f32::max);
        worst_frame_motion = worst_frame_motion.max(motion);
        checked += 1;
    }
    assert!(checked >= 4);
    // The comparison means something only if the face moved.
    assert!(
        worst_frame_motion > 1e-3,
        "face moved at most {worst_frame_motion} m"
    );
    // The rest mesh is the OBJ's neutral mesh, with the seam stitches left out.
    assert!(s.triangles > 50_000);
}

/// The validator's node_modules: `$FACEBRIDGE_GLTF_VALIDATOR` or the cache `.ci/run` installs into.
fn validator_dir() -> Option<PathBuf> {
    let dir = std::env::var_os("FACEBRIDGE_GLTF_VALIDATOR")
        .map(PathBuf::from)
        .or_else(|| {
            std::env::var_os("HOME").map(|h| PathBuf::from(h).join(".cache/facebridge/npm"))
        })?;
    dir.join("node_modules/gltf-validator")
        .is_dir()
        .then_some(dir)
}

#[test]
fn the_khronos_validator_accepts_the_shipped_rigs_exports() {
    let Some(dir) = validator_dir() else {
        let msg = "SKIPPED: the Khronos glTF validator is not installed \
                   (npm install --prefix ~/.cache/facebridge/npm gltf-validator; .ci/run does it)";
        assert!(
            std::env::var_os("FACEBRIDGE_REQUIRE_GLTF_VALIDATOR").is_none(),
            "{msg}, and FACEBRIDGE_REQUIRE_GLTF_VALIDATOR is set"
        );
        eprintln!("{msg}");
        return;
    };
    let tmp = tempfile::tempdir().unwrap();
    for rig in ["ict", "mediapipe", "lee_perry_smith"] {
        let file = tmp.path().join(format!("{rig}.glb"));
        std::fs::write(&file, export(rig)).unwrap();
        let script = "const v = require('gltf-validator'); const fs = require('fs'); \
             v.validateBytes(new Uint8Array(fs.readFileSync(process.argv[1])), {maxIssues: 50}) \
             .then(r => console.log(JSON.stringify(r.issues))) \
             .catch(e => { console.error(e); process.exit(3); });";
        let out = std::process::Command::new("node")
            .arg("-e")
            .arg(script)
            .arg(&file)
            .env("NODE_PATH", dir.join("node_modules"))
            .output()
            .expect("node runs");
        assert!(
            out.status.success(),
            "{}",
            String::from_utf8_lossy(&out.stderr)
        );
        let issues: serde_json::Value = serde_json::from_slice(&out.stdout).unwrap();
        assert_eq!(
            (issues["numErrors"].as_u64(), issues["numWarnings"].as_u64()),
            (Some(0), Some(0)),
            "{rig}: {:#}",
            issues["messages"]
        );
        assert_eq!(issues["truncated"], false);
    }
}
