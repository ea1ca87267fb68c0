//! The metrics every report uses (docs/metrics.md), as pure functions.
//!
//! - **Percentiles**: linear interpolation between closest ranks, as numpy's default: on `n` sorted
//!   values the q-quantile sits at rank `q·(n−1)`, interpolated between its two neighbours.
//!   Non-finite values (NaN, ±∞) are ignored; no finite value gives `None`.
//! - **Stationary deviation**: for each stationary window of at least [`MIN_STATIONARY_SAMPLES`]
//!   samples, the distance of each sample from that window's own mean; max and RMS over all samples
//!   of all kept windows (mm).
//! - **Lateral deviation**: signed distance of each moving sample to the centreline; max |d|, RMS,
//!   p95 of |d| (mm).
//! - **Consistency**: over repeated runs of one route, along-track position in
//!   [`CONSISTENCY_BIN_MM`] bins (bin `k` holds `20k ≤ s < 20(k+1)`); per bin each run's mean lateral
//!   deviation; the largest spread (max − min across runs) over bins visited by at least two runs.
//! - **Rate**: valid samples per second over a span, and the longest gap (ms), counting the silent
//!   stretches from span start to the first sample and from the last sample to span end.
//! - **Latency**: sensor capture to the fused state that includes it (ms; median, p95, max).
//! - **Against ground truth**: along-track |error|, 2-D error, correct-track rate after switches,
//!   signed stopping error at the end of authority.
//!
//! Timestamps are `i64` nanoseconds; differences are taken in `i128`, so no input overflows.

use std::collections::BTreeMap;
use std::ops::Range;

use serde::{Deserialize, Serialize};

/// Fewest samples a stationary window needs to count.
pub const MIN_STATIONARY_SAMPLES: usize = 100;
/// Width of an along-track bin for consistency.
pub const CONSISTENCY_BIN_MM: f64 = 20.0;
/// Runs that must visit a bin for its spread to count.
pub const MIN_RUNS_PER_BIN: usize = 2;

const MEDIAN_Q: f64 = 0.5;
const P95_Q: f64 = 0.95;
const NS_PER_S: f64 = 1e9;
const NS_PER_MS: f64 = 1e6;

/// Median, 95th percentile and maximum of a series, in the series' unit.
#[derive(Debug, Clone, Copy, PartialEq, Serialize, Deserialize)]
pub struct Percentiles {
    pub p50: f64,
    pub p95: f64,
    pub max: f64,
}

/// The `q`-quantile (`0 ≤ q ≤ 1`) of ascending finite values, interpolated linearly between closest
/// ranks. `None` when empty or `q` is outside `0..=1`.
pub fn percentile(values_sorted: &[f64], q: f64) -> Option<f64> {
    if !(0.0..=1.0).contains(&q) {
        return None;
    }
    let last_index = values_sorted.len().checked_sub(1)?;
    let rank = q * last_index as f64;
    let below_index = rank.floor() as usize;
    let below = *values_sorted.get(below_index)?;
    let above = *values_sorted.get(rank.ceil() as usize)?;
    Some(below + (above - below) * (rank - below_index as f64))
}

/// Median, p95 and max of the finite values; `None` when there is none.
pub fn percentiles(values: &[f64]) -> Option<Percentiles> {
    let mut finite: Vec<f64> = values.iter().copied().filter(|v| v.is_finite()).collect();
    finite.sort_by(f64::total_cmp);
    Some(Percentiles {
        p50: percentile(&finite, MEDIAN_Q)?,
        p95: percentile(&finite, P95_Q)?,
        max: *finite.last()?,
    })
}

/// Scatter of a standing locomotive's fixes around their mean.
#[derive(Debug, Clone, Copy, PartialEq, Serialize, Deserialize)]
pub struct StationaryDeviation {
    pub max_mm: f64,
    pub rms_mm: f64,
    /// Windows with at least [`MIN_STATIONARY_SAMPLES`] finite samples.
    pub windows: usize,
    /// Finite samples over all kept windows.
    pub samples: usize,
}

