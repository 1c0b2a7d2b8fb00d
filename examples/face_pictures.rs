//! Truth beside result, as a person sees it: front orthographic, flat-shaded, z-buffered pictures
//! of the shipped avatars driven by the ICT-FaceKit performer (its blendshapes), for the
//! deformation before and after session 3's per-region reach (docs/method.md §3). Writes into the
//! given folder:
//!
//! * `deform-ict.png` — rows: truth (the blended ICT mesh), before (`ClusterOptions::UNIFORM_2`),
//!   after (the default); columns: the expressions below.
//! * `deform-ict-mouth.png` — the mouth and chin at jaw-open, truth / before / after.
//! * (`reference` only) `reference-ict-blink.png` — the left eye at the blink, truth / reference /
//!   default / default with the skirt and the lid followers.
//! * `deform-mediapipe.png`, `deform-lee_perry_smith.png` — rows: before, after (no truth).
//!
//! Back faces (a triangle folded over, or the inside of the mouth seen through it) are drawn dark.
//!
//! With a second argument `reference`, the "before" rows are the score's reference setting
//! (`facebridge::score::takes::reference_method`, issue 10's simple reference), a last row adds
//! the default with a 12 mm skirt (`deform::with_skirt`: the mouth and eye sockets follow the
//! rims) and the lid shells and lashes following the lids (`deform::with_lid_followers`), and
//! the files are named `reference-*.png`.
//!
//! ```text
//! cargo run --release --example face_pictures -- docs/img [reference]
//! ```

use std::path::{Path, PathBuf};
use std::process::ExitCode;

use facebridge::deform::metrics;
use facebridge::deform::ClusterOptions;
use facebridge::rig::{Blendshapes, Rig};
use glam::Vec3;

/// The expressions drawn, as blend weights by ICT shape name: the review's four, then held-out
/// mixes no default was chosen on.
const EXPRESSIONS: [(&str, &[(&str, f32)]); 6] = [
    ("jawOpen", &[("jawOpen", 1.0)]),
    (
        "jawOpen + smile",
        &[
            ("jawOpen", 1.0),
            ("mouthSmile_L", 1.0),
            ("mouthSmile_R", 1.0),
        ],
    ),
    (
        "pucker + browDown",
        &[
            ("mouthPucker", 1.0),
            ("browDown_L", 1.0),
            ("browDown_R", 1.0),
        ],
    ),
    ("blink", &[("eyeBlink_L", 1.0), ("eyeBlink_R", 1.0)]),
    (
        "smirk + brow",
        &[
            ("mouthSmile_L", 1.0),
            ("browInnerUp_R", 0.8),
            ("jawOpen", 0.3),
        ],
    ),
    ("half jaw + wink", &[("jawOpen", 0.5), ("eyeBlink_L", 1.0)]),
];

fn main() -> ExitCode {
    let args: Vec<String> = std::env::args().collect();
    let before = match args.get(2).map(String::as_str) {
        None => ("deform", ClusterOptions::UNIFORM_2),
        Some("reference") => (
            "reference",
            facebridge::score::takes::reference_method().cluster,
        ),
        Some(_) => {
            eprintln!("usage: face_pictures <output folder> [reference]");
            return ExitCode::from(2);
        }
    };
    if args.len() < 2 || args.len() > 3 {
        eprintln!("usage: face_pictures <output folder> [reference]");
        return ExitCode::from(2);
    }
    match run(Path::new(&args[1]), before) {
        Ok(()) => ExitCode::SUCCESS,
        Err(e) => {
            eprintln!("error: {e}");
            ExitCode::FAILURE
        }
    }
}

