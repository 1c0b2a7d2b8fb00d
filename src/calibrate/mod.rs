//! Calibration: the performer's own neutral face from a few seconds of labelled marker frames.
//!
//! The RBF space transform maps the actor's neutral feature points S0 onto the avatar's T0
//! (paper Eq. 2–4). A mesh actor takes S0 from its mesh; a real performer's S0 is measured here,
//! from S seconds in which they hold a neutral face, and written as an actor rig without a mesh
//! ([`ActorRig`], docs/rigs.md).
//!
//! # API (stable; other code calls it)
//! ```text
//! calibrate::fit(template: &ActorRig, frames: &[LabelledFrame], opts: &CalibrateOptions)
//!     -> Result<ActorRig, CalibrationError>
//! ```
//! * `template` gives the feature-point names, the marker label map and the stable set (a mesh
//!   rig such as `configs/rigs/ict.toml` through [`ActorRig::from_rig`], or an earlier actor
//!   rig), and the head frame the result is aligned to.
//! * each [`LabelledFrame`] holds one position per template feature point (template order,
//!   metres, mocap space; non-finite = not seen in that frame) and its time in seconds.
//! * the result has the template's names, labels and stable set, the measured neutral
//!   positions, each marker's spread and a [`crate::rig::Calibration`] record (source and UTC
//!   from `opts`, frames used, residuals). On error nothing is returned, so nothing is written.
//!
//! Pure and deterministic: no clock, no I/O. It allocates (set-up code); the bridge runs it on
//! a thread of its own and hands the fitted result to the solver between frames
//! ([`crate::bridge::calibrating`]).
//!
//! # Method
//! 1. **Enough frames, every marker seen.** Fewer than [`CalibrateOptions::min_frames`] frames
//!    is [`CalibrationError::TooFewFrames`]; a marker seen in less than
//!    [`CalibrateOptions::min_seen`] of them is [`CalibrationError::Missing`] (all such markers
//!    named).
//! 2. **Register every frame to one head frame.** A reference is built from the component-wise
//!    median of the raw frames; each frame's stable points are fitted to it by the robust
//!    (Huber-reweighted Kabsch) fit of [`crate::retarget::stabilize`] and the whole frame brought
//!    into the reference head frame. The per-marker centre (below) becomes the next reference;
//!    three rounds converge (the first reference is blurred by the head motion, the second is
//!    not).
//! 3. **Robust centre per marker**: the component-wise median of its registered positions, then
//!    the mean of the half of them closest to it (a trimmed mean: as robust as the median to a
//!    blink or a glitch, less noisy on Gaussian noise).
//! 4. **Still and neutral?** A marker's spread is the 95th percentile of its distance to its
//!    centre. Any spread above [`CalibrateOptions::max_motion`] is
//!    [`CalibrationError::Moved`], naming every such marker with its spread and the threshold:
//!    the face moved (an expression, a blink held, talking) or a marker slid. Rigid head motion
//!    does not count: it was removed in step 2.
//! 5. **Head frame**: the centres are rigidly aligned (least-squares Kabsch on the stable
//!    points, no scale) to the template's stable points, so the actor's head frame has the
//!    template's axes and origin (Y up, face toward +Z) whatever the head pose in the room was.

use std::fmt;

use glam::Vec3;

use crate::retarget::{PoseStatus, StabilizeOptions, Stabilizer};
use crate::rig::{ActorPoint, ActorRig, Calibration};

/// One frame of labelled markers: a position per template feature point.
#[derive(Debug, Clone, PartialEq)]
pub struct LabelledFrame {
    /// Seconds (any origin: only differences are used, and the window start is reported from
    /// [`CalibrateOptions::start_s`]).
    pub time_s: f64,
    /// One position per template feature point, template order, metres; non-finite = not seen.
    pub points: Vec<Vec3>,
}

/// What a calibration accepts, and what it records.
#[derive(Debug, Clone, PartialEq)]
pub struct CalibrateOptions {
    /// Largest accepted spread of a marker around its neutral (95th percentile of its distance
    /// after head-motion removal), metres. Default 1.5 mm: well above optical marker noise
    /// (σ 0.1–0.2 mm per axis gives a 95th percentile of 0.3–0.6 mm) and below what any
    /// expression moves an expressive marker (6–42 mm on ICT) or a blink a lid.
    pub max_motion: f32,
    /// Fraction of the frames in which every marker must be seen. Default 0.5.
    pub min_seen: f32,
    /// Fewest frames accepted. Default 10.
    pub min_frames: usize,
    /// Name of the actor rig written.
    pub name: String,
    /// Recorded in [`Calibration::source`].
    pub source: String,
    /// Recorded in [`Calibration::utc`] (see [`utc_now`]).
    pub utc: String,
    /// Recorded in [`Calibration::start_s`].
    pub start_s: f64,
}

