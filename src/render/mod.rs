//! A small deterministic software rasteriser for looking at faces: `facebridge preview` renders
//! the deformed avatar with it, tests and docs pictures too.
//!
//! Geometry layer: pure. [`Camera::framing`] and [`Renderer::new`] are set-up;
//! [`Renderer::render_into`] draws one mesh into an [`Image`] without allocating (its scratch
//! buffers grow once to the mesh and image size and are then reused).
//!
//! # Camera
//! A view direction (from the face toward the eye; [`View`]) and the world up axis (+Y, the
//! rigs' convention) give an orthonormal basis `right, up, back`. [`Camera::framing`] centres
//! the bounding box of the points it is given (the avatar's face mask) in that basis and scales
//! it to fill the image with a margin. [`Projection::Orthographic`] keeps sizes independent of
//! depth; [`Projection::Perspective`] puts the eye at 4 face heights on the view axis (a
//! portrait lens, about 14° vertical field of view) and scales so the framed box's centre plane
//! fills the image the same way.
//!
//! # Rasterisation
//! Every vertex is projected in `f32` and then **snapped to fixed point**: screen positions to
//! 1/16 pixel ([`SUBPIXEL`]), depth to a 24-bit integer (orthographic: linear in view depth;
//! perspective: linear in `1/z`, which is affine in screen space, so interpolating it is exact).
//! Coverage (edge functions with the top-left fill rule), depth interpolation, the z-test
//! (nearer wins; equal depth keeps the earlier triangle) and colour interpolation are all
//! integer arithmetic. Triangles are drawn from both sides in mesh order.
//!
//! # Shading
//! Lambert with one directional light fixed to the camera (from the upper left, in front) and
//! an ambient term. [`Shading::Smooth`] (Gouraud) uses area-weighted vertex normals of the
//! deformed mesh, computed per frame; [`Shading::Flat`] one normal per triangle. A normal facing
//! away from the eye is flipped first (the inside of the mouth, eyelids seen from below), so
//! nothing is black only because of its winding. The intensity is quantised to 1/4096 per
//! vertex (or triangle) before interpolation.
//!
//! With [`RenderOptions::back_face`] set, a triangle whose winding faces away from the eye (its
//! geometric normal `(b − a) × (c − a)` points away from the eye at its centroid) is instead
//! drawn unlit in that colour: a fold — a triangle the deformation turned over — then shows as
//! a dark patch in the lit skin, as does the inside of a surface seen through an opening (the
//! mouth socket through parted lips).
//!
//! # Determinism
//! The same mesh, camera and options give the same bytes on every run and machine: the only
//! floating-point operations are IEEE `+ − × ÷ √` (correctly rounded everywhere; Rust never
//! contracts them into FMAs), done in a fixed order on one thread; no `sin`/`cos` or other
//! library functions whose last bit may differ between platforms (the views are given as
//! direction vectors, not angles); everything after the snap is integer.

pub mod font;
pub mod png;

use glam::Vec3;

pub use font::{draw_text, text_width, GLYPH_H, GLYPH_W};

/// Sub-pixel precision of snapped screen coordinates: 1/16 pixel.
pub const SUBPIXEL: i64 = 16;
/// Depth buffer resolution: 24 bits.
pub const DEPTH_MAX: i64 = (1 << 24) - 1;
/// Fixed-point one of the shading intensity.
pub const INTENSITY_ONE: i64 = 4096;

/// An RGB colour.
pub type Rgb = [u8; 3];

/// An 8-bit RGB image, rows top to bottom.
#[derive(Debug, Clone, PartialEq, Eq)]
pub struct Image {
    pub width: u32,
    pub height: u32,
    /// `width × height × 3` bytes.
    pub rgb: Vec<u8>,
}

impl Image {
    /// An image filled with `color`.
    pub fn new(width: u32, height: u32, color: Rgb) -> Image {
        let n = width as usize * height as usize;
        let mut rgb = Vec::with_capacity(n * 3);
        for _ in 0..n {
            rgb.extend_from_slice(&color);
        }
        Image { width, height, rgb }
    }

    /// Fills the whole image with `color`.
    pub fn fill(&mut self, color: Rgb) {
        for px in self.rgb.chunks_exact_mut(3) {
            px.copy_from_slice(&color);
        }
    }