/// Stationary deviation over windows of (x, y) mm samples. Samples with a non-finite coordinate are
/// dropped before a window is counted; `None` when no window is kept.
pub fn stationary_deviation(windows: &[&[[f64; 2]]]) -> Option<StationaryDeviation> {
    let mut distances_mm = Vec::new();
    let mut kept_windows = 0;
    for window in windows {
        let finite: Vec<[f64; 2]> = window
            .iter()
            .copied()
            .filter(|[x, y]| x.is_finite() && y.is_finite())
            .collect();
        if finite.len() < MIN_STATIONARY_SAMPLES {
            continue;
        }
        let count = finite.len() as f64;
        let mean_x = finite.iter().map(|[x, _]| x).sum::<f64>() / count;
        let mean_y = finite.iter().map(|[_, y]| y).sum::<f64>() / count;
        distances_mm.extend(finite.iter().map(|[x, y]| (x - mean_x).hypot(y - mean_y)));
        kept_windows += 1;
    }
    if kept_windows == 0 {
        return None;
    }
    Some(StationaryDeviation {
        max_mm: distances_mm.iter().copied().fold(0.0, f64::max),
        rms_mm: rms(&distances_mm),
        windows: kept_windows,
        samples: distances_mm.len(),
    })
}

/// Maximal runs of `false` (standing still) at least [`MIN_STATIONARY_SAMPLES`] long, in order.
pub fn stationary_windows(moving: &[bool]) -> Vec<Range<usize>> {
    let mut windows = Vec::new();
    let mut run_start = None;
    for (index, &is_moving) in moving.iter().chain(std::iter::once(&true)).enumerate() {
        match (is_moving, run_start) {
            (false, None) => run_start = Some(index),
            (true, Some(start)) => {
                if index - start >= MIN_STATIONARY_SAMPLES {
                    windows.push(start..index);
                }
                run_start = None;
            }
            _ => {}
        }
    }
    windows
}

/// Signed distance of moving samples to the reference centreline, summarised.
#[derive(Debug, Clone, Copy, PartialEq, Serialize, Deserialize)]
pub struct LateralDeviation {
    pub max_abs_mm: f64,
    pub rms_mm: f64,
    pub p95_abs_mm: f64,
    /// Finite samples behind the figures.
    pub samples: usize,
}

/// Max |d|, RMS and p95 of |d| over the finite signed deviations; `None` when there is none.
pub fn lateral_deviation(lateral_mm: &[f64]) -> Option<LateralDeviation> {
    let finite: Vec<f64> = lateral_mm
        .iter()
        .copied()
        .filter(|d| d.is_finite())
        .collect();
    let abs_mm: Vec<f64> = finite.iter().map(|d| d.abs()).collect();
    let abs_percentiles = percentiles(&abs_mm)?;
    Some(LateralDeviation {
        max_abs_mm: abs_percentiles.max,
        rms_mm: rms(&finite),
        p95_abs_mm: abs_percentiles.p95,
        samples: finite.len(),
    })
}

/// One sample of a run: along-track position and signed lateral deviation.
#[derive(Debug, Clone, Copy, PartialEq, Serialize, Deserialize)]
pub struct RunSample {
    pub s_mm: f64,
    pub lateral_mm: f64,
}

/// Largest spread of per-run mean lateral deviation over shared along-track bins. `None` with fewer
/// than two runs or no bin visited by two runs ("n/a"). Non-finite samples are dropped.
pub fn consistency_mm(runs: &[&[RunSample]]) -> Option<f64> {
    struct BinSpread {
        min_mm: f64,
        max_mm: f64,
        runs: usize,
    }
    let mut spreads: BTreeMap<i64, BinSpread> = BTreeMap::new();
    for run in runs {
        for (bin, mean_mm) in bin_means_mm(run) {
            let spread = spreads.entry(bin).or_insert(BinSpread {
                min_mm: mean_mm,
                max_mm: mean_mm,
                runs: 0,
            });
            spread.min_mm = spread.min_mm.min(mean_mm);
            spread.max_mm = spread.max_mm.max(mean_mm);
            spread.runs += 1;
        }
    }
    spreads
        .values()
        .filter(|spread| spread.runs >= MIN_RUNS_PER_BIN)
        .map(|spread| spread.max_mm - spread.min_mm)
        .reduce(f64::max)
}

