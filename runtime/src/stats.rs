//! Run statistics in fixed memory, and the one percentile definition used by
//! `neat-rt run`, `demo`, `report` and `bench`.
//!
//! Percentiles are nearest-rank: the p-th percentile of n samples is the
//! sample of rank `ceil(p * n)` (1-based, at least 1) in ascending order; for
//! an even count the median is the lower middle sample, never an average.

/// The 1-based nearest rank of quantile `q` (0..=1) among `n > 0` samples.
pub fn nearest_rank(n: usize, q: f64) -> usize {
    let r = (q.clamp(0.0, 1.0) * n as f64).ceil() as usize;
    r.clamp(1, n.max(1))
}

/// Min, p50, p99, p99.9, max of a sample set; zeros if empty.
pub fn percentiles(samples: &[u64]) -> [u64; 5] {
    if samples.is_empty() {
        return [0; 5];
    }
    let mut v = samples.to_vec();
    v.sort_unstable();
    let q = |p: f64| v[nearest_rank(v.len(), p) - 1];
    [v[0], q(0.5), q(0.99), q(0.999), v[v.len() - 1]]
}

/// Largest value a [`LatencyHistogram`] resolves (1 h in ns); larger
/// values are counted at this value.
pub const HISTOGRAM_MAX_NS: u64 = 3_600_000_000_000;

/// A fixed-size latency histogram (HdrHistogram, 3 significant digits:
/// values below 2048 ns exact, larger ones within 0.1%): its memory is
/// allocated once, however long the run.
#[derive(Debug, Clone)]
pub struct LatencyHistogram {
    h: hdrhistogram::Histogram<u64>,
    min: u64,
    max: u64,
}

impl Default for LatencyHistogram {
    fn default() -> Self {
        Self::new()
    }
}

impl LatencyHistogram {
    /// An empty histogram (allocates its fixed table).
    pub fn new() -> Self {
        // Constant, valid bounds: 1 <= low, 2 * low <= high, 3 significant digits.
        let h = hdrhistogram::Histogram::new_with_bounds(1, HISTOGRAM_MAX_NS, 3)
            .expect("constant histogram bounds are valid");
        Self {
            h,
            min: u64::MAX,
            max: 0,
        }
    }

    /// Counts one value, ns (saturating at [`HISTOGRAM_MAX_NS`]); never
    /// allocates.
    pub fn record(&mut self, ns: u64) {
        let v = ns.min(HISTOGRAM_MAX_NS);
        self.h.saturating_record(v);
        self.min = self.min.min(v);
        self.max = self.max.max(v);
    }

    /// Values counted.
    pub fn count(&self) -> u64 {
        self.h.len()
    }

    /// The nearest-rank quantile `q` (0..=1): the highest value of the
    /// bucket holding that rank, within the exact min and max; 0 if empty.
    pub fn quantile(&self, q: f64) -> u64 {
        let n = self.count();
        if n == 0 {
            return 0;
        }
        let rank = nearest_rank(n as usize, q) as u64;
        let mut seen = 0u64;
        for v in self.h.iter_recorded() {
            seen += v.count_at_value();
            if seen >= rank {
                let at = self.h.highest_equivalent(v.value_iterated_to());
                return at.clamp(self.min, self.max);
            }
        }
        self.max
    }

    /// Min, p50, p99, p99.9, max (ns); zeros if empty.
    pub fn percentiles(&self) -> [u64; 5] {
        if self.count() == 0 {
            return [0; 5];
        }
        [
            self.min,
            self.quantile(0.5),
            self.quantile(0.99),
            self.quantile(0.999),
            self.max,
        ]
    }

    /// Bytes the histogram holds (fixed for its lifetime).
    pub fn footprint_bytes(&self) -> usize {
        self.h.distinct_values() * std::mem::size_of::<u64>()
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn nearest_rank_definition_for_even_and_odd_counts() {
        // Even count: the median is the lower middle sample.
        assert_eq!(percentiles(&[4, 1, 3, 2]), [1, 2, 4, 4, 4]);
        assert_eq!(nearest_rank(4, 0.5), 2);
        assert_eq!(nearest_rank(1000, 0.999), 999);
        assert_eq!(nearest_rank(3, 0.0), 1);
        let v: Vec<u64> = (1..=100).rev().collect();
        assert_eq!(percentiles(&v), [1, 50, 99, 100, 100]);
        assert_eq!(percentiles(&[]), [0; 5]);
    }

    #[test]
    fn histogram_matches_the_sample_definition() {
        let mut h = LatencyHistogram::new();
        for v in [4, 1, 3, 2] {
            h.record(v);
        }
        assert_eq!(h.percentiles(), [1, 2, 4, 4, 4]);
        // Large values: within the histogram's 0.1%.
        let mut h = LatencyHistogram::new();
        let v: Vec<u64> = (1..=10_000u64).map(|i| i * 7_919).collect();
        for &x in &v {
            h.record(x);
        }
        let exact = percentiles(&v);
        let got = h.percentiles();
        for (a, b) in exact.iter().zip(got) {
            assert!(
                (*a as f64 - b as f64).abs() <= *a as f64 * 1e-3,
                "{exact:?} {got:?}"
            );
        }
        assert_eq!((got[0], got[4]), (exact[0], exact[4]));
        // Fixed memory: more samples do not grow it.
        let before = h.footprint_bytes();
        for i in 0..100_000u64 {
            h.record(i * 1_000_003 % HISTOGRAM_MAX_NS);
        }
        h.record(u64::MAX);
        assert_eq!(h.footprint_bytes(), before);
        assert_eq!(h.percentiles()[4], HISTOGRAM_MAX_NS);
    }
}