    /// The pixel at `(x, y)`, `None` outside.
    pub fn get(&self, x: u32, y: u32) -> Option<Rgb> {
        if x >= self.width || y >= self.height {
            return None;
        }
        let i = (y as usize * self.width as usize + x as usize) * 3;
        Some([self.rgb[i], self.rgb[i + 1], self.rgb[i + 2]])
    }

    /// Sets the pixel at `(x, y)`; outside the image nothing happens.
    pub fn put(&mut self, x: i64, y: i64, color: Rgb) {
        if x < 0 || y < 0 || x >= i64::from(self.width) || y >= i64::from(self.height) {
            return;
        }
        let i = (y as usize * self.width as usize + x as usize) * 3;
        self.rgb[i..i + 3].copy_from_slice(&color);
    }

    /// Fills the rectangle `[x, x+w) × [y, y+h)` (clipped).
    pub fn fill_rect(&mut self, x: i64, y: i64, w: i64, h: i64, color: Rgb) {
        for yy in y.max(0)..(y + h).min(i64::from(self.height)) {
            for xx in x.max(0)..(x + w).min(i64::from(self.width)) {
                self.put(xx, yy, color);
            }
        }
    }

    /// A filled disc of radius `r` pixels around `(cx, cy)` (pixel centres inside it).
    pub fn fill_disc(&mut self, cx: i64, cy: i64, r: i64, color: Rgb) {
        for dy in -r..=r {
            for dx in -r..=r {
                if dx * dx + dy * dy <= r * r + r {
                    self.put(cx + dx, cy + dy, color);
                }
            }
        }
    }

    /// A one-pixel line from `(x0, y0)` to `(x1, y1)` (Bresenham).
    pub fn line(&mut self, x0: i64, y0: i64, x1: i64, y1: i64, color: Rgb) {
        let (dx, dy) = ((x1 - x0).abs(), -(y1 - y0).abs());
        let (sx, sy) = (if x0 < x1 { 1 } else { -1 }, if y0 < y1 { 1 } else { -1 });
        let (mut x, mut y, mut err) = (x0, y0, dx + dy);
        // Bounded: a line longer than the image is clipped pixel by pixel anyway.
        for _ in 0..=(dx - dy) {
            self.put(x, y, color);
            if x == x1 && y == y1 {
                break;
            }
            let e2 = 2 * err;
            if e2 >= dy {
                err += dy;
                x += sx;
            }
            if e2 <= dx {
                err += dx;
                y += sy;
            }
        }
    }

    /// Copies `src` with its top-left corner at `(x, y)` (clipped).
    pub fn blit(&mut self, src: &Image, x: i64, y: i64) {
        for sy in 0..i64::from(src.height) {
            let ty = y + sy;
            if ty < 0 || ty >= i64::from(self.height) {
                continue;
            }
            for sx in 0..i64::from(src.width) {
                let tx = x + sx;
                if tx < 0 || tx >= i64::from(self.width) {
                    continue;
                }
                let si = (sy as usize * src.width as usize + sx as usize) * 3;
                let ti = (ty as usize * self.width as usize + tx as usize) * 3;
                self.rgb[ti..ti + 3].copy_from_slice(&src.rgb[si..si + 3]);
            }
        }
    }
}

/// Where the camera looks from: a direction from the face toward the eye (world axes: +X the
/// subject's left, +Y up, +Z out of the face). Given as vectors, not angles (see the module's
/// determinism notes).
#[derive(Debug, Clone, Copy, PartialEq)]
pub enum View {
    /// Straight at the face.
    Front,
    /// A three-quarter view from the subject's left (about 27° around, 6° above).
    Left,
    /// A three-quarter view from the subject's right.
    Right,
    /// Any direction (need not be normalised; must not be parallel to +Y).
    Toward(Vec3),
}

impl View {
    /// The (unnormalised) direction from the face toward the eye.
    pub fn toward(self) -> Vec3 {
        match self {
            View::Front => Vec3::new(0.0, 0.0, 1.0),
            View::Left => Vec3::new(0.5, 0.1, 1.0),
            View::Right => Vec3::new(-0.5, 0.1, 1.0),
            View::Toward(v) => v,
        }
    }
}

