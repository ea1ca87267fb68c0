//! The layout fitted to a scan: iterative closest points (Besl & McKay 1992, "A method for
//! registration of 3-D shapes") of a rigid 2-D transform `scan_from_plan` against the
//! centrelines, and per track the residuals before and after.
//!
//! Each scan point, mapped into the plan by the current transform, is assigned to the nearest
//! track within [`FitOptions::max_distance_mm`] (farther points are outliers), paired with its foot
//! point on that track, and Umeyama's least-squares fit ([`crate::fit`], rigid, in the plane
//! z = 0) of foot points to scan points gives the next transform; it stops when no foot point moves
//! by more than [`FitOptions::tolerance_mm`]. Re-pairing every round lets the pairs slide along the
//! tracks; the iteration converges linearly (each round removes about a sixth of the remaining
//! error on the test field: some 25 rounds to 0.01 mm, which leaves about 0.05 mm) from any
//! misplacement well inside the assignment distance. Per track it reports the points and the RMS
//! and largest distance to the centreline, before (plan as drawn) and after the fit. A track with
//! fewer than [`FitOptions::min_points_per_track`] points is uncovered: an error naming it, or
//! listed.

use serde::Serialize;

use super::{Nearest, RigidTransform2, Scan, ScanError, assign};
use crate::fit::{FitError, MIN_PAIRS, umeyama};
use crate::geom::{Vec2, YardPoint};
use crate::plan::graph::{TrackGraph, TrackId};

/// Default largest distance of a scan point from a track's centreline for it to count as that
/// track's, mm: half the 45 mm gauge plus 7.5 mm for picking and laying errors, so a point off the
/// rails is an outlier.
pub const DEFAULT_MAX_DISTANCE_MM: f64 = 30.0;
/// Default convergence threshold of the fit: the largest movement of a foot point between two
/// iterations, mm (far below what a scan resolves).
pub const DEFAULT_TOLERANCE_MM: f64 = 0.01;
/// Default iteration limit of the fit; from a few millimetres off it takes about 25 rounds.
pub const DEFAULT_MAX_ITERATIONS: usize = 100;
/// Default fewest points a track needs to count as scanned. A single stray point is not enough:
/// beside a switch the diverging leg runs within scan noise of the other leg for a few centimetres,
/// so a point or two of the neighbour can land on a track the scan missed.
pub const DEFAULT_MIN_POINTS_PER_TRACK: usize = 3;

/// What [`fit_layout`] does with a track that has too few scan points near it.
#[derive(Clone, Copy, Debug, PartialEq, Eq, Serialize)]
#[serde(rename_all = "snake_case")]
pub enum UncoveredTracks {
    /// Fail with [`ScanError::NoPointsNearTrack`] naming the first such track (plan order).
    Fail,
    /// Fit without them and list them in [`ScanFit::uncovered`].
    Report,
}

/// How [`fit_layout`] assigns points and when it stops.
#[derive(Clone, Copy, Debug, PartialEq, Serialize)]
pub struct FitOptions {
    /// Largest distance of a point from its track's centreline; farther points are outliers, mm.
    pub max_distance_mm: f64,
    /// The fit stops once no foot point moves by more than this between iterations, mm.
    pub tolerance_mm: f64,
    /// Iterations allowed before [`ScanError::NoConvergence`].
    pub max_iterations: usize,
    /// Fewest points a track needs to count as scanned.
    pub min_points_per_track: usize,
    pub uncovered: UncoveredTracks,
}

impl Default for FitOptions {
    fn default() -> Self {
        Self {
            max_distance_mm: DEFAULT_MAX_DISTANCE_MM,
            tolerance_mm: DEFAULT_TOLERANCE_MM,
            max_iterations: DEFAULT_MAX_ITERATIONS,
            min_points_per_track: DEFAULT_MIN_POINTS_PER_TRACK,
            uncovered: UncoveredTracks::Fail,
        }
    }
}

/// Distances of a set of scan points to their track's centreline.
#[derive(Clone, Copy, Debug, PartialEq, Serialize)]
pub struct Residuals {
    /// At least one.
    pub points: usize,
    pub rms_mm: f64,
    pub max_mm: f64,
}

