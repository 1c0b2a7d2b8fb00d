//! The simulated face performance: deterministic per seed, the neutral face at zero weights,
//! bounded and looping weights, blinks, head motion, noise and occlusion statistics.

use std::path::Path;
use std::sync::OnceLock;

use facebridge::rig::{Blendshapes, Rig};
use facebridge::sim::performance::{
    HeadPose, MarkerSample, Performance, PerformanceConfig, PerformanceError,
};
use facebridge::sim::performer::{Performer, MAX_SCALE};
use glam::{Quat, Vec3};

fn rig() -> &'static Rig {
    static RIG: OnceLock<Rig> = OnceLock::new();
    RIG.get_or_init(|| {
        Rig::load(&Path::new(env!("CARGO_MANIFEST_DIR")).join("configs/rigs/ict.toml")).unwrap()
    })
}

fn shapes() -> &'static Blendshapes {
    static SHAPES: OnceLock<Blendshapes> = OnceLock::new();
    SHAPES.get_or_init(|| {
        Blendshapes::load(
            &Path::new(env!("CARGO_MANIFEST_DIR")).join("assets/ict_facekit/expressions.fbbs"),
        )
        .unwrap()
        .scaled(rig().metres_per_unit)
    })
}

fn perf(config: PerformanceConfig) -> Performance {
    Performance::from_rig(rig(), shapes().clone(), config).unwrap()
}

fn samples(p: &mut Performance, frame: u64) -> Vec<MarkerSample> {
    let mut out = vec![MarkerSample::default(); p.marker_count()];
    p.sample_into(frame, &mut out);
    out
}

fn busy(seed: u64) -> PerformanceConfig {
    PerformanceConfig {
        seed,
        head_motion: true,
        noise_mm: 0.5,
        occlusion: 0.05,
        ..PerformanceConfig::default()
    }
}

#[test]
fn markers_follow_the_rig_label_map() {
    let p = perf(PerformanceConfig::default());
    assert_eq!(p.marker_count(), 33);
    for (i, label) in p.marker_labels().iter().enumerate() {
        assert_eq!(rig().fp_for_label_str(label), Some(i), "{label}");
    }
    assert_eq!(p.vertex_ids(), rig().fp_vertices().as_slice());
    assert_eq!(p.shape_count(), 10);
    assert_eq!(p.stable_markers(), rig().stable.as_slice());
}

#[test]
fn same_seed_same_frames_other_seed_other_frames() {
    let mut a = perf(busy(42));
    let mut b = perf(busy(42));
    let mut c = perf(busy(43));
    for frame in [0u64, 1, 239, 10_000, 1_000_003] {
        let (sa, sb, sc) = (
            samples(&mut a, frame),
            samples(&mut b, frame),
            samples(&mut c, frame),
        );
        assert_eq!(sa, sb, "frame {frame}");
        assert_ne!(sa, sc, "frame {frame}");
    }
    // Random access: frame n does not depend on which frames were sampled before.
    let mut fresh = perf(busy(42));
    assert_eq!(samples(&mut fresh, 10_000), samples(&mut a, 10_000));
}

#[test]
fn zero_weights_give_the_neutral_feature_points_plus_placement() {
    let p = perf(PerformanceConfig::default());
    let zeros = vec![0.0f32; p.shape_count()];
    let rest = HeadPose {
        rotation: Quat::IDENTITY,
        translation: p.config().placement,
    };
    let mut out = vec![Vec3::ZERO; p.marker_count()];
    p.markers_for(&zeros, &rest, &mut out).unwrap();
    for (i, (o, fp)) in out.iter().zip(&rig().feature_points).enumerate() {
        assert_eq!(*o, fp.position + Vec3::new(0.0, 1.6, 0.0), "marker {i}");
        // Mocap space: metres, Y up, a head at standing height.
        assert!((1.45..1.8).contains(&o.y), "marker {i} at {o}");
    }
}