fn run(out: &Path, (prefix, before_opts): (&str, ClusterOptions)) -> Result<(), String> {
    let root = PathBuf::from(env!("CARGO_MANIFEST_DIR"));
    let load = |name: &str| {
        Rig::load(&root.join(format!("configs/rigs/{name}.toml"))).map_err(|e| e.to_string())
    };
    let ict = load("ict")?;
    let shapes = Blendshapes::load(&root.join("assets/ict_facekit/expressions.fbbs"))
        .map_err(|e| e.to_string())?
        .to_metres();
    let mut weights = Vec::new();
    for (_, parts) in EXPRESSIONS {
        let mut w = vec![0.0; shapes.len()];
        for (s, x) in parts {
            w[shapes.index_of(s).ok_or(format!("no shape {s}"))?] = *x;
        }
        weights.push(w);
    }
    for name in ["ict", "mediapipe", "lee_perry_smith"] {
        let avatar = load(name)?;
        let before = metrics::drive(&ict, &shapes, &weights, &avatar, before_opts)
            .map_err(|e| e.to_string())?;
        let after = metrics::drive(&ict, &shapes, &weights, &avatar, ClusterOptions::default())
            .map_err(|e| e.to_string())?;
        // In the reference comparison, a last row with the sockets following the rims.
        let skirted = (prefix == "reference")
            .then(|| {
                metrics::drive_extended(
                    &ict,
                    &shapes,
                    &weights,
                    &avatar,
                    ClusterOptions::default(),
                    0.012,
                    true,
                )
            })
            .transpose()
            .map_err(|e| e.to_string())?;
        let mut rows = Vec::new();
        if name == "ict" {
            let truth: Vec<Vec<Vec3>> = weights
                .iter()
                .map(|w| {
                    let mut m = vec![Vec3::ZERO; ict.mesh.positions.len()];
                    shapes.blend_into(w, &ict.mesh.positions, &mut m).map(|_| m)
                })
                .collect::<Result<_, _>>()
                .map_err(|e| e.to_string())?;
            // The mouth at jaw-open, larger.
            let mouth = mouth_view(&avatar);
            let mut shown = vec![&truth[0], &before.frames[0], &after.frames[0]];
            if let Some(s) = &skirted {
                shown.push(&s.frames[0]);
            }
            let panels: Vec<Image> = shown
                .iter()
                .map(|m| render(&avatar.mesh.triangles, m, mouth, 300))
                .collect();
            write_png(
                &out.join(format!("{prefix}-ict-mouth.png")),
                &Image::row(&panels),
            )?;
            // The blink, the left eye, larger: truth, before, after (and the last row's).
            if let Some(s) = &skirted {
                let eye = eye_view(&avatar);
                let panels: Vec<Image> =
                    [&truth[3], &before.frames[3], &after.frames[3], &s.frames[3]]
                        .iter()
                        .map(|m| render(&avatar.mesh.triangles, m, eye, 300))
                        .collect();
                write_png(
                    &out.join(format!("{prefix}-ict-blink.png")),
                    &Image::row(&panels),
                )?;
            }
            rows.push(truth);
        }
        rows.push(before.frames);
        rows.push(after.frames);
        if let Some(s) = skirted {
            rows.push(s.frames);
        }
        let view = face_view(&avatar);
        let sheet: Vec<Image> = rows
            .iter()
            .map(|frames| {
                let panels: Vec<Image> = frames
                    .iter()
                    .map(|m| render(&avatar.mesh.triangles, m, view, 170))
                    .collect();
                Image::row(&panels)
            })
            .collect();
        write_png(
            &out.join(format!("{prefix}-{name}.png")),
            &Image::column(&sheet),
        )?;
    }
    Ok(())
}

/// An axis-aligned window of the front (x, y) plane, metres.
#[derive(Debug, Clone, Copy)]
struct View {
    x0: f32,
    x1: f32,
    y0: f32,
    y1: f32,
}

