//! The face the simulator "performs": marker trajectories sampled at the rig's feature-point
//! vertices of the ICT-FaceKit neutral mesh while its expression blendshapes are blended over
//! time, optionally carried by a moving head, with marker noise and occlusions, in mocap space.
//!
//! # Model
//! For frame `n` at rate `r`, with `t = (n mod N_loop) / r` (the performance loops every
//! [`PerformanceConfig::loop_seconds`], `N_loop = round(loop_seconds · r)` frames):
//!
//! * **weights** `w_s(t)`: each shape follows a *channel* chosen from its name — jaw, smile,
//!   pucker, brows, blink, or a generic one. A channel is `c(t) = o + Σ_k a_k sin(2π m_k t / L +
//!   φ_k)` with integer harmonics `m_k` of the loop length `L` (so it loops without a seam) and
//!   seeded phases; left/right shapes share the channel plus a small seeded asymmetry term.
//!   Brows are one signed channel split into `browInnerUp = max(c, 0)` and `browDown =
//!   max(−c, 0)`; pucker is suppressed while smiling. Blinks are events: one per
//!   [`BLINK_SLOT_S`]-second slot at a seeded instant, a `sin²` bump of [`BLINK_S`] seconds.
//!   Everything is clamped to `[0, 1]`.
//! * **local markers** `p_i = n_{v_i} + Σ_s w_s d_{s,v_i}` (the delta blendshape model, sampled
//!   only at the marker vertices with [`Blendshapes::sample_into`]), in metres, mesh frame
//!   (Y up, face toward +Z — the same axes as Motive's default Y-up frame).
//! * **head pose** `x_i = R(t) p_i + T(t)`: `T = placement + pivot − R·pivot + τ(t)` where
//!   `R(t)` is a small yaw/pitch/roll (≤ ~10°/6°/4°) about [`HEAD_PIVOT`] (the upper neck, in
//!   mesh coordinates) and `τ(t)` a translation of ≤ ~1.5 cm; both are sums of sines like the
//!   weights. With head motion off, `R = I` and `T = placement` (default `(0, 1.6, 0)` m: a
//!   standing actor's head).
//! * **performer** ([`PerformanceConfig::performer`]): the rig's own face, or another face made
//!   from it by a seeded warp `W` of its proportions ([`super::performer`]): the markers become
//!   `W(p_i)` before the head pose, so a marker's displacement is the warp's image of the rig's
//!   displacement; the weights (the truth on the rig as avatar) do not change.
//! * **noise**: i.i.d. Gaussian per axis, σ = [`PerformanceConfig::noise_mm`].
//! * **occlusion**: per-marker dropout *runs*. Time is cut into slots of `2·L_max` frames
//!   (`L_max` = 0.2 s of frames); in each slot a marker starts, with probability `q`, one run at
//!   a seeded offset lasting 1..=`L_max` frames (mean ≈ 0.1 s). `q` is chosen so that the
//!   fraction of occluded frames is ≈ [`PerformanceConfig::occlusion`] (exact when runs of
//!   neighbouring slots do not overlap).
//!
//! Every random draw is a hash of `(seed, purpose, frame, marker)` (see [`super::rng`]), so a
//! frame's content depends only on the seed, the configuration and `n`: the ground truth of
//! any frame is reproducible without replaying the ones before it.
//!
//! # Real-time contract
//! [`Performance::sample_into`], [`Performance::weights_into`] and [`Performance::head_pose`]
//! allocate nothing and make no system call (the server calls them once per frame; pinned by
//! `tests/sim_noalloc.rs`). Loading (`load*`, `from_rig`) allocates and takes its time.

use std::fmt;
use std::path::{Path, PathBuf};

use glam::{EulerRot, Quat, Vec3};

use super::performer::{Performer, Warp};
use super::rng::{self, SplitMix64};
use crate::rig::blendshapes::{BlendError, BlendshapeLoadError};
use crate::rig::{Blendshapes, Rig, RigError};

