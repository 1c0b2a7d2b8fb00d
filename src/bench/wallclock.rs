//! Mapping the simulator's wall-clock send stamps onto the pipeline's monotonic clock.
//!
//! The bundled NatNet simulator stamps each frame's NatNet 3.0+ *transmit timestamp* with
//! nanoseconds of `SystemTime` since the UNIX epoch (HighResClockFrequency = 1e9, see
//! docs/simulator.md), so that a receiver in *another* process can compare it with its own clock.
//! The bench runs the simulator in-process and measures everything else on
//! [`crate::pipeline::clock`] (monotonic), so it converts: the offset `wall − monotonic` is
//! measured at the start and at the end of each phase and interpolated linearly in between,
//! which cancels an NTP slew (a constant rate of a few ppm) over the phase. A clock *step*
//! (someone sets the time) shows as a large difference between the two offsets; the report
//! carries that difference so such a run can be recognised and discarded.

use std::time::{SystemTime, UNIX_EPOCH};

use crate::pipeline::clock;

/// Nanoseconds of `SystemTime` since the UNIX epoch (the simulator's tick clock).
pub fn wall_ns() -> u64 {
    SystemTime::now()
        .duration_since(UNIX_EPOCH)
        .map_or(0, |d| u64::try_from(d.as_nanos()).unwrap_or(u64::MAX))
}

/// One reading of `wall − monotonic`, in ns, and the monotonic time it was taken at.
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
pub struct Offset {
    /// Monotonic time of the reading (ns on [`clock`]).
    pub at_mono_ns: u64,
    /// `wall_ns − mono_ns` at that time (as i128 would be exact; wall time since 1970 always
    /// exceeds the process's monotonic age, so this fits u64).
    pub wall_minus_mono_ns: u64,
}

impl Offset {
    /// Reads both clocks several times and keeps the reading whose monotonic bracket around the
    /// wall read was tightest (bounds the error of a single reading to that bracket, typically
    /// < 100 ns).
    pub fn measure() -> Offset {
        let mut best = (u64::MAX, Offset::read_once());
        for _ in 0..16 {
            let a = clock::now_ns();
            let w = wall_ns();
            let b = clock::now_ns();
            let gap = b - a;
            if gap < best.0 {
                let mid = a + gap / 2;
                best = (
                    gap,
                    Offset {
                        at_mono_ns: mid,
                        wall_minus_mono_ns: w.saturating_sub(mid),
                    },
                );
            }
        }
        best.1
    }

    fn read_once() -> Offset {
        let m = clock::now_ns();
        Offset {
            at_mono_ns: m,
            wall_minus_mono_ns: wall_ns().saturating_sub(m),
        }
    }
}

/// Converts wall-clock ns to monotonic ns between two [`Offset`] readings.
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct WallToMono {
    start: Offset,
    /// d(offset)/d(mono): the drift rate between the readings.
    slope: f64,
}

impl WallToMono {
    /// A constant offset (until [`WallToMono::with_end`] is known).
    pub fn new(start: Offset) -> WallToMono {
        WallToMono { start, slope: 0.0 }
    }

    /// Adds the end reading: the offset is interpolated between `start` and `end`.
    pub fn with_end(self, end: Offset) -> WallToMono {
        let dt = end.at_mono_ns.saturating_sub(self.start.at_mono_ns);
        let d = end.wall_minus_mono_ns as f64 - self.start.wall_minus_mono_ns as f64;
        WallToMono {
            start: self.start,
            slope: if dt > 0 { d / dt as f64 } else { 0.0 },
        }
    }

    /// How much the offset moved between the readings, ns (≈ 0 unless the wall clock was slewed
    /// hard or stepped during the phase).
    pub fn drift_ns(&self, over_ns: u64) -> f64 {
        self.slope * over_ns as f64
    }

    /// The monotonic time at which the wall clock read `wall`.
    pub fn to_mono(&self, wall: u64) -> u64 {
        let approx = wall.saturating_sub(self.start.wall_minus_mono_ns);
        let dt = approx as f64 - self.start.at_mono_ns as f64;
        let off = self.start.wall_minus_mono_ns as f64 + self.slope * dt;
        let m = wall as f64 - off;
        if m <= 0.0 {
            0
        } else {
            m.round() as u64
        }
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn wall_stamp_maps_to_now() {
        let map = WallToMono::new(Offset::measure());
        let w = wall_ns();
        let m = clock::now_ns();
        let mapped = map.to_mono(w);
        // Within a millisecond of the monotonic time read right after (the bracket is far
        // tighter, but the test must survive a loaded machine).
        assert!(mapped.abs_diff(m) < 1_000_000, "{mapped} vs {m}");
    }

    #[test]
    fn interpolates_a_drifting_offset() {
        let start = Offset {
            at_mono_ns: 1_000,
            wall_minus_mono_ns: 1_000_000,
        };
        let end = Offset {
            at_mono_ns: 1_001_000,
            wall_minus_mono_ns: 1_000_100,
        };
        let map = WallToMono::new(start).with_end(end);
        // Halfway through, the offset is 1_000_050.
        let mono = 501_000u64;
        assert_eq!(map.to_mono(mono + 1_000_050), mono);
        assert!((map.drift_ns(1_000_000) - 100.0).abs() < 1e-9);
    }
}