/// Mean lateral deviation of one run per along-track bin index.
fn bin_means_mm(run: &[RunSample]) -> BTreeMap<i64, f64> {
    let mut sums: BTreeMap<i64, (f64, usize)> = BTreeMap::new();
    for sample in run
        .iter()
        .filter(|s| s.s_mm.is_finite() && s.lateral_mm.is_finite())
    {
        let bin = (sample.s_mm / CONSISTENCY_BIN_MM).floor() as i64;
        let (sum_mm, count) = sums.entry(bin).or_insert((0.0, 0));
        *sum_mm += sample.lateral_mm;
        *count += 1;
    }
    sums.into_iter()
        .map(|(bin, (sum_mm, count))| (bin, sum_mm / count as f64))
        .collect()
}

/// Sample rate over a span and the longest silence in it.
#[derive(Debug, Clone, Copy, PartialEq, Serialize, Deserialize)]
pub struct Rate {
    /// Samples inside the span.
    pub samples: usize,
    pub rate_hz: f64,
    pub longest_gap_ms: f64,
}

/// Rate of the samples with `span_start_t_ns ≤ t_ns ≤ span_end_t_ns` (others are ignored), in any
/// order. The longest gap includes span start → first sample and last sample → span end; with no
/// sample it is the whole span. `None` if the span is not positive.
pub fn rate(t_ns: &[i64], span_start_t_ns: i64, span_end_t_ns: i64) -> Option<Rate> {
    let span_ns = ns_between(span_start_t_ns, span_end_t_ns);
    if span_ns <= 0.0 {
        return None;
    }
    let span = span_start_t_ns..=span_end_t_ns;
    let mut in_span_t_ns: Vec<i64> = t_ns.iter().copied().filter(|t| span.contains(t)).collect();
    in_span_t_ns.sort_unstable();
    let mut longest_gap_ns: f64 = 0.0;
    let mut previous_t_ns = span_start_t_ns;
    for &t in in_span_t_ns.iter().chain(std::iter::once(&span_end_t_ns)) {
        longest_gap_ns = longest_gap_ns.max(ns_between(previous_t_ns, t));
        previous_t_ns = t;
    }
    Some(Rate {
        samples: in_span_t_ns.len(),
        rate_hz: in_span_t_ns.len() as f64 / (span_ns / NS_PER_S),
        longest_gap_ms: longest_gap_ns / NS_PER_MS,
    })
}

/// Latency percentiles in ms, and how many pairs were dropped for a negative latency.
#[derive(Debug, Clone, Copy, PartialEq, Serialize, Deserialize)]
pub struct LatencyMs {
    /// `None` when no pair has a non-negative latency.
    pub percentiles: Option<Percentiles>,
    /// Pairs whose output preceded their capture: a caller bug, counted so it is seen.
    pub dropped_negative: usize,
}

/// Latency from `(t_capture_ns, t_output_ns)` pairs; zero latency is kept, negative is dropped.
pub fn latency_ms(pairs: &[(i64, i64)]) -> LatencyMs {
    let latencies_ns: Vec<f64> = pairs
        .iter()
        .map(|&(t_capture_ns, t_output_ns)| ns_between(t_capture_ns, t_output_ns))
        .collect();
    let latencies_ms: Vec<f64> = latencies_ns
        .iter()
        .filter(|&&ns| ns >= 0.0)
        .map(|ns| ns / NS_PER_MS)
        .collect();
    LatencyMs {
        percentiles: percentiles(&latencies_ms),
        dropped_negative: latencies_ns.len() - latencies_ms.len(),
    }
}

/// Percentiles of |along-track error| against truth.
pub fn along_track_error_mm(errors_mm: &[f64]) -> Option<Percentiles> {
    let abs_mm: Vec<f64> = errors_mm.iter().map(|e| e.abs()).collect();
    percentiles(&abs_mm)
}

/// Percentiles of the Euclidean distance between estimates and truth paired by index. `None` if the
/// lengths differ or no pair is finite.
pub fn error_2d_mm(estimates_mm: &[[f64; 2]], truth_mm: &[[f64; 2]]) -> Option<Percentiles> {
    if estimates_mm.len() != truth_mm.len() {
        return None;
    }
    let distances_mm: Vec<f64> = estimates_mm
        .iter()
        .zip(truth_mm)
        .map(|([ex, ey], [tx, ty])| (ex - tx).hypot(ey - ty))
        .collect();
    percentiles(&distances_mm)
}

/// Share of `true` (e.g. on the correct track after a switch), in `0..=1`; `None` when empty.
pub fn correct_rate(correct: &[bool]) -> Option<f64> {
    if correct.is_empty() {
        return None;
    }
    let correct_count = correct.iter().filter(|&&is_correct| is_correct).count();
    Some(correct_count as f64 / correct.len() as f64)
}