/// Seconds between blink slots: one blink per slot, at a seeded instant.
pub const BLINK_SLOT_S: f64 = 4.0;
/// Duration of a blink (the `sin²` bump), seconds.
pub const BLINK_S: f64 = 0.2;
/// Longest occlusion run, seconds (runs last 1..=this many frames; mean ≈ half).
pub const OCCLUSION_RUN_MAX_S: f64 = 0.2;
/// Largest accepted occlusion fraction: with slots of `2·L_max` frames the run-start
/// probability `q ≈ 4·fraction` must stay ≤ 1.
pub const MAX_OCCLUSION: f32 = 0.25;
/// After [`PerformanceConfig::neutral_s`] the expressions fade in over this many seconds
/// (smoothstep), so the end of the neutral hold is not a jump.
pub const NEUTRAL_RAMP_S: f64 = 0.5;
/// The head's rotation pivot in mesh coordinates (metres): below the ICT head's centre, about
/// where the skull meets the neck, so a nod moves the chin more than the forehead.
pub const HEAD_PIVOT: Vec3 = Vec3::new(0.0, -0.06, -0.02);

/// Draw purposes, so different uses of the same (seed, frame, marker) are independent.
mod purpose {
    pub const PHASES: u64 = 1;
    pub const BLINK: u64 = 2;
    pub const NOISE: u64 = 3;
    pub const OCCLUSION: u64 = 4;
}

/// How the performance is generated and placed.
#[derive(Debug, Clone, PartialEq)]
pub struct PerformanceConfig {
    /// Seed of every random draw (phases, blinks, noise, occlusions).
    pub seed: u64,
    /// Whose face performs: the rig's own, or a warped one (another person).
    pub performer: Performer,
    /// Frame rate, Hz: frame `n` is at `t = n / rate_hz` seconds.
    pub rate_hz: f64,
    /// Small rigid head rotations and translations on top of the expressions.
    pub head_motion: bool,
    /// Gaussian marker noise, σ per axis, millimetres (0 = exact positions).
    pub noise_mm: f32,
    /// Fraction of frames each marker is occluded, `0 ..= 0.25`.
    pub occlusion: f32,
    /// The performance repeats after this many seconds.
    pub loop_seconds: f64,
    /// Where the head's mesh origin sits in mocap space (metres, Y up) at rest.
    pub placement: Vec3,
    /// Seconds of neutral face at the start of the take (every weight 0; head motion, noise and
    /// occlusions go on), then the expressions fade in over [`NEUTRAL_RAMP_S`]: a performer
    /// holding still for calibration (`facebridge calibrate`, `run --calibrate`).
    pub neutral_s: f64,
}

impl Default for PerformanceConfig {
    fn default() -> Self {
        PerformanceConfig {
            seed: 1,
            performer: Performer::Rig,
            rate_hz: 240.0,
            head_motion: false,
            noise_mm: 0.0,
            occlusion: 0.0,
            loop_seconds: 60.0,
            placement: Vec3::new(0.0, 1.6, 0.0),
            neutral_s: 0.0,
        }
    }
}

/// One marker of one frame.
#[derive(Debug, Clone, Copy, PartialEq, Default)]
pub struct MarkerSample {
    /// What a mocap system would report: `truth` plus noise (metres, mocap space). Meaningless
    /// when `occluded`.
    pub position: Vec3,
    /// The exact marker position on the performer's face (metres, mocap space), noise-free,
    /// also when occluded.
    pub truth: Vec3,
    /// The marker is not seen this frame.
    pub occluded: bool,
}

/// A rigid head pose: `world = rotation · mesh_point + translation`.
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct HeadPose {
    /// Rotation of the head (mesh frame → mocap frame).
    pub rotation: Quat,
    /// Translation, metres: where the mesh origin lands in mocap space.
    pub translation: Vec3,
}

impl HeadPose {
    /// Maps a mesh-frame point to mocap space.
    pub fn apply(&self, p: Vec3) -> Vec3 {
        self.rotation * p + self.translation
    }
}

/// Why a performance could not be set up. Each names the file (and, for rigs, the key).
#[derive(Debug)]
pub enum PerformanceError {
    /// The rig file failed to load.
    Rig(RigError),
    /// The blendshape file failed to load.
    Blendshapes(BlendshapeLoadError),
    /// The blendshapes were made for a mesh with another vertex count.
    VertexCount {
        /// The blendshape file.
        file: PathBuf,
        /// Vertices of the rig's mesh.
        rig: usize,
        /// Vertices the blendshapes expect.
        shapes: usize,
    },
    /// A rig feature point has no marker label, so it cannot be streamed.
    UnlabeledFeaturePoint {
        /// The rig file.
        file: PathBuf,
        /// The feature point.
        name: String,
    },
    /// A configuration value is out of range.
    BadConfig {
        /// The field (`rate_hz`, `noise_mm`, `occlusion`, `loop_seconds`).
        field: &'static str,
        /// What was expected.
        expected: &'static str,
    },
}

