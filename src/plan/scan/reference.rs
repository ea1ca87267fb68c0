//! The scan as a lateral reference: [`ScanReference`] joins each track's scan points, in the order
//! of their arc length along the track, into a polyline (in the scan's frame, the room as built) and
//! measures a position's signed distance to the nearest one, positive to the left facing increasing
//! s like [`crate::plan::Projection::lateral_mm`]. Replays with a scan use it instead of the plan's
//! centreline.

use serde::Serialize;

use super::ScanFit;
use crate::geom::{Vec2, YardPoint};
use crate::plan::graph::TrackId;

/// Segments of a lateral-reference polyline shorter than this are skipped, mm (duplicate points).
const MIN_SEGMENT_MM: f64 = 1e-6;

/// One track's scanned centreline: its scan points in order of arc length (scan frame).
#[derive(Clone, Debug, PartialEq, Serialize)]
pub struct ScanPolyline {
    pub track: TrackId,
    pub name: String,
    /// At least two, the first and last extended to the track's ends along the end segments.
    pub vertices: Vec<YardPoint>,
}

/// The nearest point of a polyline to a query point.
#[derive(Clone, Copy, Debug, PartialEq)]
struct PolylineFoot {
    distance_mm: f64,
    lateral_mm: f64,
}

impl ScanPolyline {
    /// Joins `points` (track arc length, scan position), sorted here, into the polyline of a track
    /// of length `length_mm`; `None` with fewer than two distinct points.
    fn new(
        track: TrackId,
        name: &str,
        length_mm: f64,
        mut points: Vec<(f64, YardPoint)>,
    ) -> Option<Self> {
        points.sort_by(|a, b| a.0.total_cmp(&b.0));
        let mut vertices: Vec<YardPoint> = Vec::with_capacity(points.len() + 2);
        for &(_, p) in &points {
            if vertices
                .last()
                .is_none_or(|&last| last.distance_to(p) > MIN_SEGMENT_MM)
            {
                vertices.push(p);
            }
        }
        let (&(s_first, _), &(s_last, _)) = (points.first()?, points.last()?);
        let [first, second, ..] = vertices.as_slice() else {
            return None;
        };
        let [.., before_last, last] = vertices.as_slice() else {
            return None;
        };
        // Picked points rarely sit at the very ends: extend along the end segments to the track's.
        let start = *first + unit(*first - *second) * s_first.max(0.0);
        let end = *last + unit(*last - *before_last) * (length_mm - s_last).max(0.0);
        if let Some(v) = vertices.first_mut() {
            *v = start;
        }
        if let Some(v) = vertices.last_mut() {
            *v = end;
        }
        Some(Self {
            track,
            name: name.to_string(),
            vertices,
        })
    }

    /// The signed distance of `q` to the polyline, positive to its left. At a vertex the side is
    /// taken against the bisector of the two segments meeting there.
    fn foot(&self, q: YardPoint) -> Option<PolylineFoot> {
        let segments: Vec<(YardPoint, Vec2)> = self
            .vertices
            .windows(2)
            .filter_map(|w| match w {
                [a, b] => Some((*a, *b - *a)),
                _ => None,
            })
            .filter(|(_, ab)| ab.norm() > MIN_SEGMENT_MM)
            .collect();
        let mut best: Option<(f64, usize, f64)> = None;
        for (i, &(a, ab)) in segments.iter().enumerate() {
            let t = ((q - a).dot(ab) / ab.norm_squared()).clamp(0.0, 1.0);
            let d = q.distance_to(a + ab * t);
            if best.is_none_or(|(bd, _, _)| d < bd) {
                best = Some((d, i, t));
            }
        }
        let (distance_mm, i, t) = best?;
        let (a, ab) = *segments.get(i)?;
        let neighbour = if t <= 0.0 {
            i.checked_sub(1).and_then(|j| segments.get(j))
        } else if t >= 1.0 {
            segments.get(i + 1)
        } else {
            None
        };
        let direction = match neighbour {
            Some(&(_, other)) => unit(ab) + unit(other),
            None => ab,
        };
        let side = direction.cross(q - (a + ab * t));
        Some(PolylineFoot {
            distance_mm,
            lateral_mm: if side < 0.0 {
                -distance_mm
            } else {
                distance_mm
            },
        })
    }
}

fn unit(v: Vec2) -> Vec2 {
    let n = v.norm();
    if n > 0.0 { v * (1.0 / n) } else { v }
}

/// The lateral reference of a scanned layout: each track's scan points joined into a polyline.
#[derive(Clone, Debug, PartialEq, Serialize)]
pub struct ScanReference {
    /// The tracks with at least two points, in plan order.
    pub polylines: Vec<ScanPolyline>,
}

impl ScanReference {
    /// The reference of a fit: per track, its assigned points ordered by arc length along it.
    pub fn from_fit(fit: &ScanFit) -> Self {
        let polylines = fit
            .tracks
            .iter()
            .filter_map(|track| {
                let points: Vec<(f64, YardPoint)> = fit
                    .assigned
                    .iter()
                    .filter(|a| a.track == track.track)
                    .map(|a| (a.s_mm, a.scan_xy))
                    .collect();
                ScanPolyline::new(track.track, &track.name, track.length_mm, points)
            })
            .collect();
        Self { polylines }
    }