/// How depth maps to the image.
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
pub enum Projection {
    Orthographic,
    Perspective,
}

/// Eye distance of [`Projection::Perspective`], in framed-box heights.
pub const PERSPECTIVE_DISTANCE: f32 = 4.0;

/// A camera: basis, centre, scale and depth range, all fixed at [`Camera::framing`].
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct Camera {
    right: Vec3,
    up: Vec3,
    back: Vec3,
    center: Vec3,
    /// Pixels per metre at the centre plane.
    scale: f32,
    width: u32,
    height: u32,
    projection: Projection,
    /// Perspective: eye distance from the centre plane (metres).
    distance: f32,
    /// View-depth range (metres along `back`, relative to the centre) mapped to the depth buffer.
    depth_near: f32,
    depth_far: f32,
}

/// Why a camera could not be made.
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
pub enum CameraError {
    /// No finite point to frame.
    NothingToFrame,
    /// The view direction is zero or parallel to the up axis.
    BadView,
    /// A zero image dimension.
    EmptyImage,
}

impl std::fmt::Display for CameraError {
    fn fmt(&self, f: &mut std::fmt::Formatter<'_>) -> std::fmt::Result {
        f.write_str(match self {
            CameraError::NothingToFrame => "no finite point to frame",
            CameraError::BadView => "the view direction is zero or parallel to the up axis",
            CameraError::EmptyImage => "the image has no pixels",
        })
    }
}

impl std::error::Error for CameraError {}

impl Camera {
    /// A camera looking along `view` at the bounding box of `frame` (the face), filling a
    /// `width × height` image with `margin` (a fraction of the box, e.g. 0.08) around it. The
    /// depth range covers `depth_points` (the whole mesh; `frame` is added) with slack for motion.
    pub fn framing(
        frame: &[Vec3],
        depth_points: &[Vec3],
        view: View,
        projection: Projection,
        width: u32,
        height: u32,
        margin: f32,
    ) -> Result<Camera, CameraError> {
        if width == 0 || height == 0 {
            return Err(CameraError::EmptyImage);
        }
        let t = view.toward();
        let len = t.length();
        if !(len.is_finite() && len > 0.0) {
            return Err(CameraError::BadView);
        }
        let back = t / len;
        let r = Vec3::Y.cross(back);
        let rl = r.length();
        if !(rl.is_finite() && rl > 1e-6) {
            return Err(CameraError::BadView);
        }
        let right = r / rl;
        let up = back.cross(right);
        let finite = |p: &&Vec3| p.is_finite();
        let mut lo = Vec3::splat(f32::INFINITY);
        let mut hi = Vec3::splat(f32::NEG_INFINITY);
        for p in frame.iter().filter(finite) {
            let q = Vec3::new(p.dot(right), p.dot(up), p.dot(back));
            lo = lo.min(q);
            hi = hi.max(q);
        }
        if lo.x.is_infinite() {
            return Err(CameraError::NothingToFrame);
        }
        let mid = (lo + hi) * 0.5;
        let center = right * mid.x + up * mid.y + back * mid.z;
        let box_w = (hi.x - lo.x).max(1e-6) * (1.0 + 2.0 * margin);
        let box_h = (hi.y - lo.y).max(1e-6) * (1.0 + 2.0 * margin);
        let scale = (width as f32 / box_w).min(height as f32 / box_h);
        let (mut dn, mut df) = (hi.z - mid.z, lo.z - mid.z);
        for p in depth_points.iter().filter(finite) {
            let d = (*p - center).dot(back);
            dn = dn.max(d);
            df = df.min(d);
        }
        let slack = (dn - df).max(box_h) * 0.25;
        let distance = PERSPECTIVE_DISTANCE * box_h;
        let depth_near = match projection {
            // Stay in front of the eye.
            Projection::Perspective => (dn + slack).min(distance * 0.9),
            Projection::Orthographic => dn + slack,
        };
        Ok(Camera {
            right,
            up,
            back,
            center,
            scale,
            width,
            height,
            projection,
            distance,
            depth_near,
            depth_far: df - slack,
        })
    }

    /// Image width and height.
    pub fn size(&self) -> (u32, u32) {
        (self.width, self.height)
    }

