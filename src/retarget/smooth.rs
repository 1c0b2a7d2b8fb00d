//! The One Euro filter (Casiez, Roussel, Vogel: "1 € Filter: A Simple Speed-based Low-pass Filter
//! for Noisy Input in Interactive Systems", CHI 2012) on the stabilised feature points.
//!
//! Per point, a first-order low-pass whose cut-off rises with the point's speed: still points are
//! smoothed hard (jitter removed), fast ones lightly (little lag). With `τ = 1 / (2π f_c)` and
//! `α(f_c, Δt) = 1 / (1 + τ / Δt)` (the paper's Eq. for the exponential smoothing factor):
//!
//! ```text
//! ẋ_i   = (x_i − x̂_{i−1}) / Δt
//! ẋ̂_i   = ẋ̂_{i−1} + α(d_cutoff, Δt) (ẋ_i − ẋ̂_{i−1})
//! f_c   = min_cutoff + β |ẋ̂_i|
//! x̂_i   = x̂_{i−1} + α(f_c, Δt) (x_i − x̂_{i−1})
//! ```
//!
//! Here `x` is a 3-D point and `|ẋ̂|` its speed (m/s), so one cut-off serves all three axes and
//! a point moving diagonally is not filtered differently from one moving along an axis. The
//! filter runs in the neutral head frame (after stabilisation), so head motion does not count as
//! speed and the head pose itself is not delayed. Off by default; docs/bridge.md has the
//! jitter-against-lag table measured at 0.2 mm noise.
//!
//! Per frame ([`OneEuro::filter_into`]): no allocation, no lock, no system call.

use std::fmt;

use glam::Vec3;

use super::LengthMismatch;

/// Parameters of the filter.
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct OneEuroOptions {
    /// Cut-off at rest, Hz (lower: less jitter, more lag when slow).
    pub min_cutoff_hz: f32,
    /// Cut-off increase per m/s of speed, Hz·s/m (higher: less lag when fast).
    pub beta: f32,
    /// Cut-off of the speed estimate, Hz.
    pub d_cutoff_hz: f32,
}

impl OneEuroOptions {
    /// A starting point measured on the simulator at 0.2 mm noise (docs/bridge.md).
    pub const DEFAULT: OneEuroOptions = OneEuroOptions {
        min_cutoff_hz: 1.0,
        beta: 50.0,
        d_cutoff_hz: 1.0,
    };

    /// Checks the parameters; the error names the field and what it expects.
    pub fn validate(&self) -> Result<(), OneEuroError> {
        let ok = |v: f32| v.is_finite() && v > 0.0;
        if !ok(self.min_cutoff_hz) {
            return Err(OneEuroError {
                field: "min_cutoff",
                expected: "a frequency in Hz greater than 0",
            });
        }
        if !(self.beta.is_finite() && self.beta >= 0.0) {
            return Err(OneEuroError {
                field: "beta",
                expected: "a number >= 0 (Hz per m/s)",
            });
        }
        if !ok(self.d_cutoff_hz) {
            return Err(OneEuroError {
                field: "d_cutoff",
                expected: "a frequency in Hz greater than 0",
            });
        }
        Ok(())
    }
}

impl Default for OneEuroOptions {
    fn default() -> Self {
        OneEuroOptions::DEFAULT
    }
}

/// A parameter out of range.
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
pub struct OneEuroError {
    /// `min_cutoff`, `beta` or `d_cutoff`.
    pub field: &'static str,
    /// What it must be.
    pub expected: &'static str,
}

impl fmt::Display for OneEuroError {
    fn fmt(&self, f: &mut fmt::Formatter<'_>) -> fmt::Result {
        write!(f, "{}: expected {}", self.field, self.expected)
    }
}

impl std::error::Error for OneEuroError {}

fn alpha(cutoff_hz: f32, dt: f32) -> f32 {
    let tau = 1.0 / (std::f32::consts::TAU * cutoff_hz);
    1.0 / (1.0 + tau / dt)
}

/// One Euro filter state over a fixed number of points.
#[derive(Debug, Clone)]
pub struct OneEuro {
    opts: OneEuroOptions,
    x: Vec<Vec3>,
    dx: Vec<Vec3>,
    primed: bool,
}

