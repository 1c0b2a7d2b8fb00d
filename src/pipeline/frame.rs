//! The two frame types that travel through the pipeline's rings.
//!
//! [`MarkerFrame`] is fixed-capacity and `Copy`: the reader decodes into one it owns and moves it
//! through the SPSC ring by value (about 4 KiB), so nothing is allocated per frame and no slot has
//! to be returned. [`SolvedFrame`] holds the avatar side, whose size (feature points, mask
//! vertices) is known only at set-up: its `Vec`s are allocated once, and the slots circulate
//! between solver and emitter through a forward ring and a return ring.

use glam::{Quat, Vec3};

/// Capacity of a [`MarkerFrame`]. A face rig uses 30–60 markers; 256 leaves room for a body suit
/// and the unlabeled markers a Motive stream also carries.
pub const MAX_MARKERS: usize = 256;

/// One marker as the solver sees it: the label slot assigned by the decoder from the model
/// definitions, its position in the rig's units (metres for Motive) and its state.
#[derive(Debug, Clone, Copy, PartialEq, Default)]
pub struct Marker {
    /// Index into the rig's marker-label map (the decoder resolves NatNet ids / names to slots).
    pub slot: u16,
    /// Position in the capture volume's frame.
    pub position: [f32; 3],
    /// `false` when the marker is occluded in this frame (NatNet 3.0+ labeled-marker flag bit 0)
    /// or its position is otherwise unusable; the solver treats it as missing.
    pub valid: bool,
}

/// Timestamps the source itself attached to a frame, in the source's own clocks.
///
/// NatNet 2.7+ sends the software timestamp as f64 seconds (2.6: f32); NatNet 3.0+ adds the
/// camera mid-exposure and transmit timestamps in high-resolution ticks, whose frequency comes from
/// NAT_SERVERINFO. Fields the source does not have are `NaN` / 0.
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct SourceTime {
    /// Source timestamp in seconds since the source's own start (`NaN` when absent).
    pub timestamp_s: f64,
    /// Camera mid-exposure time in source ticks (0 when absent).
    pub mid_exposure_ticks: u64,
    /// Time the source sent the frame, in source ticks (0 when absent).
    pub transmit_ticks: u64,
    /// Source tick frequency in Hz (0 when unknown).
    pub tick_hz: u64,
}

impl Default for SourceTime {
    fn default() -> Self {
        SourceTime {
            timestamp_s: f64::NAN,
            mid_exposure_ticks: 0,
            transmit_ticks: 0,
            tick_hz: 0,
        }
    }
}

/// The marker capacity of a frame was exceeded; the marker was not stored.
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
pub struct FrameFull;

impl std::fmt::Display for FrameFull {
    fn fmt(&self, f: &mut std::fmt::Formatter<'_>) -> std::fmt::Result {
        write!(f, "marker frame full ({MAX_MARKERS} markers)")
    }
}

impl std::error::Error for FrameFull {}

/// One decoded mocap frame: the reader thread's output, the solver's input.
#[derive(Debug, Clone, Copy)]
pub struct MarkerFrame {
    /// Frame number from the source (NatNet `iFrame`).
    pub frame: u32,
    /// The decoder's model-definition generation this frame was labeled with; it changes when the
    /// source's marker set changes, so the solver can re-map slots.
    pub model_generation: u32,
    /// The source's own timestamps.
    pub source_time: SourceTime,
    /// Receive time ([`crate::pipeline::clock`] ns), stamped by the source right after `recv`.
    pub recv_ns: u64,
    /// Time decoding finished.
    pub parsed_ns: u64,
    len: u16,
    markers: [Marker; MAX_MARKERS],
}

impl Default for MarkerFrame {
    fn default() -> Self {
        MarkerFrame {
            frame: 0,
            model_generation: 0,
            source_time: SourceTime::default(),
            recv_ns: 0,
            parsed_ns: 0,
            len: 0,
            markers: [Marker::default(); MAX_MARKERS],
        }
    }
}

impl MarkerFrame {
    /// Empties the marker list and resets the header fields, keeping the storage.
    pub fn clear(&mut self) {
        self.frame = 0;
        self.model_generation = 0;
        self.source_time = SourceTime::default();
        self.recv_ns = 0;
        self.parsed_ns = 0;
        self.len = 0;
    }

    /// Appends a marker; fails (without storing it) when the frame already holds
    /// [`MAX_MARKERS`]. A decoder must report that as an error rather than drop markers silently.
    pub fn push(&mut self, marker: Marker) -> Result<(), FrameFull> {
        let i = usize::from(self.len);
        let slot = self.markers.get_mut(i).ok_or(FrameFull)?;
        *slot = marker;
        self.len += 1;
        Ok(())
    }

    /// The markers stored so far.
    pub fn markers(&self) -> &[Marker] {
        &self.markers[..usize::from(self.len)]
    }

    /// Mutable access to the stored markers (e.g. to fix up slots after a model change).
    pub fn markers_mut(&mut self) -> &mut [Marker] {
        &mut self.markers[..usize::from(self.len)]
    }

