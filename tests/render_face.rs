//! The renderer on the real face: the ICT neutral against the ICT `jawOpen` expression (the
//! shipped blendshapes), front view. The mouth region changes, the forehead does not, and the
//! face fills a plausible share of the picture.

use std::path::Path;

use facebridge::render::{Camera, Image, Projection, RenderOptions, Renderer, View};
use facebridge::rig::{Blendshapes, Rig};
use glam::Vec3;

const W: u32 = 160;
const H: u32 = 160;

/// Mean absolute channel difference of two images over a square of half-size `r` at `(x, y)`.
fn window_diff(a: &Image, b: &Image, (x, y): (f32, f32), r: i64) -> f64 {
    let (cx, cy) = (x.round() as i64, y.round() as i64);
    let mut sum = 0u64;
    let mut n = 0u64;
    for yy in cy - r..=cy + r {
        for xx in cx - r..=cx + r {
            let (Some(p), Some(q)) = (a.get(xx as u32, yy as u32), b.get(xx as u32, yy as u32))
            else {
                continue;
            };
            for c in 0..3 {
                sum += u64::from(p[c].abs_diff(q[c]));
                n += 1;
            }
        }
    }
    sum as f64 / n.max(1) as f64
}

#[test]
fn an_open_jaw_changes_the_mouth_and_not_the_forehead() {
    let root = Path::new(env!("CARGO_MANIFEST_DIR"));
    let rig = Rig::load(&root.join("configs/rigs/ict.toml")).unwrap();
    let shapes = Blendshapes::load(&root.join("assets/ict_facekit/expressions.fbbs"))
        .unwrap()
        .to_metres();
    let mut weights = vec![0.0; shapes.len()];
    weights[shapes.index_of("jawOpen").expect("ICT has jawOpen")] = 1.0;
    let mut open = vec![Vec3::ZERO; rig.mesh.positions.len()];
    shapes
        .blend_into(&weights, &rig.mesh.positions, &mut open)
        .unwrap();

    let fps = rig.fp_positions();
    let cam = Camera::framing(
        &fps,
        &rig.mesh.positions,
        View::Front,
        Projection::Perspective,
        W,
        H,
        0.3,
    )
    .unwrap();
    let opts = RenderOptions::default();
    let mut r = Renderer::new();
    let mut neutral_img = Image::new(W, H, opts.background);
    let mut open_img = neutral_img.clone();
    let s = r.render_into(
        &cam,
        &rig.mesh.positions,
        &rig.mesh.triangles,
        &opts,
        &mut neutral_img,
    );
    r.render_into(&cam, &open, &rig.mesh.triangles, &opts, &mut open_img);

    let share = s.pixels_covered as f64 / f64::from(W * H);
    assert!(
        (0.4..0.98).contains(&share),
        "the face covers {share:.2} of the picture"
    );
    let at = |name: &str| {
        let p = fps[rig.fp_index(name).unwrap()];
        let (x, y, _) = cam.project(p).unwrap();
        (x, y)
    };
    // Between the lips (the mouth opens there) and on the forehead.
    let (ux, uy) = at("UpperLipC");
    let (lx, ly) = at("LowerLipC");
    let mouth = window_diff(
        &neutral_img,
        &open_img,
        ((ux + lx) / 2.0, (uy + ly) / 2.0 + 3.0),
        6,
    );
    let chin = window_diff(&neutral_img, &open_img, at("Chin"), 4);
    let forehead = window_diff(&neutral_img, &open_img, at("ForeheadC"), 6);
    assert!(
        mouth > 15.0,
        "mouth region changed by {mouth:.1} levels on average"
    );
    assert!(chin > 5.0, "chin region changed by {chin:.1}");
    assert!(forehead < 1.0, "forehead changed by {forehead:.1}");
    // Same input, same pixels.
    let mut again = Image::new(W, H, opts.background);
    Renderer::new().render_into(&cam, &open, &rig.mesh.triangles, &opts, &mut again);
    assert_eq!(again, open_img);
}