#[test]
fn truth_is_the_blendshape_model_under_the_head_pose() {
    let mut p = perf(busy(5));
    let mut w = vec![0.0f32; p.shape_count()];
    let mut model = vec![Vec3::ZERO; p.marker_count()];
    for frame in [0u64, 100, 5_000] {
        p.weights_into(frame, &mut w);
        let pose = p.head_pose(frame);
        p.markers_for(&w, &pose, &mut model).unwrap();
        let s = samples(&mut p, frame);
        for (m, s) in model.iter().zip(&s) {
            assert_eq!(*m, s.truth);
        }
    }
}

#[test]
fn weights_are_bounded_smooth_looping_and_expressive() {
    let p = perf(PerformanceConfig::default());
    let n = p.shape_count();
    let names: Vec<String> = p.shape_names().map(String::from).collect();
    let mut w = vec![0.0f32; n];
    let mut prev = vec![0.0f32; n];
    let mut max = vec![0.0f32; n];
    let mut min = vec![1.0f32; n];
    let frames = p.loop_frames();
    assert_eq!(frames, 60 * 240);
    for f in 0..frames {
        p.weights_into(f, &mut w);
        for s in 0..n {
            assert!((0.0..=1.0).contains(&w[s]), "{} = {}", names[s], w[s]);
            if f > 0 {
                // 240 Hz: no weight jumps by more than 0.05 between frames (blinks are the
                // fastest: a 0.2 s sin² bump moves ≤ π/48 ≈ 0.065 per frame at its steepest).
                let limit = if names[s].contains("Blink") {
                    0.07
                } else {
                    0.02
                };
                assert!(
                    (w[s] - prev[s]).abs() <= limit,
                    "{} jumps {} → {} at frame {f}",
                    names[s],
                    prev[s],
                    w[s]
                );
            }
            max[s] = max[s].max(w[s]);
            min[s] = min[s].min(w[s]);
        }
        prev.copy_from_slice(&w);
    }
    for s in 0..n {
        assert!(
            max[s] - min[s] > 0.3,
            "{} barely moves: {}..{}",
            names[s],
            min[s],
            max[s]
        );
    }
    let blink = names.iter().position(|n| n == "eyeBlink_L").unwrap();
    assert!(max[blink] > 0.95, "blinks close the eye: {}", max[blink]);
    let jaw = names.iter().position(|n| n == "jawOpen").unwrap();
    assert!(max[jaw] > 0.6, "the jaw opens: {}", max[jaw]);
    // The loop closes: frame L equals frame 0.
    let mut a = vec![0.0f32; n];
    p.weights_into(0, &mut a);
    p.weights_into(frames, &mut w);
    assert_eq!(a, w);
}

#[test]
fn blinks_happen_every_few_seconds() {
    let p = perf(PerformanceConfig::default());
    let blink = p.shape_names().position(|n| n == "eyeBlink_R").unwrap();
    let mut w = vec![0.0f32; p.shape_count()];
    let mut closed = false;
    let mut blinks = 0;
    for f in 0..p.loop_frames() {
        p.weights_into(f, &mut w);
        if w[blink] > 0.9 && !closed {
            blinks += 1;
        }
        closed = w[blink] > 0.9;
    }
    // One per 4-second slot.
    assert_eq!(blinks, 15);
}

#[test]
fn head_motion_is_small_and_off_by_default() {
    let still = perf(PerformanceConfig::default());
    let pose = still.head_pose(1234);
    assert_eq!(pose.rotation, Quat::IDENTITY);
    assert_eq!(pose.translation, Vec3::new(0.0, 1.6, 0.0));

    let moving = perf(busy(3));
    let mut max_angle = 0.0f32;
    let mut max_shift = 0.0f32;
    for f in (0..moving.loop_frames()).step_by(7) {
        let pose = moving.head_pose(f);
        max_angle = max_angle.max(pose.rotation.angle_between(Quat::IDENTITY));
        // Where the nose tip goes relative to its rest position.
        let nose = rig().feature_points[rig().fp_index("NoseTip").unwrap()].position;
        let rest = nose + Vec3::new(0.0, 1.6, 0.0);
        max_shift = max_shift.max(pose.apply(nose).distance(rest));
    }
    assert!(
        max_angle.to_degrees() > 3.0 && max_angle.to_degrees() < 20.0,
        "{}",
        max_angle.to_degrees()
    );
    assert!(max_shift > 0.005 && max_shift < 0.06, "{max_shift}");
}

