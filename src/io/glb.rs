//! The avatar as a skinned glTF 2.0 binary (`.glb`): `facebridge export`.
//!
//! Set-up only (allocates freely; never on the per-frame path).
//!
//! # What the file holds
//! * One mesh, one primitive: the avatar's rest mesh in **metres, Y-up, right-handed** (the rig
//!   loader's frame, the frame of the OSC mesh stream and the OBJ sink; it is also glTF's own),
//!   vertex `i` of the file = avatar vertex `i` (the numbering `P/desc/mask` uses). `POSITION`,
//!   area-weighted `NORMAL`, `JOINTS_n` / `WEIGHTS_n` and `uint32` triangle indices. The
//!   zero-area seam stitches the rig loader adds for geodesics are left out; every other
//!   triangle is kept.
//! * A skin of `1 + N` joints: joint 0 is the root (node 0, at the origin, named
//!   [`ROOT_JOINT`]); joint `1 + i` is the avatar's feature point `i`, named after it, a child of
//!   the root with its rest translation the feature point's neutral position `T0_i`. Inverse
//!   bind matrices are `translate(−T0_i)` (identity for the root).
//! * Weights: the bridge's own LBS weights, the quantised values [`Lbs`] blends with
//!   (`q / 2¹⁵`, exact in `f32`), on joint `1 + i`; the root takes what is left
//!   (`1 − Σ w`, exact too), so every vertex's weights sum to exactly 1 as glTF requires, and
//!   a vertex outside the mask has weight 1 on the root. Duplicate feature points in a vertex's
//!   slots are merged, zero weights are left out; a vertex has at most `k + 1` influences, so
//!   `k = 4` needs a second set (`JOINTS_1` / `WEIGHTS_1`), written only when some vertex uses
//!   more than 4. Joint indices are `unsigned byte` up to 256 joints, else `unsigned short`.
//!
//! # Why that reproduces the bridge exactly
//! A joint translated from `T0_i` to the received feature point `F_i = T0_i + d_i` has the
//! skinning matrix `translate(F_i) · translate(−T0_i) = translate(d_i)`, so glTF skinning gives
//! `v' = Σ_j w_j (v + d_j) = v + Σ_i w_i d_i` (the root's `d` is 0): paper Eq. 5 with the
//! bridge's weights. A receiver in points mode sets joint `1 + i`'s translation to the received
//! point of the feature point with that name (docs/osc.md); the head pose goes on the node
//! above the skin (or the object), never on the joints.
//!
//! # Why hand-written JSON
//! The document is a dozen fixed objects; `serde_json::json!` writes them in a few lines with no
//! new dependency. The `gltf` crate (already a dependency) reads the files back in the tests, and
//! the Khronos validator checks them (`tests/export_gltf.rs`).

use std::collections::HashMap;

use glam::{Vec3, Vec3A};
use serde_json::{json, Value};

use crate::deform::{ClusterWeights, Lbs, WEIGHT_ONE};
use crate::rig::Rig;

/// Name of joint 0, the root that carries each vertex's weight left over by the feature points.
pub const ROOT_JOINT: &str = "facebridge_root";

/// Why the avatar could not be exported.
#[derive(Debug, Clone, PartialEq, Eq)]
pub enum GlbError {
    /// The deformer was built for a different mesh or feature-point count than the rig.
    Mismatch(String),
    /// A feature point is named like the root joint.
    RootNameTaken,
}

impl std::fmt::Display for GlbError {
    fn fmt(&self, f: &mut std::fmt::Formatter<'_>) -> std::fmt::Result {
        match self {
            GlbError::Mismatch(m) => write!(f, "{m}"),
            GlbError::RootNameTaken => write!(
                f,
                "a feature point is named {ROOT_JOINT:?}, the name of the export's root joint"
            ),
        }
    }
}

impl std::error::Error for GlbError {}

