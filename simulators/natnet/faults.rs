//! Network faults the simulator can inject into its frame stream (`facebridge-sim natnet
//! --loss … --duplicate … --reorder … --garbage … --truncate … --restart-every …`), so the
//! bridge can be tried against a misbehaving rig network without one (issue #13's scenario:
//! 10 % loss, 5 % duplicated, 5 % reordered, 2 % garbage and 2 % truncated datagrams, a server
//! restart).
//!
//! Every decision is a hash of `(seed, purpose, frame)` ([`crate::sim::rng`]), so a run's faults
//! are reproducible. Per frame, in this order:
//! 1. **garbage** — a datagram of 1–200 random bytes is sent first (it comes from the server's
//!    data socket, so a client cannot tell it by its source);
//! 2. **loss** — the frame is not sent;
//! 3. **truncate** — only a random prefix of the frame is sent;
//! 4. **reorder** — the frame is held back and sent right after the next one;
//! 5. **duplicate** — the frame is sent twice.
//!
//! A **restart** re-creates the server core every `restart_every`: tracked clients are
//! forgotten and frame numbers start from 0 again, as when Motive is restarted.

use std::time::Duration;

use super::super::rng;

/// Purposes of the fault draws (independent of the performance's).
mod purpose {
    pub const GARBAGE: u64 = 101;
    pub const LOSS: u64 = 102;
    pub const TRUNCATE: u64 = 103;
    pub const REORDER: u64 = 104;
    pub const DUPLICATE: u64 = 105;
    pub const BYTES: u64 = 106;
}

/// Fault probabilities per frame (0 – 1) and the restart period.
#[derive(Debug, Clone, Copy, PartialEq, Default)]
pub struct Faults {
    /// Seed of the fault draws.
    pub seed: u64,
    pub loss: f64,
    pub duplicate: f64,
    pub reorder: f64,
    pub garbage: f64,
    pub truncate: f64,
    /// Restart the server this often (`None`: never).
    pub restart_every: Option<Duration>,
}

impl Faults {
    /// Issue #13's scenario (restart every `restart_every`).
    pub fn scenario(seed: u64, restart_every: Option<Duration>) -> Faults {
        Faults {
            seed,
            loss: 0.10,
            duplicate: 0.05,
            reorder: 0.05,
            garbage: 0.02,
            truncate: 0.02,
            restart_every,
        }
    }

    /// True when no fault is configured.
    pub fn is_none(&self) -> bool {
        self.loss <= 0.0
            && self.duplicate <= 0.0
            && self.reorder <= 0.0
            && self.garbage <= 0.0
            && self.truncate <= 0.0
            && self.restart_every.is_none()
    }

    /// Checks every probability is in `[0, 1]`; the error names the field.
    pub fn validate(&self) -> Result<(), &'static str> {
        for (name, p) in [
            ("loss", self.loss),
            ("duplicate", self.duplicate),
            ("reorder", self.reorder),
            ("garbage", self.garbage),
            ("truncate", self.truncate),
        ] {
            if !(0.0..=1.0).contains(&p) {
                return Err(name);
            }
        }
        if self.restart_every.is_some_and(|d| d.is_zero()) {
            return Err("restart_every");
        }
        Ok(())
    }

    fn draw(&self, purpose: u64, frame: u64, p: f64) -> bool {
        p > 0.0 && rng::unit_f64(rng::hash(self.seed, purpose, frame, 0)) < p
    }

    /// What to do with frame `frame` (a running count, not the frame number).
    pub fn plan(&self, frame: u64, len: usize) -> Plan {
        let garbage = if self.draw(purpose::GARBAGE, frame, self.garbage) {
            1 + (rng::hash(self.seed, purpose::BYTES, frame, 0) % 200) as usize
        } else {
            0
        };
        if self.draw(purpose::LOSS, frame, self.loss) {
            return Plan {
                garbage,
                lost: true,
                ..Plan::default()
            };
        }
        let send_len = if len > 1 && self.draw(purpose::TRUNCATE, frame, self.truncate) {
            1 + (rng::hash(self.seed, purpose::BYTES, frame, 1) % (len as u64 - 1)) as usize
        } else {
            len
        };
        Plan {
            garbage,
            lost: false,
            send_len,
            hold: self.draw(purpose::REORDER, frame, self.reorder),
            duplicate: self.draw(purpose::DUPLICATE, frame, self.duplicate),
        }
    }

    /// Fills `out` with the garbage bytes of frame `frame`.
    pub fn garbage_into(&self, frame: u64, out: &mut [u8]) {
        for (i, b) in out.iter_mut().enumerate() {
            *b = rng::hash(self.seed, purpose::BYTES, frame, 2 + i as u64) as u8;
        }
    }
}

/// The faults applied to one frame.
#[derive(Debug, Clone, Copy, PartialEq, Eq, Default)]
pub struct Plan {
    /// Bytes of garbage to send before the frame (0: none).
    pub garbage: usize,
    /// The frame is not sent.
    pub lost: bool,
    /// Bytes of the frame to send (less than its length: truncated).
    pub send_len: usize,
    /// Hold the frame back and send it after the next one.
    pub hold: bool,
    /// Send the frame twice.
    pub duplicate: bool,
}

/// What the injected faults did, counted as it went out (in [`super::SimStats`]): a fault
/// planned for a frame nobody receives (unicast before a client connects) is not counted.
#[derive(Debug, Clone, Copy, PartialEq, Eq, Default)]
pub struct FaultStats {
    /// Frames not sent (including a frame held back for reordering when the server restarts).
    pub lost: u64,
    /// Frames sent twice.
    pub duplicated: u64,
    /// Frames sent after their successor.
    pub reordered: u64,
    /// Frames preceded by a garbage datagram.
    pub garbage: u64,
    /// Frames sent truncated (only a prefix).
    pub truncated: u64,
    pub restarts: u64,
    /// Frames sent whole at least once: what a client can deliver (the denominator of the
    /// delivered share).
    pub intact: u64,
    /// Datagrams no NatNet decoder can accept that left the socket (garbage and truncated
    /// frames, a duplicated truncated frame twice, once per unicast client): what the bridge's
    /// `malformed` bucket must count, less what the kernel dropped.
    pub malformed_sent: u64,
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn the_scenario_rates_are_met_and_reproducible() {
        let f = Faults::scenario(3, None);
        let n = 100_000u64;
        let mut s = FaultStats::default();
        for k in 0..n {
            let p = f.plan(k, 500);
            assert_eq!(p, f.plan(k, 500));
            s.garbage += u64::from(p.garbage > 0);
            if p.lost {
                s.lost += 1;
                continue;
            }
            assert!(p.send_len >= 1 && p.send_len <= 500);
            s.truncated += u64::from(p.send_len < 500);
            s.reordered += u64::from(p.hold);
            s.duplicated += u64::from(p.duplicate);
        }
        let rate = |c: u64| c as f64 / n as f64;
        assert!((rate(s.lost) - 0.10).abs() < 0.005, "{s:?}");
        assert!((rate(s.garbage) - 0.02).abs() < 0.003, "{s:?}");
        // Conditional on not lost.
        assert!((rate(s.duplicated) / 0.9 - 0.05).abs() < 0.004, "{s:?}");
        assert!((rate(s.truncated) / 0.9 - 0.02).abs() < 0.003, "{s:?}");
        assert!(Faults::default().is_none() && !f.is_none());
        assert_eq!(
            Faults {
                loss: 1.5,
                ..Faults::default()
            }
            .validate(),
            Err("loss")
        );
    }
}