impl Residuals {
    /// The residuals of `distances_mm`; `None` when there are none.
    fn of(distances_mm: impl Iterator<Item = f64>) -> Option<Self> {
        let (points, sum_squares, max_mm) = distances_mm
            .fold((0_usize, 0.0, 0.0_f64), |(n, sum, max), d| {
                (n + 1, sum + d * d, max.max(d))
            });
        (points > 0).then(|| Residuals {
            points,
            rms_mm: (sum_squares / points as f64).sqrt(),
            max_mm,
        })
    }
}

/// One track's share of a fit.
#[derive(Clone, Debug, PartialEq, Serialize)]
pub struct TrackFit {
    pub track: TrackId,
    pub name: String,
    pub length_mm: f64,
    /// The points nearest this track with the plan as drawn; `None` when there are none.
    pub before: Option<Residuals>,
    /// The points nearest this track with the plan fitted; `None` when there are none.
    pub after: Option<Residuals>,
}

impl TrackFit {
    /// The scan points assigned to the track after the fit.
    pub fn points(&self) -> usize {
        self.after.map_or(0, |r| r.points)
    }
}

/// A scan point with the track it was assigned to after the fit.
#[derive(Clone, Copy, Debug, PartialEq, Serialize)]
pub struct AssignedPoint {
    /// The point's index in [`Scan::points`].
    pub index: usize,
    /// The point as scanned (scan frame), mm.
    pub scan_xy: YardPoint,
    pub track: TrackId,
    /// Arc length of its foot point along the track, mm.
    pub s_mm: f64,
    /// Signed distance to the fitted centreline, positive to the left facing increasing s, mm.
    pub lateral_mm: f64,
}

/// The plan fitted to a scan.
#[derive(Clone, Debug, PartialEq, Serialize)]
pub struct ScanFit {
    /// Maps plan coordinates to where the scan found the track.
    pub scan_from_plan: RigidTransform2,
    /// Assignment-and-fit rounds run.
    pub iterations: usize,
    /// The centroid of the assigned points' feet on the plan. The translation about the yard origin
    /// is correlated with the rotation through the lever arm to the layout; the shift here,
    /// `scan_from_plan.shift_at(plan_centroid)`, is not, and is what "the layout moved by" means.
    pub plan_centroid: YardPoint,
    /// Every track of the plan, in plan order.
    pub tracks: Vec<TrackFit>,
    /// All assigned points with the plan as drawn.
    pub overall_before: Option<Residuals>,
    /// All assigned points with the plan fitted.
    pub overall_after: Option<Residuals>,
    /// Points farther than the assignment distance from every track after the fit.
    pub outliers: usize,
    /// Names of the tracks with too few points, in plan order (empty unless
    /// [`UncoveredTracks::Report`]).
    pub uncovered: Vec<String>,
    /// The assigned points after the fit, in scan order.
    #[serde(skip)]
    pub assigned: Vec<AssignedPoint>,
}

fn check_options(options: &FitOptions) -> Result<(), ScanError> {
    let positive = |name: &'static str, value: f64| {
        if value.is_finite() && value > 0.0 {
            Ok(())
        } else {
            Err(ScanError::BadOption {
                name,
                value,
                requirement: "must be a positive finite number",
            })
        }
    };
    positive("max_distance_mm", options.max_distance_mm)?;
    positive("tolerance_mm", options.tolerance_mm)?;
    if options.max_iterations == 0 {
        return Err(ScanError::BadOption {
            name: "max_iterations",
            value: 0.0,
            requirement: "must be at least 1",
        });
    }
    Ok(())
}

/// Tracks named in an error before the rest are counted.
const NAMES_SHOWN: usize = 4;

/// `names` for a message: `track "a"`, or `tracks "a", "b" and 3 more`.
pub(super) fn name_list(names: &[String]) -> String {
    let quoted: Vec<String> = names
        .iter()
        .take(NAMES_SHOWN)
        .map(|n| format!("{n:?}"))
        .collect();
    match names.len() {
        0 => "no track".to_owned(),
        1 => format!("track {}", quoted.join("")),
        n if n <= NAMES_SHOWN => format!("tracks {}", quoted.join(", ")),
        n => format!("tracks {} and {} more", quoted.join(", "), n - NAMES_SHOWN),
    }
}