impl Default for CalibrateOptions {
    fn default() -> Self {
        CalibrateOptions {
            max_motion: 1.5e-3,
            min_seen: 0.5,
            min_frames: 10,
            name: "actor".into(),
            source: String::new(),
            utc: String::new(),
            start_s: 0.0,
        }
    }
}

/// A marker seen in too few frames.
#[derive(Debug, Clone, PartialEq)]
pub struct MissingMarker {
    /// Its label (or feature-point name when the template has no label for it).
    pub label: String,
    /// Frames it was seen in.
    pub seen: usize,
}

/// A marker that moved too much.
#[derive(Debug, Clone, PartialEq)]
pub struct MovedMarker {
    /// Its label (or feature-point name).
    pub label: String,
    /// Its spread (95th percentile distance to its centre), metres.
    pub spread: f32,
    /// When it was farthest from its centre, seconds after the first frame.
    pub worst_at_s: f64,
}

/// Why a calibration failed. Nothing was produced.
#[derive(Debug, Clone, PartialEq)]
pub enum CalibrationError {
    /// Too few frames in the window.
    TooFewFrames { got: usize, need: usize },
    /// A frame does not have one position per template feature point (a caller's bug).
    FrameLength {
        frame: usize,
        got: usize,
        expected: usize,
    },
    /// Markers seen in too few frames.
    Missing {
        markers: Vec<MissingMarker>,
        frames: usize,
        min_seen: f32,
    },
    /// Markers that moved more than the threshold: not a still, neutral face.
    Moved {
        /// Worst first.
        markers: Vec<MovedMarker>,
        /// The threshold, metres.
        threshold: f32,
        /// Markers checked.
        of: usize,
    },
    /// The head pose could not be fitted in enough frames (stable points missing or collinear).
    NoHeadPose { fitted: usize, frames: usize },
    /// The template's stable points cannot carry a head pose.
    Template(String),
}

impl fmt::Display for CalibrationError {
    fn fmt(&self, f: &mut fmt::Formatter<'_>) -> fmt::Result {
        match self {
            CalibrationError::TooFewFrames { got, need } => write!(
                f,
                "too few frames to calibrate: {got}, at least {need} needed (a longer window, or a source that streams)"
            ),
            CalibrationError::FrameLength {
                frame,
                got,
                expected,
            } => write!(
                f,
                "frame {frame} has {got} positions, expected one per feature point ({expected})"
            ),
            CalibrationError::Missing {
                markers,
                frames,
                min_seen,
            } => {
                write!(
                    f,
                    "{} marker(s) missing (seen in fewer than {:.0} % of the {frames} frames): ",
                    markers.len(),
                    min_seen * 100.0
                )?;
                for (i, m) in markers.iter().enumerate() {
                    if i > 0 {
                        f.write_str(", ")?;
                    }
                    write!(f, "{} (seen in {})", m.label, m.seen)?;
                }
                Ok(())
            }
            CalibrationError::Moved {
                markers,
                threshold,
                of,
            } => {
                write!(
                    f,
                    "the face was not still and neutral: {} of {of} markers moved more than {:.2} mm (after removing head motion): ",
                    markers.len(),
                    threshold * 1e3
                )?;
                for (i, m) in markers.iter().enumerate() {
                    if i > 0 {
                        f.write_str(", ")?;
                    }
                    write!(
                        f,
                        "{} {:.2} mm (worst at {:.2} s)",
                        m.label,
                        m.spread * 1e3,
                        m.worst_at_s
                    )?;
                }
                Ok(())
            }
            CalibrationError::NoHeadPose { fitted, frames } => write!(
                f,
                "the head pose could be fitted in only {fitted} of {frames} frames (at least 3 stable markers must be seen)"
            ),
            CalibrationError::Template(e) => write!(f, "the template's stable points: {e}"),
        }
    }
}

impl std::error::Error for CalibrationError {}

/// Registration rounds (method step 2).
const ROUNDS: usize = 3;