impl fmt::Display for PerformanceError {
    fn fmt(&self, f: &mut fmt::Formatter<'_>) -> fmt::Result {
        match self {
            PerformanceError::Rig(e) => write!(f, "{e}"),
            PerformanceError::Blendshapes(e) => write!(f, "{e}"),
            PerformanceError::VertexCount { file, rig, shapes } => write!(
                f,
                "{}: blendshapes are for a mesh of {shapes} vertices, the rig's mesh has {rig}",
                file.display()
            ),
            PerformanceError::UnlabeledFeaturePoint { file, name } => write!(
                f,
                "{}: markers: feature point {name:?} has no marker label (the simulator streams one marker per feature point)",
                file.display()
            ),
            PerformanceError::BadConfig { field, expected } => {
                write!(f, "performance: {field}: expected {expected}")
            }
        }
    }
}

impl std::error::Error for PerformanceError {}

/// A weight channel: offset plus three seeded sines with integer harmonics of the loop.
#[derive(Debug, Clone, Copy)]
struct Channel {
    offset: f64,
    /// (amplitude, harmonic, phase).
    terms: [(f64, f64, f64); 3],
}

impl Channel {
    fn new(g: &mut SplitMix64, offset: f64, terms: [(f64, f64); 3]) -> Self {
        let mut out = Channel {
            offset,
            terms: [(0.0, 0.0, 0.0); 3],
        };
        for (o, (a, m)) in out.terms.iter_mut().zip(terms) {
            *o = (a, m, g.next_f64() * core::f64::consts::TAU);
        }
        out
    }

    /// `c(t)` for `t` in seconds and `omega = 2π / L`.
    fn eval(&self, omega: f64, t: f64) -> f64 {
        self.offset
            + self
                .terms
                .iter()
                .map(|&(a, m, p)| a * (m * omega * t + p).sin())
                .sum::<f64>()
    }
}

/// Which half of a left/right pair a shape is: the left one gets `+asymmetry`, the right one
/// `−asymmetry`, so the two sides move together but not identically.
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
enum Side {
    Centre,
    Left,
    Right,
}

impl Side {
    fn sign(self) -> f64 {
        match self {
            Side::Centre => 0.0,
            Side::Left => 1.0,
            Side::Right => -1.0,
        }
    }
}

/// What drives one blendshape.
#[derive(Debug, Clone, Copy)]
enum Drive {
    /// `clamp(channel + asymmetry)`.
    Plain { channel: usize, side: Side },
    /// `clamp(−(channel + asymmetry))` (brow lower: the negative half of the brow channel).
    Negative { channel: usize, side: Side },
    /// Pucker: `clamp(channel − 1.5·smile)`.
    Pucker { channel: usize, smile: usize },
    /// Blink events over a small lid flutter channel: `max(blink, flutter)`, so a blink always closes the eye.
    Blink { flutter: usize },
}

const CH_JAW: usize = 0;
const CH_SMILE: usize = 1;
const CH_PUCKER: usize = 2;
const CH_BROW: usize = 3;
const CH_LID: usize = 4;
const CH_ASYM: usize = 5;
const CH_GENERIC: usize = 6;
const CH_HEAD: usize = 7; // 6 channels: yaw, pitch, roll, tx, ty, tz
const CHANNELS: usize = CH_HEAD + 6;

/// Most shapes one performance drives (fixed so per-frame weights live on the stack).
pub const MAX_SHAPES: usize = 64;

/// A seeded, looping facial performance over a rig. See the module documentation.
#[derive(Debug, Clone)]
pub struct Performance {
    config: PerformanceConfig,
    labels: Vec<String>,
    fp_names: Vec<String>,
    stable: Vec<usize>,
    vertex_ids: Vec<u32>,
    neutral: Vec<Vec3>,
    neutral_markers: Vec<Vec3>,
    shapes: Blendshapes,
    drives: Vec<Drive>,
    channels: [Channel; CHANNELS],
    loop_frames: u64,
    occ_run_max: u64,
    occ_start_p: f64,
    warp: Option<Warp>,
    local: Vec<Vec3>,
}

