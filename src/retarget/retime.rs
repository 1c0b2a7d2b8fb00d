//! Retiming: predicting a solved frame forward to the moment a renderer shows it.
//!
//! A frame leaves the bridge some time after its markers were exposed — the source's own
//! latency (NatNet 3.0+: camera mid-exposure to transmit, in the frame's ticks), the bridge's
//! (receive to send, measured per frame on the monotonic clock) — and the renderer shows it
//! later still (its frame time; a per-destination `lead` the user states). [`Retimer`]
//! extrapolates each feature point, each mesh vertex and the head pose by **constant velocity
//! over the last two frames**, measured on the source's capture clock (mid-exposure ticks, else
//! the source timestamp, else the bridge's receive time — so network jitter does not enter the
//! velocity), over the horizon `source latency + bridge latency + lead`, capped at
//! [`RetimeOptions::max_horizon_ns`].
//!
//! No prediction (the frame is passed on as it is) for the first frame, after a gap of more
//! than [`MAX_FRAME_GAP_NS`] or a capture clock that went backwards, after a model change, and
//! for the head pose unless both frames have a valid one.
//!
//! Geometry layer: [`Retimer::new`] allocates the previous frame's buffers once;
//! [`Retimer::predict_into`] allocates nothing, takes no lock and makes no system call (the OSC
//! sink calls it per destination in the emitter; `tests/osc_retime.rs` counts allocations).
//! Its error against the true motion is measured by `facebridge bench` (docs/latency.md).

use glam::{Quat, Vec3};

use crate::pipeline::{HeadPose, SolvedFrame};

/// Default cap on the prediction horizon: 20 ms. Constant velocity over longer than a few
/// expression changes overshoots more than holding the frame would.
pub const DEFAULT_MAX_HORIZON_NS: u64 = 20_000_000;

/// Largest lead a destination may ask for (also the largest cap): 100 ms.
pub const MAX_LEAD_NS: u64 = 100_000_000;

/// Two frames further apart on the capture clock than this (100 ms: a gap, a reconnection)
/// give no velocity.
pub const MAX_FRAME_GAP_NS: u64 = 100_000_000;

/// Retiming settings of one destination.
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
pub struct RetimeOptions {
    /// Renderer-side latency added to the measured one: from the bridge's send to the moment
    /// the renderer shows the frame (ns).
    pub lead_ns: u64,
    /// Largest horizon (ns); a longer one is cut to this.
    pub max_horizon_ns: u64,
}

impl RetimeOptions {
    /// `lead_ns` with the default cap (raised to the lead if the lead is larger).
    pub fn lead(lead_ns: u64) -> RetimeOptions {
        RetimeOptions {
            lead_ns,
            max_horizon_ns: DEFAULT_MAX_HORIZON_NS.max(lead_ns),
        }
    }
}

/// What [`Retimer::predict_into`] did with one frame.
#[derive(Debug, Clone, Copy, PartialEq, Eq, Default)]
pub struct Retimed {
    /// The horizon predicted over (ns, after the cap); 0 when not predicted.
    pub horizon_ns: u64,
    /// Whether the frame was extrapolated (else copied as it is).
    pub predicted: bool,
}

/// Constant-velocity prediction of solved frames for one destination (see the module docs).
#[derive(Debug, Clone)]
pub struct Retimer {
    options: RetimeOptions,
    vertices: bool,
    have_prev: bool,
    prev_t_s: f64,
    prev_generation: u32,
    prev_points: Vec<Vec3>,
    prev_vertices: Vec<Vec3>,
    prev_head: HeadPose,
}

/// The capture time of `f` in seconds on the source's clock: camera mid-exposure ticks when
/// the source sends them (NatNet 3.0+), else its timestamp, else the bridge's receive time.
pub fn capture_time_s(f: &SolvedFrame) -> f64 {
    let t = &f.source_time;
    if t.mid_exposure_ticks > 0 && t.tick_hz > 0 {
        t.mid_exposure_ticks as f64 / t.tick_hz as f64
    } else if t.timestamp_s.is_finite() {
        t.timestamp_s
    } else {
        f.recv_ns as f64 * 1e-9
    }
}

/// The latency of `f` from exposure to the bridge's send (ns): the source's own (transmit −
/// mid-exposure, when it sends both) plus the bridge's (send − receive).
pub fn measured_latency_ns(f: &SolvedFrame) -> u64 {
    let t = &f.source_time;
    let source =
        if t.mid_exposure_ticks > 0 && t.transmit_ticks > t.mid_exposure_ticks && t.tick_hz > 0 {
            let ticks = u128::from(t.transmit_ticks - t.mid_exposure_ticks);
            u64::try_from(ticks * 1_000_000_000 / u128::from(t.tick_hz)).unwrap_or(u64::MAX)
        } else {
            0
        };
    source.saturating_add(f.sent_ns.saturating_sub(f.recv_ns))
}

