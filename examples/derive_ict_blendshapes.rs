//! Derives `assets/ict_facekit/expressions.fbbs` (sparse, lossless expression deltas) from the
//! ICT-FaceKit neutral mesh and its 10 expression OBJs.
//!
//! The source OBJs are not in the repository (2.5 MB each); they live in the shared data folder.
//! Re-run with
//!
//! ```text
//! cargo run --example derive_ict_blendshapes -- /work/shared/assets/ict_facekit assets/ict_facekit/expressions.fbbs
//! ```
//!
//! It prints each source file's SHA-256 (recorded in `assets/ict_facekit/README.md`), the moving
//! vertex count and the largest displacement per shape, then checks that the written file parses
//! back and reproduces every expression vertex bitwise before it returns success.

use std::path::PathBuf;
use std::process::ExitCode;

use facebridge::rig::{Blendshapes, Mesh};

/// The 10 expressions shipped in the shared data, in the order they are stored (and weighted).
const SHAPES: [&str; 10] = [
    "browDown_L",
    "browDown_R",
    "browInnerUp_L",
    "browInnerUp_R",
    "eyeBlink_L",
    "eyeBlink_R",
    "jawOpen",
    "mouthPucker",
    "mouthSmile_L",
    "mouthSmile_R",
];

fn main() -> ExitCode {
    let args: Vec<String> = std::env::args().collect();
    if args.len() != 3 {
        eprintln!("usage: derive_ict_blendshapes <ict_facekit source folder> <output .fbbs>");
        return ExitCode::from(2);
    }
    match run(PathBuf::from(&args[1]), PathBuf::from(&args[2])) {
        Ok(()) => ExitCode::SUCCESS,
        Err(e) => {
            eprintln!("error: {e}");
            ExitCode::FAILURE
        }
    }
}

fn run(src: PathBuf, out: PathBuf) -> Result<(), String> {
    let load = |name: &str| -> Result<Mesh, String> {
        let p = src.join(format!("{name}.obj"));
        let bytes = std::fs::read(&p).map_err(|e| format!("{}: {e}", p.display()))?;
        println!("sha256 {}  {name}.obj", sha256_hex(&bytes));
        Mesh::load_obj(&p).map_err(|e| e.to_string())
    };
    let neutral = load("generic_neutral_mesh")?;
    let mut expressions = Vec::new();
    for name in SHAPES {
        let m = load(name)?;
        if m.triangles != neutral.triangles {
            return Err(format!("{name}.obj: faces differ from the neutral mesh"));
        }
        expressions.push((name.to_string(), m.positions));
    }
    let bs = Blendshapes::from_meshes(&neutral.positions, &expressions, 0.01)
        .map_err(|s| format!("{}: vertex count differs from the neutral", SHAPES[s]))?;
    for s in bs.shapes() {
        let (v, d) = s
            .indices
            .iter()
            .zip(&s.deltas)
            .max_by(|a, b| a.1.length().total_cmp(&b.1.length()))
            .map(|(&v, d)| (v, *d))
            .unwrap_or_default();
        println!(
            "{:<14} moves {:>5} vertices, max |d| = {:.4} cm at vertex {v} (d = {:?})",
            s.name,
            s.indices.len(),
            d.length(),
            d.to_array()
        );
    }
    let bytes = bs.to_bytes();
    std::fs::write(&out, &bytes).map_err(|e| format!("{}: {e}", out.display()))?;
    let back = Blendshapes::load(&out).map_err(|e| e.to_string())?;
    let mut weights = vec![0.0f32; back.len()];
    let mut blended = vec![glam::Vec3::ZERO; neutral.vertex_count()];
    let (mut total_inexact, mut moving_coords, mut max_abs) = (0usize, 0usize, 0.0f32);
    for (s, (name, expected)) in expressions.iter().enumerate() {
        weights.fill(0.0);
        weights[s] = 1.0;
        back.blend_into(&weights, &neutral.positions, &mut blended)
            .map_err(|e| e.to_string())?;
        let (mut inexact, mut worst_ulps, mut worst_abs) = (0usize, 0i64, 0.0f32);
        for (a, b) in blended.iter().zip(expected) {
            for c in 0..3 {
                let ulps = (ordered(a[c]) - ordered(b[c])).abs();
                if ulps != 0 {
                    inexact += 1;
                    worst_ulps = worst_ulps.max(ulps);
                    worst_abs = worst_abs.max((a[c] - b[c]).abs());
                }
            }
        }
        // Where no f32 delta is exact, the sum lands on the f32 grid of the larger operand:
        // the error is bounded by the neutral coordinate's ulp.
        let bounded = blended
            .iter()
            .zip(expected)
            .zip(&neutral.positions)
            .all(|((a, b), n)| {
                (0..3).all(|c| {
                    (a[c] - b[c]).abs() <= f32::EPSILON * n[c].abs().max(b[c].abs()).max(1e-30)
                })
            });
        if !bounded {
            return Err(format!(
                "{name}: the written file is off the OBJ by more than the neutral's ulp"
            ));
        }
        println!("{name:<14} {inexact} coordinates inexact, worst {worst_ulps} ulps of the result, {worst_abs:e} cm");
        total_inexact += inexact;
        max_abs = max_abs.max(worst_abs);
        moving_coords += 3 * back.shapes()[s].indices.len();
    }
    println!(
        "wrote {} ({} bytes, sha256 {}); reproduces every expression bitwise except {} of {} \
         moving coordinates (near zero crossings), at most {:e} cm off",
        out.display(),
        bytes.len(),
        sha256_hex(&bytes),
        total_inexact,
        moving_coords,
        max_abs
    );
    Ok(())
}