/// Signed stopping error: positive when the stop lies beyond the target in the direction of travel
/// (`forward` = travelling towards increasing s), i.e. an overrun of the end of authority.
pub fn stopping_error_mm(stop_s_mm: f64, target_s_mm: f64, forward: bool) -> f64 {
    if forward {
        stop_s_mm - target_s_mm
    } else {
        target_s_mm - stop_s_mm
    }
}

fn rms(values: &[f64]) -> f64 {
    (values.iter().map(|v| v * v).sum::<f64>() / values.len() as f64).sqrt()
}

fn ns_between(from_t_ns: i64, to_t_ns: i64) -> f64 {
    (i128::from(to_t_ns) - i128::from(from_t_ns)) as f64
}

#[cfg(test)]
#[allow(clippy::unwrap_used, reason = "a None in a test is a test failure")]
mod tests {
    use super::*;
    use proptest::prelude::*;

    const TOLERANCE: f64 = 1e-9;
    const NS_PER_MS_I64: i64 = 1_000_000;
    const NS_PER_S_I64: i64 = 1_000_000_000;

    fn assert_close(actual: f64, expected: f64) {
        assert!(
            (actual - expected).abs() < TOLERANCE,
            "{actual} != {expected}"
        );
    }

    /// 100 samples around (10, 20): two at distance 1 mm and two at 3 mm, repeated.
    fn window_around_10_20() -> Vec<[f64; 2]> {
        let pattern = [[11.0, 20.0], [9.0, 20.0], [10.0, 23.0], [10.0, 17.0]];
        pattern
            .iter()
            .copied()
            .cycle()
            .take(MIN_STATIONARY_SAMPLES)
            .collect()
    }

    #[test]
    fn percentile_interpolates_between_closest_ranks() {
        let sorted = [1.0, 2.0, 3.0, 4.0];
        assert_eq!(percentile(&sorted, 0.0), Some(1.0));
        assert_eq!(percentile(&sorted, 0.5), Some(2.5));
        assert_eq!(percentile(&sorted, 1.0), Some(4.0));
        assert_eq!(percentile(&[7.0], 0.95), Some(7.0));
        assert_eq!(percentile(&[], 0.5), None);
        assert_eq!(percentile(&sorted, 1.5), None);
        assert_eq!(percentile(&sorted, f64::NAN), None);
    }

    #[test]
    fn percentiles_match_numpy_and_ignore_nan() {
        let mut values: Vec<f64> = (1..=100).rev().map(f64::from).collect();
        values.push(f64::NAN);
        let p = percentiles(&values).unwrap();
        assert_close(p.p50, 50.5);
        assert_close(p.p95, 95.05);
        assert_close(p.max, 100.0);
        assert_eq!(percentiles(&[]), None);
        assert_eq!(percentiles(&[f64::NAN, f64::INFINITY]), None);
    }

    #[test]
    fn stationary_deviation_of_known_window_skips_short_and_nan_windows() {
        let window = window_around_10_20();
        let short = &window[..MIN_STATIONARY_SAMPLES - 1];
        let mut with_nan = window_around_10_20();
        with_nan[0] = [f64::NAN, 0.0];
        let d = stationary_deviation(&[&window, short, &with_nan]).unwrap();
        assert_close(d.max_mm, 3.0);
        assert_close(d.rms_mm, 5.0_f64.sqrt());
        assert_eq!((d.windows, d.samples), (1, MIN_STATIONARY_SAMPLES));
        assert_eq!(stationary_deviation(&[short, &with_nan]), None);
        assert_eq!(stationary_deviation(&[]), None);
    }

    #[test]
    fn stationary_windows_are_long_runs_of_standing_still() {
        let mut moving = vec![true; 5];
        moving.extend([false; MIN_STATIONARY_SAMPLES]);
        moving.push(true);
        moving.extend([false; MIN_STATIONARY_SAMPLES - 1]);
        moving.push(true);
        moving.extend([false; MIN_STATIONARY_SAMPLES + 1]);
        let end = moving.len();
        assert_eq!(
            stationary_windows(&moving),
            vec![5..105, end - (MIN_STATIONARY_SAMPLES + 1)..end]
        );
        assert!(stationary_windows(&[]).is_empty());
    }