    /// The unit vector from the scene toward the eye (orthographic: everywhere).
    pub fn back(&self) -> Vec3 {
        self.back
    }

    /// The eye position (perspective) or `None` (orthographic).
    pub fn eye(&self) -> Option<Vec3> {
        match self.projection {
            Projection::Perspective => Some(self.center + self.back * self.distance),
            Projection::Orthographic => None,
        }
    }

    /// Screen position of `p` in pixels (x right, y down) and its view depth (metres toward
    /// the eye from the centre plane); `None` when not finite or behind the near limit.
    pub fn project(&self, p: Vec3) -> Option<(f32, f32, f32)> {
        let q = p - self.center;
        let (x, y, d) = (q.dot(self.right), q.dot(self.up), q.dot(self.back));
        let k = match self.projection {
            Projection::Orthographic => self.scale,
            Projection::Perspective => {
                if d > self.depth_near {
                    return None;
                }
                self.scale * self.distance / (self.distance - d)
            }
        };
        let sx = self.width as f32 * 0.5 + x * k;
        let sy = self.height as f32 * 0.5 - y * k;
        (sx.is_finite() && sy.is_finite() && d.is_finite()).then_some((sx, sy, d))
    }

    /// Snapped fixed-point screen position and depth-buffer value (larger = nearer).
    fn snap(&self, p: Vec3) -> Option<[i64; 3]> {
        let (sx, sy, d) = self.project(p)?;
        let limit = 1.0e6_f32;
        if sx.abs() > limit || sy.abs() > limit {
            return None;
        }
        let depth = match self.projection {
            Projection::Orthographic => (d - self.depth_far) / (self.depth_near - self.depth_far),
            Projection::Perspective => {
                let inv = |v: f32| 1.0 / (self.distance - v);
                (inv(d) - inv(self.depth_far)) / (inv(self.depth_near) - inv(self.depth_far))
            }
        };
        let z = (depth.clamp(0.0, 1.0) * DEPTH_MAX as f32) as i64;
        Some([
            (sx * SUBPIXEL as f32).round() as i64,
            (sy * SUBPIXEL as f32).round() as i64,
            z,
        ])
    }

    /// Unit direction from `p` toward the eye.
    fn toward_eye(&self, p: Vec3) -> Vec3 {
        match self.eye() {
            Some(e) => (e - p).normalize_or_zero(),
            None => self.back,
        }
    }
}

/// Per-triangle or per-vertex normals.
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
pub enum Shading {
    Flat,
    Smooth,
}

/// Material and light.
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct RenderOptions {
    pub shading: Shading,
    /// Surface colour at full light.
    pub color: Rgb,
    pub background: Rgb,
    /// Direction toward the light in the camera's basis (right, up, back); need not be unit.
    pub light: Vec3,
    /// Ambient share of the intensity, 0..=1.
    pub ambient: f32,
    /// Draw triangles seen from behind unlit in this colour (folds show); `None`: light them
    /// from whichever side faces the eye. See the module docs.
    pub back_face: Option<Rgb>,
}

impl Default for RenderOptions {
    fn default() -> Self {
        RenderOptions {
            shading: Shading::Smooth,
            color: [232, 196, 172],
            background: [38, 42, 48],
            light: Vec3::new(-0.45, 0.55, 1.0),
            ambient: 0.18,
            back_face: None,
        }
    }
}

/// Scratch buffers of the rasteriser, reused across frames.
#[derive(Debug, Default)]
pub struct Renderer {
    depth: Vec<i32>,
    snapped: Vec<Option<[i64; 3]>>,
    normals: Vec<Vec3>,
    intensity: Vec<i64>,
}

/// What a render drew.
#[derive(Debug, Clone, Copy, PartialEq, Eq, Default)]
pub struct RenderStats {
    /// Triangles with at least one covered pixel center inside the image.
    pub triangles_drawn: usize,
    /// Triangles skipped: a vertex not finite or behind the eye, or an index out of range.
    pub triangles_skipped: usize,
    /// Pixels that passed the depth test at least once.
    pub pixels_covered: usize,
}

impl Renderer {
    pub fn new() -> Renderer {
        Renderer::default()
    }