/// Per-vertex joint influences (joint index, weight in units of 2⁻¹⁵), ≤ `k + 1` per vertex.
fn influences(vertex_count: usize, weights: &ClusterWeights, lbs: &Lbs) -> Vec<Vec<(u32, u32)>> {
    let one = u32::from(WEIGHT_ONE);
    let mut out: Vec<Vec<(u32, u32)>> = vec![vec![(0, one)]; vertex_count];
    let k = lbs.k();
    let q = lbs.quantised_weights();
    for (j, &v) in lbs.mask().iter().enumerate() {
        let mut row: Vec<(u32, u32)> = Vec::with_capacity(k + 1);
        for s in 0..k {
            let (fp, w) = (weights.indices()[j * k + s], u32::from(q[j * k + s]));
            if w == 0 {
                continue;
            }
            match row.iter_mut().find(|(joint, _)| *joint == fp + 1) {
                Some(slot) => slot.1 += w,
                None => row.push((fp + 1, w)),
            }
        }
        let sum: u32 = row.iter().map(|r| r.1).sum();
        if sum < one {
            row.push((0, one - sum));
        }
        out[v as usize] = row;
    }
    out
}

/// Area-weighted vertex normals over the non-degenerate triangles (unit length; +Z where a
/// vertex has no triangle area).
fn normals(positions: &[Vec3], triangles: &[[u32; 3]]) -> Vec<Vec3> {
    let mut n = vec![Vec3A::ZERO; positions.len()];
    for t in triangles {
        let [a, b, c] = t.map(|i| Vec3A::from(positions[i as usize]));
        let f = (b - a).cross(c - a);
        for &i in t {
            n[i as usize] += f;
        }
    }
    n.into_iter()
        .map(|v| Vec3::from(v.try_normalize().unwrap_or(Vec3A::Z)))
        .collect()
}

/// The binary buffer and its buffer views, 4-byte aligned.
#[derive(Default)]
struct Bin {
    bytes: Vec<u8>,
    views: Vec<Value>,
    accessors: Vec<Value>,
}

impl Bin {
    /// Appends `data` as a new buffer view (with `target` when given) and an accessor over it;
    /// returns the accessor index.
    fn push(&mut self, data: &[u8], target: Option<u32>, mut accessor: Value) -> usize {
        while self.bytes.len() % 4 != 0 {
            self.bytes.push(0);
        }
        let mut view = json!({
            "buffer": 0,
            "byteOffset": self.bytes.len(),
            "byteLength": data.len(),
        });
        if let Some(t) = target {
            view["target"] = json!(t);
        }
        self.bytes.extend_from_slice(data);
        accessor["bufferView"] = json!(self.views.len());
        self.views.push(view);
        self.accessors.push(accessor);
        self.accessors.len() - 1
    }
}

fn f32_bytes(values: impl IntoIterator<Item = f32>) -> Vec<u8> {
    values.into_iter().flat_map(f32::to_le_bytes).collect()
}

const ARRAY_BUFFER: u32 = 34962;
const ELEMENT_ARRAY_BUFFER: u32 = 34963;
const UNSIGNED_BYTE: u32 = 5121;
const UNSIGNED_SHORT: u32 = 5123;
const UNSIGNED_INT: u32 = 5125;
const FLOAT: u32 = 5126;