fn fp_box(rig: &Rig, names: &[&str]) -> View {
    let mut v = View {
        x0: f32::INFINITY,
        x1: f32::NEG_INFINITY,
        y0: f32::INFINITY,
        y1: f32::NEG_INFINITY,
    };
    for f in &rig.feature_points {
        if names.is_empty() || names.contains(&f.name.as_str()) {
            v.x0 = v.x0.min(f.position.x);
            v.x1 = v.x1.max(f.position.x);
            v.y0 = v.y0.min(f.position.y);
            v.y1 = v.y1.max(f.position.y);
        }
    }
    v
}

/// The whole face: the feature points' box, widened by 30 % sideways and down to below the chin.
fn face_view(rig: &Rig) -> View {
    let b = fp_box(rig, &[]);
    let (w, h) = (b.x1 - b.x0, b.y1 - b.y0);
    View {
        x0: b.x0 - 0.3 * w,
        x1: b.x1 + 0.3 * w,
        y0: b.y0 - 0.35 * h,
        y1: b.y1 + 0.1 * h,
    }
}

/// The mouth and chin: from the nose base down past the chin, as wide as the jaw points.
fn mouth_view(rig: &Rig) -> View {
    let b = fp_box(rig, &["NoseBase", "MouthCornerL", "MouthCornerR", "Chin"]);
    let w = b.x1 - b.x0;
    let h = b.y1 - b.y0;
    View {
        x0: b.x0 - 0.45 * w,
        x1: b.x1 + 0.45 * w,
        y0: b.y0 - 0.6 * h,
        y1: b.y1 + 0.1 * h,
    }
}

fn eye_view(rig: &Rig) -> View {
    let b = fp_box(rig, &["UpperLidL", "LowerLidL", "BrowMidL"]);
    let h = b.y1 - b.y0;
    let (cx, cy) = (0.5 * (b.x0 + b.x1), b.y0 + 0.3 * h);
    View {
        x0: cx - 0.9 * h,
        x1: cx + 0.9 * h,
        y0: cy - 0.55 * h,
        y1: cy + 0.55 * h,
    }
}

/// A grey image.
struct Image {
    w: usize,
    h: usize,
    px: Vec<u8>,
}

impl Image {
    fn row(parts: &[Image]) -> Image {
        let h = parts.iter().map(|p| p.h).max().unwrap_or(0);
        let w: usize = parts.iter().map(|p| p.w).sum();
        let mut px = vec![255u8; w * h];
        let mut x0 = 0;
        for p in parts {
            for y in 0..p.h {
                px[y * w + x0..y * w + x0 + p.w].copy_from_slice(&p.px[y * p.w..(y + 1) * p.w]);
            }
            x0 += p.w;
        }
        Image { w, h, px }
    }

    fn column(parts: &[Image]) -> Image {
        let w = parts.iter().map(|p| p.w).max().unwrap_or(0);
        let mut px = Vec::new();
        let mut h = 0;
        for p in parts {
            for y in 0..p.h {
                px.extend_from_slice(&p.px[y * p.w..(y + 1) * p.w]);
                px.resize(px.len() + w - p.w, 255);
            }
            h += p.h;
        }
        Image { w, h, px }
    }
}