    /// Renders `triangles` over `positions` into `out` (which must have the camera's size; it
    /// is cleared to the background first).
    pub fn render_into(
        &mut self,
        camera: &Camera,
        positions: &[Vec3],
        triangles: &[[u32; 3]],
        opts: &RenderOptions,
        out: &mut Image,
    ) -> RenderStats {
        let (w, h) = camera.size();
        if out.width != w || out.height != h {
            *out = Image::new(w, h, opts.background);
        } else {
            out.fill(opts.background);
        }
        let pixels = w as usize * h as usize;
        self.depth.clear();
        self.depth.resize(pixels, i32::MIN);
        self.snapped.clear();
        self.snapped
            .extend(positions.iter().map(|&p| camera.snap(p)));
        let light_view = opts.light.normalize_or_zero();
        // The light in world axes (it is fixed to the camera).
        let light =
            camera.right * light_view.x + camera.up * light_view.y + camera.back * light_view.z;
        let ambient = opts.ambient.clamp(0.0, 1.0);
        let lambert = |n: Vec3, toward_eye: Vec3| -> i64 {
            let n = if n.dot(toward_eye) < 0.0 { -n } else { n };
            let i = ambient + (1.0 - ambient) * n.dot(light).max(0.0);
            (i.clamp(0.0, 1.0) * INTENSITY_ONE as f32).round() as i64
        };
        let valid = |t: &[u32; 3]| t.iter().all(|&i| (i as usize) < positions.len());
        if opts.shading == Shading::Smooth {
            self.normals.clear();
            self.normals.resize(positions.len(), Vec3::ZERO);
            for t in triangles.iter().filter(|t| valid(t)) {
                let [a, b, c] = t.map(|i| positions[i as usize]);
                let n = (b - a).cross(c - a);
                if n.is_finite() {
                    for &i in t {
                        self.normals[i as usize] += n;
                    }
                }
            }
            self.intensity.clear();
            for (i, n) in self.normals.iter().enumerate() {
                let n = n.normalize_or_zero();
                self.intensity
                    .push(lambert(n, camera.toward_eye(positions[i])));
            }
        }
        let mut stats = RenderStats::default();
        for t in triangles {
            if !valid(t) {
                stats.triangles_skipped += 1;
                continue;
            }
            let (Some(a), Some(b), Some(c)) = (
                self.snapped[t[0] as usize],
                self.snapped[t[1] as usize],
                self.snapped[t[2] as usize],
            ) else {
                stats.triangles_skipped += 1;
                continue;
            };
            let facing_away = opts.back_face.is_some() && {
                let [pa, pb, pc] = t.map(|i| positions[i as usize]);
                let n = (pb - pa).cross(pc - pa);
                n.dot(camera.toward_eye((pa + pb + pc) / 3.0)) < 0.0
            };
            let (shade, color) = match (opts.back_face, facing_away) {
                (Some(back), true) => ([INTENSITY_ONE; 3], back),
                _ => (
                    self.shade(t, positions, camera, opts.shading, &lambert),
                    opts.color,
                ),
            };
            let covered = raster_triangle(
                [a, b, c],
                shade,
                color,
                &mut self.depth,
                out,
                &mut stats.pixels_covered,
            );
            if covered {
                stats.triangles_drawn += 1;
            }
        }
        stats
    }

    /// The triangle's three vertex intensities (smooth: from the per-vertex pass; flat: one).
    fn shade(
        &self,
        t: &[u32; 3],
        positions: &[Vec3],
        camera: &Camera,
        shading: Shading,
        lambert: &impl Fn(Vec3, Vec3) -> i64,
    ) -> [i64; 3] {
        match shading {
            Shading::Smooth => [
                self.intensity[t[0] as usize],
                self.intensity[t[1] as usize],
                self.intensity[t[2] as usize],
            ],
            Shading::Flat => {
                let [pa, pb, pc] = t.map(|i| positions[i as usize]);
                let n = (pb - pa).cross(pc - pa).normalize_or_zero();
                let centroid = (pa + pb + pc) / 3.0;
                let i = lambert(n, camera.toward_eye(centroid));
                [i, i, i]
            }
        }
    }
}

/// Edge function of `p` against the edge `a → b` (twice the signed area, in subpixel² units).
fn edge(a: [i64; 3], b: [i64; 3], px: i64, py: i64) -> i64 {
    (b[0] - a[0]) * (py - a[1]) - (b[1] - a[1]) * (px - a[0])
}