/// Calibrates (see the module documentation).
pub fn fit(
    template: &ActorRig,
    frames: &[LabelledFrame],
    opts: &CalibrateOptions,
) -> Result<ActorRig, CalibrationError> {
    let n = template.fp_count();
    let need = opts.min_frames.max(3);
    if frames.len() < need {
        return Err(CalibrationError::TooFewFrames {
            got: frames.len(),
            need,
        });
    }
    for (i, fr) in frames.iter().enumerate() {
        if fr.points.len() != n {
            return Err(CalibrationError::FrameLength {
                frame: i,
                got: fr.points.len(),
                expected: n,
            });
        }
    }
    let template_neutral = template.fp_positions();
    // The template must carry a pose at all (checked once, with a clear error).
    Stabilizer::with_options(
        &template_neutral,
        &template.stable,
        StabilizeOptions::LEAST_SQUARES,
    )
    .map_err(|e| CalibrationError::Template(e.to_string()))?;

    // 1. Every marker seen often enough.
    let min_seen = (opts.min_seen.clamp(0.0, 1.0) * frames.len() as f32).ceil() as usize;
    let mut missing = Vec::new();
    for i in 0..n {
        let seen = frames.iter().filter(|f| f.points[i].is_finite()).count();
        if seen < min_seen.max(1) {
            missing.push(MissingMarker {
                label: template.display_name(i),
                seen,
            });
        }
    }
    if !missing.is_empty() {
        return Err(CalibrationError::Missing {
            markers: missing,
            frames: frames.len(),
            min_seen: opts.min_seen,
        });
    }

    // 2.–3. Register, take robust centres, repeat.
    let mut reference: Vec<Vec3> = (0..n)
        .map(|i| centre(frames.iter().map(|f| f.points[i])))
        .collect();
    let mut registered: Vec<Vec<Vec3>> = Vec::new();
    let mut fitted = Vec::new();
    for _ in 0..ROUNDS {
        let mut stab = Stabilizer::new(&reference, &template.stable)
            .map_err(|e| CalibrationError::Template(e.to_string()))?;
        registered.clear();
        fitted.clear();
        let mut out = vec![Vec3::NAN; n];
        for (k, fr) in frames.iter().enumerate() {
            // A frame is registered only with a pose of its own (a held pose belongs to
            // another frame).
            let status = stab
                .stabilize_into(&fr.points, &mut out)
                .map_err(|e| CalibrationError::Template(e.to_string()))?;
            if let PoseStatus::Fitted { .. } = status {
                registered.push(out.clone());
                fitted.push(k);
            }
        }
        if fitted.len() < need {
            return Err(CalibrationError::NoHeadPose {
                fitted: fitted.len(),
                frames: frames.len(),
            });
        }
        reference = (0..n)
            .map(|i| centre(registered.iter().map(|f| f[i])))
            .collect();
    }

    // 4. Spread per marker.
    let t0 = frames[0].time_s;
    let mut spreads = Vec::with_capacity(n);
    let mut moved = Vec::new();
    for (i, c) in reference.iter().enumerate() {
        let mut d: Vec<(f32, usize)> = registered
            .iter()
            .zip(&fitted)
            .filter(|(f, _)| f[i].is_finite())
            .map(|(f, &k)| (f[i].distance(*c), k))
            .collect();
        d.sort_by(|a, b| a.0.total_cmp(&b.0));
        let p95 = d[((d.len() - 1) as f32 * 0.95).round() as usize].0;
        spreads.push(p95);
        if p95 > opts.max_motion {
            let worst = d[d.len() - 1].1;
            moved.push(MovedMarker {
                label: template.display_name(i),
                spread: p95,
                worst_at_s: frames[worst].time_s - t0,
            });
        }
    }
    if !moved.is_empty() {
        moved.sort_by(|a, b| b.spread.total_cmp(&a.spread));
        return Err(CalibrationError::Moved {
            markers: moved,
            threshold: opts.max_motion,
            of: n,
        });
    }

    // Head residual: the stable points' distance to their centre, over all registered frames.
    let (mut sum2, mut count) = (0.0f64, 0usize);
    for f in &registered {
        for &i in &template.stable {
            if f[i].is_finite() {
                sum2 += f64::from(f[i].distance_squared(reference[i]));
                count += 1;
            }
        }
    }
    let head_rms = (sum2 / count.max(1) as f64).sqrt() as f32;

    // 5. Into the template's head frame.
    let mut align = Stabilizer::with_options(
        &template_neutral,
        &template.stable,
        StabilizeOptions::LEAST_SQUARES,
    )
    .map_err(|e| CalibrationError::Template(e.to_string()))?;
    let mut neutral = vec![Vec3::ZERO; n];
    let status = align
        .stabilize_into(&reference, &mut neutral)
        .map_err(|e| CalibrationError::Template(e.to_string()))?;
    if let PoseStatus::Held { .. } = status {
        return Err(CalibrationError::NoHeadPose {
            fitted: 0,
            frames: frames.len(),
        });
    }

    let first = frames[fitted[0]].time_s;
    let last = frames[fitted[fitted.len() - 1]].time_s;
    Ok(ActorRig {
        name: opts.name.clone(),
        file: Default::default(),
        from_mesh: false,
        feature_points: template
            .feature_points
            .iter()
            .zip(&neutral)
            .zip(&spreads)
            .map(|((t, &p), &s)| ActorPoint {
                name: t.name.clone(),
                position: p,
                stable: t.stable,
                spread: Some(s),
            })
            .collect(),
        label_to_fp: template.label_to_fp.clone(),
        stable: template.stable.clone(),
        fp_tags: template.fp_tags.clone(),
        units: crate::rig::Units::MM,
        calibration: Some(Calibration {
            source: opts.source.clone(),
            utc: opts.utc.clone(),
            start_s: opts.start_s,
            seconds: last - first,
            frames: fitted.len(),
            head_rms,
            spread_max: spreads.iter().copied().fold(0.0, f32::max),
            template: template.file.display().to_string(),
        }),
    })
}