/// Front orthographic view (looking down −Z, Y up), flat Lambert shading from a light above the
/// viewer, z-buffer; back faces dark grey.
fn render(triangles: &[[u32; 3]], p: &[Vec3], v: View, width: usize) -> Image {
    let scale = width as f32 / (v.x1 - v.x0);
    let height = ((v.y1 - v.y0) * scale).round() as usize;
    let mut img = Image {
        w: width,
        h: height,
        px: vec![255; width * height],
    };
    let mut depth = vec![f32::NEG_INFINITY; width * height];
    let light = Vec3::new(0.25, 0.45, 1.0).normalize();
    for t in triangles {
        let [a, b, c] = t.map(|i| p[i as usize]);
        let n = (b - a).cross(c - a);
        if !n.is_finite() || n.length_squared() == 0.0 {
            continue;
        }
        let n = n.normalize();
        let shade = if n.z >= 0.0 {
            (40.0 + 210.0 * n.dot(light).max(0.0)) as u8
        } else {
            45
        };
        let s = [a, b, c].map(|q| ((q.x - v.x0) * scale, (v.y1 - q.y) * scale, q.z));
        // The pixel span of one screen axis, clipped to the image.
        let span = |axis: fn(&(f32, f32, f32)) -> f32, size: usize| {
            let lo = s.iter().map(axis).fold(f32::INFINITY, f32::min);
            let hi = s.iter().map(axis).fold(f32::NEG_INFINITY, f32::max);
            (
                lo.floor().max(0.0) as usize,
                hi.ceil().min(size as f32 - 1.0),
            )
        };
        let (xmin, xmax) = span(|q| q.0, width);
        let (ymin, ymax) = span(|q| q.1, height);
        if xmax < 0.0 || ymax < 0.0 {
            continue;
        }
        let area = (s[1].0 - s[0].0) * (s[2].1 - s[0].1) - (s[2].0 - s[0].0) * (s[1].1 - s[0].1);
        if area.abs() < 1e-12 {
            continue;
        }
        for y in ymin..=ymax as usize {
            for x in xmin..=xmax as usize {
                let (px, py) = (x as f32 + 0.5, y as f32 + 0.5);
                let edge = |i: usize, j: usize| {
                    ((s[j].0 - s[i].0) * (py - s[i].1) - (px - s[i].0) * (s[j].1 - s[i].1)) / area
                };
                let (l0, l1, l2) = (edge(1, 2), edge(2, 0), edge(0, 1));
                if l0 < 0.0 || l1 < 0.0 || l2 < 0.0 {
                    continue;
                }
                let z = l0 * s[0].2 + l1 * s[1].2 + l2 * s[2].2;
                let at = y * width + x;
                if z > depth[at] {
                    depth[at] = z;
                    img.px[at] = shade;
                }
            }
        }
    }
    img
}

/// An 8-bit greyscale PNG: rows filtered by "up" (flat shading repeats rows), zlib stream of
/// fixed-Huffman deflate blocks with a simple LZ77 (one hash candidate per position).
fn write_png(path: &Path, img: &Image) -> Result<(), String> {
    let mut raw = Vec::with_capacity((img.w + 1) * img.h);
    for y in 0..img.h {
        raw.push(2u8); // filter: up
        for x in 0..img.w {
            let above = if y == 0 {
                0
            } else {
                img.px[(y - 1) * img.w + x]
            };
            raw.push(img.px[y * img.w + x].wrapping_sub(above));
        }
    }
    let crc = crc::Crc::<u32>::new(&crc::CRC_32_ISO_HDLC);
    let chunk = |out: &mut Vec<u8>, kind: &[u8; 4], data: &[u8]| {
        out.extend_from_slice(&(data.len() as u32).to_be_bytes());
        let mut d = crc.digest();
        d.update(kind);
        d.update(data);
        out.extend_from_slice(kind);
        out.extend_from_slice(data);
        out.extend_from_slice(&d.finalize().to_be_bytes());
    };
    let mut png = b"\x89PNG\r\n\x1a\n".to_vec();
    let mut ihdr = Vec::new();
    ihdr.extend_from_slice(&(img.w as u32).to_be_bytes());
    ihdr.extend_from_slice(&(img.h as u32).to_be_bytes());
    ihdr.extend_from_slice(&[8, 0, 0, 0, 0]); // 8-bit grey
    chunk(&mut png, b"IHDR", &ihdr);
    chunk(&mut png, b"IDAT", &zlib(&raw));
    chunk(&mut png, b"IEND", &[]);
    std::fs::write(path, png).map_err(|e| format!("{}: {e}", path.display()))
}

/// Bits written least significant first, as deflate wants.
struct Bits {
    out: Vec<u8>,
    acc: u64,
    n: u32,
}