    /// Number of stored markers.
    pub fn len(&self) -> usize {
        usize::from(self.len)
    }

    /// `true` when no marker is stored.
    pub fn is_empty(&self) -> bool {
        self.len == 0
    }
}

/// The rigid head pose removed by stabilisation, reported so a renderer can apply it.
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct HeadPose {
    /// `false` when too few stable markers were visible; rotation and translation then hold the
    /// last valid pose.
    pub valid: bool,
    /// Head rotation (actor neutral → current).
    pub rotation: Quat,
    /// Head translation in the rig's units.
    pub translation: Vec3,
}

impl Default for HeadPose {
    fn default() -> Self {
        HeadPose {
            valid: false,
            rotation: Quat::IDENTITY,
            translation: Vec3::ZERO,
        }
    }
}

/// The avatar-side sizes every [`SolvedFrame`] is allocated with at set-up.
#[derive(Debug, Clone, Copy, PartialEq, Eq, Default)]
pub struct SolvedLayout {
    /// Number of avatar feature points.
    pub points: usize,
    /// Number of deformed vertices carried per frame (the face mask's vertices, in mask order);
    /// 0 in points-only set-ups.
    pub vertices: usize,
}

/// One solved frame: the solver's output, the emitter's input.
///
/// The `Vec`s are sized once from a [`SolvedLayout`]; a [`crate::pipeline::Solver`] writes into
/// them in place and must not change their length (the pipeline checks and counts a solve that
/// does as failed).
#[derive(Debug, Clone, PartialEq)]
pub struct SolvedFrame {
    /// Frame number from the source.
    pub frame: u32,
    /// Model generation the input frame was labeled with.
    pub model_generation: u32,
    /// The source's own timestamps, copied from the input frame.
    pub source_time: SourceTime,
    /// Receive time of the input frame (ns on [`crate::pipeline::clock`]).
    pub recv_ns: u64,
    /// Decode finished.
    pub parsed_ns: u64,
    /// The solver picked the frame up.
    pub solve_start_ns: u64,
    /// Retargeting (feature points, head pose) finished; set by the solver, or by the pipeline to
    /// `deformed_ns` when the solver leaves it 0.
    pub solved_ns: u64,
    /// Deformation finished (stamped by the pipeline when `solve_into` returned).
    pub deformed_ns: u64,
    /// Stamped by the emitter just before the sinks run.
    pub sent_ns: u64,
    /// Head pose removed by stabilisation.
    pub head: HeadPose,
    /// Avatar feature-point positions.
    pub points: Vec<Vec3>,
    /// Confidence of each feature point in `[0, 1]`, in the order of `points`: 1 = measured this
    /// frame, lower = estimated for an occluded marker (decays with the occlusion's length), 0 =
    /// lost (easing back to neutral) or never seen. See [`crate::retarget::gaps`].
    pub confidence: Vec<f32>,
    /// Deformed positions of the masked vertices, in mask order.
    pub vertices: Vec<Vec3>,
    /// The `mesh16` offsets from rest of the mask vertices that move, blended by the solver
    /// ([`crate::deform::MaskOffsets::for_each_block`]: 12 coordinates per block of four
    /// vertices, the last block padded with zeros), when it computes them for the sinks
    /// ([`crate::pipeline::Solver::offsets_len`]); empty otherwise. Not part of the
    /// [`SolvedLayout`]: the pipeline sizes it once per slot at set-up.
    pub offsets: Vec<f32>,
}

impl SolvedFrame {
    /// Allocates a frame for `layout` (set-up only).
    pub fn new(layout: SolvedLayout) -> Self {
        SolvedFrame {
            frame: 0,
            model_generation: 0,
            source_time: SourceTime::default(),
            recv_ns: 0,
            parsed_ns: 0,
            solve_start_ns: 0,
            solved_ns: 0,
            deformed_ns: 0,
            sent_ns: 0,
            head: HeadPose::default(),
            points: vec![Vec3::ZERO; layout.points],
            confidence: vec![1.0; layout.points],
            vertices: vec![Vec3::ZERO; layout.vertices],
            offsets: Vec::new(),
        }
    }

    /// The layout this frame currently has.
    pub fn layout(&self) -> SolvedLayout {
        SolvedLayout {
            points: self.points.len(),
            vertices: self.vertices.len(),
        }
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn push_stops_at_capacity() {
        let mut f = MarkerFrame::default();
        for i in 0..MAX_MARKERS {
            let slot = u16::try_from(i).unwrap();
            f.push(Marker {
                slot,
                position: [0.0; 3],
                valid: true,
            })
            .unwrap();
        }
        assert_eq!(f.len(), MAX_MARKERS);
        assert_eq!(f.push(Marker::default()), Err(FrameFull));
        assert_eq!(f.markers()[255].slot, 255);
        f.clear();
        assert!(f.is_empty());
    }

    #[test]
    fn solved_frame_has_its_layout() {
        let l = SolvedLayout {
            points: 33,
            vertices: 1000,
        };
        assert_eq!(SolvedFrame::new(l).layout(), l);
    }
}