/// The rigid `scan_from_plan` that best maps the foot points onto their scan points (Umeyama).
fn fit_pairs(
    graph: &TrackGraph,
    points: &[YardPoint],
    assignment: &[Option<Nearest>],
    max_distance_mm: f64,
) -> Result<RigidTransform2, ScanError> {
    let pairs: Vec<([f64; 3], [f64; 3])> = points
        .iter()
        .zip(assignment)
        .filter_map(|(p, a)| {
            a.map(|a| {
                (
                    [a.foot.foot.x_mm, a.foot.foot.y_mm, 0.0],
                    [p.x_mm, p.y_mm, 0.0],
                )
            })
        })
        .collect();
    if pairs.len() < MIN_PAIRS {
        let bare_tracks = graph
            .tracks()
            .iter()
            .enumerate()
            .filter(|(index, _)| {
                !assignment
                    .iter()
                    .flatten()
                    .any(|a| usize::try_from(a.track.0).is_ok_and(|t| t == *index))
            })
            .map(|(_, track)| track.name.clone())
            .collect();
        return Err(ScanError::TooFewPointsNearTracks {
            found: pairs.len(),
            needed: MIN_PAIRS,
            max_distance_mm,
            bare_tracks,
        });
    }
    let registration = umeyama(&pairs, false).map_err(|e| match e {
        FitError::Degenerate {
            singular_value_mm,
            min_mm,
            ..
        } => ScanError::Degenerate {
            spread_mm: singular_value_mm,
            min_mm,
        },
        other => ScanError::Fit(other),
    })?;
    let [[r00, _, _], [r10, _, _], _] = registration.rotation;
    let [dx_mm, dy_mm, _] = registration.translation_mm;
    Ok(RigidTransform2 {
        dx_mm,
        dy_mm,
        rotation_mrad: r10.atan2(r00) * 1e3,
    })
}

/// The largest distance the assigned foot points move between two transforms, mm.
fn largest_move_mm(
    assignment: &[Option<Nearest>],
    from: RigidTransform2,
    to: RigidTransform2,
) -> f64 {
    assignment
        .iter()
        .flatten()
        .map(|a| from.apply(a.foot.foot).distance_to(to.apply(a.foot.foot)))
        .fold(0.0, f64::max)
}

/// The mean of `points`; the origin when there are none.
fn centroid(points: impl Iterator<Item = YardPoint>) -> YardPoint {
    let (n, sum) = points.fold((0_usize, Vec2::default()), |(n, sum), p| {
        (n + 1, sum + (p - YardPoint::default()))
    });
    if n == 0 {
        YardPoint::default()
    } else {
        YardPoint::default() + sum * (1.0 / n as f64)
    }
}

fn residuals_of_track(assignment: &[Option<Nearest>], track: TrackId) -> Option<Residuals> {
    Residuals::of(
        assignment
            .iter()
            .flatten()
            .filter(|a| a.track == track)
            .map(|a| a.foot.distance_mm),
    )
}

/// Fits the plan to a scan: the rigid transform `scan_from_plan` and each track's residuals before
/// and after (see the module documentation for the method).
pub fn fit_layout(
    graph: &TrackGraph,
    scan: &Scan,
    options: FitOptions,
) -> Result<ScanFit, ScanError> {
    check_options(&options)?;
    if scan.points.is_empty() {
        return Err(ScanError::Empty);
    }
    let points: Vec<YardPoint> = scan.xy().collect();
    let before = assign(
        graph,
        &points,
        RigidTransform2::IDENTITY,
        options.max_distance_mm,
    );
    let mut transform = RigidTransform2::IDENTITY;
    let mut assignment = before.clone();
    let mut iterations = 0;
    let mut change_mm = f64::INFINITY;
    while change_mm > options.tolerance_mm {
        if iterations == options.max_iterations {
            return Err(ScanError::NoConvergence {
                iterations,
                change_mm,
                tolerance_mm: options.tolerance_mm,
            });
        }
        iterations += 1;
        let next = fit_pairs(graph, &points, &assignment, options.max_distance_mm)?;
        change_mm = largest_move_mm(&assignment, transform, next);
        transform = next;
        assignment = assign(graph, &points, transform, options.max_distance_mm);
    }

    let mut tracks = Vec::with_capacity(graph.tracks().len());
    let mut uncovered = Vec::new();
    for (index, track) in graph.tracks().iter().enumerate() {
        let id = TrackId(u32::try_from(index).unwrap_or(u32::MAX));
        let fit = TrackFit {
            track: id,
            name: track.name.clone(),
            length_mm: track.length_mm,
            before: residuals_of_track(&before, id),
            after: residuals_of_track(&assignment, id),
        };
        if fit.points() < options.min_points_per_track {
            match options.uncovered {
                UncoveredTracks::Fail => {
                    return Err(ScanError::NoPointsNearTrack {
                        track: track.name.clone(),
                        found: fit.points(),
                        needed: options.min_points_per_track,
                        max_distance_mm: options.max_distance_mm,
                    });
                }
                UncoveredTracks::Report => uncovered.push(track.name.clone()),
            }
        }
        tracks.push(fit);
    }
    let assigned: Vec<AssignedPoint> = assignment
        .iter()
        .zip(&points)
        .enumerate()
        .filter_map(|(index, (a, &scan_xy))| {
            a.map(|a| AssignedPoint {
                index,
                scan_xy,
                track: a.track,
                s_mm: a.foot.s_mm,
                lateral_mm: a.foot.lateral_mm,
            })
        })
        .collect();
    Ok(ScanFit {
        scan_from_plan: transform,
        iterations,
        plan_centroid: centroid(assignment.iter().flatten().map(|a| a.foot.foot)),
        tracks,
        overall_before: Residuals::of(before.iter().flatten().map(|a| a.foot.distance_mm)),
        overall_after: Residuals::of(assignment.iter().flatten().map(|a| a.foot.distance_mm)),
        outliers: points.len() - assigned.len(),
        uncovered,
        assigned,
    })
}

