//! The RBF space transform from the actor's feature-point space to the avatar's (paper §3.3, §4.2).
//!
//! A Hardy multiquadric interpolant (paper Eq. 2–4):
//!
//! ```text
//! h_j(r) = sqrt(r² + sc_j²)                 sc_j = distance from centre j to its nearest other centre
//! F(x)   = Σ_j w_j h_j(‖x − c_j‖)  [+ a₀ + A x   with the affine option]
//! ```
//!
//! fitted so that `F(c_i) = t_i` for every actor neutral feature point `c_i` and avatar neutral
//! feature point `t_i`. The three output axes share one N×N matrix `Φ_ij = h_j(‖c_i − c_j‖)`, so
//! the system is factorised once (full-pivot LU in f64) and solved for three right-hand sides; no
//! inverse is ever formed. With the affine option the standard augmented system
//! `[[Φ P] [Pᵀ 0]] [w; a] = [t; 0]` (P rows `[1 x y z]`) is solved instead, so any affine map
//! between actor and avatar — in particular scale, rotation and translation — is reproduced
//! exactly everywhere, not only at the centres. Tikhonov regularisation adds `λ I` to Φ.
//!
//! Coordinates are centred on the source centroid and scaled so that the centres' RMS distance
//! from it is 1 before fitting. The interpolant is unchanged by this (the multiquadric with
//! `sc_j` tied to the centre spacing scales with the data), but the matrix is better scaled and
//! `λ` becomes dimensionless.
//!
//! # Real-time contract and precision
//! [`Rbf::fit`] allocates and runs once at set-up (in f64). [`Rbf::map_into`] and
//! [`Rbf::displacements_into`] run per frame: no allocation, no lock, no system call.
//!
//! The per-frame path evaluates the multiquadric sum in f32 on **tiles of [`LANES`] points**: the
//! points of a tile sit in the lanes of one SSE vector and every centre is applied to all of them
//! at once, its coordinates, `sc_j²` and weights stored pre-splatted across the lanes (16-byte
//! aligned structure of arrays built at fit time). The inner loop is then 16 packed operations per
//! centre and tile (`subps`/`mulps`/`addps`/`sqrtps`, one `sqrtps` for four points) with no
//! shuffles and no horizontal sum: each lane accumulates its own point's sum. This is the x86-64
//! baseline (SSE2); no `target-cpu` flag is needed. Square roots vectorise without fast-math
//! because IEEE `sqrt` is exactly rounded in both forms; the sums are not reassociated, so the
//! result is identical to a scalar loop over the centres in order.
//!
//! The normalisation of the input point and the affine part (a 3×4 matrix on `[x' 1]`) stay in
//! f64. In normalised coordinates the centres are O(1), so f32 loses ~1e-7 of `Σ |w_j| h_j` —
//! with the affine term the weights only carry the non-affine residual of the map, and the
//! deviation from the f64 path ([`Rbf::eval`]) stays far below marker noise (bound asserted in
//! `tests/geometry_rbf.rs`).

use glam::{DVec3, Vec3};
use nalgebra::DMatrix;

use super::LengthMismatch;

/// Lanes of the f64 reference loop in [`Rbf::eval`] (centres padded to a multiple of this).
const LANES_F64: usize = 4;

/// Points per tile of the f32 per-frame kernel: one SSE vector (the x86-64 baseline). Wider
/// tiles would need more than the 16 vector registers for the tile's coordinates and its three
/// accumulators, and would waste more lanes on the last, partly filled tile (33 points = 8 full
/// tiles and one with a single point).
pub const LANES: usize = 4;

/// One f32 value per point of a tile, aligned so that SSE arithmetic can take it straight from
/// memory.
#[derive(Debug, Clone, Copy, PartialEq)]
#[repr(C, align(16))]
struct F4([f32; LANES]);

impl F4 {
    const ZERO: F4 = F4([0.0; LANES]);

    fn splat(v: f32) -> F4 {
        F4([v; LANES])
    }
}