impl Performance {
    /// The shipped ICT-FaceKit rig (`configs/rigs/ict.toml`) and blendshapes
    /// (`assets/ict_facekit/expressions.fbbs`) of this source tree.
    pub fn load_ict(config: PerformanceConfig) -> Result<Self, PerformanceError> {
        Self::load(&default_rig_path(), &default_blendshapes_path(), config)
    }

    /// Loads a rig and its blendshapes (in the rig mesh's file units, e.g. ICT's centimetres).
    pub fn load(
        rig: &Path,
        blendshapes: &Path,
        config: PerformanceConfig,
    ) -> Result<Self, PerformanceError> {
        let rig = Rig::load(rig).map_err(PerformanceError::Rig)?;
        let shapes = Blendshapes::load(blendshapes).map_err(PerformanceError::Blendshapes)?;
        if shapes.vertex_count() != rig.mesh.vertex_count() {
            return Err(PerformanceError::VertexCount {
                file: blendshapes.to_path_buf(),
                rig: rig.mesh.vertex_count(),
                shapes: shapes.vertex_count(),
            });
        }
        // The rig's mesh is in metres; the shapes are in the mesh file's units.
        let shapes = shapes.scaled(rig.metres_per_unit);
        Self::from_rig(&rig, shapes, config)
    }

    /// Builds a performance from a loaded rig and blendshapes whose deltas are in metres on
    /// `rig.mesh`. One marker per feature point, in feature-point order, named by the rig's
    /// marker label for that point (the first in sorted order if several map to it).
    pub fn from_rig(
        rig: &Rig,
        shapes: Blendshapes,
        config: PerformanceConfig,
    ) -> Result<Self, PerformanceError> {
        check_config(&config)?;
        if shapes.vertex_count() != rig.mesh.vertex_count() {
            return Err(PerformanceError::VertexCount {
                file: rig.file.clone(),
                rig: rig.mesh.vertex_count(),
                shapes: shapes.vertex_count(),
            });
        }
        if shapes.len() > MAX_SHAPES {
            return Err(PerformanceError::BadConfig {
                field: "blendshapes",
                expected: "at most 64 shapes",
            });
        }
        let mut labels = Vec::with_capacity(rig.fp_count());
        for (i, fp) in rig.feature_points.iter().enumerate() {
            let mut names: Vec<&str> = rig.labels_of(i);
            names.sort_unstable();
            match names.first() {
                Some(l) => labels.push((*l).to_string()),
                None => {
                    return Err(PerformanceError::UnlabeledFeaturePoint {
                        file: rig.file.clone(),
                        name: fp.name.clone(),
                    })
                }
            }
        }
        let mut g = SplitMix64::new(rng::hash(config.seed, purpose::PHASES, 0, 0));
        let channels = [
            // jaw: mostly closed, opening up to ~0.8 in phrases.
            Channel::new(&mut g, 0.2, [(0.25, 3.0), (0.15, 11.0), (0.12, 23.0)]),
            // smile
            Channel::new(&mut g, 0.15, [(0.3, 2.0), (0.12, 7.0), (0.08, 17.0)]),
            // pucker
            Channel::new(&mut g, 0.0, [(0.35, 5.0), (0.15, 13.0), (0.1, 29.0)]),
            // brows, signed: up > 0, down < 0
            Channel::new(&mut g, 0.05, [(0.45, 4.0), (0.2, 9.0), (0.1, 19.0)]),
            // lid flutter (small, mostly ≤ 0)
            Channel::new(&mut g, -0.05, [(0.06, 6.0), (0.03, 31.0), (0.02, 37.0)]),
            // left/right asymmetry
            Channel::new(&mut g, 0.0, [(0.06, 1.0), (0.04, 8.0), (0.02, 21.0)]),
            // anything else
            Channel::new(&mut g, 0.1, [(0.2, 3.0), (0.1, 10.0), (0.05, 27.0)]),
            // head yaw, pitch, roll (radians)
            Channel::new(&mut g, 0.0, [(0.12, 2.0), (0.04, 7.0), (0.015, 19.0)]),
            Channel::new(&mut g, 0.0, [(0.07, 3.0), (0.025, 11.0), (0.01, 23.0)]),
            Channel::new(&mut g, 0.0, [(0.05, 2.0), (0.015, 9.0), (0.005, 29.0)]),
            // head translation (metres)
            Channel::new(&mut g, 0.0, [(0.008, 1.0), (0.003, 5.0), (0.001, 17.0)]),
            Channel::new(&mut g, 0.0, [(0.004, 2.0), (0.002, 7.0), (0.001, 13.0)]),
            Channel::new(&mut g, 0.0, [(0.008, 1.0), (0.003, 6.0), (0.001, 15.0)]),
        ];
        let drives = shapes.names().map(drive_for).collect();
        let vertex_ids = rig.fp_vertices();
        let neutral = rig.mesh.positions.clone();
        let rig_markers: Vec<Vec3> = vertex_ids.iter().map(|&v| neutral[v as usize]).collect();
        let warp = match config.performer {
            Performer::Rig => None,
            Performer::Warp { seed } => Some(Warp::new(seed, &rig_markers)),
        };
        let neutral_markers = match &warp {
            None => rig_markers,
            Some(w) => rig_markers.iter().map(|&p| w.apply(p)).collect(),
        };

        let loop_frames = ((config.loop_seconds * config.rate_hz).round() as u64).max(1);
        let occ_run_max = ((OCCLUSION_RUN_MAX_S * config.rate_hz).round() as u64).max(1);
        let mean_run = (occ_run_max as f64 + 1.0) / 2.0;
        let occ_start_p =
            (f64::from(config.occlusion) * (2 * occ_run_max) as f64 / mean_run).clamp(0.0, 1.0);
        Ok(Performance {
            local: vec![Vec3::ZERO; vertex_ids.len()],
            labels,
            fp_names: rig.feature_points.iter().map(|f| f.name.clone()).collect(),
            stable: rig.stable.clone(),
            vertex_ids,
            neutral,
            neutral_markers,
            shapes,
            drives,
            channels,
            loop_frames,
            occ_run_max,
            occ_start_p,
            warp,
            config,
        })
    }