/// Extrapolates `q` (the later rotation) by `k` times the rotation from `prev` to `q`.
fn extrapolate_rotation(prev: Quat, q: Quat, k: f32) -> Quat {
    let mut delta = q * prev.inverse();
    // The short way round.
    if delta.w < 0.0 {
        delta = -delta;
    }
    let (axis, angle) = delta.to_axis_angle();
    if !(angle.is_finite() && axis.is_finite()) || angle == 0.0 {
        return q;
    }
    (Quat::from_axis_angle(axis, angle * k) * q).normalize()
}

impl Retimer {
    /// A retimer for frames of `points` feature points and `vertices` mesh vertices
    /// (`vertices = 0`: the vertices are neither predicted nor written — points-only
    /// destinations, which do not send them). Allocates the previous frame's buffers.
    pub fn new(points: usize, vertices: usize, options: RetimeOptions) -> Retimer {
        Retimer {
            options,
            vertices: vertices > 0,
            have_prev: false,
            prev_t_s: 0.0,
            prev_generation: 0,
            prev_points: vec![Vec3::ZERO; points],
            prev_vertices: vec![Vec3::ZERO; vertices],
            prev_head: HeadPose::default(),
        }
    }

    /// The settings.
    pub fn options(&self) -> RetimeOptions {
        self.options
    }

    /// Forgets the previous frame (the next one is passed on unpredicted).
    pub fn reset(&mut self) {
        self.have_prev = false;
    }

    /// The horizon `f` would be predicted over: measured latency plus the lead, capped.
    pub fn horizon_ns(&self, f: &SolvedFrame) -> u64 {
        measured_latency_ns(f)
            .saturating_add(self.options.lead_ns)
            .min(self.options.max_horizon_ns)
    }

    /// Writes `f` predicted to the renderer's "now" into `out` and remembers `f` for the next
    /// frame. `f` and `out` must have this retimer's sizes (vertices only if it predicts
    /// them; otherwise `out.vertices` is left alone); otherwise nothing is written and `None`
    /// comes back (the caller sends `f` as it is). No allocation.
    pub fn predict_into(&mut self, f: &SolvedFrame, out: &mut SolvedFrame) -> Option<Retimed> {
        let n = self.prev_points.len();
        let m = self.prev_vertices.len();
        let vertices_fit = !self.vertices || (f.vertices.len() == m && out.vertices.len() == m);
        if f.points.len() != n || out.points.len() != n || !vertices_fit {
            return None;
        }
        let t = capture_time_s(f);
        let dt = t - self.prev_t_s;
        let usable = self.have_prev
            && self.prev_generation == f.model_generation
            && dt > 0.0
            && dt <= MAX_FRAME_GAP_NS as f64 * 1e-9;
        let horizon_ns = self.horizon_ns(f);
        let k = if usable {
            (horizon_ns as f64 * 1e-9 / dt) as f32
        } else {
            0.0
        };
        let predicted = usable && k > 0.0;

        out.frame = f.frame;
        out.model_generation = f.model_generation;
        out.source_time = f.source_time;
        out.recv_ns = f.recv_ns;
        out.parsed_ns = f.parsed_ns;
        out.solve_start_ns = f.solve_start_ns;
        out.solved_ns = f.solved_ns;
        out.deformed_ns = f.deformed_ns;
        out.sent_ns = f.sent_ns;
        out.head = f.head;
        // Confidence (gap filling) is passed on as measured: a prediction does not change how
        // sure the solver was of each point.
        if out.confidence.len() == f.confidence.len() {
            out.confidence.copy_from_slice(&f.confidence);
        }
        if predicted {
            for ((o, &p), &q) in out.points.iter_mut().zip(&f.points).zip(&self.prev_points) {
                *o = p + (p - q) * k;
            }
            if self.vertices {
                for ((o, &p), &q) in out
                    .vertices
                    .iter_mut()
                    .zip(&f.vertices)
                    .zip(&self.prev_vertices)
                {
                    *o = p + (p - q) * k;
                }
            }
            if f.head.valid && self.prev_head.valid {
                let h = f.head;
                out.head.translation =
                    h.translation + (h.translation - self.prev_head.translation) * k;
                out.head.rotation = extrapolate_rotation(self.prev_head.rotation, h.rotation, k);
            }
        } else {
            out.points.copy_from_slice(&f.points);
            if self.vertices {
                out.vertices.copy_from_slice(&f.vertices);
            }
        }

        self.prev_points.copy_from_slice(&f.points);
        if self.vertices {
            self.prev_vertices.copy_from_slice(&f.vertices);
        }
        self.prev_head = f.head;
        self.prev_t_s = t;
        self.prev_generation = f.model_generation;
        self.have_prev = true;
        Some(Retimed {
            horizon_ns: if predicted { horizon_ns } else { 0 },
            predicted,
        })
    }
}