/// One centre for the per-frame kernel, every value repeated in all lanes.
#[derive(Debug, Clone, Copy, PartialEq)]
#[repr(C)]
struct Centre {
    cx: F4,
    cy: F4,
    cz: F4,
    sc2: F4,
    wx: F4,
    wy: F4,
    wz: F4,
}

/// The multiquadric sums `Σ_j w_j sqrt(‖q − c_j‖² + sc_j²)` for the [`LANES`] points of one tile
/// (`q[axis].0[lane]`, normalised coordinates), written to `acc[axis].0[lane]`.
///
/// Kept out of line on purpose: its only inputs and outputs are aligned 4-lane arrays, so the
/// SLP vectoriser sees four isomorphic lanes from the loads to the stores and emits one packed
/// instruction per statement. (Inlined into a caller that converts the lanes to f64 one by one,
/// LLVM split the lanes into 2-wide halves and shuffled between them — ~85 instructions per
/// centre block in the previous kernel.)
#[inline(never)]
fn multiquadric_tile(centres: &[Centre], q: &[F4; 3], acc: &mut [F4; 3]) {
    let (qx, qy, qz) = (q[0].0, q[1].0, q[2].0);
    let mut sx = [0.0f32; LANES];
    let mut sy = [0.0f32; LANES];
    let mut sz = [0.0f32; LANES];
    for c in centres {
        for l in 0..LANES {
            let dx = qx[l] - c.cx.0[l];
            let dy = qy[l] - c.cy.0[l];
            let dz = qz[l] - c.cz.0[l];
            let h = (dx * dx + dy * dy + dz * dz + c.sc2.0[l]).sqrt();
            sx[l] += c.wx.0[l] * h;
            sy[l] += c.wy.0[l] * h;
            sz[l] += c.wz.0[l] * h;
        }
    }
    acc[0].0 = sx;
    acc[1].0 = sy;
    acc[2].0 = sz;
}

/// Reciprocal condition estimate below which the system is rejected.
///
/// The estimate is `min |u_kk| / max |u_kk|` of the full-pivot LU factor; full pivoting makes it
/// a reliable rank-revealing indicator (it is what the factorisation itself would divide by).
pub const MIN_RCOND: f64 = 1e-10;

/// Options beside the paper's plain form.
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct RbfOptions {
    /// Add a degree-1 polynomial (affine) term and solve the augmented system. Off is the paper's
    /// form; on reproduces affine maps (identity, similarity) exactly between the centres.
    pub affine: bool,
    /// Tikhonov regularisation λ added to Φ's diagonal (in normalised coordinates, see module
    /// docs). 0 interpolates exactly; > 0 smooths noisy markers at the cost of exactness.
    pub regularization: f64,
    /// Soft shrinkage of small displacements, metres (0 = off; docs/method.md §2, "Small
    /// displacements"): each feature-point displacement `d` becomes [`shrink`]`(d, c)` =
    /// `d |d|² / (|d|² + c²)` — a displacement of `c` keeps half its length, one of `3c` 90 %,
    /// marker jitter and the head fit's residual (≪ `c`) nearly vanish.
    pub shrink: f32,
}

impl RbfOptions {
    /// The paper's form: plain multiquadric, no regularisation, no shrinkage.
    pub const PAPER: RbfOptions = RbfOptions {
        affine: false,
        regularization: 0.0,
        shrink: 0.0,
    };
    /// Multiquadric plus affine term, no regularisation, no shrinkage (the score's reference).
    pub const AFFINE: RbfOptions = RbfOptions {
        affine: true,
        regularization: 0.0,
        shrink: 0.0,
    };
    /// The default shrinkage (metres): see [`RbfOptions::default`].
    pub const SHRINK: f32 = 0.7 * 1e-3;
}