#[cfg(test)]
#[allow(clippy::unwrap_used)]
mod tests {
    use super::*;
    use crate::plan::scan::synthetic::synthetic_scan_of;
    use crate::plan::scan::test_support::*;
    use crate::plan::scan::*;

    // ---- fit ----------------------------------------------------------------------------------

    /// The fit moves the layout's centre within 0.3 mm of where the true misplacement does, and
    /// turns it within 0.2 mrad. (About the yard origin, 3.4 m from the centre, the translation
    /// carries the rotation's error, σ ≈ 0.07 mrad at 1.5 mm noise, times that lever arm.)
    fn assert_recovers(fit: &ScanFit, expected: RigidTransform2) {
        let found = fit.scan_from_plan;
        let miss = found.shift_at(fit.plan_centroid) - expected.shift_at(fit.plan_centroid);
        assert!(
            miss.norm() < 0.3 && (found.rotation_mrad - expected.rotation_mrad).abs() < 0.2,
            "found {found:?}, expected {expected:?}: {miss:?} off at {:?}",
            fit.plan_centroid
        );
    }

    #[test]
    fn fit_recovers_the_synthetic_misplacement() {
        let graph = test_field();
        let scan = parse_scan_csv(SHIPPED_SCAN).unwrap();
        let fit = fit_layout(&graph, &scan, FitOptions::default()).unwrap();
        assert_recovers(&fit, TEST_FIELD_SCAN_OPTIONS.scan_from_plan);
        assert!(fit.iterations <= 40, "{} iterations", fit.iterations);
        assert_eq!(fit.outliers, 0);
        assert!(fit.uncovered.is_empty());
        // Noise-free, the fit converges on the misplacement itself: to 0.1 mm at the default
        // tolerance (the iteration converges linearly, so it stops a few steps short), and to
        // 0.002 mm at a tolerance of 0.1 µm.
        let offset = RigidTransform2 {
            dx_mm: -8.0,
            dy_mm: 5.0,
            rotation_mrad: -1.5,
        };
        let clean = synthetic_scan(&graph, noise_free(offset));
        for (tolerance_mm, close_mm) in [(DEFAULT_TOLERANCE_MM, 0.1), (1e-4, 0.002)] {
            let options = FitOptions {
                tolerance_mm,
                ..FitOptions::default()
            };
            let exact = fit_layout(&graph, &clean, options).unwrap();
            let found = exact.scan_from_plan;
            assert!(
                (found.dx_mm - offset.dx_mm).abs() < close_mm
                    && (found.dy_mm - offset.dy_mm).abs() < close_mm
                    && (found.rotation_mrad - offset.rotation_mrad).abs() < close_mm / 3.0,
                "tolerance {tolerance_mm}: {found:?}"
            );
            assert!(exact.overall_after.unwrap().max_mm < close_mm);
        }
    }