/// Fill rule: does the directed edge `a → b` own the pixel centres exactly on it? Exactly one of
/// `a → b` and `b → a` does, so two triangles sharing an edge never both draw (nor both miss) a
/// centre on it (the top-left rule of the usual rasterisers, for this orientation).
fn owns(a: [i64; 3], b: [i64; 3]) -> bool {
    let (dx, dy) = (b[0] - a[0], b[1] - a[1]);
    dy < 0 || (dy == 0 && dx > 0)
}

/// Rasterises one snapped triangle; returns whether any pixel was covered.
fn raster_triangle(
    v: [[i64; 3]; 3],
    shade: [i64; 3],
    color: Rgb,
    depth: &mut [i32],
    out: &mut Image,
    pixels_covered: &mut usize,
) -> bool {
    let [a, mut b, mut c] = v;
    let [sa, mut sb, mut sc] = shade;
    let mut area = edge(a, b, c[0], c[1]);
    if area == 0 {
        return false;
    }
    if area < 0 {
        std::mem::swap(&mut b, &mut c);
        std::mem::swap(&mut sb, &mut sc);
        area = -area;
    }
    let (w, h) = (i64::from(out.width), i64::from(out.height));
    let min_x = (a[0].min(b[0]).min(c[0]) - SUBPIXEL / 2)
        .div_euclid(SUBPIXEL)
        .max(0);
    let max_x = (a[0].max(b[0]).max(c[0]) - SUBPIXEL / 2)
        .div_euclid(SUBPIXEL)
        .min(w - 1);
    let min_y = (a[1].min(b[1]).min(c[1]) - SUBPIXEL / 2)
        .div_euclid(SUBPIXEL)
        .max(0);
    let max_y = (a[1].max(b[1]).max(c[1]) - SUBPIXEL / 2)
        .div_euclid(SUBPIXEL)
        .min(h - 1);
    if min_x > max_x || min_y > max_y {
        return false;
    }
    // Bias: a pixel centre exactly on an edge belongs to the triangle only for owned edges.
    let bias = |o: bool| if o { 0 } else { -1 };
    let (b0, b1, b2) = (bias(owns(b, c)), bias(owns(c, a)), bias(owns(a, b)));
    let mut any = false;
    for py in min_y..=max_y {
        let cy = py * SUBPIXEL + SUBPIXEL / 2;
        for px in min_x..=max_x {
            let cx = px * SUBPIXEL + SUBPIXEL / 2;
            let w0 = edge(b, c, cx, cy);
            let w1 = edge(c, a, cx, cy);
            let w2 = edge(a, b, cx, cy);
            if w0 + b0 < 0 || w1 + b1 < 0 || w2 + b2 < 0 {
                continue;
            }
            // Barycentric weights w0/area (vertex a), w1/area (b), w2/area (c).
            let z =
                (w0 as i128 * a[2] as i128 + w1 as i128 * b[2] as i128 + w2 as i128 * c[2] as i128)
                    / area as i128;
            let z = z as i32;
            let i = (py * w + px) as usize;
            if z <= depth[i] {
                continue;
            }
            if depth[i] == i32::MIN {
                *pixels_covered += 1;
            }
            depth[i] = z;
            let s = (w0 as i128 * sa as i128 + w1 as i128 * sb as i128 + w2 as i128 * sc as i128)
                / area as i128;
            let s = s as i64;
            let k = i * 3;
            for (o, &c) in out.rgb[k..k + 3].iter_mut().zip(&color) {
                *o = ((i64::from(c) * s) / INTENSITY_ONE).clamp(0, 255) as u8;
            }
            any = true;
        }
    }
    any
}

#[cfg(test)]
mod tests {
    use super::*;

    fn camera(w: u32, h: u32, projection: Projection) -> Camera {
        let frame = [Vec3::new(-1.0, -1.0, 0.0), Vec3::new(1.0, 1.0, 0.0)];
        Camera::framing(&frame, &frame, View::Front, projection, w, h, 0.0).unwrap()
    }

    fn flat(ambient: f32) -> RenderOptions {
        RenderOptions {
            shading: Shading::Flat,
            ambient,
            ..RenderOptions::default()
        }
    }