impl Default for RbfOptions {
    /// Affine on: measured on ICT-FaceKit, the plain form misplaces feature points by up to ~16 mm
    /// when a face is retargeted onto itself (see docs/quality.md); displacements shrunk by
    /// [`RbfOptions::SHRINK`] (0.7 mm, chosen on the score's takes: docs/quality.md).
    fn default() -> Self {
        RbfOptions {
            shrink: RbfOptions::SHRINK,
            ..RbfOptions::AFFINE
        }
    }
}

/// The soft shrinkage of a displacement ([`RbfOptions::shrink`]): `d |d|² / (|d|² + c²)`, the
/// displacement unchanged when `c` is not positive or `d` not finite. Smooth in `d` (no step
/// at any size), so a growing motion grows continuously.
#[inline]
pub fn shrink(d: Vec3, c: f32) -> Vec3 {
    let l2 = d.length_squared();
    if c > 0.0 && l2.is_finite() {
        d * (l2 / (l2 + c * c))
    } else {
        d
    }
}

/// Why an RBF could not be fitted.
#[derive(Debug, Clone, Copy, PartialEq)]
pub enum RbfError {
    /// Fewer centres than the form needs (1 for the plain form, 4 with the affine term).
    TooFewCentres { needed: usize, got: usize },
    /// `source` and `target` differ in length.
    LengthMismatch { source: usize, target: usize },
    /// A source (`in_target == false`) or target point is NaN or infinite.
    NonFinite { index: usize, in_target: bool },
    /// Two centres coincide, so the shape parameter `sc` is 0 and Φ has two equal rows.
    DuplicateCentres { a: usize, b: usize },
    /// The regularisation is negative or not finite.
    BadRegularization,
    /// With the affine term, all centres lie on a plane (or a line), so the polynomial part is
    /// undetermined.
    AffineDegenerate,
    /// The system is numerically singular. `closest` is the pair of centres nearest to each
    /// other relative to the median spacing — the usual culprit.
    IllConditioned { rcond: f64, closest: (usize, usize) },
}

impl std::fmt::Display for RbfError {
    fn fmt(&self, f: &mut std::fmt::Formatter<'_>) -> std::fmt::Result {
        match *self {
            RbfError::TooFewCentres { needed, got } => {
                write!(f, "RBF needs at least {needed} feature points, got {got}")
            }
            RbfError::LengthMismatch { source, target } => write!(
                f,
                "RBF source has {source} feature points but target has {target}"
            ),
            RbfError::NonFinite { index, in_target } => write!(
                f,
                "RBF {} feature point {index} is not finite",
                if in_target { "target" } else { "source" }
            ),
            RbfError::DuplicateCentres { a, b } => write!(
                f,
                "RBF source feature points {a} and {b} coincide (multiquadric shape parameter would be 0)"
            ),
            RbfError::BadRegularization => {
                write!(f, "RBF regularization must be finite and >= 0")
            }
            RbfError::AffineDegenerate => write!(
                f,
                "RBF affine term needs feature points that are not all on one plane"
            ),
            RbfError::IllConditioned { rcond, closest } => write!(
                f,
                "RBF system is ill-conditioned (reciprocal condition estimate {rcond:.3e}); \
                 feature points {} and {} are the closest pair",
                closest.0, closest.1
            ),
        }
    }
}

impl std::error::Error for RbfError {}

/// A fitted multiquadric space transform. See the module docs for the equations.
#[derive(Debug, Clone)]
pub struct Rbf {
    n: usize,
    /// Normalisation: x' = (x − origin) · inv_scale.
    origin: DVec3,
    inv_scale: f64,
    // f64 reference: padded structure of arrays, length a multiple of LANES_F64 (padding w = 0).
    cx: Vec<f64>,
    cy: Vec<f64>,
    cz: Vec<f64>,
    sc2: Vec<f64>,
    wx: Vec<f64>,
    wy: Vec<f64>,
    wz: Vec<f64>,
    /// Affine part in normalised coordinates: F += a0 + a · x' (zero without the option).
    a0: DVec3,
    ax: DVec3,
    ay: DVec3,
    az: DVec3,
    /// Centres, pre-splatted, for the f32 per-frame kernel (no padding: the tiles run over points).
    centres: Vec<Centre>,
    /// Affine part as a 3×4 matrix on `[x' y' z' 1]` (normalised coordinates), f64.
    affine: [[f64; 4]; 3],
    rcond: f64,
    opts: RbfOptions,
}

