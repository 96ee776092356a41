//! Order statistics of a stage and latency histograms, on
//! `neat_runtime::stats`' nearest-rank percentile definition.

use neat_runtime::stats::nearest_rank;
use serde::Serialize;
use std::collections::BTreeMap;

/// Order statistics of one stage (its unit is in the report key's name).
#[derive(Debug, Clone, Copy, Serialize, PartialEq)]
pub struct Stats {
    /// Smallest sample.
    pub min: f64,
    /// Median (nearest rank: the lower middle sample of an even count).
    pub p50: f64,
    /// 99th percentile.
    pub p99: f64,
    /// 99.9th percentile.
    pub p999: f64,
    /// Largest sample.
    pub max: f64,
}

impl Stats {
    /// Nearest-rank percentiles of `v` (sorted in place); zeros when empty.
    pub fn of(v: &mut [f64]) -> Stats {
        if v.is_empty() {
            return Stats {
                min: 0.0,
                p50: 0.0,
                p99: 0.0,
                p999: 0.0,
                max: 0.0,
            };
        }
        v.sort_by(f64::total_cmp);
        Stats {
            min: v[0],
            p50: quantile_sorted(v, 0.5),
            p99: quantile_sorted(v, 0.99),
            p999: quantile_sorted(v, 0.999),
            max: v[v.len() - 1],
        }
    }
}

/// The nearest-rank quantile `q` of ascending `sorted` (non-empty).
pub(crate) fn quantile_sorted<T: Copy>(sorted: &[T], q: f64) -> T {
    sorted[nearest_rank(sorted.len(), q) - 1]
}

/// 1 us buckets of `v` (us), non-empty only, ascending: `[bucket_us, count]`.
pub fn histogram_1us(v: &[f64]) -> Vec<[u64; 2]> {
    let mut h: BTreeMap<u64, u64> = BTreeMap::new();
    for &x in v {
        *h.entry(x.max(0.0) as u64).or_default() += 1;
    }
    h.into_iter().map(|(k, n)| [k, n]).collect()
}
