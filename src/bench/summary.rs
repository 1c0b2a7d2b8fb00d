//! Latency histograms and their summaries.
//!
//! Every interval is recorded in an HDR histogram (hdrhistogram, 3 significant digits: any value
//! is reported within 0.1 %) with the same bounds as the pipeline's, 1 ns … 60 s, so histograms
//! from different threads and phases add without resizing.

use hdrhistogram::Histogram;
use serde::Serialize;

/// A new histogram with the bench's bounds (1 ns … 60 s, 3 significant digits).
pub fn new_histogram() -> Histogram<u64> {
    Histogram::new_with_bounds(1, 60_000_000_000, 3).expect("constant histogram bounds are valid")
}

/// Records `ns` (clamped to the histogram's range: 0 becomes 1 ns, anything past 60 s is 60 s).
pub fn record(h: &mut Histogram<u64>, ns: u64) {
    h.saturating_record(ns.max(1));
}

/// The figures reported for one interval, in microseconds.
#[derive(Debug, Clone, Copy, PartialEq, Serialize)]
pub struct Percentiles {
    /// Number of frames measured.
    pub count: u64,
    /// Mean, µs.
    pub mean_us: f64,
    /// Median, µs.
    pub p50_us: f64,
    /// 90th percentile, µs.
    pub p90_us: f64,
    /// 99th percentile, µs.
    pub p99_us: f64,
    /// 99.9th percentile, µs.
    pub p999_us: f64,
    /// Largest value, µs.
    pub max_us: f64,
}

impl Percentiles {
    /// Summarises `h` (all zeros when it is empty).
    pub fn of(h: &Histogram<u64>) -> Percentiles {
        if h.is_empty() {
            return Percentiles {
                count: 0,
                mean_us: 0.0,
                p50_us: 0.0,
                p90_us: 0.0,
                p99_us: 0.0,
                p999_us: 0.0,
                max_us: 0.0,
            };
        }
        let us = |ns: u64| ns as f64 / 1000.0;
        Percentiles {
            count: h.len(),
            mean_us: h.mean() / 1000.0,
            p50_us: us(h.value_at_quantile(0.5)),
            p90_us: us(h.value_at_quantile(0.9)),
            p99_us: us(h.value_at_quantile(0.99)),
            p999_us: us(h.value_at_quantile(0.999)),
            max_us: us(h.max()),
        }
    }

    /// The five reported quantiles in order (p50, p90, p99, p99.9, max).
    pub fn values(&self) -> [f64; 5] {
        [
            self.p50_us,
            self.p90_us,
            self.p99_us,
            self.p999_us,
            self.max_us,
        ]
    }

    /// Element-wise `self / floor` (NaN where the floor is 0): how many "null relays" each
    /// figure costs.
    pub fn ratio_to(&self, floor: &Percentiles) -> Ratios {
        let r = |a: f64, b: f64| if b > 0.0 { a / b } else { f64::NAN };
        Ratios {
            p50: r(self.p50_us, floor.p50_us),
            p90: r(self.p90_us, floor.p90_us),
            p99: r(self.p99_us, floor.p99_us),
            p999: r(self.p999_us, floor.p999_us),
            max: r(self.max_us, floor.max_us),
        }
    }
}

/// A figure divided by the same figure of the null relay in the same run.
#[derive(Debug, Clone, Copy, PartialEq, Serialize)]
pub struct Ratios {
    /// p50 / floor p50.
    pub p50: f64,
    /// p90 / floor p90.
    pub p90: f64,
    /// p99 / floor p99.
    pub p99: f64,
    /// p99.9 / floor p99.9.
    pub p999: f64,
    /// max / floor max.
    pub max: f64,
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn percentiles_are_ordered_and_in_microseconds() {
        let mut h = new_histogram();
        for i in 1..=10_000u64 {
            record(&mut h, i * 1000);
        }
        record(&mut h, 0);
        let p = Percentiles::of(&h);
        assert_eq!(p.count, 10_001);
        let v = p.values();
        assert!(v.windows(2).all(|w| w[0] <= w[1]), "{v:?}");
        assert!((p.p50_us - 5000.0).abs() < 10.0, "{}", p.p50_us);
        assert!((p.max_us - 10_000.0).abs() < 10.0);
        let r = p.ratio_to(&p);
        assert!((r.p99 - 1.0).abs() < 1e-12);
        assert!(p.ratio_to(&Percentiles::of(&new_histogram())).p50.is_nan());
        assert_eq!(Percentiles::of(&new_histogram()).count, 0);
    }
}