impl Rbf {
    /// Fits the transform mapping `source[i]` to `target[i]` (paper Eq. 4).
    pub fn fit<P: Copy + Into<DVec3>>(
        source: &[P],
        target: &[P],
        opts: RbfOptions,
    ) -> Result<Rbf, RbfError> {
        let n = source.len();
        if target.len() != n {
            return Err(RbfError::LengthMismatch {
                source: n,
                target: target.len(),
            });
        }
        let needed = if opts.affine { 4 } else { 1 };
        if n < needed {
            return Err(RbfError::TooFewCentres { needed, got: n });
        }
        if !(opts.regularization.is_finite() && opts.regularization >= 0.0) {
            return Err(RbfError::BadRegularization);
        }
        let src: Vec<DVec3> = source.iter().map(|&p| p.into()).collect();
        let tgt: Vec<DVec3> = target.iter().map(|&p| p.into()).collect();
        for (i, p) in src.iter().enumerate() {
            if !p.is_finite() {
                return Err(RbfError::NonFinite {
                    index: i,
                    in_target: false,
                });
            }
        }
        for (i, p) in tgt.iter().enumerate() {
            if !p.is_finite() {
                return Err(RbfError::NonFinite {
                    index: i,
                    in_target: true,
                });
            }
        }

        // Normalise: centre on the centroid, unit RMS radius.
        let origin = src.iter().copied().sum::<DVec3>() / n as f64;
        let rms = (src
            .iter()
            .map(|p| (*p - origin).length_squared())
            .sum::<f64>()
            / n as f64)
            .sqrt();
        let inv_scale = if rms > 0.0 { 1.0 / rms } else { 1.0 };
        let c: Vec<DVec3> = src.iter().map(|p| (*p - origin) * inv_scale).collect();

        // Shape parameters sc_j (paper §4.2): distance to the nearest other centre.
        let mut sc = vec![f64::INFINITY; n];
        let mut nearest = vec![0usize; n];
        for j in 0..n {
            for k in 0..n {
                if k != j {
                    let d = c[j].distance(c[k]);
                    if d < sc[j] {
                        sc[j] = d;
                        nearest[j] = k;
                    }
                }
            }
        }
        if n == 1 {
            // A single centre has no neighbour; any positive shape parameter gives a constant
            // interpolant through the one target, so use the unit (normalised) radius.
            sc[0] = 1.0;
        }
        for j in 0..n {
            if sc[j] == 0.0 {
                let (a, b) = (j.min(nearest[j]), j.max(nearest[j]));
                return Err(RbfError::DuplicateCentres { a, b });
            }
        }
        let closest = closest_pair(&sc, &nearest);

        if opts.affine {
            // The polynomial part needs the centres to span 3-D.
            let mut cov = nalgebra::Matrix3::<f64>::zeros();
            for p in &c {
                let v = nalgebra::Vector3::new(p.x, p.y, p.z);
                cov += v * v.transpose();
            }
            let eig = cov.symmetric_eigenvalues();
            let max = eig.max();
            let min = eig.min();
            if max.is_nan() || max <= 0.0 || min / max < 1e-10 {
                return Err(RbfError::AffineDegenerate);
            }
        }

        let m = if opts.affine { n + 4 } else { n };
        let mut a = DMatrix::<f64>::zeros(m, m);
        for i in 0..n {
            for j in 0..n {
                let r2 = c[i].distance_squared(c[j]);
                a[(i, j)] = (r2 + sc[j] * sc[j]).sqrt();
            }
            a[(i, i)] += opts.regularization;
        }
        if opts.affine {
            for i in 0..n {
                let row = [1.0, c[i].x, c[i].y, c[i].z];
                for (k, v) in row.iter().enumerate() {
                    a[(i, n + k)] = *v;
                    a[(n + k, i)] = *v;
                }
            }
        }
        let mut b = DMatrix::<f64>::zeros(m, 3);
        for (i, t) in tgt.iter().enumerate() {
            b[(i, 0)] = t.x;
            b[(i, 1)] = t.y;
            b[(i, 2)] = t.z;
        }

        let lu = a.clone().full_piv_lu();
        let u = lu.u();
        let (mut umin, mut umax) = (f64::INFINITY, 0.0f64);
        for k in 0..m {
            let v = u[(k, k)].abs();
            umin = umin.min(v);
            umax = umax.max(v);
        }
        let rcond = if umax > 0.0 { umin / umax } else { 0.0 };
        if rcond.is_nan() || rcond < MIN_RCOND {
            return Err(RbfError::IllConditioned { rcond, closest });
        }
        let x = lu
            .solve(&b)
            .ok_or(RbfError::IllConditioned { rcond, closest })?;
        // A posteriori check: the solve must actually satisfy the system.
        let resid = (&a * &x - &b).abs().max();
        let scale = a.abs().max() * x.abs().max() * m as f64 + b.abs().max();
        if !resid.is_finite() || resid > 1e-9 * scale {
            return Err(RbfError::IllConditioned { rcond, closest });
        }

        let padded = n.div_ceil(LANES_F64) * LANES_F64;
        let mut rbf = Rbf {
            n,
            origin,
            inv_scale,
            cx: vec![0.0; padded],
            cy: vec![0.0; padded],
            cz: vec![0.0; padded],
            sc2: vec![1.0; padded],
            wx: vec![0.0; padded],
            wy: vec![0.0; padded],
            wz: vec![0.0; padded],
            a0: DVec3::ZERO,
            ax: DVec3::ZERO,
            ay: DVec3::ZERO,
            az: DVec3::ZERO,
            centres: Vec::with_capacity(n),
            affine: [[0.0; 4]; 3],
            rcond,
            opts,
        };
        for j in 0..n {
            rbf.cx[j] = c[j].x;
            rbf.cy[j] = c[j].y;
            rbf.cz[j] = c[j].z;
            rbf.sc2[j] = sc[j] * sc[j];
            rbf.wx[j] = x[(j, 0)];
            rbf.wy[j] = x[(j, 1)];
            rbf.wz[j] = x[(j, 2)];
        }
        if opts.affine {
            let row = |k: usize| DVec3::new(x[(n + k, 0)], x[(n + k, 1)], x[(n + k, 2)]);
            rbf.a0 = row(0);
            rbf.ax = row(1);
            rbf.ay = row(2);
            rbf.az = row(3);
        }
        let (a0, ax, ay, az) = (rbf.a0, rbf.ax, rbf.ay, rbf.az);
        rbf.affine = [
            [ax.x, ay.x, az.x, a0.x],
            [ax.y, ay.y, az.y, a0.y],
            [ax.z, ay.z, az.z, a0.z],
        ];
        for j in 0..n {
            rbf.centres.push(Centre {
                cx: F4::splat(c[j].x as f32),
                cy: F4::splat(c[j].y as f32),
                cz: F4::splat(c[j].z as f32),
                sc2: F4::splat((sc[j] * sc[j]) as f32),
                wx: F4::splat(x[(j, 0)] as f32),
                wy: F4::splat(x[(j, 1)] as f32),
                wz: F4::splat(x[(j, 2)] as f32),
            });
        }
        Ok(rbf)
    }

