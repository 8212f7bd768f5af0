//! Sample statistics: the one quantile rule, and the summaries the outputs print.
//!
//! Every quantile the crate reports follows one rule, the nearest rank: the q-quantile of n
//! samples is the ⌈q·n⌉-th smallest (at least the first), with no interpolation, so a reported
//! p99 is a value that really occurred (a tick that really took that long, a pair that really
//! came that close). Two ways of applying it exist because the samples are kept in two ways:
//!
//! - `nearest_rank` over the samples themselves, sorted (`Sorted`): the simulator, the
//!   campaign, the comparison, the benchmark and the daemon's windows keep every value.
//! - `histogram_quantile` over an HDR histogram: the load generator records every latency of
//!   a long run, too many to keep. The rank is the same; the value is the highest its bucket
//!   stands for, so a latency is never under-stated (by at most the histogram's precision).
//!
//! A crate-root layer: every other layer may import it, and it imports none of them.

use hdrhistogram::Histogram;
use serde::Serialize;

/// The nearest-rank quantile `q` ∈ [0, 1] of an ascending, non-empty sample.
pub(crate) fn nearest_rank(sorted: &[f64], q: f64) -> f64 {
    let n = sorted.len();
    sorted[((q * n as f64).ceil() as usize).clamp(1, n) - 1]
}

/// The nearest-rank quantile `q` ∈ [0, 1] of the values recorded in `h` (HDR histogram's
/// `value_at_quantile`: the highest value of the bucket that holds rank ⌈q·n⌉); 0 when nothing
/// was recorded.
pub fn histogram_quantile(h: &Histogram<u64>, q: f64) -> u64 {
    if h.is_empty() {
        0
    } else {
        h.value_at_quantile(q)
    }
}

/// A sample in ascending order (`f64::total_cmp`).
pub struct Sorted(Vec<f64>);

impl Sorted {
    /// The samples, sorted by `f64::total_cmp`.
    pub fn new(mut v: Vec<f64>) -> Sorted {
        v.sort_by(f64::total_cmp);
        Sorted(v)
    }

    /// How many samples.
    pub fn len(&self) -> usize {
        self.0.len()
    }

    /// No samples.
    pub fn is_empty(&self) -> bool {
        self.0.is_empty()
    }

    /// The nearest-rank quantile; `None` for an empty sample.
    pub fn quantile(&self, q: f64) -> Option<f64> {
        (!self.0.is_empty()).then(|| nearest_rank(&self.0, q))
    }

    /// The mean (summed in ascending order); `None` for an empty sample.
    pub fn mean(&self) -> Option<f64> {
        (!self.0.is_empty()).then(|| self.0.iter().sum::<f64>() / self.0.len() as f64)
    }

    /// The smallest sample.
    pub fn min(&self) -> Option<f64> {
        self.0.first().copied()
    }

    /// The largest sample.
    pub fn max(&self) -> Option<f64> {
        self.0.last().copied()
    }
}

/// The mean of a sample and the standard error of that mean (sample standard deviation over
/// √n); (0, None) for no sample, no error for one.
pub fn mean_and_standard_error(v: &[f64]) -> (f64, Option<f64>) {
    if v.is_empty() {
        return (0.0, None);
    }
    let n = v.len() as f64;
    let mean = v.iter().sum::<f64>() / n;
    if v.len() < 2 {
        return (mean, None);
    }
    let var = v.iter().map(|x| (x - mean).powi(2)).sum::<f64>() / (n - 1.0);
    (mean, Some((var / n).sqrt()))
}

/// Times in milliseconds (solve time per tick): the mean, the median and the tail a deadline
/// is judged by. All zero for no samples.
#[derive(Debug, Clone, Copy, PartialEq, Serialize)]
pub struct TimeSummary {
    pub mean: f64,
    pub p50: f64,
    pub p99: f64,
    pub max: f64,
}

impl TimeSummary {
    /// The summary of `samples` (zeros when there are none).
    pub fn of(samples: &[f64]) -> TimeSummary {
        let s = Sorted::new(samples.to_vec());
        TimeSummary {
            mean: s.mean().unwrap_or(0.0),
            p50: s.quantile(0.5).unwrap_or(0.0),
            p99: s.quantile(0.99).unwrap_or(0.0),
            max: s.max().unwrap_or(0.0),
        }
    }
}

/// A sample's size, mean and upper quantiles (delays: the long ones matter). All zero for an
/// empty sample: `count` says so.
#[derive(Debug, Clone, Copy, PartialEq, Serialize)]
pub struct Spread {
    pub count: usize,
    pub mean: f64,
    pub p50: f64,
    pub p95: f64,
    pub max: f64,
}

impl Spread {
    /// The spread of `v` (zeros when it is empty).
    pub fn of(v: Vec<f64>) -> Spread {
        let s = Sorted::new(v);
        Spread {
            count: s.len(),
            mean: s.mean().unwrap_or(0.0),
            p50: s.quantile(0.5).unwrap_or(0.0),
            p95: s.quantile(0.95).unwrap_or(0.0),
            max: s.max().unwrap_or(0.0),
        }
    }
}

/// Quantiles of a sample from its low end (TTCs and PETs: the small ones are the risky ones);
/// `None` for an empty sample.
#[derive(Debug, Clone, Copy, PartialEq, Serialize)]
pub struct LowQuantiles {
    pub min: f64,
    pub p01: f64,
    pub p05: f64,
    pub p50: f64,
    pub count: usize,
}

impl LowQuantiles {
    /// The low quantiles of `v`, if it has a sample.
    pub fn of(v: Vec<f64>) -> Option<LowQuantiles> {
        let s = Sorted::new(v);
        Some(LowQuantiles {
            min: s.min()?,
            p01: s.quantile(0.01)?,
            p05: s.quantile(0.05)?,
            p50: s.quantile(0.5)?,
            count: s.len(),
        })
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn nearest_rank_takes_a_sample_never_interpolates() {
        let v: Vec<f64> = (1..=100).map(f64::from).collect();
        let s = Spread::of(v.iter().rev().copied().collect());
        assert_eq!((s.count, s.p50, s.p95, s.max), (100, 50.0, 95.0, 100.0));
        assert!((s.mean - 50.5).abs() < 1e-12);
        assert_eq!(nearest_rank(&[7.0], 0.95), 7.0);
        assert_eq!(nearest_rank(&[1.0, 2.0], 0.0), 1.0);
        let t = TimeSummary::of(&v);
        assert_eq!((t.mean, t.p50, t.p99, t.max), (50.5, 50.0, 99.0, 100.0));
        let q = LowQuantiles::of(v).unwrap();
        assert_eq!(
            (q.min, q.p01, q.p05, q.p50, q.count),
            (1.0, 1.0, 5.0, 50.0, 100)
        );
    }

    #[test]
    fn empty_samples() {
        assert_eq!(Spread::of(Vec::new()).count, 0);
        assert_eq!(TimeSummary::of(&[]).max, 0.0);
        assert!(LowQuantiles::of(Vec::new()).is_none());
        assert_eq!(mean_and_standard_error(&[]), (0.0, None));
        assert_eq!(mean_and_standard_error(&[2.0]), (2.0, None));
    }

    #[test]
    fn histogram_uses_the_same_rank() {
        let mut h = Histogram::<u64>::new(3).unwrap();
        for v in 1..=100u64 {
            h.record(v).unwrap();
        }
        assert_eq!(histogram_quantile(&h, 0.95), 95);
        assert_eq!(
            histogram_quantile(&Histogram::<u64>::new(3).unwrap(), 0.5),
            0
        );
    }
}
