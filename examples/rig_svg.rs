//! Draws a front view (orthographic along -Z, metres, Y up) of each shipped rig as an SVG: the
//! outline of the face mask (its boundary edges, which also trace the cut-out eyes and mouth),
//! the lip and lid tag regions as coloured dots, and the feature points with their names (stable
//! points red, with a ★). Used to check the placement by eye and for docs/rigs.md; the pictures
//! are checked against the rig files by `tests/docs_rig_pictures.rs`, so after changing a rig:
//!
//! ```text
//! cargo run --example rig_svg -- configs/rigs docs/img
//! ```

use std::collections::HashMap;
use std::fmt::Write as _;
use std::path::PathBuf;
use std::process::ExitCode;

use facebridge::rig::{Rig, Tags};

/// The shipped rigs, by file stem in `configs/rigs/` (and picture name in `docs/img/`).
pub const RIGS: [&str; 3] = ["ict", "mediapipe", "lee_perry_smith"];

fn main() -> ExitCode {
    let args: Vec<String> = std::env::args().collect();
    if args.len() != 3 {
        eprintln!("usage: rig_svg <rigs folder> <output folder>");
        return ExitCode::from(2);
    }
    let (rigs, out) = (PathBuf::from(&args[1]), PathBuf::from(&args[2]));
    for name in RIGS {
        let rig = match Rig::load(&rigs.join(format!("{name}.toml"))) {
            Ok(r) => r,
            Err(e) => {
                eprintln!("error: {e}");
                return ExitCode::FAILURE;
            }
        };
        let path = out.join(format!("{name}.svg"));
        if let Err(e) = std::fs::write(&path, svg(&rig)) {
            eprintln!("error: {}: {e}", path.display());
            return ExitCode::FAILURE;
        }
        println!("wrote {}", path.display());
    }
    ExitCode::SUCCESS
}

/// The SVG text of `rig`'s front view (deterministic: the same rig gives the same bytes).
pub fn svg(rig: &Rig) -> String {
    let pts: Vec<(f32, f32)> = rig
        .mask
        .iter()
        .map(|&v| {
            let p = rig.mesh.positions[v as usize];
            (p.x, p.y)
        })
        .collect();
    let (mut x0, mut x1, mut y0, mut y1) = (f32::MAX, f32::MIN, f32::MAX, f32::MIN);
    for &(x, y) in &pts {
        x0 = x0.min(x);
        x1 = x1.max(x);
        y0 = y0.min(y);
        y1 = y1.max(y);
    }
    let width = 640.0f32;
    let margin = 60.0f32;
    let s = (width - 2.0 * margin) / (x1 - x0).max(y1 - y0);
    let height = (y1 - y0) * s + 2.0 * margin;
    let px = |x: f32| margin + (x - x0) * s;
    let py = |y: f32| margin + (y1 - y) * s;
    let mut o = String::new();
    let _ = writeln!(
        o,
        r#"<svg xmlns="http://www.w3.org/2000/svg" width="{width:.0}" height="{height:.0}" viewBox="0 0 {width:.0} {height:.0}" font-family="sans-serif" font-size="9">"#
    );
    let _ = writeln!(
        o,
        r#"<rect width="100%" height="100%" fill="white"/><text x="8" y="16" font-size="13">{} — front view, face mask outline, lip/lid tags, {} feature points ({} stable, ★)</text>"#,
        rig.name,
        rig.feature_points.len(),
        rig.stable.len()
    );
    // Mask boundary: edges of mask triangles used by exactly one mask triangle, with seam
    // duplicates (same position) counted as one vertex so UV seams are not drawn.
    let mut canon: HashMap<[u32; 3], u32> = HashMap::new();
    let id: Vec<u32> = (0..rig.mesh.vertex_count() as u32)
        .map(|v| {
            let key = rig.mesh.positions[v as usize].to_array().map(f32::to_bits);
            *canon.entry(key).or_insert(v)
        })
        .collect();
    let mut edges: HashMap<(u32, u32), u32> = HashMap::new();
    for t in &rig.mesh.triangles {
        if t[0] == t[1] || t[1] == t[2] || t[0] == t[2] {
            continue; // seam stitches
        }
        if t.iter().all(|&v| rig.in_mask[v as usize]) {
            for k in 0..3 {
                let (a, b) = (id[t[k] as usize], id[t[(k + 1) % 3] as usize]);
                *edges.entry((a.min(b), a.max(b))).or_default() += 1;
            }
        }
    }
    // Sorted, so that the same rig always gives the same file (a `HashMap`'s order changes from
    // run to run, and `tests/docs_rig_pictures.rs` compares the files byte for byte).
    let mut boundary: Vec<(u32, u32)> = edges
        .into_iter()
        .filter(|&(_, n)| n == 1)
        .map(|(e, _)| e)
        .collect();
    boundary.sort_unstable();
    let mut path = String::new();
    for (a, b) in boundary {
        let (pa, pb) = (
            rig.mesh.positions[a as usize],
            rig.mesh.positions[b as usize],
        );
        let _ = write!(
            path,
            "M{:.1} {:.1}L{:.1} {:.1}",
            px(pa.x),
            py(pa.y),
            px(pb.x),
            py(pb.y)
        );
    }
    let _ = writeln!(
        o,
        r##"<path d="{path}" stroke="#888" stroke-width="0.7" fill="none"/>"##
    );
    for (tag, colour) in [
        (Tags::UPPER_LIP, "#e8743b"),
        (Tags::LOWER_LIP, "#945ecf"),
        (Tags::UPPER_LID, "#19a979"),
        (Tags::LOWER_LID, "#1f78c1"),
    ] {
        let _ = write!(o, r#"<g fill="{colour}" fill-opacity="0.5">"#);
        for &v in &rig.mask {
            if rig.vertex_tags[v as usize].contains(tag) {
                let p = rig.mesh.positions[v as usize];
                let _ = write!(
                    o,
                    r#"<circle cx="{:.1}" cy="{:.1}" r="1.3"/>"#,
                    px(p.x),
                    py(p.y)
                );
            }
        }
        let _ = writeln!(o, "</g>");
    }
    for fp in &rig.feature_points {
        let (x, y) = (px(fp.position.x), py(fp.position.y));
        let colour = if fp.stable { "#d00" } else { "#000" };
        let (anchor, dx) = if fp.tags.contains(Tags::RIGHT) {
            ("end", -5.0)
        } else {
            ("start", 5.0)
        };
        let _ = writeln!(
            o,
            r#"<circle cx="{x:.1}" cy="{y:.1}" r="3" fill="{colour}"/><text x="{:.1}" y="{:.1}" text-anchor="{anchor}" fill="{colour}">{}{}</text>"#,
            x + dx,
            y - 3.0,
            fp.name,
            if fp.stable { " ★" } else { "" }
        );
    }
    o.push_str("</svg>\n");
    o
}