#[test]
fn noise_has_the_configured_sigma() {
    let cfg = PerformanceConfig {
        noise_mm: 0.5,
        ..PerformanceConfig::default()
    };
    let mut p = perf(cfg);
    let (mut sum, mut sum2, mut count) = (0.0f64, 0.0f64, 0usize);
    for f in 0..400 {
        for s in samples(&mut p, f) {
            for d in (s.position - s.truth).to_array() {
                sum += f64::from(d);
                sum2 += f64::from(d) * f64::from(d);
                count += 1;
            }
        }
    }
    let mean = sum / count as f64;
    let sigma_mm = (sum2 / count as f64 - mean * mean).sqrt() * 1e3;
    assert!(mean.abs() < 2e-5, "mean {mean}");
    assert!((sigma_mm - 0.5).abs() < 0.02, "sigma {sigma_mm} mm");
    // No noise: observed equals truth exactly.
    let mut exact = perf(PerformanceConfig::default());
    assert!(samples(&mut exact, 9).iter().all(|s| s.position == s.truth));
}

#[test]
fn occlusions_come_in_runs_at_the_configured_rate() {
    let cfg = PerformanceConfig {
        occlusion: 0.05,
        seed: 11,
        ..PerformanceConfig::default()
    };
    let p = perf(cfg);
    let frames = 240 * 120;
    let mut occluded = 0usize;
    let mut runs = 0usize;
    let mut longest = 0u64;
    for m in 0..p.marker_count() {
        let mut run = 0u64;
        for f in 0..frames {
            if p.occluded(f, m) {
                occluded += 1;
                run += 1;
                if run == 1 {
                    runs += 1;
                }
                longest = longest.max(run);
            } else {
                run = 0;
            }
        }
    }
    let fraction = occluded as f64 / (frames as usize * p.marker_count()) as f64;
    assert!(
        (0.035..0.065).contains(&fraction),
        "occluded fraction {fraction}"
    );
    // Runs, not single-frame flicker: mean length ≈ 0.1 s = 24 frames; max 0.2 s (+ overlap).
    let mean_run = occluded as f64 / runs as f64;
    assert!(
        (12.0..36.0).contains(&mean_run),
        "mean run {mean_run} frames"
    );
    assert!(longest <= 2 * 48, "longest run {longest}");
    // Occlusion 0 hides nothing.
    let none = perf(PerformanceConfig::default());
    assert!((0..2000).all(|f| (0..33).all(|m| !none.occluded(f, m))));
}

#[test]
fn bad_values_are_refused_naming_the_field() {
    for (cfg, field) in [
        (
            PerformanceConfig {
                rate_hz: 0.0,
                ..PerformanceConfig::default()
            },
            "rate_hz",
        ),
        (
            PerformanceConfig {
                noise_mm: -1.0,
                ..PerformanceConfig::default()
            },
            "noise_mm",
        ),
        (
            PerformanceConfig {
                occlusion: 0.5,
                ..PerformanceConfig::default()
            },
            "occlusion",
        ),
        (
            PerformanceConfig {
                loop_seconds: f64::NAN,
                ..PerformanceConfig::default()
            },
            "loop_seconds",
        ),
    ] {
        match Performance::from_rig(rig(), shapes().clone(), cfg) {
            Err(e @ PerformanceError::BadConfig { .. }) => {
                assert!(e.to_string().contains(field), "{e}")
            }
            other => panic!("{field}: {other:?}"),
        }
    }
    let missing = Performance::load(
        Path::new("/nonexistent/rig.toml"),
        Path::new("/nonexistent/x.fbbs"),
        PerformanceConfig::default(),
    )
    .unwrap_err();
    assert!(
        missing.to_string().contains("/nonexistent/rig.toml"),
        "{missing}"
    );
}