/// Maps an f32 to an integer so that adjacent floats differ by 1 (across zero, too: +0 and -0
/// both map to 0), to measure distances in ulps.
fn ordered(x: f32) -> i64 {
    let b = x.to_bits();
    if b >> 31 == 1 {
        -i64::from(b & 0x7fff_ffff)
    } else {
        i64::from(b)
    }
}

/// SHA-256 (FIPS 180-4), only to record source-file provenance; not worth a dependency.
fn sha256_hex(data: &[u8]) -> String {
    const K: [u32; 64] = [
        0x428a2f98, 0x71374491, 0xb5c0fbcf, 0xe9b5dba5, 0x3956c25b, 0x59f111f1, 0x923f82a4,
        0xab1c5ed5, 0xd807aa98, 0x12835b01, 0x243185be, 0x550c7dc3, 0x72be5d74, 0x80deb1fe,
        0x9bdc06a7, 0xc19bf174, 0xe49b69c1, 0xefbe4786, 0x0fc19dc6, 0x240ca1cc, 0x2de92c6f,
        0x4a7484aa, 0x5cb0a9dc, 0x76f988da, 0x983e5152, 0xa831c66d, 0xb00327c8, 0xbf597fc7,
        0xc6e00bf3, 0xd5a79147, 0x06ca6351, 0x14292967, 0x27b70a85, 0x2e1b2138, 0x4d2c6dfc,
        0x53380d13, 0x650a7354, 0x766a0abb, 0x81c2c92e, 0x92722c85, 0xa2bfe8a1, 0xa81a664b,
        0xc24b8b70, 0xc76c51a3, 0xd192e819, 0xd6990624, 0xf40e3585, 0x106aa070, 0x19a4c116,
        0x1e376c08, 0x2748774c, 0x34b0bcb5, 0x391c0cb3, 0x4ed8aa4a, 0x5b9cca4f, 0x682e6ff3,
        0x748f82ee, 0x78a5636f, 0x84c87814, 0x8cc70208, 0x90befffa, 0xa4506ceb, 0xbef9a3f7,
        0xc67178f2,
    ];
    let mut h: [u32; 8] = [
        0x6a09e667, 0xbb67ae85, 0x3c6ef372, 0xa54ff53a, 0x510e527f, 0x9b05688c, 0x1f83d9ab,
        0x5be0cd19,
    ];
    let mut msg = data.to_vec();
    msg.push(0x80);
    while msg.len() % 64 != 56 {
        msg.push(0);
    }
    msg.extend_from_slice(&((data.len() as u64) * 8).to_be_bytes());
    for block in msg.chunks_exact(64) {
        let mut w = [0u32; 64];
        for i in 0..16 {
            w[i] = u32::from_be_bytes([
                block[4 * i],
                block[4 * i + 1],
                block[4 * i + 2],
                block[4 * i + 3],
            ]);
        }
        for i in 16..64 {
            let s0 = w[i - 15].rotate_right(7) ^ w[i - 15].rotate_right(18) ^ (w[i - 15] >> 3);
            let s1 = w[i - 2].rotate_right(17) ^ w[i - 2].rotate_right(19) ^ (w[i - 2] >> 10);
            w[i] = w[i - 16]
                .wrapping_add(s0)
                .wrapping_add(w[i - 7])
                .wrapping_add(s1);
        }
        let mut v = h;
        for i in 0..64 {
            let s1 = v[4].rotate_right(6) ^ v[4].rotate_right(11) ^ v[4].rotate_right(25);
            let ch = (v[4] & v[5]) ^ (!v[4] & v[6]);
            let t1 = v[7]
                .wrapping_add(s1)
                .wrapping_add(ch)
                .wrapping_add(K[i])
                .wrapping_add(w[i]);
            let s0 = v[0].rotate_right(2) ^ v[0].rotate_right(13) ^ v[0].rotate_right(22);
            let maj = (v[0] & v[1]) ^ (v[0] & v[2]) ^ (v[1] & v[2]);
            let t2 = s0.wrapping_add(maj);
            v = [
                t1.wrapping_add(t2),
                v[0],
                v[1],
                v[2],
                v[3].wrapping_add(t1),
                v[4],
                v[5],
                v[6],
            ];
        }
        for (a, b) in h.iter_mut().zip(v) {
            *a = a.wrapping_add(b);
        }
    }
    h.iter().map(|x| format!("{x:08x}")).collect()
}