#[cfg(test)]
mod tests {
    use super::*;
    use crate::pipeline::SolvedLayout;

    fn frame(i: u64, x: f32) -> SolvedFrame {
        let mut f = SolvedFrame::new(SolvedLayout {
            points: 2,
            vertices: 3,
        });
        f.frame = i as u32;
        // 100 Hz on a 1 MHz capture clock; exposure-to-transmit 1 ms; bridge 0.5 ms.
        f.source_time.tick_hz = 1_000_000;
        f.source_time.mid_exposure_ticks = 1_000_000 + i * 10_000;
        f.source_time.transmit_ticks = f.source_time.mid_exposure_ticks + 1_000;
        f.recv_ns = 5_000_000 + i * 10_000_000;
        f.sent_ns = f.recv_ns + 500_000;
        f.points.fill(Vec3::new(x, 0.0, 1.0));
        f.vertices.fill(Vec3::new(0.0, x, 2.0));
        f.head = HeadPose {
            valid: true,
            rotation: Quat::from_rotation_y(x),
            translation: Vec3::new(x, 1.6, 0.0),
        };
        f
    }

    #[test]
    fn constant_velocity_is_extrapolated_over_the_measured_latency_plus_the_lead() {
        // 8.5 ms lead + 1 ms source + 0.5 ms bridge = 10 ms = one frame ahead.
        let mut r = Retimer::new(2, 3, RetimeOptions::lead(8_500_000));
        let mut out = SolvedFrame::new(SolvedLayout {
            points: 2,
            vertices: 3,
        });
        let first = r.predict_into(&frame(0, 0.0), &mut out).unwrap();
        assert!(!first.predicted, "nothing to extrapolate from yet");
        assert_eq!(out.points[0].x, 0.0);
        let second = r.predict_into(&frame(1, 0.1), &mut out).unwrap();
        assert_eq!(
            second,
            Retimed {
                horizon_ns: 10_000_000,
                predicted: true
            }
        );
        assert!((out.points[1].x - 0.2).abs() < 1e-5, "{}", out.points[1]);
        assert!((out.vertices[2].y - 0.2).abs() < 1e-5);
        assert!((out.head.translation.x - 0.2).abs() < 1e-5);
        assert!(out.head.rotation.angle_between(Quat::from_rotation_y(0.2)) < 1e-4);
        assert_eq!(out.frame, 1);
    }

    #[test]
    fn the_horizon_is_capped_and_gaps_and_model_changes_are_not_extrapolated() {
        let mut r = Retimer::new(
            2,
            3,
            RetimeOptions {
                lead_ns: 50_000_000,
                max_horizon_ns: 20_000_000,
            },
        );
        let mut out = SolvedFrame::new(SolvedLayout {
            points: 2,
            vertices: 3,
        });
        r.predict_into(&frame(0, 0.0), &mut out).unwrap();
        let capped = r.predict_into(&frame(1, 0.1), &mut out).unwrap();
        assert_eq!(capped.horizon_ns, 20_000_000);
        assert!((out.points[0].x - 0.3).abs() < 1e-5, "two frames ahead");
        // 20 frames (200 ms) later: a gap, held.
        let gap = r.predict_into(&frame(21, 5.0), &mut out).unwrap();
        assert!(!gap.predicted);
        assert_eq!(out.points[0].x, 5.0);
        let mut changed = frame(22, 5.1);
        changed.model_generation = 1;
        assert!(!r.predict_into(&changed, &mut out).unwrap().predicted);
        // Wrong sizes: refused, nothing written.
        let mut small = SolvedFrame::new(SolvedLayout {
            points: 1,
            vertices: 3,
        });
        assert_eq!(r.predict_into(&frame(23, 5.2), &mut small), None);
    }

    #[test]
    fn points_only_retimers_leave_the_vertices_alone() {
        let mut r = Retimer::new(2, 0, RetimeOptions::lead(9_000_000));
        let mut out = SolvedFrame::new(SolvedLayout {
            points: 2,
            vertices: 0,
        });
        r.predict_into(&frame(0, 0.0), &mut out).unwrap();
        assert!(r.predict_into(&frame(1, 0.1), &mut out).unwrap().predicted);
        assert!(out.points[0].x > 0.15);
    }

    #[test]
    fn capture_time_falls_back_to_timestamp_then_receive() {
        let mut f = frame(3, 0.0);
        assert!((capture_time_s(&f) - 1.03).abs() < 1e-12);
        assert_eq!(measured_latency_ns(&f), 1_500_000);
        f.source_time.mid_exposure_ticks = 0;
        f.source_time.timestamp_s = 7.5;
        assert_eq!(capture_time_s(&f), 7.5);
        assert_eq!(measured_latency_ns(&f), 500_000);
        f.source_time.timestamp_s = f64::NAN;
        assert!((capture_time_s(&f) - 0.035).abs() < 1e-12);
    }
}