fn warped(seed: u64) -> PerformanceConfig {
    PerformanceConfig {
        performer: Performer::Warp { seed },
        ..busy(seed)
    }
}

/// Another person's face: the same expressions (weights, head, occlusions) as the rig's own
/// performance, markers on a face of other proportions, and each marker's motion the warp's
/// image of the rig's motion.
#[test]
fn a_warped_performer_is_another_face_making_the_same_expressions() {
    let own = perf(busy(9));
    let other = perf(warped(9));
    let w = other.warp().expect("warp:9 warps");
    assert!(own.warp().is_none());
    // Proportions really differ, within the stated bounds.
    let s = w.scale();
    assert!(
        (s - Vec3::ONE).abs().max_element() <= MAX_SCALE + 1e-6,
        "{s}"
    );
    assert!((s - Vec3::ONE).abs().max_element() > 0.02, "{s}");
    assert_ne!(perf(warped(10)).warp().unwrap().scale(), s);
    // Same truth: weights and head pose are the rig performance's.
    let (mut wa, mut wb) = (vec![0.0f32; 10], vec![0.0f32; 10]);
    for frame in [0u64, 700, 9_999] {
        own.weights_into(frame, &mut wa);
        other.weights_into(frame, &mut wb);
        assert_eq!(wa, wb, "frame {frame}");
        assert_eq!(own.head_pose(frame), other.head_pose(frame));
    }
    // Neutral markers are W(rig neutral); markers of any expression are W(rig markers).
    let rest = HeadPose {
        rotation: Quat::IDENTITY,
        translation: Vec3::ZERO,
    };
    let mut rig_m = vec![Vec3::ZERO; 33];
    let mut per_m = vec![Vec3::ZERO; 33];
    let jaw = {
        let mut x = vec![0.0f32; 10];
        x[6] = 1.0;
        x
    };
    own.markers_for(&jaw, &rest, &mut rig_m).unwrap();
    other.markers_for(&jaw, &rest, &mut per_m).unwrap();
    let mut largest_change = 0.0f32;
    for i in 0..33 {
        let n_rig = own.neutral_markers()[i];
        let n_per = other.neutral_markers()[i];
        assert!((n_per - w.apply(n_rig)).length() < 1e-7, "marker {i}");
        assert!((per_m[i] - w.apply(rig_m[i])).length() < 1e-7, "marker {i}");
        largest_change = largest_change.max((n_per - n_rig).length());
        // The displacement is the warp's image of the rig's displacement: to first order J·d
        // (the bumps curve over the 4 cm a jaw opening moves the chin, hence the slack).
        let d_rig = rig_m[i] - n_rig;
        let d_per = per_m[i] - n_per;
        let linear = w.jacobian(n_rig) * d_rig;
        assert!(
            (d_per - linear).length() < 0.15 * d_rig.length() + 2e-4,
            "marker {i}: {d_per} vs J·d = {linear}"
        );
    }
    // Several millimetres to a couple of centimetres: another face, not noise.
    assert!((0.005..0.03).contains(&largest_change), "{largest_change}");
    // The streamed truth is on the performer's face.
    let mut o = perf(warped(9));
    let mut model = vec![Vec3::ZERO; 33];
    other.weights_into(1234, &mut wb);
    other
        .markers_for(&wb, &other.head_pose(1234), &mut model)
        .unwrap();
    for (m, s) in model.iter().zip(samples(&mut o, 1234)) {
        assert_eq!(*m, s.truth);
    }
}