    /// The nearest track polyline to `xy` and the signed distance to it, positive to the left facing
    /// increasing s, mm; `None` when the reference has no track.
    pub fn lateral_mm(&self, xy: YardPoint) -> Option<(TrackId, f64)> {
        self.polylines
            .iter()
            .filter_map(|p| p.foot(xy).map(|f| (p.track, f)))
            .min_by(|a, b| a.1.distance_mm.total_cmp(&b.1.distance_mm))
            .map(|(track, foot)| (track, foot.lateral_mm))
    }

    /// The polyline of one track, if it has one.
    pub fn polyline(&self, track: TrackId) -> Option<&ScanPolyline> {
        self.polylines.iter().find(|p| p.track == track)
    }
}

#[cfg(test)]
#[allow(clippy::unwrap_used)]
mod tests {
    use super::*;
    use crate::plan::scan::test_support::*;
    use crate::plan::scan::*;

    // ---- lateral reference --------------------------------------------------------------------

    #[test]
    fn lateral_mm_of_a_point_left_of_a_track_is_its_offset() {
        let graph = test_field();
        let offset = TEST_FIELD_SCAN_OPTIONS.scan_from_plan;
        let clean = synthetic_scan(&graph, noise_free(offset));
        let reference =
            ScanReference::from_fit(&fit_layout(&graph, &clean, FitOptions::default()).unwrap());
        assert_eq!(reference.polylines.len(), graph.tracks().len());
        let main = track_id(&graph, "main");
        let track = graph.track(main);
        // s = 200 mm is on main-1, a straight: the polyline is the centreline there.
        for (s_mm, tolerance_mm) in [(200.0, 0.02), (1500.0, 1.1)] {
            let plan = point_on_track(&graph, track, s_mm).unwrap();
            let ahead = point_on_track(&graph, track, s_mm + 1.0).unwrap();
            let left = offset.rotate(unit(ahead - plan).left_normal());
            let on_scan = offset.apply(plan);
            for side_mm in [5.0, -5.0] {
                let (found, lateral_mm) = reference.lateral_mm(on_scan + left * side_mm).unwrap();
                assert_eq!(found, main);
                assert!(
                    (lateral_mm - side_mm).abs() < tolerance_mm,
                    "s = {s_mm}: {lateral_mm} for {side_mm}"
                );
            }
        }
        // On the noisy shipped scan, 5 mm left of the true centreline averages 5 mm (away from
        // switches, where another track runs within a few mm).
        let scan = parse_scan_csv(SHIPPED_SCAN).unwrap();
        let noisy =
            ScanReference::from_fit(&fit_layout(&graph, &scan, FitOptions::default()).unwrap());
        let clear_of_other_tracks =
            |plan: YardPoint| {
                graph.tracks().iter().filter(|t| t.name != "main").all(|t| {
                    project_on_track(&graph, t, plan).is_some_and(|f| f.distance_mm > 20.0)
                })
            };
        let samples: Vec<f64> = (1..95)
            .filter_map(|i| {
                let s_mm = f64::from(i) * 103.0;
                let plan = point_on_track(&graph, track, s_mm).unwrap();
                let ahead = point_on_track(&graph, track, s_mm + 1.0).unwrap();
                let left = offset.rotate(unit(ahead - plan).left_normal());
                clear_of_other_tracks(plan).then(|| {
                    let (found, lateral_mm) =
                        noisy.lateral_mm(offset.apply(plan) + left * 5.0).unwrap();
                    assert_eq!(found, main, "s = {s_mm}");
                    lateral_mm
                })
            })
            .collect();
        assert!(samples.len() > 60, "{} samples", samples.len());
        let mean_mm = samples.iter().sum::<f64>() / samples.len() as f64;
        assert!((mean_mm - 5.0).abs() < 0.5, "mean {mean_mm}");
        assert!(
            ScanReference { polylines: vec![] }
                .lateral_mm(YardPoint::default())
                .is_none()
        );
    }

    #[test]
    fn polyline_extends_to_the_track_ends_in_arc_length_order() {
        let points = vec![
            (300.0, YardPoint::new(300.0, 1.0)),
            (100.0, YardPoint::new(100.0, 1.0)),
            (200.0, YardPoint::new(200.0, 1.0)),
        ];
        let line = ScanPolyline::new(TrackId(0), "t", 500.0, points).unwrap();
        assert_eq!(
            line.vertices,
            vec![
                YardPoint::new(0.0, 1.0),
                YardPoint::new(200.0, 1.0),
                YardPoint::new(500.0, 1.0)
            ]
        );
        let foot = line.foot(YardPoint::new(450.0, 4.0)).unwrap();
        assert!((foot.lateral_mm - 3.0).abs() < 1e-12);
        assert!(
            ScanPolyline::new(TrackId(0), "t", 500.0, vec![(1.0, YardPoint::default())]).is_none()
        );
    }
}