    #[test]
    fn lateral_deviation_of_known_series() {
        let d = lateral_deviation(&[3.0, -4.0, 0.0, 0.0, f64::NAN]).unwrap();
        assert_close(d.max_abs_mm, 4.0);
        assert_close(d.rms_mm, 2.5);
        assert_close(d.p95_abs_mm, 3.85);
        assert_eq!(d.samples, 4);
        assert_eq!(lateral_deviation(&[]), None);
        assert_eq!(lateral_deviation(&[f64::NAN]), None);
    }

    fn run(samples: &[(f64, f64)]) -> Vec<RunSample> {
        samples
            .iter()
            .map(|&(s_mm, lateral_mm)| RunSample { s_mm, lateral_mm })
            .collect()
    }

    #[test]
    fn consistency_of_two_offset_runs() {
        let a = run(&[(5.0, 0.0), (15.0, 0.0), (25.0, 1.0)]);
        let b = run(&[(5.0, 2.5), (15.0, 2.5), (25.0, 3.5), (45.0, 90.0)]);
        assert_close(consistency_mm(&[&a, &b]).unwrap(), 2.5);
    }

    #[test]
    fn consistency_uses_per_run_bin_means() {
        let a = run(&[(1.0, 1.0), (19.0, 3.0)]);
        let b = run(&[(10.0, -1.0)]);
        let c = run(&[(-5.0, 100.0), (10.0, 4.0)]);
        assert_close(consistency_mm(&[&a, &b, &c]).unwrap(), 5.0);
    }

    #[test]
    fn consistency_needs_two_runs_sharing_a_bin() {
        let a = run(&[(5.0, 0.0)]);
        let b = run(&[(25.0, 1.0), (f64::NAN, 0.0)]);
        assert_eq!(consistency_mm(&[&a]), None);
        assert_eq!(consistency_mm(&[&a, &b]), None);
        assert_eq!(consistency_mm(&[]), None);
    }

    #[test]
    fn rate_of_10_hz_with_one_500_ms_hole() {
        let period_ns = 100 * NS_PER_MS_I64;
        let mut t_ns: Vec<i64> = (0..100)
            .filter(|i| !(51..=54).contains(i))
            .map(|i| i * period_ns)
            .collect();
        t_ns.reverse();
        let r = rate(&t_ns, 0, 100 * period_ns).unwrap();
        assert_eq!(r.samples, 96);
        assert_close(r.rate_hz, 9.6);
        assert_close(r.longest_gap_ms, 500.0);
        let silent_end = rate(&t_ns, 0, 120 * period_ns).unwrap();
        assert_close(silent_end.longest_gap_ms, 2100.0);
    }

    #[test]
    fn rate_edge_cases() {
        assert_eq!(rate(&[1, 2], 10, 10), None);
        assert_eq!(rate(&[1, 2], 10, 0), None);
        let empty = rate(&[], 0, 2 * NS_PER_MS_I64).unwrap();
        assert_eq!(empty.samples, 0);
        assert_close(empty.longest_gap_ms, 2.0);
        let outside = rate(&[-5, 50], 0, 10).unwrap();
        assert_eq!(outside.samples, 0);
        assert!(rate(&[0], i64::MIN, i64::MAX).is_some());
    }

    #[test]
    fn latency_of_10_to_100_ms_drops_negative() {
        let mut pairs: Vec<(i64, i64)> = (1..=10)
            .map(|i| (i * NS_PER_S_I64, i * NS_PER_S_I64 + i * 10 * NS_PER_MS_I64))
            .collect();
        pairs.push((5 * NS_PER_MS_I64, 0));
        let latency = latency_ms(&pairs);
        let p = latency.percentiles.unwrap();
        assert_close(p.p50, 55.0);
        assert_close(p.p95, 95.5);
        assert_close(p.max, 100.0);
        assert_eq!(latency.dropped_negative, 1);
        let none = latency_ms(&[(1, 0)]);
        assert_eq!((none.percentiles, none.dropped_negative), (None, 1));
        assert_eq!(latency_ms(&[(i64::MAX, i64::MIN)]).dropped_negative, 1);
    }