    #[test]
    fn residuals_after_the_fit_are_the_scan_noise() {
        let graph = test_field();
        let scan = parse_scan_csv(SHIPPED_SCAN).unwrap();
        let fit = fit_layout(&graph, &scan, FitOptions::default()).unwrap();
        let noise_mm = TEST_FIELD_SCAN_OPTIONS.noise_mm;
        let before = fit.overall_before.unwrap();
        let after = fit.overall_after.unwrap();
        assert_eq!(after.points, scan.points.len());
        // Across the track only: the along-track noise slides along it.
        assert!(
            (after.rms_mm - noise_mm).abs() < 0.1 * noise_mm,
            "{after:?}"
        );
        // The misplacement adds about 1.3 mm RMS across the tracks before the fit.
        assert!(before.rms_mm > 1.2 * after.rms_mm, "{before:?} {after:?}");
        assert_eq!(fit.tracks.len(), graph.tracks().len());
        for track in &fit.tracks {
            let after = track.after.unwrap();
            let before = track.before.unwrap();
            assert!(
                after.points >= DEFAULT_MIN_POINTS_PER_TRACK,
                "{}: {after:?}",
                track.name
            );
            assert!(after.rms_mm < 2.0 * noise_mm, "{}: {after:?}", track.name);
            assert!(after.max_mm < 5.0 * noise_mm, "{}: {after:?}", track.name);
            assert!(before.rms_mm > 0.0, "{}: {before:?}", track.name);
        }
    }

    #[test]
    fn a_scan_without_a_track_names_it() {
        let graph = test_field();
        let scan = synthetic_scan_of(&graph, TEST_FIELD_SCAN_OPTIONS, |t| t.name != "arrival-3");
        let error = fit_layout(&graph, &scan, FitOptions::default()).unwrap_err();
        assert!(
            matches!(&error, ScanError::NoPointsNearTrack { track, needed: 3, .. } if track == "arrival-3"),
            "{error}"
        );
        assert!(
            error.to_string().starts_with("track \"arrival-3\": "),
            "{error}"
        );
        let reported = fit_layout(
            &graph,
            &scan,
            FitOptions {
                uncovered: UncoveredTracks::Report,
                ..FitOptions::default()
            },
        )
        .unwrap();
        assert_eq!(reported.uncovered, vec!["arrival-3".to_string()]);
        assert_recovers(&reported, TEST_FIELD_SCAN_OPTIONS.scan_from_plan);
    }

    #[test]
    fn far_points_are_outliers_and_bad_options_are_refused() {
        let graph = test_field();
        let mut scan = parse_scan_csv(SHIPPED_SCAN).unwrap();
        let n = scan.points.len();
        // A tripod leg in the middle of the U and a wall point.
        scan.points.push(YardPoint3 {
            x_mm: 3100.0,
            y_mm: 2500.0,
            z_mm: 0.0,
        });
        scan.points.push(YardPoint3 {
            x_mm: -900.0,
            y_mm: 1000.0,
            z_mm: 1200.0,
        });
        let fit = fit_layout(&graph, &scan, FitOptions::default()).unwrap();
        assert_eq!(fit.outliers, 2);
        assert_eq!(fit.assigned.len(), n);
        assert_recovers(&fit, TEST_FIELD_SCAN_OPTIONS.scan_from_plan);
        let bad = FitOptions {
            max_distance_mm: -1.0,
            ..FitOptions::default()
        };
        assert_eq!(
            fit_layout(&graph, &scan, bad).unwrap_err().to_string(),
            "max_distance_mm = -1: must be a positive finite number"
        );
        let far = Scan {
            points: vec![YardPoint3::default(); 5],
        };
        let error = fit_layout(&graph, &far, FitOptions::default()).unwrap_err();
        assert!(
            matches!(&error, ScanError::TooFewPointsNearTracks { found: 0, bare_tracks, .. } if bare_tracks.len() == graph.tracks().len()),
            "{error:?}"
        );
        let first = &graph.tracks()[0].name;
        assert!(
            error
                .to_string()
                .contains(&format!("no scan point lies near tracks {first:?}")),
            "{error}"
        );
        assert!(error.to_string().ends_with(&format!(
            "and {} more (a scan of another place, or in another frame)",
            graph.tracks().len() - NAMES_SHOWN
        )));
    }
}