    #[test]
    fn the_nearer_triangle_wins_whatever_the_drawing_order() {
        // A far triangle facing the camera and a nearer one tilted away from the light: they
        // overlap in the middle and shade differently.
        let positions = [
            Vec3::new(-0.9, -0.9, -0.5),
            Vec3::new(0.9, -0.9, -0.5),
            Vec3::new(0.0, 0.9, -0.5),
            Vec3::new(-0.5, -0.5, 0.3),
            Vec3::new(0.5, -0.5, 0.5),
            Vec3::new(0.0, 0.5, 0.1),
        ];
        for projection in [Projection::Orthographic, Projection::Perspective] {
            let cam = camera(64, 64, projection);
            let opts = flat(0.2);
            let mut r = Renderer::new();
            let mut img = Image::new(1, 1, [0; 3]);
            r.render_into(&cam, &positions, &[[3, 4, 5]], &opts, &mut img);
            let near = img.get(32, 32).unwrap();
            r.render_into(&cam, &positions, &[[0, 1, 2]], &opts, &mut img);
            let far = img.get(32, 32).unwrap();
            assert_ne!(near, far, "the test needs two shades");
            assert_ne!(near, opts.background);
            for order in [[[0, 1, 2], [3, 4, 5]], [[3, 4, 5], [0, 1, 2]]] {
                let s = r.render_into(&cam, &positions, &order, &opts, &mut img);
                assert_eq!(img.get(32, 32), Some(near), "{projection:?} {order:?}");
                assert_eq!(s.triangles_drawn, 2);
                // Outside the near triangle the far one shows.
                assert_eq!(img.get(32, 54), Some(far), "{projection:?}");
            }
        }
    }

    #[test]
    fn a_triangle_seen_from_behind_takes_the_back_face_colour_only_when_asked() {
        // The same triangle wound toward the eye (counter-clockwise seen from +Z) and away.
        let positions = [
            Vec3::new(-0.8, -0.8, 0.0),
            Vec3::new(0.8, -0.8, 0.0),
            Vec3::new(0.0, 0.8, 0.0),
        ];
        let back = [200, 0, 0];
        for projection in [Projection::Orthographic, Projection::Perspective] {
            let cam = camera(32, 32, projection);
            let mut r = Renderer::new();
            let mut img = Image::new(1, 1, [0; 3]);
            for shading in [Shading::Flat, Shading::Smooth] {
                let lit = RenderOptions {
                    shading,
                    ..RenderOptions::default()
                };
                let marked = RenderOptions {
                    back_face: Some(back),
                    ..lit
                };
                r.render_into(&cam, &positions, &[[0, 1, 2]], &lit, &mut img);
                let front = img.get(16, 16).unwrap();
                assert_ne!(front, lit.background);
                r.render_into(&cam, &positions, &[[0, 2, 1]], &lit, &mut img);
                assert_eq!(
                    img.get(16, 16),
                    Some(front),
                    "lit from the side facing the eye"
                );
                r.render_into(&cam, &positions, &[[0, 1, 2]], &marked, &mut img);
                assert_eq!(img.get(16, 16), Some(front), "a front face is unchanged");
                r.render_into(&cam, &positions, &[[0, 2, 1]], &marked, &mut img);
                assert_eq!(img.get(16, 16), Some(back), "{projection:?} {shading:?}");
            }
        }
    }

