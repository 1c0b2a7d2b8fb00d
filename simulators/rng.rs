//! A small, seeded, counter-based random source (SplitMix64).
//!
//! The simulator needs randomness that is a *function of (seed, what, frame, marker)* rather than
//! of the history of calls: the ground truth of frame `n` must be reproducible without replaying
//! frames `0..n` (tests sample frame 10 000 directly; the server skips frames when it falls
//! behind). So every draw hashes its coordinates with the SplitMix64 finaliser (Steele, Lea &
//! Flood, "Fast splittable pseudorandom number generators", OOPSLA 2014), which passes BigCrush
//! as a generator and is a good 64-bit mixer. It is not cryptographic, and need not be.
//!
//! Writing these twenty lines avoids a dependency (`rand`/`rand_chacha`) and pins the streams:
//! a crate upgrade can never change the simulator's recorded performances.

/// The SplitMix64 golden-ratio increment.
const GAMMA: u64 = 0x9E37_79B9_7F4A_7C15;

/// SplitMix64's output function: a bijective 64-bit mix.
#[inline]
pub fn mix64(mut z: u64) -> u64 {
    z = (z ^ (z >> 30)).wrapping_mul(0xBF58_476D_1CE4_E5B9);
    z = (z ^ (z >> 27)).wrapping_mul(0x94D0_49BB_1331_11EB);
    z ^ (z >> 31)
}

/// A hash of `seed` and up to three coordinates, each folded in with its own SplitMix64 step,
/// so `(a, b, c)` and `(b, a, c)` give unrelated values.
#[inline]
pub fn hash(seed: u64, a: u64, b: u64, c: u64) -> u64 {
    let h = mix64(seed.wrapping_add(GAMMA));
    let h = mix64(h ^ a.wrapping_mul(GAMMA).wrapping_add(1));
    let h = mix64(h ^ b.wrapping_mul(GAMMA).wrapping_add(2));
    mix64(h ^ c.wrapping_mul(GAMMA).wrapping_add(3))
}

/// A uniform `f64` in `[0, 1)` from the top 53 bits of `x`.
#[inline]
pub fn unit_f64(x: u64) -> f64 {
    (x >> 11) as f64 * (1.0 / (1u64 << 53) as f64)
}

/// A standard normal deviate from two hashes (Box–Muller). `u1` is moved into `(0, 1]` so the
/// logarithm is finite.
#[inline]
pub fn gaussian(x1: u64, x2: u64) -> f64 {
    let u1 = 1.0 - unit_f64(x1);
    let u2 = unit_f64(x2);
    (-2.0 * u1.ln()).sqrt() * (core::f64::consts::TAU * u2).cos()
}

/// The sequential SplitMix64 generator, for set-up draws (curve phases).
#[derive(Debug, Clone)]
pub struct SplitMix64 {
    state: u64,
}

impl SplitMix64 {
    /// A generator seeded with `seed`.
    pub fn new(seed: u64) -> Self {
        SplitMix64 { state: seed }
    }

    /// The next 64 random bits.
    pub fn next_u64(&mut self) -> u64 {
        self.state = self.state.wrapping_add(GAMMA);
        mix64(self.state)
    }

    /// A uniform `f64` in `[0, 1)`.
    pub fn next_f64(&mut self) -> f64 {
        unit_f64(self.next_u64())
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn splitmix_reference_values() {
        // First outputs of SplitMix64 seeded with 0, as printed by the reference C code
        // (Vigna, prng.di.unimi.it/splitmix64.c).
        let mut g = SplitMix64::new(0);
        assert_eq!(g.next_u64(), 0xE220_A839_7B1D_CDAF);
        assert_eq!(g.next_u64(), 0x6E78_9E6A_A1B9_65F4);
        assert_eq!(g.next_u64(), 0x06C4_5D18_8009_454F);
    }

    #[test]
    fn hash_depends_on_every_coordinate_and_its_position() {
        let base = hash(1, 2, 3, 4);
        assert_ne!(base, hash(0, 2, 3, 4));
        assert_ne!(base, hash(1, 0, 3, 4));
        assert_ne!(base, hash(1, 2, 0, 4));
        assert_ne!(base, hash(1, 2, 3, 0));
        assert_ne!(hash(1, 2, 3, 4), hash(1, 3, 2, 4));
        assert_eq!(base, hash(1, 2, 3, 4));
    }

    #[test]
    fn gaussian_moments_are_standard() {
        let n = 20_000u64;
        let (mut s, mut s2) = (0.0, 0.0);
        for i in 0..n {
            let g = gaussian(hash(7, i, 0, 0), hash(7, i, 1, 0));
            assert!(g.is_finite());
            s += g;
            s2 += g * g;
        }
        let mean = s / n as f64;
        let var = s2 / n as f64 - mean * mean;
        assert!(mean.abs() < 0.03, "mean {mean}");
        assert!((var - 1.0).abs() < 0.05, "variance {var}");
    }

    #[test]
    fn unit_is_in_range() {
        assert_eq!(unit_f64(0), 0.0);
        assert!(unit_f64(u64::MAX) < 1.0);
    }
}
