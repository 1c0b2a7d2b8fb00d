//! Reading the bridge's `jsonl:` file sink back (one JSON object per emitted frame; the schema
//! is in docs/bridge.md).
#![allow(dead_code)] // each test binary uses the part it needs

use std::collections::BTreeMap;
use std::path::Path;

use glam::Vec3;

/// The frames of a JSON-lines file, by frame number.
pub fn read_jsonl(p: &Path) -> BTreeMap<u32, serde_json::Value> {
    std::fs::read_to_string(p)
        .unwrap()
        .lines()
        .map(|l| {
            let v: serde_json::Value = serde_json::from_str(l).unwrap();
            (v["frame"].as_u64().unwrap() as u32, v)
        })
        .collect()
}

/// Frame numbers in the order the sink wrote them.
pub fn frame_order(p: &Path) -> Vec<u32> {
    std::fs::read_to_string(p)
        .unwrap()
        .lines()
        .map(|l| {
            let v: serde_json::Value = serde_json::from_str(l).unwrap();
            v["frame"].as_u64().unwrap() as u32
        })
        .collect()
}

/// A `[x, y, z]` array of a frame object.
pub fn json_vec3(v: &serde_json::Value) -> Vec3 {
    let f = |i: usize| v[i].as_f64().unwrap() as f32;
    Vec3::new(f(0), f(1), f(2))
}
