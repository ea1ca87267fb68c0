//! The quality gates a camera fit passes before its result is written or reported as found:
//! `calibrate intrinsics`, `calibrate stereo`, `calibrate plate` and `stitch homography` refuse
//! (exit status 2) a fit beyond these bounds, naming each bound it broke, unless `--force`.
//!
//! The bounds let real data through with a wide margin: OpenCV's chessboards calibrate at 0.39 px
//! RMS (left) and their stereo pair at about 0.4 px; the simulated lab's 4K views at 0.07 px, its
//! plate poses at 0.3 px; the graffiti pair's homography has 82 inliers of 230 matches (0.36).
//! Two unrelated images give a handful of chance inliers (5 of 35), a plate pose with a wrong mark
//! an RMS of thousands of pixels.

/// Largest RMS reprojection error of an intrinsics calibration, px.
pub const MAX_INTRINSICS_RMS_PX: f64 = 1.0;

/// Largest RMS reprojection error of a stereo calibration over both views, px.
pub const MAX_STEREO_RMS_PX: f64 = 1.0;

/// Largest RMS distance of the corners from their epipolar lines in a stereo calibration, px.
pub const MAX_STEREO_EPIPOLAR_RMS_PX: f64 = 1.0;

/// Fewest image pairs a stereo calibration uses.
pub const MIN_STEREO_PAIRS: usize = 3;

/// Largest RMS reprojection error of a plate pose over its inliers, px.
pub const MAX_PLATE_RMS_PX: f64 = 2.0;

/// Fewest inliers of a plate pose: one more than the four a pose of coplanar points needs, so the
/// residual checks something.
pub const MIN_PLATE_INLIERS: usize = 5;

/// Smallest share of a plate pose's points that are inliers.
pub const MIN_PLATE_INLIER_RATIO: f64 = 0.8;

/// Fewest inliers of an overlap homography.
pub const MIN_HOMOGRAPHY_INLIERS: usize = 20;

/// Smallest share of the matches that are inliers of an overlap homography.
pub const MIN_HOMOGRAPHY_INLIER_RATIO: f64 = 0.25;

/// The bounds a fit broke, each said with its figure and the bound.
#[derive(Debug, Clone, Default, PartialEq)]
pub struct GateFailures(pub Vec<String>);

impl GateFailures {
    /// Whether the fit passed every bound.
    #[must_use]
    pub fn passed(&self) -> bool {
        self.0.is_empty()
    }

    fn check(&mut self, ok: bool, failure: impl FnOnce() -> String) {
        if !ok {
            self.0.push(failure());
        }
    }
}

impl std::fmt::Display for GateFailures {
    fn fmt(&self, f: &mut std::fmt::Formatter<'_>) -> std::fmt::Result {
        f.write_str(&self.0.join("; "))
    }
}

/// An intrinsics calibration against [`MAX_INTRINSICS_RMS_PX`].
#[must_use]
pub fn intrinsics_gate(rms_px: f64) -> GateFailures {
    let mut failures = GateFailures::default();
    failures.check(rms_px <= MAX_INTRINSICS_RMS_PX, || {
        format!("RMS {rms_px:.3} px exceeds the {MAX_INTRINSICS_RMS_PX} px an intrinsics calibration may have")
    });
    failures
}

/// A stereo calibration against [`MAX_STEREO_RMS_PX`], [`MAX_STEREO_EPIPOLAR_RMS_PX`] and
/// [`MIN_STEREO_PAIRS`].
#[must_use]
pub fn stereo_gate(rms_px: f64, epipolar_rms_px: f64, pairs_used: usize) -> GateFailures {
    let mut failures = GateFailures::default();
    failures.check(rms_px <= MAX_STEREO_RMS_PX, || {
        format!(
            "RMS {rms_px:.3} px exceeds the {MAX_STEREO_RMS_PX} px a stereo calibration may have"
        )
    });
    failures.check(epipolar_rms_px <= MAX_STEREO_EPIPOLAR_RMS_PX, || {
        format!(
            "epipolar RMS {epipolar_rms_px:.3} px exceeds the {MAX_STEREO_EPIPOLAR_RMS_PX} px a stereo calibration may have"
        )
    });
    failures.check(pairs_used >= MIN_STEREO_PAIRS, || {
        format!(
            "{pairs_used} pairs used, fewer than the {MIN_STEREO_PAIRS} a stereo calibration needs"
        )
    });
    failures
}

/// A plate pose against [`MAX_PLATE_RMS_PX`], [`MIN_PLATE_INLIERS`] and
/// [`MIN_PLATE_INLIER_RATIO`].
#[must_use]
pub fn plate_gate(rms_px: f64, inliers: usize, points: usize) -> GateFailures {
    let mut failures = GateFailures::default();
    failures.check(rms_px <= MAX_PLATE_RMS_PX, || {
        format!("RMS {rms_px:.3} px exceeds the {MAX_PLATE_RMS_PX} px a plate pose may have")
    });
    failures.check(inliers >= MIN_PLATE_INLIERS, || {
        format!("{inliers} inliers, fewer than the {MIN_PLATE_INLIERS} a plate pose needs")
    });
    let ratio = inliers as f64 / points.max(1) as f64;
    failures.check(ratio >= MIN_PLATE_INLIER_RATIO, || {
        format!(
            "{inliers} inliers of {points} points ({ratio:.2}), below the {MIN_PLATE_INLIER_RATIO} a plate pose needs"
        )
    });
    failures
}

/// An overlap homography against [`MIN_HOMOGRAPHY_INLIERS`] and [`MIN_HOMOGRAPHY_INLIER_RATIO`].
#[must_use]
pub fn homography_gate(inliers: usize, matches: usize) -> GateFailures {
    let mut failures = GateFailures::default();
    failures.check(inliers >= MIN_HOMOGRAPHY_INLIERS, || {
        format!(
            "{inliers} inliers, fewer than the {MIN_HOMOGRAPHY_INLIERS} an overlap homography needs"
        )
    });
    let ratio = inliers as f64 / matches.max(1) as f64;
    failures.check(ratio >= MIN_HOMOGRAPHY_INLIER_RATIO, || {
        format!(
            "{inliers} inliers of {matches} matches ({ratio:.2}), below the {MIN_HOMOGRAPHY_INLIER_RATIO} an overlap homography needs"
        )
    });
    failures
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn the_graffiti_pair_passes_and_unrelated_images_do_not() {
        assert!(homography_gate(82, 230).passed());
        assert_eq!(
            homography_gate(5, 35).to_string(),
            "5 inliers, fewer than the 20 an overlap homography needs; 5 inliers of 35 matches \
             (0.14), below the 0.25 an overlap homography needs"
        );
    }

    #[test]
    fn a_plate_pose_needs_a_small_residual_and_most_points_as_inliers() {
        assert!(plate_gate(0.3, 6, 6).passed());
        assert!(plate_gate(0.3, 5, 6).passed());
        assert_eq!(
            plate_gate(126_692.0, 4, 5).to_string(),
            "RMS 126692.000 px exceeds the 2 px a plate pose may have; 4 inliers, fewer than the 5 \
             a plate pose needs"
        );
        assert!(intrinsics_gate(0.39).passed() && !intrinsics_gate(1.5).passed());
        assert!(stereo_gate(0.4, 0.3, 13).passed() && !stereo_gate(0.4, 0.3, 2).passed());
    }
}