    /// Number of centres (feature points).
    pub fn len(&self) -> usize {
        self.n
    }

    /// Always false: a fitted RBF has at least one centre.
    pub fn is_empty(&self) -> bool {
        self.n == 0
    }

    /// The options the transform was fitted with.
    pub fn options(&self) -> RbfOptions {
        self.opts
    }

    /// The reciprocal condition estimate of the fitted system (see [`MIN_RCOND`]).
    pub fn rcond(&self) -> f64 {
        self.rcond
    }

    /// Evaluates F at every point with the f32 per-frame kernel (module docs), tile by tile, and
    /// hands each result to `emit(index, F(point))`. Non-finite points give NaN (their lane is
    /// evaluated at the origin and discarded).
    #[inline]
    fn eval_tiles(&self, points: &[Vec3], mut emit: impl FnMut(usize, DVec3)) {
        let a = &self.affine;
        for (t, chunk) in points.chunks(LANES).enumerate() {
            let mut q = [F4::ZERO; 3];
            let mut qd = [DVec3::NAN; LANES];
            for (l, p) in chunk.iter().enumerate() {
                if p.is_finite() {
                    let d = (p.as_dvec3() - self.origin) * self.inv_scale;
                    qd[l] = d;
                    q[0].0[l] = d.x as f32;
                    q[1].0[l] = d.y as f32;
                    q[2].0[l] = d.z as f32;
                }
            }
            let mut acc = [F4::ZERO; 3];
            multiquadric_tile(&self.centres, &q, &mut acc);
            for (l, d) in qd.iter().take(chunk.len()).enumerate() {
                let v = if d.is_nan() {
                    DVec3::splat(f64::NAN)
                } else {
                    DVec3::new(
                        f64::from(acc[0].0[l])
                            + a[0][0] * d.x
                            + a[0][1] * d.y
                            + a[0][2] * d.z
                            + a[0][3],
                        f64::from(acc[1].0[l])
                            + a[1][0] * d.x
                            + a[1][1] * d.y
                            + a[1][2] * d.z
                            + a[1][3],
                        f64::from(acc[2].0[l])
                            + a[2][0] * d.x
                            + a[2][1] * d.y
                            + a[2][2] * d.z
                            + a[2][3],
                    )
                };
                emit(t * LANES + l, v);
            }
        }
    }