/// The warp keeps a plausible face: smooth and orientation-preserving on every vertex of the
/// ICT face, and the landmarks keep their layout (forehead over nose over lips over chin, left
/// on the left, lids apart, lips in order).
#[test]
fn warped_faces_stay_plausible() {
    let idx = |n: &str| rig().fp_index(n).unwrap();
    for seed in 0..8 {
        let p = perf(warped(seed));
        let w = p.warp().unwrap();
        let mut min_det = f32::INFINITY;
        let mut max_det = 0.0f32;
        for &v in rig().mask.iter().step_by(7) {
            let d = w.jacobian(rig().mesh.positions[v as usize]).determinant();
            min_det = min_det.min(d);
            max_det = max_det.max(d);
        }
        assert!(
            min_det > 0.5 && max_det < 2.0,
            "seed {seed}: det J in [{min_det}, {max_det}]"
        );
        let m = p.neutral_markers();
        let y = |n: &str| m[idx(n)].y;
        let order = [
            "ForeheadC",
            "NoseBridge",
            "NoseTip",
            "NoseBase",
            "UpperLipC",
            "LowerLipC",
            "Chin",
        ];
        for pair in order.windows(2) {
            assert!(y(pair[0]) > y(pair[1]), "seed {seed}: {pair:?}");
        }
        assert!(
            y("UpperLidL") > y("LowerLidL") && y("UpperLidR") > y("LowerLidR"),
            "seed {seed}"
        );
        for side in [
            "Forehead",
            "Temple",
            "Cheek",
            "Jaw",
            "MouthCorner",
            "UpperLid",
            "BrowOuter",
        ] {
            let (l, r) = (m[idx(&format!("{side}L"))], m[idx(&format!("{side}R"))]);
            assert!(l.x > 0.0 && r.x < 0.0, "seed {seed}: {side} {l} {r}");
        }
    }
}

#[test]
fn neutral_hold_at_the_start_then_the_expressions_fade_in() {
    let rate = 120.0;
    let cfg = PerformanceConfig {
        rate_hz: rate,
        neutral_s: 1.0,
        ..busy(3)
    };
    let p = perf(cfg.clone());
    let plain = perf(PerformanceConfig {
        neutral_s: 0.0,
        ..cfg
    });
    let mut w = vec![0.0; p.shape_count()];
    let mut w_plain = vec![0.0; p.shape_count()];
    // Every weight 0 during the hold (the take without the hold moves in the same frames).
    let mut moving_without_hold = 0;
    for f in 0..120 {
        p.weights_into(f, &mut w);
        assert!(w.iter().all(|&x| x == 0.0), "frame {f}: {w:?}");
        plain.weights_into(f, &mut w_plain);
        moving_without_hold += usize::from(w_plain.iter().any(|&x| x > 0.01));
    }
    assert!(moving_without_hold > 100, "{moving_without_hold}");
    // Head motion goes on during the hold.
    assert_ne!(p.head_pose(0), p.head_pose(60));
    // Fading in over NEUTRAL_RAMP_S, then the plain performance.
    p.weights_into(126, &mut w);
    plain.weights_into(126, &mut w_plain);
    let sum = |v: &[f32]| v.iter().sum::<f32>();
    assert!(
        sum(&w) > 0.0 && sum(&w) < sum(&w_plain),
        "{w:?} vs {w_plain:?}"
    );
    let after = (rate * (1.0 + facebridge::sim::performance::NEUTRAL_RAMP_S)) as u64 + 1;
    p.weights_into(after, &mut w);
    plain.weights_into(after, &mut w_plain);
    assert_eq!(w, w_plain);
    // Checked like every other field.
    let bad = Performance::from_rig(
        rig(),
        shapes().clone(),
        PerformanceConfig {
            neutral_s: -1.0,
            ..PerformanceConfig::default()
        },
    )
    .unwrap_err();
    assert!(bad.to_string().contains("neutral_s"), "{bad}");
}