impl OneEuro {
    /// Set-up for `points` points (allocates).
    pub fn new(points: usize, opts: OneEuroOptions) -> Result<OneEuro, OneEuroError> {
        opts.validate()?;
        Ok(OneEuro {
            opts,
            x: vec![Vec3::ZERO; points],
            dx: vec![Vec3::ZERO; points],
            primed: false,
        })
    }

    /// The parameters.
    pub fn options(&self) -> OneEuroOptions {
        self.opts
    }

    /// Forgets the state: the next frame passes through unfiltered.
    pub fn reset(&mut self) {
        self.primed = false;
    }

    /// Filters `points` in place; `dt_s` is the time since the previous frame. A non-positive or
    /// non-finite `dt_s` leaves the points as the last output (a repeated timestamp carries no new
    /// time). Non-finite points pass through and do not disturb the state. No allocation.
    pub fn filter_into(&mut self, points: &mut [Vec3], dt_s: f32) -> Result<(), LengthMismatch> {
        LengthMismatch::check("one euro points", self.x.len(), points.len())?;
        if !self.primed {
            for (x, (p, dx)) in self.x.iter_mut().zip(points.iter().zip(&mut self.dx)) {
                *x = *p;
                *dx = Vec3::ZERO;
            }
            self.primed = true;
            return Ok(());
        }
        let o = self.opts;
        let usable = dt_s.is_finite() && dt_s > 0.0;
        let ad = if usable {
            alpha(o.d_cutoff_hz, dt_s)
        } else {
            0.0
        };
        for (p, (x, dx)) in points.iter_mut().zip(self.x.iter_mut().zip(&mut self.dx)) {
            if !p.is_finite() {
                continue;
            }
            if !x.is_finite() {
                *x = *p;
                *dx = Vec3::ZERO;
                continue;
            }
            if !usable {
                *p = *x;
                continue;
            }
            let speed = (*p - *x) / dt_s;
            *dx += ad * (speed - *dx);
            let a = alpha(o.min_cutoff_hz + o.beta * dx.length(), dt_s);
            *x += a * (*p - *x);
            *p = *x;
        }
        Ok(())
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn a_still_noisy_point_is_smoothed_and_a_step_is_followed() {
        let mut f = OneEuro::new(1, OneEuroOptions::DEFAULT).unwrap();
        // Deterministic ±0.2 mm jitter around 0 at 240 Hz.
        let mut max_out = 0.0f32;
        for i in 0..480 {
            let j = if i % 2 == 0 { 2e-4 } else { -2e-4 };
            let mut p = [Vec3::new(j, 0.0, 0.0)];
            f.filter_into(&mut p, 1.0 / 240.0).unwrap();
            if i > 240 {
                max_out = max_out.max(p[0].x.abs());
            }
        }
        assert!(max_out < 2e-5, "jitter left: {max_out}");
        // A 10 mm step: within 50 ms the output is past 90 %.
        let mut p = [Vec3::ZERO];
        for _ in 0..12 {
            p = [Vec3::new(0.01, 0.0, 0.0)];
            f.filter_into(&mut p, 1.0 / 240.0).unwrap();
        }
        assert!(p[0].x > 0.009, "{}", p[0].x);
    }

    #[test]
    fn parameters_are_validated_and_repeated_time_holds() {
        let bad = OneEuroOptions {
            min_cutoff_hz: 0.0,
            ..OneEuroOptions::DEFAULT
        };
        assert_eq!(OneEuro::new(1, bad).unwrap_err().field, "min_cutoff");
        let bad = OneEuroOptions {
            beta: -1.0,
            ..OneEuroOptions::DEFAULT
        };
        assert_eq!(OneEuro::new(1, bad).unwrap_err().field, "beta");
        let bad = OneEuroOptions {
            d_cutoff_hz: f32::NAN,
            ..OneEuroOptions::DEFAULT
        };
        assert_eq!(OneEuro::new(1, bad).unwrap_err().field, "d_cutoff");
        let mut f = OneEuro::new(1, OneEuroOptions::DEFAULT).unwrap();
        let mut p = [Vec3::ONE];
        f.filter_into(&mut p, 0.01).unwrap();
        let mut p = [Vec3::ZERO];
        f.filter_into(&mut p, 0.0).unwrap();
        assert_eq!(p[0], Vec3::ONE);
        assert!(f.filter_into(&mut [], 0.01).is_err());
    }
}