    /// Evaluates F at one point, all in f64: the reference the per-frame f32 path is tested
    /// against. Non-finite input gives NaN.
    pub fn eval(&self, p: DVec3) -> DVec3 {
        if !p.is_finite() {
            return DVec3::splat(f64::NAN);
        }
        let q = (p - self.origin) * self.inv_scale;
        let mut sx = [0.0f64; LANES_F64];
        let mut sy = [0.0f64; LANES_F64];
        let mut sz = [0.0f64; LANES_F64];
        let chunks = self
            .cx
            .chunks_exact(LANES_F64)
            .zip(self.cy.chunks_exact(LANES_F64))
            .zip(self.cz.chunks_exact(LANES_F64))
            .zip(self.sc2.chunks_exact(LANES_F64))
            .zip(self.wx.chunks_exact(LANES_F64))
            .zip(self.wy.chunks_exact(LANES_F64))
            .zip(self.wz.chunks_exact(LANES_F64));
        for ((((((cx, cy), cz), s2), wx), wy), wz) in chunks {
            for l in 0..LANES_F64 {
                let dx = q.x - cx[l];
                let dy = q.y - cy[l];
                let dz = q.z - cz[l];
                let h = (dx * dx + dy * dy + dz * dz + s2[l]).sqrt();
                sx[l] += wx[l] * h;
                sy[l] += wy[l] * h;
                sz[l] += wz[l] * h;
            }
        }
        let rbf = DVec3::new(
            (sx[0] + sx[1]) + (sx[2] + sx[3]),
            (sy[0] + sy[1]) + (sy[2] + sy[3]),
            (sz[0] + sz[1]) + (sz[2] + sz[3]),
        );
        rbf + self.a0 + self.ax * q.x + self.ay * q.y + self.az * q.z
    }

    /// Maps actor points into avatar space: `out[i] = F(points[i])`.
    ///
    /// A point with a NaN or infinite coordinate (an occluded marker) maps to NaN in every
    /// coordinate, so the gap stays visible downstream; it never panics. No allocation.
    pub fn map_into(&self, points: &[Vec3], out: &mut [Vec3]) -> Result<(), LengthMismatch> {
        LengthMismatch::check("RBF output", points.len(), out.len())?;
        self.eval_tiles(points, |i, v| out[i] = v.as_vec3());
        Ok(())
    }