    /// The configuration.
    pub fn config(&self) -> &PerformanceConfig {
        &self.config
    }

    /// Number of markers (= rig feature points).
    pub fn marker_count(&self) -> usize {
        self.labels.len()
    }

    /// Marker labels, in marker order (the rig's marker-label map inverted).
    pub fn marker_labels(&self) -> &[String] {
        &self.labels
    }

    /// The rig feature point each marker sits on, in marker order.
    pub fn feature_point_names(&self) -> &[String] {
        &self.fp_names
    }

    /// Markers on the rig's stable feature points (ICT: forehead, temples, nose: they move
    /// with the skull only), ascending.
    pub fn stable_markers(&self) -> &[usize] {
        &self.stable
    }

    /// The mesh vertex each marker sits on.
    pub fn vertex_ids(&self) -> &[u32] {
        &self.vertex_ids
    }

    /// Neutral marker positions in the mesh frame (metres), before head placement: the
    /// performer's own (warped, for [`Performer::Warp`]).
    pub fn neutral_markers(&self) -> &[Vec3] {
        &self.neutral_markers
    }

    /// Blendshape names, in weight order.
    pub fn shape_names(&self) -> impl Iterator<Item = &str> {
        self.shapes.names()
    }

    /// Number of blendshapes (length of the weight vector).
    pub fn shape_count(&self) -> usize {
        self.shapes.len()
    }

    /// The performer's warp (`None`: the rig's own face).
    pub fn warp(&self) -> Option<&Warp> {
        self.warp.as_ref()
    }

    /// Frames after which the performance repeats.
    pub fn loop_frames(&self) -> u64 {
        self.loop_frames
    }

    fn time(&self, frame: u64) -> (f64, f64) {
        let t = (frame % self.loop_frames) as f64 / self.config.rate_hz;
        let omega = core::f64::consts::TAU / (self.loop_frames as f64 / self.config.rate_hz);
        (t, omega)
    }