/// Robust centre of the finite points: component-wise median, then the mean of the half
/// closest to it. NaN when no point is finite.
fn centre(points: impl Iterator<Item = Vec3>) -> Vec3 {
    let pts: Vec<Vec3> = points.filter(|p| p.is_finite()).collect();
    if pts.is_empty() {
        return Vec3::NAN;
    }
    let median = |mut v: Vec<f32>| {
        v.sort_by(f32::total_cmp);
        let m = v.len() / 2;
        if v.len() % 2 == 1 {
            v[m]
        } else {
            0.5 * (v[m - 1] + v[m])
        }
    };
    let med = Vec3::new(
        median(pts.iter().map(|p| p.x).collect()),
        median(pts.iter().map(|p| p.y).collect()),
        median(pts.iter().map(|p| p.z).collect()),
    );
    let mut by_distance: Vec<(f32, Vec3)> =
        pts.iter().map(|&p| (p.distance_squared(med), p)).collect();
    by_distance.sort_by(|a, b| a.0.total_cmp(&b.0));
    let keep = by_distance.len().div_ceil(2);
    let sum: glam::DVec3 = by_distance[..keep].iter().map(|(_, p)| p.as_dvec3()).sum();
    (sum / keep as f64).as_vec3()
}

/// The current time, UTC, RFC 3339 to the second (`2026-12-16T15:40:00Z`), for
/// [`CalibrateOptions::utc`].
pub fn utc_now() -> String {
    let secs = std::time::SystemTime::now()
        .duration_since(std::time::UNIX_EPOCH)
        .map_or(0, |d| d.as_secs());
    utc_string(secs)
}

/// Seconds since the Unix epoch as RFC 3339 UTC (civil-from-days, H. Hinnant's algorithm).
pub fn utc_string(unix_s: u64) -> String {
    let days = (unix_s / 86_400) as i64;
    let rem = unix_s % 86_400;
    let z = days + 719_468;
    let era = z.div_euclid(146_097);
    let doe = z - era * 146_097;
    let yoe = (doe - doe / 1460 + doe / 36_524 - doe / 146_096) / 365;
    let doy = doe - (365 * yoe + yoe / 4 - yoe / 100);
    let mp = (5 * doy + 2) / 153;
    let day = doy - (153 * mp + 2) / 5 + 1;
    let month = if mp < 10 { mp + 3 } else { mp - 9 };
    let year = yoe + era * 400 + i64::from(month <= 2);
    format!(
        "{year:04}-{month:02}-{day:02}T{:02}:{:02}:{:02}Z",
        rem / 3600,
        rem % 3600 / 60,
        rem % 60
    )
}

#[cfg(test)]
mod tests {
    use super::*;
    use glam::Quat;

    fn template() -> ActorRig {
        let p = std::path::Path::new(env!("CARGO_MANIFEST_DIR")).join("configs/rigs/ict.toml");
        ActorRig::load(&p).unwrap()
    }