    #[test]
    fn triangles_sharing_an_edge_cover_every_pixel_once() {
        // A fan of thin triangles around an off-grid centre, rasterised one at a time: every
        // pixel of the covered disc is drawn by exactly one triangle.
        let (w, h) = (48u32, 40u32);
        let c = [23 * SUBPIXEL + 5, 19 * SUBPIXEL + 11, 0];
        let n = 37;
        let ring: Vec<[i64; 3]> = (0..n)
            .map(|k| {
                // A polygon from integer points: no trigonometry needed.
                let pts = [
                    (300, 0),
                    (280, 110),
                    (220, 210),
                    (120, 280),
                    (0, 300),
                    (-110, 280),
                    (-210, 220),
                    (-280, 120),
                    (-300, 0),
                    (-280, -110),
                    (-220, -210),
                    (-120, -280),
                    (0, -300),
                    (110, -280),
                    (210, -220),
                    (280, -120),
                ];
                let (x, y) = pts[k % pts.len()];
                [
                    c[0] + x + (k as i64 * 7) % 13,
                    c[1] + y - (k as i64 * 5) % 11,
                    0,
                ]
            })
            .take(16)
            .collect();
        let mut counts = vec![0u32; (w * h) as usize];
        for k in 0..ring.len() {
            let a = ring[k];
            let b = ring[(k + 1) % ring.len()];
            let mut depth = vec![i32::MIN; (w * h) as usize];
            let mut img = Image::new(w, h, [0; 3]);
            let mut covered = 0;
            raster_triangle(
                [c, a, b],
                [INTENSITY_ONE; 3],
                [255; 3],
                &mut depth,
                &mut img,
                &mut covered,
            );
            for (i, d) in depth.iter().enumerate() {
                if *d != i32::MIN {
                    counts[i] += 1;
                }
            }
        }
        let _ = n;
        assert!(counts.iter().all(|&k| k <= 1), "a pixel drawn twice");
        // The centre's neighbourhood is inside the fan: no hole.
        for y in 15..24 {
            for x in 19..28 {
                assert_eq!(counts[(y * w + x) as usize], 1, "hole at {x},{y}");
            }
        }
    }

    #[test]
    fn the_same_scene_gives_the_same_pixels_and_nan_vertices_are_skipped() {
        let positions = [
            Vec3::new(-0.8, -0.8, 0.0),
            Vec3::new(0.8, -0.7, 0.1),
            Vec3::new(0.1, 0.9, -0.2),
            Vec3::new(f32::NAN, 0.0, 0.0),
        ];
        let tris = [[0, 1, 2], [0, 1, 3], [0, 1, 9]];
        let cam = camera(32, 24, Projection::Perspective);
        let opts = RenderOptions::default();
        let mut a = Image::new(32, 24, [0; 3]);
        let mut b = a.clone();
        let s = Renderer::new().render_into(&cam, &positions, &tris, &opts, &mut a);
        Renderer::new().render_into(&cam, &positions, &tris, &opts, &mut b);
        assert_eq!(a, b);
        assert_eq!(s.triangles_drawn, 1);
        assert_eq!(s.triangles_skipped, 2);
        assert!(s.pixels_covered > 32 * 24 / 8, "{s:?}");
    }

    #[test]
    fn a_surface_facing_the_light_is_brighter_than_one_turned_away() {
        let cam = camera(32, 32, Projection::Orthographic);
        let opts = flat(0.1);
        let lit = [
            Vec3::new(-1.0, -1.0, 0.0),
            Vec3::new(1.0, -1.0, 0.0),
            Vec3::new(0.0, 1.0, 0.0),
        ];
        // Tilted to face down and right, away from the upper-left light.
        let away = [
            Vec3::new(-1.0, -1.0, -0.6),
            Vec3::new(1.0, -1.0, 0.6),
            Vec3::new(0.0, 1.0, 1.2),
        ];
        let mut r = Renderer::new();
        let mut img = Image::new(32, 32, [0; 3]);
        r.render_into(&cam, &lit, &[[0, 1, 2]], &opts, &mut img);
        let bright = img.get(16, 18).unwrap();
        r.render_into(&cam, &away, &[[0, 1, 2]], &opts, &mut img);
        let dim = img.get(16, 18).unwrap();
        assert!(bright[0] > dim[0] + 20, "{bright:?} vs {dim:?}");
    }

    #[test]
    fn camera_errors_are_named() {
        let p = [Vec3::ZERO];
        assert_eq!(
            Camera::framing(&[], &p, View::Front, Projection::Orthographic, 8, 8, 0.1),
            Err(CameraError::NothingToFrame)
        );
        assert_eq!(
            Camera::framing(
                &p,
                &p,
                View::Toward(Vec3::Y),
                Projection::Orthographic,
                8,
                8,
                0.1
            ),
            Err(CameraError::BadView)
        );
        assert_eq!(
            Camera::framing(&p, &p, View::Front, Projection::Orthographic, 0, 8, 0.1),
            Err(CameraError::EmptyImage)
        );
    }
}