    /// The true blendshape weights of frame `frame` (`out.len()` must be
    /// [`Performance::shape_count`]; extra entries are left alone, missing ones not written).
    pub fn weights_into(&self, frame: u64, out: &mut [f32]) {
        let (t, omega) = self.time(frame);
        let ch = |i: usize| self.channels[i].eval(omega, t);
        // The neutral hold at the start of the take (absolute time, not loop time).
        // No hold (`neutral_s` = 0): no fade either, frame 0 is the loop's frame 0.
        let fade = if self.config.neutral_s > 0.0 {
            let u = ((frame as f64 / self.config.rate_hz - self.config.neutral_s) / NEUTRAL_RAMP_S)
                .clamp(0.0, 1.0);
            u * u * (3.0 - 2.0 * u)
        } else {
            1.0
        };
        let asym = ch(CH_ASYM);
        let blink = self.blink(t);
        for (o, d) in out.iter_mut().zip(&self.drives) {
            let w = match *d {
                Drive::Plain { channel, side } => ch(channel) + asym * side.sign(),
                Drive::Negative { channel, side } => -(ch(channel) + asym * side.sign()),
                Drive::Pucker { channel, smile } => ch(channel) - 1.5 * ch(smile).max(0.0),
                Drive::Blink { flutter } => blink.max(ch(flutter)),
            };
            *o = (w.clamp(0.0, 1.0) * fade) as f32;
        }
    }

    /// The blink envelope at loop time `t`: one `sin²` bump per slot at a seeded instant.
    fn blink(&self, t: f64) -> f64 {
        let slot = (t / BLINK_SLOT_S).floor();
        let start = slot * BLINK_SLOT_S
            + 0.3
            + rng::unit_f64(rng::hash(self.config.seed, purpose::BLINK, slot as u64, 0))
                * (BLINK_SLOT_S - 0.6 - BLINK_S);
        let u = (t - start) / BLINK_S;
        if (0.0..1.0).contains(&u) {
            (core::f64::consts::PI * u).sin().powi(2)
        } else {
            0.0
        }
    }

    /// The true head pose of frame `frame` (identity rotation and `placement` without head
    /// motion).
    pub fn head_pose(&self, frame: u64) -> HeadPose {
        let placement = self.config.placement;
        if !self.config.head_motion {
            return HeadPose {
                rotation: Quat::IDENTITY,
                translation: placement,
            };
        }
        let (t, omega) = self.time(frame);
        let ch = |i: usize| self.channels[CH_HEAD + i].eval(omega, t) as f32;
        let rotation = Quat::from_euler(EulerRot::YXZ, ch(0), ch(1), ch(2));
        let tau = Vec3::new(ch(3), ch(4), ch(5));
        HeadPose {
            rotation,
            translation: placement + HEAD_PIVOT - rotation * HEAD_PIVOT + tau,
        }
    }

    /// Whether marker `marker` is occluded in frame `frame` (see the module documentation).
    pub fn occluded(&self, frame: u64, marker: usize) -> bool {
        if self.occ_start_p <= 0.0 {
            return false;
        }
        let slot_len = 2 * self.occ_run_max;
        let slot = frame / slot_len;
        (slot.saturating_sub(1)..=slot).any(|s| {
            let h = rng::hash(self.config.seed, purpose::OCCLUSION, s, marker as u64);
            if rng::unit_f64(h) >= self.occ_start_p {
                return false;
            }
            let h2 = rng::mix64(h);
            let start = s * slot_len + h2 % slot_len;
            let len = 1 + (h2 >> 32) % self.occ_run_max;
            (start..start + len).contains(&frame)
        })
    }

    /// The exact marker positions (mocap space) for given blend `weights` and head `pose`: the
    /// noise-free model of the module documentation, for any weights (tests pin the neutral
    /// face with all-zero weights). `weights.len()` must be [`Performance::shape_count`] and
    /// `out.len()` [`Performance::marker_count`]. No allocation.
    pub fn markers_for(
        &self,
        weights: &[f32],
        pose: &HeadPose,
        out: &mut [Vec3],
    ) -> Result<(), BlendError> {
        self.shapes
            .sample_into(weights, &self.vertex_ids, &self.neutral, out)?;
        for p in out.iter_mut() {
            *p = pose.apply(self.performer_point(*p));
        }
        Ok(())
    }