impl Bits {
    fn put(&mut self, value: u32, bits: u32) {
        self.acc |= (value as u64) << self.n;
        self.n += bits;
        while self.n >= 8 {
            self.out.push(self.acc as u8);
            self.acc >>= 8;
            self.n -= 8;
        }
    }
    /// A Huffman code, most significant bit first.
    fn code(&mut self, code: u32, len: u32) {
        self.put(code.reverse_bits() >> (32 - len), len);
    }
    fn literal(&mut self, sym: u32) {
        match sym {
            0..=143 => self.code(0x30 + sym, 8),
            144..=255 => self.code(0x190 + sym - 144, 9),
            256..=279 => self.code(sym - 256, 7),
            _ => self.code(0xC0 + sym - 280, 8),
        }
    }
}

const LEN_BASE: [u32; 29] = [
    3, 4, 5, 6, 7, 8, 9, 10, 11, 13, 15, 17, 19, 23, 27, 31, 35, 43, 51, 59, 67, 83, 99, 115, 131,
    163, 195, 227, 258,
];
const LEN_EXTRA: [u32; 29] = [
    0, 0, 0, 0, 0, 0, 0, 0, 1, 1, 1, 1, 2, 2, 2, 2, 3, 3, 3, 3, 4, 4, 4, 4, 5, 5, 5, 5, 0,
];
const DIST_BASE: [u32; 30] = [
    1, 2, 3, 4, 5, 7, 9, 13, 17, 25, 33, 49, 65, 97, 129, 193, 257, 385, 513, 769, 1025, 1537,
    2049, 3073, 4097, 6145, 8193, 12289, 16385, 24577,
];
const DIST_EXTRA: [u32; 30] = [
    0, 0, 0, 0, 1, 1, 2, 2, 3, 3, 4, 4, 5, 5, 6, 6, 7, 7, 8, 8, 9, 9, 10, 10, 11, 11, 12, 12, 13,
    13,
];

fn zlib(data: &[u8]) -> Vec<u8> {
    let mut b = Bits {
        out: vec![0x78, 0x01],
        acc: 0,
        n: 0,
    };
    b.put(1, 1); // final block
    b.put(1, 2); // fixed Huffman
    let mut head = vec![usize::MAX; 1 << 15];
    let hash = |i: usize| {
        (((data[i] as usize) << 10) ^ ((data[i + 1] as usize) << 5) ^ (data[i + 2] as usize))
            & 0x7fff
    };
    let mut i = 0;
    while i < data.len() {
        let mut best = (0usize, 0usize);
        if i + 3 <= data.len() {
            let h = hash(i);
            let cand = head[h];
            head[h] = i;
            if cand != usize::MAX && i - cand <= 32768 {
                let max = (data.len() - i).min(258);
                let len = (0..max)
                    .take_while(|&k| data[cand + k] == data[i + k])
                    .count();
                if len >= 3 {
                    best = (len, i - cand);
                }
            }
        }
        if best.0 >= 3 {
            let (len, dist) = (best.0 as u32, best.1 as u32);
            let li = LEN_BASE.iter().rposition(|&x| x <= len).unwrap_or(0);
            b.literal(257 + li as u32);
            b.put(len - LEN_BASE[li], LEN_EXTRA[li]);
            let di = DIST_BASE.iter().rposition(|&x| x <= dist).unwrap_or(0);
            b.code(di as u32, 5);
            b.put(dist - DIST_BASE[di], DIST_EXTRA[di]);
            for k in i + 1..(i + len as usize).min(data.len().saturating_sub(2)) {
                head[hash(k)] = k;
            }
            i += len as usize;
        } else {
            b.literal(data[i] as u32);
            i += 1;
        }
    }
    b.literal(256);
    if b.n > 0 {
        b.put(0, 8 - b.n);
    }
    let (mut s1, mut s2) = (1u32, 0u32);
    for &x in data {
        s1 = (s1 + x as u32) % 65521;
        s2 = (s2 + s1) % 65521;
    }
    b.out.extend_from_slice(&((s2 << 16) | s1).to_be_bytes());
    b.out
}