    #[test]
    fn along_track_error_uses_magnitude() {
        let p = along_track_error_mm(&[-3.0, 1.0, 2.0, f64::NAN]).unwrap();
        assert_close(p.p50, 2.0);
        assert_close(p.p95, 2.9);
        assert_close(p.max, 3.0);
        assert_eq!(along_track_error_mm(&[]), None);
    }

    #[test]
    fn error_2d_pairs_by_index() {
        let estimates = [[3.0, 4.0], [1.0, 1.0], [10.0, 0.0]];
        let truth = [[0.0, 0.0], [1.0, 1.0], [4.0, 8.0]];
        let p = error_2d_mm(&estimates, &truth).unwrap();
        assert_close(p.p50, 5.0);
        assert_close(p.max, 10.0);
        assert_eq!(error_2d_mm(&estimates, &truth[..2]), None);
        assert_eq!(error_2d_mm(&[], &[]), None);
    }

    #[test]
    fn correct_rate_is_share_of_true() {
        assert_eq!(correct_rate(&[true, true, false, true]), Some(0.75));
        assert_eq!(correct_rate(&[false]), Some(0.0));
        assert_eq!(correct_rate(&[]), None);
    }

    #[test]
    fn stopping_error_is_positive_beyond_target() {
        assert_close(stopping_error_mm(1010.0, 1000.0, true), 10.0);
        assert_close(stopping_error_mm(990.0, 1000.0, true), -10.0);
        assert_close(stopping_error_mm(990.0, 1000.0, false), 10.0);
        assert_close(stopping_error_mm(1010.0, 1000.0, false), -10.0);
    }

    proptest! {
        #[test]
        fn stationary_deviation_is_invariant_under_translation(
            window in prop::collection::vec([-1e3..1e3, -1e3..1e3], MIN_STATIONARY_SAMPLES..300),
            dx_mm in -1e4..1e4,
            dy_mm in -1e4..1e4,
        ) {
            let moved: Vec<[f64; 2]> = window.iter().map(|[x, y]| [x + dx_mm, y + dy_mm]).collect();
            let a = stationary_deviation(&[&window]).unwrap();
            let b = stationary_deviation(&[&moved]).unwrap();
            prop_assert!((a.max_mm - b.max_mm).abs() < 1e-6);
            prop_assert!((a.rms_mm - b.rms_mm).abs() < 1e-6);
        }

        #[test]
        fn percentiles_are_monotone(values in prop::collection::vec(prop::num::f64::ANY, 0..200)) {
            if let Some(p) = percentiles(&values) {
                prop_assert!(p.p50 <= p.p95 && p.p95 <= p.max);
            }
        }

        #[test]
        fn evenly_spaced_samples_give_their_rate(
            count in 1_i64..500,
            period_ms in 1_i64..1000,
            start_t_ns in -1_000_000_000_000_i64..1_000_000_000_000,
        ) {
            let period_ns = period_ms * NS_PER_MS_I64;
            let t_ns: Vec<i64> = (0..count).map(|i| start_t_ns + i * period_ns).collect();
            let r = rate(&t_ns, start_t_ns, start_t_ns + count * period_ns).unwrap();
            prop_assert!((r.rate_hz - 1000.0 / period_ms as f64).abs() < 1e-6);
            prop_assert!((r.longest_gap_ms - period_ms as f64).abs() < 1e-6);
        }

        #[test]
        fn no_input_panics(
            values in prop::collection::vec(prop::num::f64::ANY, 0..50),
            t_ns in prop::collection::vec(any::<i64>(), 0..50),
            span_start_t_ns in any::<i64>(),
            span_end_t_ns in any::<i64>(),
        ) {
            let points: Vec<[f64; 2]> = values.chunks_exact(2).map(|c| [c[0], c[1]]).collect();
            let samples: Vec<RunSample> =
                points.iter().map(|&[s_mm, lateral_mm]| RunSample { s_mm, lateral_mm }).collect();
            let pairs: Vec<(i64, i64)> = t_ns.chunks_exact(2).map(|c| (c[0], c[1])).collect();
            let _ = percentiles(&values);
            let _ = lateral_deviation(&values);
            let _ = along_track_error_mm(&values);
            let _ = stationary_deviation(&[&points]);
            let _ = error_2d_mm(&points, &points);
            let _ = consistency_mm(&[&samples, &samples]);
            let _ = rate(&t_ns, span_start_t_ns, span_end_t_ns);
            let _ = latency_ms(&pairs);
        }
    }
}
