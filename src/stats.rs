//! Latency statistics: percentiles over a run, as the benchmarks report them.

use serde::Serialize;

/// Latency summary in milliseconds.
#[derive(Clone, Copy, Debug, PartialEq, Serialize)]
pub struct LatencySummary {
    /// Median.
    pub p50: f64,
    /// 90th percentile.
    pub p90: f64,
    /// 99th percentile.
    pub p99: f64,
    /// Arithmetic mean.
    pub mean: f64,
}

/// The `q`-quantile (0..=1) of sorted values, by linear interpolation between ranks.
pub fn quantile(sorted: &[f64], q: f64) -> f64 {
    if sorted.is_empty() {
        return f64::NAN;
    }
    let pos = q.clamp(0.0, 1.0) * (sorted.len() - 1) as f64;
    let lo = pos.floor() as usize;
    let hi = pos.ceil() as usize;
    sorted[lo] + (sorted[hi] - sorted[lo]) * (pos - lo as f64)
}

/// Summarises latencies given in milliseconds.
pub fn summarize(latencies_ms: &[f64]) -> LatencySummary {
    let mut sorted = latencies_ms.to_vec();
    sorted.sort_by(f64::total_cmp);
    LatencySummary {
        p50: quantile(&sorted, 0.50),
        p90: quantile(&sorted, 0.90),
        p99: quantile(&sorted, 0.99),
        mean: sorted.iter().sum::<f64>() / sorted.len().max(1) as f64,
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn percentiles_by_hand() {
        let v: Vec<f64> = (1..=11).map(f64::from).collect();
        let s = summarize(&v);
        assert_eq!(s.p50, 6.0);
        assert_eq!(s.p90, 10.0);
        assert!((s.p99 - 10.9).abs() < 1e-12);
        assert_eq!(s.mean, 6.0);
    }
}