    /// A still neutral face under a slowly moving head, with deterministic noise.
    fn frames(t: &ActorRig, count: usize, noise: f32) -> Vec<LabelledFrame> {
        let neutral = t.fp_positions();
        let mut seed = 0x9E37_79B9_7F4A_7C15u64;
        let mut rnd = move || {
            seed ^= seed << 13;
            seed ^= seed >> 7;
            seed ^= seed << 17;
            (seed >> 40) as f32 / (1u64 << 24) as f32 - 0.5
        };
        (0..count)
            .map(|k| {
                let s = k as f32 / 120.0;
                let r = Quat::from_euler(glam::EulerRot::YXZ, 0.3 + 0.05 * s, 0.1 * s, -0.02);
                let tr = Vec3::new(0.1, 1.6 + 0.01 * s, -0.3);
                LabelledFrame {
                    time_s: f64::from(s),
                    points: neutral
                        .iter()
                        .map(|&p| r * p + tr + Vec3::new(rnd(), rnd(), rnd()) * 2.0 * noise)
                        .collect(),
                }
            })
            .collect()
    }

    #[test]
    fn a_still_face_under_head_motion_gives_the_neutral_back_in_the_template_frame() {
        let t = template();
        let a = fit(&t, &frames(&t, 240, 0.0), &CalibrateOptions::default()).unwrap();
        for (x, y) in a.feature_points.iter().zip(&t.feature_points) {
            assert!(x.position.distance(y.position) < 2e-6, "{x:?} vs {y:?}");
        }
        let c = a.calibration.as_ref().unwrap();
        assert_eq!(c.frames, 240);
        assert!((c.seconds - 239.0 / 120.0).abs() < 1e-6, "{c:?}");
        assert!(c.head_rms < 1e-6 && c.spread_max < 1e-5, "{c:?}");
        assert_eq!(
            (a.label_to_fp.clone(), a.stable.clone()),
            (t.label_to_fp.clone(), t.stable.clone())
        );
    }

    #[test]
    fn noise_averages_out() {
        let t = template();
        // Uniform noise of ±0.35 mm per axis (σ 0.2 mm).
        let a = fit(&t, &frames(&t, 240, 0.35e-3), &CalibrateOptions::default()).unwrap();
        let worst = a
            .feature_points
            .iter()
            .zip(&t.feature_points)
            .map(|(x, y)| x.position.distance(y.position))
            .fold(0.0, f32::max);
        assert!(worst < 0.1e-3, "worst {worst} m");
    }

    #[test]
    fn a_moving_marker_is_named_with_its_spread_and_the_threshold() {
        let t = template();
        let mut fr = frames(&t, 120, 0.0);
        let jaw = t.fp_index("Chin").unwrap();
        for (k, f) in fr.iter_mut().enumerate() {
            f.points[jaw].y -= 0.02 * k as f32 / 120.0;
        }
        let e = fit(&t, &fr, &CalibrateOptions::default()).unwrap_err();
        let CalibrationError::Moved {
            markers, threshold, ..
        } = &e
        else {
            panic!("{e}");
        };
        assert_eq!(markers.len(), 1);
        assert_eq!(markers[0].label, "Face_Chin");
        assert!(markers[0].spread > 5e-3, "{e}");
        assert_eq!(*threshold, 1.5e-3);
        let s = e.to_string();
        assert!(s.contains("Face_Chin") && s.contains("1.50 mm"), "{s}");
    }

    #[test]
    fn missing_markers_and_too_few_frames_are_named() {
        let t = template();
        let mut fr = frames(&t, 60, 0.0);
        let lid = t.fp_index("UpperLidL").unwrap();
        for f in fr.iter_mut().take(50) {
            f.points[lid] = Vec3::NAN;
        }
        let e = fit(&t, &fr, &CalibrateOptions::default()).unwrap_err();
        assert!(
            matches!(&e, CalibrationError::Missing { markers, .. } if markers.len() == 1 && markers[0].label == "Face_UpperLidL" && markers[0].seen == 10),
            "{e}"
        );
        let e = fit(&t, &fr[..5], &CalibrateOptions::default()).unwrap_err();
        assert_eq!(e, CalibrationError::TooFewFrames { got: 5, need: 10 });
    }

    #[test]
    fn utc() {
        assert_eq!(utc_string(0), "1970-01-01T00:00:00Z");
        assert_eq!(utc_string(1_765_000_000), "2025-12-06T05:46:40Z");
        assert_eq!(utc_string(951_782_400), "2000-02-29T00:00:00Z");
    }
}