    /// Writes frame `frame`'s markers into `out` (`out.len()` must be
    /// [`Performance::marker_count`]; extra entries are left alone). Per frame: no allocation.
    pub fn sample_into(&mut self, frame: u64, out: &mut [MarkerSample]) {
        let mut weights = [0.0f32; MAX_SHAPES];
        let weights = &mut weights[..self.shapes.len()];
        self.weights_into(frame, weights);
        // Lengths are fixed at construction, so this cannot fail; keep neutral positions if
        // it ever did rather than panic mid-stream.
        if self
            .shapes
            .sample_into(weights, &self.vertex_ids, &self.neutral, &mut self.local)
            .is_err()
        {
            for (l, &v) in self.local.iter_mut().zip(&self.vertex_ids) {
                *l = self.neutral[v as usize];
            }
        }
        let pose = self.head_pose(frame);
        let sigma = f64::from(self.config.noise_mm) * 1e-3;
        for (i, (o, &p)) in out.iter_mut().zip(&self.local).enumerate() {
            let truth = pose.apply(self.performer_point(p));
            let mut position = truth;
            if sigma > 0.0 {
                let m = i as u64;
                let g = |axis: u64| {
                    let a = rng::hash(self.config.seed, purpose::NOISE, frame, m * 8 + axis);
                    (rng::gaussian(a, rng::mix64(a)) * sigma) as f32
                };
                position += Vec3::new(g(0), g(1), g(2));
            }
            *o = MarkerSample {
                position,
                truth,
                occluded: self.occluded(frame, i),
            };
        }
    }
}

impl Performance {
    /// A point of the rig's face (mesh frame) on the performer's face.
    fn performer_point(&self, p: Vec3) -> Vec3 {
        match &self.warp {
            None => p,
            Some(w) => w.apply(p),
        }
    }
}

fn drive_for(name: &str) -> Drive {
    let lower = name.to_ascii_lowercase();
    let side = if lower.ends_with("_l") || lower.ends_with("left") {
        Side::Left
    } else if lower.ends_with("_r") || lower.ends_with("right") {
        Side::Right
    } else {
        Side::Centre
    };
    let plain = |channel| Drive::Plain { channel, side };
    if lower.contains("blink") {
        Drive::Blink { flutter: CH_LID }
    } else if lower.contains("jaw") {
        Drive::Plain {
            channel: CH_JAW,
            side: Side::Centre,
        }
    } else if lower.contains("smile") {
        plain(CH_SMILE)
    } else if lower.contains("pucker") {
        Drive::Pucker {
            channel: CH_PUCKER,
            smile: CH_SMILE,
        }
    } else if lower.contains("browinnerup") || lower.contains("browup") {
        plain(CH_BROW)
    } else if lower.contains("browdown") {
        Drive::Negative {
            channel: CH_BROW,
            side,
        }
    } else {
        plain(CH_GENERIC)
    }
}

fn check_config(c: &PerformanceConfig) -> Result<(), PerformanceError> {
    let bad = |field, expected| Err(PerformanceError::BadConfig { field, expected });
    if !(c.rate_hz.is_finite() && c.rate_hz > 0.0 && c.rate_hz <= 100_000.0) {
        return bad("rate_hz", "a frame rate in (0, 100000] Hz");
    }
    if !(c.noise_mm.is_finite() && c.noise_mm >= 0.0 && c.noise_mm <= 1000.0) {
        return bad("noise_mm", "a noise sigma in [0, 1000] mm");
    }
    if !(c.occlusion.is_finite() && (0.0..=MAX_OCCLUSION).contains(&c.occlusion)) {
        return bad("occlusion", "an occluded fraction in [0, 0.25]");
    }
    if !(c.loop_seconds.is_finite() && c.loop_seconds >= 1.0 && c.loop_seconds <= 86_400.0) {
        return bad("loop_seconds", "a loop length in [1, 86400] s");
    }
    if !(c.neutral_s.is_finite() && (0.0..=86_400.0).contains(&c.neutral_s)) {
        return bad("neutral_s", "seconds of neutral face in [0, 86400]");
    }
    if !c.placement.is_finite() {
        return bad("placement", "a finite position");
    }
    Ok(())
}

/// `configs/rigs/ict.toml` of this source tree: relative to the working directory if it exists
/// there (a checkout), else where the crate was built from.
pub fn default_rig_path() -> PathBuf {
    source_path("configs/rigs/ict.toml")
}

/// `assets/ict_facekit/expressions.fbbs` of this source tree (see [`default_rig_path`]).
pub fn default_blendshapes_path() -> PathBuf {
    source_path("assets/ict_facekit/expressions.fbbs")
}

fn source_path(rel: &str) -> PathBuf {
    let local = PathBuf::from(rel);
    if local.exists() {
        local
    } else {
        Path::new(env!("CARGO_MANIFEST_DIR")).join(rel)
    }
}