/// The skinned avatar as a `.glb` file's bytes (see the module docs). `weights` and `lbs` come
/// from [`crate::bridge::solver::avatar_deformer`] with the avatar's own feature-point order.
pub fn avatar_glb(avatar: &Rig, weights: &ClusterWeights, lbs: &Lbs) -> Result<Vec<u8>, GlbError> {
    let positions = &avatar.mesh.positions;
    if lbs.vertex_count() != positions.len() || weights.vertex_count() != positions.len() {
        return Err(GlbError::Mismatch(format!(
            "the deformer is for {} vertices, the avatar mesh has {}",
            lbs.vertex_count(),
            positions.len()
        )));
    }
    if lbs.fp_count() != avatar.fp_count() || weights.mask() != lbs.mask() {
        return Err(GlbError::Mismatch(format!(
            "the deformer is for {} feature points, the avatar has {}",
            lbs.fp_count(),
            avatar.fp_count()
        )));
    }
    if avatar.feature_points.iter().any(|f| f.name == ROOT_JOINT) {
        return Err(GlbError::RootNameTaken);
    }
    let triangles: Vec<[u32; 3]> = avatar
        .mesh
        .triangles
        .iter()
        .copied()
        .filter(|[a, b, c]| a != b && b != c && a != c)
        .collect();
    let joints = avatar.fp_count() + 1;
    let infl = influences(positions.len(), weights, lbs);
    let sets = infl
        .iter()
        .map(Vec::len)
        .max()
        .unwrap_or(1)
        .div_ceil(4)
        .max(1);

    let mut bin = Bin::default();
    let (mut min, mut max) = (Vec3::splat(f32::INFINITY), Vec3::splat(f32::NEG_INFINITY));
    for &p in positions {
        min = min.min(p);
        max = max.max(p);
    }
    if positions.is_empty() {
        (min, max) = (Vec3::ZERO, Vec3::ZERO);
    }
    let count = positions.len();
    let vec3 =
        |name: &str| json!({"componentType": FLOAT, "count": count, "type": "VEC3", "name": name});
    let mut acc_pos = vec3("POSITION");
    acc_pos["min"] = json!(min.to_array());
    acc_pos["max"] = json!(max.to_array());
    let position = bin.push(
        &f32_bytes(positions.iter().flat_map(|p| p.to_array())),
        Some(ARRAY_BUFFER),
        acc_pos,
    );
    let normal = bin.push(
        &f32_bytes(
            normals(positions, &triangles)
                .iter()
                .flat_map(|p| p.to_array()),
        ),
        Some(ARRAY_BUFFER),
        vec3("NORMAL"),
    );
    let mut attributes = json!({"POSITION": position, "NORMAL": normal});
    let wide = joints > 256;
    let scale = 1.0 / f32::from(WEIGHT_ONE);
    for set in 0..sets {
        let mut jb = Vec::with_capacity(count * 4 * if wide { 2 } else { 1 });
        let mut wv = Vec::with_capacity(count * 4);
        for row in &infl {
            for slot in 0..4 {
                let (joint, w) = row.get(set * 4 + slot).copied().unwrap_or((0, 0));
                if wide {
                    jb.extend_from_slice(&(joint as u16).to_le_bytes());
                } else {
                    jb.push(joint as u8);
                }
                wv.push(w as f32 * scale);
            }
        }
        let ctype = if wide { UNSIGNED_SHORT } else { UNSIGNED_BYTE };
        let j = bin.push(
            &jb,
            Some(ARRAY_BUFFER),
            json!({"componentType": ctype, "count": count, "type": "VEC4", "name": format!("JOINTS_{set}")}),
        );
        let w = bin.push(
            &f32_bytes(wv),
            Some(ARRAY_BUFFER),
            json!({"componentType": FLOAT, "count": count, "type": "VEC4", "name": format!("WEIGHTS_{set}")}),
        );
        attributes[format!("JOINTS_{set}")] = json!(j);
        attributes[format!("WEIGHTS_{set}")] = json!(w);
    }
    let indices = bin.push(
        &triangles
            .iter()
            .flatten()
            .flat_map(|i| i.to_le_bytes())
            .collect::<Vec<u8>>(),
        Some(ELEMENT_ARRAY_BUFFER),
        json!({"componentType": UNSIGNED_INT, "count": triangles.len() * 3, "type": "SCALAR", "name": "indices"}),
    );
    let rest: Vec<Vec3> = avatar.fp_positions();
    let mut ibm = Vec::with_capacity(joints * 16);
    for t in std::iter::once(Vec3::ZERO).chain(rest.iter().copied()) {
        // Column-major 4×4: identity with translation −t.
        ibm.extend_from_slice(&[
            1.0, 0.0, 0.0, 0.0, 0.0, 1.0, 0.0, 0.0, 0.0, 0.0, 1.0, 0.0, -t.x, -t.y, -t.z, 1.0,
        ]);
    }
    let inverse_bind = bin.push(
        &f32_bytes(ibm),
        None,
        json!({"componentType": FLOAT, "count": joints, "type": "MAT4", "name": "inverseBindMatrices"}),
    );

    let mut nodes = vec![json!({
        "name": ROOT_JOINT,
        "children": (1..joints).collect::<Vec<usize>>(),
    })];
    for (f, t) in avatar.feature_points.iter().zip(&rest) {
        nodes.push(json!({"name": f.name, "translation": t.to_array()}));
    }
    let mesh_node = nodes.len();
    nodes.push(json!({"name": avatar.name, "mesh": 0, "skin": 0}));
    let names: HashMap<&str, usize> = avatar
        .feature_points
        .iter()
        .enumerate()
        .map(|(i, f)| (f.name.as_str(), i + 1))
        .collect();
    let doc = json!({
        "asset": {
            "version": "2.0",
            "generator": format!("facebridge {} export", env!("CARGO_PKG_VERSION")),
        },
        "scene": 0,
        "scenes": [{"name": avatar.name, "nodes": [0, mesh_node]}],
        "nodes": nodes,
        "meshes": [{
            "name": avatar.name,
            "primitives": [{"attributes": attributes, "indices": indices, "mode": 4}],
        }],
        "skins": [{
            "name": format!("{}_face", avatar.name),
            "joints": (0..joints).collect::<Vec<usize>>(),
            "skeleton": 0,
            "inverseBindMatrices": inverse_bind,
        }],
        "accessors": bin.accessors,
        "bufferViews": bin.views,
        "buffers": [{"byteLength": bin.bytes.len()}],
        "extras": {
            "facebridge": {
                "convention": "points mode: set joint `name`'s translation to the received feature point `name` (metres, Y-up, avatar head frame); docs/osc.md",
                "joints_by_feature_point": names,
            }
        },
    });
    Ok(glb_bytes(&doc, bin.bytes))
}

