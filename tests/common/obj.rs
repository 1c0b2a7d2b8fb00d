//! Reading the bridge's `obj:` file sink back (`v x y z` lines, in vertex order).
#![allow(dead_code)] // each test binary uses the part it needs

use std::path::Path;

use glam::Vec3;

/// The vertices of one OBJ file the bridge wrote.
pub fn read_obj(p: &Path) -> Vec<Vec3> {
    std::fs::read_to_string(p)
        .unwrap_or_else(|e| panic!("{}: {e}", p.display()))
        .lines()
        .filter_map(|l| l.strip_prefix("v "))
        .map(|l| {
            let v: Vec<f32> = l.split_whitespace().map(|x| x.parse().unwrap()).collect();
            Vec3::new(v[0], v[1], v[2])
        })
        .collect()
}

/// The OBJ the bridge wrote into `dir` for source frame `frame`.
pub fn read_frame_obj(dir: &Path, frame: u32) -> Vec<Vec3> {
    read_obj(&dir.join(facebridge::io::files::obj_file_name(frame)))
}
