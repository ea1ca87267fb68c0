//! Synthetic scans: [`synthetic_scan`] samples every track's centreline, misplaces the whole layout
//! by a known transform and adds seeded Gaussian noise: the known answer of the fit's tests, and
//! `layout/scans/test-field.csv` ([`test_field_scan_csv`]). A unit test fails when the shipped
//! file is stale; `YARDMASTER_WRITE_SCAN=1 cargo test --test scan_file` rewrites it.

use rand::SeedableRng;
use rand_chacha::ChaCha8Rng;
use serde::Serialize;

use super::{RigidTransform2, Scan, point_on_track, scan_to_csv};
use crate::geom::YardPoint3;
use crate::noise::standard_normal;
use crate::plan::graph::{Track, TrackGraph};

/// The recipe of `layout/scans/test-field.csv`: 100 mm spacing, 1.5 mm scan noise, the layout
/// 3 mm / −2 mm / 0.5 mrad off the plan, seed 1.
pub const TEST_FIELD_SCAN_OPTIONS: SyntheticScanOptions = SyntheticScanOptions {
    spacing_mm: 100.0,
    noise_mm: 1.5,
    scan_from_plan: RigidTransform2 {
        dx_mm: 3.0,
        dy_mm: -2.0,
        rotation_mrad: 0.5,
    },
    seed: 1,
};

/// Intervals per track at most in a synthetic scan, against a spacing of almost nothing.
const MAX_SYNTHETIC_INTERVALS: f64 = 1.0e6;

/// Options of [`synthetic_scan`].
#[derive(Clone, Copy, Debug, PartialEq, Serialize)]
pub struct SyntheticScanOptions {
    /// Largest distance between neighbouring points along a track, mm; each track is cut into equal
    /// intervals no longer than this, both ends included.
    pub spacing_mm: f64,
    /// Standard deviation of the Gaussian noise added to every coordinate, mm.
    pub noise_mm: f64,
    /// The misplacement of the whole layout: the true track is this transform of the plan.
    pub scan_from_plan: RigidTransform2,
    pub seed: u64,
}

/// A scan of the layout as built: every track sampled along its centreline, both ends included,
/// the whole moved by `options.scan_from_plan`, each coordinate (z from 0) with Gaussian noise.
/// Tracks come in plan order; a spacing that is not a positive number gives the ends only.
pub fn synthetic_scan(graph: &TrackGraph, options: SyntheticScanOptions) -> Scan {
    synthetic_scan_of(graph, options, |_| true)
}

/// [`synthetic_scan`] of the tracks `include` accepts (the random draws differ from the full scan).
pub(super) fn synthetic_scan_of(
    graph: &TrackGraph,
    options: SyntheticScanOptions,
    include: impl Fn(&Track) -> bool,
) -> Scan {
    let mut rng = ChaCha8Rng::seed_from_u64(options.seed);
    let mut points = Vec::new();
    for track in graph.tracks().iter().filter(|t| include(t)) {
        let intervals = (track.length_mm / options.spacing_mm).ceil();
        // A whole number in [1, MAX_SYNTHETIC_INTERVALS]: exact in usize.
        let intervals = if intervals.is_finite() && intervals >= 1.0 {
            intervals.min(MAX_SYNTHETIC_INTERVALS) as usize
        } else {
            1
        };
        for i in 0..=intervals {
            let s_mm = track.length_mm * i as f64 / intervals as f64;
            let Some(plan) = point_on_track(graph, track, s_mm) else {
                continue;
            };
            let p = options.scan_from_plan.apply(plan);
            points.push(YardPoint3 {
                x_mm: p.x_mm + options.noise_mm * standard_normal(&mut rng),
                y_mm: p.y_mm + options.noise_mm * standard_normal(&mut rng),
                z_mm: options.noise_mm * standard_normal(&mut rng),
            });
        }
    }
    Scan { points }
}

/// The text of `layout/scans/test-field.csv`: [`synthetic_scan`] of the test field with
/// [`TEST_FIELD_SCAN_OPTIONS`] and a header saying how it was made.
pub fn test_field_scan_csv(graph: &TrackGraph) -> String {
    let o = TEST_FIELD_SCAN_OPTIONS;
    let comment = format!(
        "GENERATED -- do not edit by hand. A synthetic scan of layout/test-field.toml made by\n\
         yardmaster::plan::scan::synthetic_scan (TEST_FIELD_SCAN_OPTIONS): track-centre points every\n\
         <= {} mm along every track, the layout moved by scan_from_plan dx = {} mm, dy = {} mm,\n\
         rotation = {} mrad (about the yard origin), Gaussian noise sigma = {} mm on x, y and z,\n\
         ChaCha8 seed {}. Regenerate: YARDMASTER_WRITE_SCAN=1 cargo test --test scan_file",
        o.spacing_mm,
        o.scan_from_plan.dx_mm,
        o.scan_from_plan.dy_mm,
        o.scan_from_plan.rotation_mrad,
        o.noise_mm,
        o.seed
    );
    scan_to_csv(&synthetic_scan(graph, o), &comment)
}

#[cfg(test)]
#[allow(clippy::unwrap_used)]
mod tests {
    use super::*;
    use crate::plan::scan::test_support::*;
    use crate::plan::scan::*;

    // ---- the shipped scan ---------------------------------------------------------------------

    #[test]
    fn shipped_test_field_scan_is_current() {
        let expected_text = test_field_scan_csv(&test_field());
        let expected = parse_scan_csv(&expected_text).unwrap();
        let shipped = parse_scan_csv(SHIPPED_SCAN).unwrap();
        let comments = |text: &str| -> Vec<String> {
            text.lines()
                .filter(|l| l.starts_with('#'))
                .map(str::to_string)
                .collect()
        };
        // Coordinates within the last printed digit, so a last-bit difference of the platform's
        // sin/cos/ln cannot fail the comparison.
        let same_points = expected.points.len() == shipped.points.len()
            && expected.points.iter().zip(&shipped.points).all(|(a, b)| {
                (a.x_mm - b.x_mm).abs() <= 2e-3
                    && (a.y_mm - b.y_mm).abs() <= 2e-3
                    && (a.z_mm - b.z_mm).abs() <= 2e-3
            });
        assert!(
            same_points && comments(&expected_text) == comments(SHIPPED_SCAN),
            "layout/scans/test-field.csv is stale (the test field or the synthetic scan changed): \
             rewrite it with `YARDMASTER_WRITE_SCAN=1 cargo test --test scan_file` and commit it"
        );
    }
}