    /// Shrinks mapped feature points towards their neutral targets by the options' `shrink`
    /// (`points[i] = t + shrink(points[i] − t)`) and writes each displacement
    /// `displacements[i] = points[i] − t` recomputed from the shrunk point, so that a consumer
    /// blending `points − t` itself gets the same bits. Pairs beyond the shortest slice are left
    /// alone. No allocation.
    pub fn shrink_points_into(
        &self,
        points: &mut [Vec3],
        neutral_target: &[Vec3],
        displacements: &mut [Vec3],
    ) {
        let c = self.opts.shrink;
        for ((d, f), t) in displacements
            .iter_mut()
            .zip(points.iter_mut())
            .zip(neutral_target)
        {
            *f = *t + shrink(*f - *t, c);
            *d = *f - *t;
        }
    }

    /// Feature-point displacements in avatar space: `out[i] = F(points[i]) − neutral_target[i]`
    /// (the paper's `d_if = F(s_if) − t_i0`), then [`shrink`]ed by the options' `shrink`.
    /// Non-finite inputs give NaN. No allocation.
    pub fn displacements_into(
        &self,
        points: &[Vec3],
        neutral_target: &[Vec3],
        out: &mut [Vec3],
    ) -> Result<(), LengthMismatch> {
        LengthMismatch::check("RBF neutral target", points.len(), neutral_target.len())?;
        LengthMismatch::check("RBF output", points.len(), out.len())?;
        let c = self.opts.shrink;
        self.eval_tiles(points, |i, v| {
            out[i] = shrink((v - neutral_target[i].as_dvec3()).as_vec3(), c)
        });
        Ok(())
    }
}

/// The pair of centres nearest to each other relative to the median spacing.
fn closest_pair(sc: &[f64], nearest: &[usize]) -> (usize, usize) {
    let mut best = 0;
    for j in 1..sc.len() {
        if sc[j] < sc[best] {
            best = j;
        }
    }
    let other = nearest.get(best).copied().unwrap_or(best);
    (best.min(other), best.max(other))
}

#[cfg(test)]
mod tests {
    use super::*;

    fn grid() -> Vec<DVec3> {
        let mut v = Vec::new();
        for i in 0..3 {
            for j in 0..3 {
                for k in 0..2 {
                    v.push(DVec3::new(
                        i as f64 * 0.02 + 0.001 * (j as f64),
                        j as f64 * 0.015,
                        k as f64 * 0.03 + 0.002 * (i as f64),
                    ));
                }
            }
        }
        v
    }

    #[test]
    fn interpolates_the_centres_in_both_forms() {
        let s = grid();
        let t: Vec<DVec3> = s
            .iter()
            .map(|p| DVec3::new(p.x.sin(), p.y * p.z + 0.1, p.x * 3.0 - p.z))
            .collect();
        for opts in [RbfOptions::PAPER, RbfOptions::AFFINE] {
            let rbf = Rbf::fit(&s, &t, opts).unwrap();
            for (p, q) in s.iter().zip(&t) {
                let e = rbf.eval(*p).distance(*q);
                assert!(e < 1e-10, "{opts:?}: error {e}");
            }
        }
    }

    #[test]
    fn duplicate_centres_are_named() {
        let mut s = grid();
        s[7] = s[3];
        let err = Rbf::fit(&s, &s, RbfOptions::PAPER).unwrap_err();
        assert_eq!(err, RbfError::DuplicateCentres { a: 3, b: 7 });
    }