/// A GLB container: 12-byte header, JSON chunk (space padded), BIN chunk (zero padded).
fn glb_bytes(doc: &Value, mut bin: Vec<u8>) -> Vec<u8> {
    let mut json = serde_json::to_vec(doc).expect("a serde_json Value always serialises");
    while json.len() % 4 != 0 {
        json.push(b' ');
    }
    while bin.len() % 4 != 0 {
        bin.push(0);
    }
    let total = 12 + 8 + json.len() + 8 + bin.len();
    let mut out = Vec::with_capacity(total);
    out.extend_from_slice(b"glTF");
    out.extend_from_slice(&2u32.to_le_bytes());
    out.extend_from_slice(&(total as u32).to_le_bytes());
    out.extend_from_slice(&(json.len() as u32).to_le_bytes());
    out.extend_from_slice(b"JSON");
    out.extend_from_slice(&json);
    out.extend_from_slice(&(bin.len() as u32).to_le_bytes());
    out.extend_from_slice(b"BIN\0");
    out.extend_from_slice(&bin);
    out
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn influences_add_the_root_share_and_merge_duplicates() {
        // Vertex 1: fp 0 twice (0.25 + 0.25) and fp 1 at 0.25 → root 0.25. Vertex 2: a partition
        // of unity → no root. Vertex 0 is outside the mask → root 1.
        let w = ClusterWeights::from_parts(
            3,
            2,
            3,
            vec![1, 2],
            vec![0, 0, 1, 1, 0, 0],
            vec![0.25, 0.25, 0.25, 0.5, 0.5, 0.0],
        )
        .unwrap();
        let neutral = [Vec3::ZERO, Vec3::X, Vec3::Y];
        let lbs = Lbs::new(&neutral, &w).unwrap();
        let one = u32::from(WEIGHT_ONE);
        let i = influences(3, &w, &lbs);
        assert_eq!(i[0], vec![(0, one)]);
        assert_eq!(i[1], vec![(1, one / 2), (2, one / 4), (0, one / 4)]);
        assert_eq!(i[2], vec![(2, one / 2), (1, one / 2)]);
    }

    #[test]
    fn normals_are_unit_and_follow_the_winding() {
        let p = [Vec3::ZERO, Vec3::X, Vec3::Y, Vec3::splat(5.0)];
        let n = normals(&p, &[[0, 1, 2]]);
        assert_eq!(&n[..3], &[Vec3::Z; 3]);
        assert_eq!(n[3], Vec3::Z, "a vertex without area gets a unit normal");
    }
}
