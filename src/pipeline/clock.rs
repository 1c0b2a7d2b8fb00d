//! The process-wide monotonic clock every timestamp in a frame is measured on.
//!
//! All pipeline timestamps are nanoseconds since one [`Instant`] taken the first time any of these
//! functions runs (normally at set-up). One epoch for the whole process means a receive stamp taken
//! by a socket reader and a send stamp taken by the OSC emitter subtract directly, across threads,
//! without converting between clocks. Reading the clock is a vDSO call on Linux: no allocation, no
//! lock, no blocking system call, so it is allowed on the per-frame path.

use std::sync::OnceLock;
use std::time::Instant;

static EPOCH: OnceLock<Instant> = OnceLock::new();

/// The epoch of [`now_ns`]; fixed for the lifetime of the process.
pub fn epoch() -> Instant {
    *EPOCH.get_or_init(Instant::now)
}

/// Monotonic nanoseconds since [`epoch`].
pub fn now_ns() -> u64 {
    instant_ns(Instant::now())
}

/// Converts an `Instant` (e.g. one taken by a socket reader right after `recv` returned) to
/// nanoseconds since [`epoch`]. Instants before the epoch map to 0.
pub fn instant_ns(t: Instant) -> u64 {
    let d = t.saturating_duration_since(epoch());
    u64::try_from(d.as_nanos()).unwrap_or(u64::MAX)
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn monotonic_and_consistent_with_instants() {
        let a = now_ns();
        let i = Instant::now();
        let b = now_ns();
        let m = instant_ns(i);
        assert!(a <= m && m <= b, "{a} <= {m} <= {b}");
        assert_eq!(instant_ns(epoch()), 0);
    }
}