    #[test]
    fn bad_inputs_are_rejected() {
        let s = grid();
        assert_eq!(
            Rbf::fit(&s[..3], &s[..3], RbfOptions::AFFINE).unwrap_err(),
            RbfError::TooFewCentres { needed: 4, got: 3 }
        );
        assert_eq!(
            Rbf::fit(&s, &s[..4], RbfOptions::AFFINE).unwrap_err(),
            RbfError::LengthMismatch {
                source: s.len(),
                target: 4
            }
        );
        let mut t = s.clone();
        t[2].y = f64::NAN;
        assert_eq!(
            Rbf::fit(&s, &t, RbfOptions::AFFINE).unwrap_err(),
            RbfError::NonFinite {
                index: 2,
                in_target: true
            }
        );
        let flat: Vec<DVec3> = (0..6)
            .map(|i| DVec3::new(i as f64, (i * i) as f64, 0.0))
            .collect();
        assert_eq!(
            Rbf::fit(&flat, &flat, RbfOptions::AFFINE).unwrap_err(),
            RbfError::AffineDegenerate
        );
        let opts = RbfOptions {
            affine: false,
            regularization: -1.0,
            shrink: 0.0,
        };
        assert_eq!(
            Rbf::fit(&s, &s, opts).unwrap_err(),
            RbfError::BadRegularization
        );
    }

    /// The shrinkage halves a displacement of `c`, leaves a large one nearly whole and a tiny one
    /// nearly gone, keeps the direction, and is the identity when off or for non-finite input.
    #[test]
    fn shrink_is_soft_and_keeps_direction() {
        let c = RbfOptions::SHRINK;
        let dir = Vec3::new(0.6, -0.8, 0.0);
        let at = |len: f32| shrink(dir * len, c);
        assert!((at(c).length() - 0.5 * c).abs() < 1e-9);
        assert!((at(3.0 * c).length() / (3.0 * c) - 0.9).abs() < 1e-6);
        assert!(at(0.01).length() > 0.995 * 0.01);
        assert!(at(0.1 * c).length() < 0.011 * c);
        assert!((at(2.0 * c).normalize() - dir).length() < 1e-6);
        assert_eq!(shrink(Vec3::ZERO, c), Vec3::ZERO);
        assert_eq!(shrink(dir * 1e-4, 0.0), dir * 1e-4);
        assert!(shrink(Vec3::new(f32::NAN, 0.0, 0.0), c).x.is_nan());
        let inf = Vec3::new(f32::INFINITY, 0.0, 0.0);
        assert_eq!(shrink(inf, c), inf);
        // Monotone in the length: a growing motion grows.
        let mut last = 0.0;
        for i in 1..200 {
            let l = at(i as f32 * 2e-5).length();
            assert!(l > last);
            last = l;
        }
    }

    #[test]
    fn nearly_coincident_centres_are_ill_conditioned() {
        let mut s = grid();
        s[5] = s[2] + DVec3::new(1e-13, 0.0, 0.0);
        match Rbf::fit(&s, &s, RbfOptions::PAPER) {
            Err(RbfError::IllConditioned { closest, .. }) => assert_eq!(closest, (2, 5)),
            other => panic!("expected IllConditioned, got {other:?}"),
        }
    }

    #[test]
    fn non_finite_points_map_to_nan() {
        let s = grid();
        let rbf = Rbf::fit(&s, &s, RbfOptions::AFFINE).unwrap();
        let pts = [Vec3::new(f32::NAN, 0.0, 0.0), Vec3::new(0.01, 0.01, 0.01)];
        let mut out = [Vec3::ZERO; 2];
        rbf.map_into(&pts, &mut out).unwrap();
        assert!(out[0].is_nan());
        assert!((out[1] - pts[1]).length() < 1e-6);
        let mut short = [Vec3::ZERO; 1];
        assert!(rbf.map_into(&pts, &mut short).is_err());
    }

    #[test]
    fn regularization_smooths_but_stays_close() {
        let s = grid();
        let rbf = Rbf::fit(
            &s,
            &s,
            RbfOptions {
                affine: true,
                regularization: 1e-3,
                shrink: 0.0,
            },
        )
        .unwrap();
        // The identity is in the affine span, so regularisation leaves it exact.
        for p in &s {
            assert!(rbf.eval(*p).distance(*p) < 1e-9);
        }
    }
}
