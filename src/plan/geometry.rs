//! The shape of an edge: straights, circular arcs and clothoids laid end to end.
//!
//! Every segment is a piece of linearly varying curvature κ(u) = κ₀ + c·u over its length; straights
//! (κ ≡ 0) and arcs (c = 0) have closed forms, clothoids are integrated with Gauss–Legendre
//! quadrature from knots precomputed every [`CLOTHOID_KNOT_MM`], so evaluation costs a few sin/cos
//! whatever the position. Curvature is signed: positive turns left (counter-clockwise).

use crate::geom::{Pose2, Vec2, YardPoint, wrap_angle};

/// Spacing of the precomputed poses along a clothoid.
pub const CLOTHOID_KNOT_MM: f64 = 50.0;
/// Newton iterations stop once a step is shorter than this.
const PROJECTION_TOLERANCE_MM: f64 = 1e-10;
const MAX_NEWTON_STEPS: usize = 32;
/// Samples per clothoid chunk that seed Newton's iteration.
const CLOTHOID_SEED_SAMPLES: usize = 8;

/// Four-point Gauss–Legendre nodes and weights on [−1, 1].
const GAUSS_NODES: [f64; 4] = [
    -0.861_136_311_594_052_6,
    -0.339_981_043_584_856_3,
    0.339_981_043_584_856_3,
    0.861_136_311_594_052_6,
];
const GAUSS_WEIGHTS: [f64; 4] = [
    0.347_854_845_137_453_8,
    0.652_145_154_862_546_1,
    0.652_145_154_862_546_1,
    0.347_854_845_137_453_8,
];

/// One piece of an edge, as written in the track plan (validated: finite, positive lengths).
#[derive(Clone, Copy, Debug, PartialEq)]
pub enum Segment {
    Straight {
        length_mm: f64,
    },
    /// `angle_rad` > 0 turns left.
    Arc {
        radius_mm: f64,
        angle_rad: f64,
    },
    /// Curvature from `start_curvature_per_mm` to `end_curvature_per_mm`, linear in arc length.
    Clothoid {
        length_mm: f64,
        start_curvature_per_mm: f64,
        end_curvature_per_mm: f64,
    },
}

impl Segment {
    pub fn length_mm(&self) -> f64 {
        match *self {
            Segment::Straight { length_mm } | Segment::Clothoid { length_mm, .. } => length_mm,
            Segment::Arc {
                radius_mm,
                angle_rad,
            } => radius_mm * angle_rad.abs(),
        }
    }

    fn curvatures_per_mm(&self) -> (f64, f64) {
        match *self {
            Segment::Straight { .. } => (0.0, 0.0),
            Segment::Arc {
                radius_mm,
                angle_rad,
            } => {
                let k = angle_rad.signum() / radius_mm;
                (k, k)
            }
            Segment::Clothoid {
                start_curvature_per_mm,
                end_curvature_per_mm,
                ..
            } => (start_curvature_per_mm, end_curvature_per_mm),
        }
    }
}

/// The nearest point of an edge (or part of it) to a query point.
#[derive(Clone, Copy, Debug, PartialEq)]
pub struct EdgeFoot {
    /// Arc length of the foot point from the edge's start, mm.
    pub s_mm: f64,
    pub foot: YardPoint,
    /// Signed distance, positive to the left when facing increasing s, mm.
    pub lateral_mm: f64,
    /// Unsigned distance from the query point to the foot, mm.
    pub distance_mm: f64,
}

/// A piece of constant curvature rate starting at `s0_mm` along the edge.
#[derive(Clone, Debug, PartialEq)]
struct Piece {
    s0_mm: f64,
    length_mm: f64,
    start: Pose2,
    k0_per_mm: f64,
    /// dκ/ds, per mm².
    rate_per_mm2: f64,
    /// Poses every [`CLOTHOID_KNOT_MM`] from the piece's start; empty unless `rate_per_mm2 != 0`.
    knots: Vec<Pose2>,
}

impl Piece {
    fn new(segment: &Segment, s0_mm: f64, start: Pose2) -> Self {
        let length_mm = segment.length_mm();
        let (k0, k1) = segment.curvatures_per_mm();
        let rate = if length_mm > 0.0 {
            (k1 - k0) / length_mm
        } else {
            0.0
        };
        let mut piece = Piece {
            s0_mm,
            length_mm,
            start,
            k0_per_mm: k0,
            rate_per_mm2: rate,
            knots: Vec::new(),
        };
        if rate != 0.0 {
            let count = (length_mm / CLOTHOID_KNOT_MM).ceil() as usize;
            let mut knots = Vec::with_capacity(count + 1);
            let mut pose = start;
            knots.push(pose);
            for j in 1..=count {
                let u0 = (j - 1) as f64 * CLOTHOID_KNOT_MM;
                let u1 = (j as f64 * CLOTHOID_KNOT_MM).min(length_mm);
                pose = piece.integrate_from(pose, u0, u1 - u0);
                knots.push(pose);
            }
            piece.knots = knots;
        }
        piece
    }

    fn heading_at(&self, u: f64) -> f64 {
        self.start.heading_rad + self.k0_per_mm * u + 0.5 * self.rate_per_mm2 * u * u
    }

    fn curvature_at(&self, u: f64) -> f64 {
        self.k0_per_mm + self.rate_per_mm2 * u
    }

    /// The pose `du` further than `from`, which lies at `u_from` along the piece (clothoid only).
    fn integrate_from(&self, from: Pose2, u_from: f64, du: f64) -> Pose2 {
        let half = 0.5 * du;
        let mut dx = 0.0;
        let mut dy = 0.0;
        for (node, weight) in GAUSS_NODES.iter().zip(GAUSS_WEIGHTS) {
            let (sin, cos) = self.heading_at(u_from + half + half * node).sin_cos();
            dx += weight * cos;
            dy += weight * sin;
        }
        Pose2::new(
            from.at + Vec2::new(dx * half, dy * half),
            self.heading_at(u_from + du),
        )
    }

    fn pose_at(&self, u: f64) -> Pose2 {
        let u = u.clamp(0.0, self.length_mm);
        if self.rate_per_mm2 != 0.0 {
            let j = ((u / CLOTHOID_KNOT_MM).round() as usize).min(self.knots.len() - 1);
            let u_knot = j as f64 * CLOTHOID_KNOT_MM;
            return self.integrate_from(self.knots[j], u_knot, u - u_knot);
        }
        let theta0 = self.start.heading_rad;
        let k = self.k0_per_mm;
        if k == 0.0 {
            return Pose2::new(self.start.at + Vec2::from_angle(theta0) * u, theta0);
        }
        let theta = theta0 + k * u;
        let offset = Vec2::new(
            (theta.sin() - theta0.sin()) / k,
            (theta0.cos() - theta.cos()) / k,
        );
        Pose2::new(self.start.at + offset, theta)
    }

    /// The nearest point to `q` with u in `[u_lo, u_hi]`.
    fn project(&self, q: YardPoint, u_lo: f64, u_hi: f64) -> (f64, Pose2) {
        if self.rate_per_mm2 != 0.0 {
            return self.project_clothoid(q, u_lo, u_hi);
        }
        let u = if self.k0_per_mm == 0.0 {
            (q - self.start.at).dot(self.start.tangent())
        } else {
            self.arc_parameter(q, u_lo, u_hi)
        };
        let u = u.clamp(u_lo, u_hi);
        (u, self.pose_at(u))
    }

    /// Arc parameter of the point of the arc's circle nearest `q`, or the nearer end of `[u_lo, u_hi]`.
    fn arc_parameter(&self, q: YardPoint, u_lo: f64, u_hi: f64) -> f64 {
        let k = self.k0_per_mm;
        let centre = self.start.at + self.start.tangent().left_normal() * (1.0 / k);
        let from_centre = q - centre;
        if from_centre.norm_squared() == 0.0 {
            return u_lo;
        }
        let radial0 = self.start.at - centre;
        // Angle swept from the start in the direction of travel, in [0, 2π).
        let swept = (k.signum() * radial0.cross(from_centre).atan2(radial0.dot(from_centre)))
            .rem_euclid(std::f64::consts::TAU);
        let u = swept / k.abs();
        if (u_lo..=u_hi).contains(&u) {
            return u;
        }
        let d_lo = q.distance_to(self.pose_at(u_lo).at);
        let d_hi = q.distance_to(self.pose_at(u_hi).at);
        if d_lo <= d_hi { u_lo } else { u_hi }
    }

    fn project_clothoid(&self, q: YardPoint, u_lo: f64, u_hi: f64) -> (f64, Pose2) {
        let mut best_u = u_lo;
        let mut best_d2 = f64::INFINITY;
        for i in 0..=CLOTHOID_SEED_SAMPLES {
            let u = u_lo + (u_hi - u_lo) * i as f64 / CLOTHOID_SEED_SAMPLES as f64;
            let d2 = (self.pose_at(u).at - q).norm_squared();
            if d2 < best_d2 {
                best_d2 = d2;
                best_u = u;
            }
        }
        let mut u = best_u;
        for _ in 0..MAX_NEWTON_STEPS {
            let pose = self.pose_at(u);
            let to_point = pose.at - q;
            let tangent = pose.tangent();
            let slope = to_point.dot(tangent);
            let curvature_term = 1.0 + self.curvature_at(u) * to_point.dot(tangent.left_normal());
            // Far on the convex side the second derivative can vanish: fall back to a gradient step.
            let step = if curvature_term > 0.1 {
                slope / curvature_term
            } else {
                slope
            };
            let next = (u - step).clamp(u_lo, u_hi);
            let moved = (next - u).abs();
            u = next;
            if moved < PROJECTION_TOLERANCE_MM {
                break;
            }
        }
        let pose = self.pose_at(u);
        if (pose.at - q).norm_squared() <= best_d2 {
            (u, pose)
        } else {
            (best_u, self.pose_at(best_u))
        }
    }
}

/// The geometry of one edge: its pieces, from s = 0 at the edge's start to its length.
#[derive(Clone, Debug, PartialEq)]
pub struct EdgeGeometry {
    pieces: Vec<Piece>,
    length_mm: f64,
}

impl EdgeGeometry {
    /// Lays `segments` end to end from `start`.
    pub fn new(start: Pose2, segments: &[Segment]) -> Self {
        let mut pieces = Vec::with_capacity(segments.len());
        let mut pose = start;
        let mut s0 = 0.0;
        for segment in segments {
            let piece = Piece::new(segment, s0, pose);
            pose = piece.pose_at(piece.length_mm);
            s0 += piece.length_mm;
            pieces.push(piece);
        }
        Self {
            pieces,
            length_mm: s0,
        }
    }

    pub fn length_mm(&self) -> f64 {
        self.length_mm
    }

    fn piece_at(&self, s_mm: f64) -> (&Piece, f64) {
        let index = self
            .pieces
            .partition_point(|p| p.s0_mm + p.length_mm < s_mm)
            .min(self.pieces.len() - 1);
        let piece = &self.pieces[index];
        (piece, s_mm - piece.s0_mm)
    }

    /// Position and heading at `s_mm` (clamped to the edge).
    pub fn pose_at(&self, s_mm: f64) -> Pose2 {
        let (piece, u) = self.piece_at(s_mm.clamp(0.0, self.length_mm));
        piece.pose_at(u)
    }

    /// Signed curvature at `s_mm`, per mm (positive turns left).
    pub fn curvature_at(&self, s_mm: f64) -> f64 {
        let (piece, u) = self.piece_at(s_mm.clamp(0.0, self.length_mm));
        piece.curvature_at(u)
    }

    pub fn start_pose(&self) -> Pose2 {
        self.pose_at(0.0)
    }

    pub fn end_pose(&self) -> Pose2 {
        self.pose_at(self.length_mm)
    }

    /// The nearest point of the whole edge to `q`.
    pub fn project(&self, q: YardPoint) -> EdgeFoot {
        self.project_within(q, 0.0, self.length_mm)
    }

    /// The nearest point to `q` with s in `[s_lo_mm, s_hi_mm]`.
    pub fn project_within(&self, q: YardPoint, s_lo_mm: f64, s_hi_mm: f64) -> EdgeFoot {
        let s_lo = s_lo_mm.clamp(0.0, self.length_mm);
        let s_hi = s_hi_mm.clamp(s_lo, self.length_mm);
        let mut best: Option<(f64, Pose2, f64)> = None;
        for piece in &self.pieces {
            let u_lo = s_lo - piece.s0_mm;
            let u_hi = s_hi - piece.s0_mm;
            if u_hi < 0.0 || u_lo > piece.length_mm {
                continue;
            }
            let (u, pose) = piece.project(q, u_lo.max(0.0), u_hi.min(piece.length_mm));
            let d2 = (pose.at - q).norm_squared();
            if best.is_none_or(|(_, _, best_d2)| d2 < best_d2) {
                best = Some((piece.s0_mm + u, pose, d2));
            }
        }
        let (s_mm, pose) = match best {
            Some((s, pose, _)) => (s, pose),
            None => (s_lo, self.pose_at(s_lo)),
        };
        let offset = q - pose.at;
        EdgeFoot {
            s_mm,
            foot: pose.at,
            lateral_mm: offset.dot(pose.tangent().left_normal()),
            distance_mm: offset.norm(),
        }
    }

    /// Poses every `step_mm` or closer (at least both ends), for drawing and indexing.
    pub fn sample(&self, step_mm: f64) -> Vec<(f64, Pose2)> {
        let count = (self.length_mm / step_mm.max(1.0)).ceil().max(1.0) as usize;
        (0..=count)
            .map(|i| {
                let s = self.length_mm * i as f64 / count as f64;
                (s, self.pose_at(s))
            })
            .collect()
    }

    /// The heading change from start to end, wrapped into (−π, π].
    pub fn turn_rad(&self) -> f64 {
        wrap_angle(self.end_pose().heading_rad - self.start_pose().heading_rad)
    }
}

#[cfg(test)]
mod tests {
    use super::*;
    use proptest::prelude::*;
    use std::f64::consts::PI;

    fn close(a: f64, b: f64, tol: f64) -> bool {
        (a - b).abs() <= tol
    }

    fn clothoid_edge() -> EdgeGeometry {
        EdgeGeometry::new(
            Pose2::new(YardPoint::new(100.0, 200.0), 0.3),
            &[
                Segment::Straight { length_mm: 250.0 },
                Segment::Clothoid {
                    length_mm: 400.0,
                    start_curvature_per_mm: 0.0,
                    end_curvature_per_mm: 1.0 / 600.0,
                },
                Segment::Arc {
                    radius_mm: 600.0,
                    angle_rad: 0.5,
                },
                Segment::Clothoid {
                    length_mm: 300.0,
                    start_curvature_per_mm: 1.0 / 600.0,
                    end_curvature_per_mm: -1.0 / 1195.0,
                },
            ],
        )
    }

    #[test]
    fn arc_closes_a_circle() {
        let circle = EdgeGeometry::new(
            Pose2::new(YardPoint::new(0.0, 0.0), 0.0),
            &[Segment::Arc {
                radius_mm: 600.0,
                angle_rad: 2.0 * PI,
            }],
        );
        let end = circle.end_pose();
        assert!(end.at.distance_to(YardPoint::new(0.0, 0.0)) < 1e-9);
        let quarter = circle.pose_at(600.0 * PI / 2.0);
        assert!(quarter.at.distance_to(YardPoint::new(600.0, 600.0)) < 1e-9);
    }

    #[test]
    fn clothoid_matches_fine_numerical_integration() {
        // Euler integration with a tiny step as an independent oracle.
        let edge = clothoid_edge();
        let step = 0.001;
        let mut p = Vec2::new(100.0, 200.0);
        let mut s = 0.0;
        while s < edge.length_mm() - step / 2.0 {
            let heading = edge.pose_at(s + step / 2.0).heading_rad;
            p = p + Vec2::from_angle(heading) * step;
            s += step;
        }
        let end = edge.end_pose().at;
        assert!(
            close(end.x_mm, p.x, 1e-4) && close(end.y_mm, p.y, 1e-4),
            "{end:?} vs {p:?}"
        );
    }

    #[test]
    fn heading_is_continuous_across_pieces() {
        let edge = clothoid_edge();
        for s in [250.0, 650.0, 950.0] {
            let before = edge.pose_at(s - 1e-7);
            let after = edge.pose_at(s + 1e-7);
            assert!(before.at.distance_to(after.at) < 1e-5);
            assert!(close(before.heading_rad, after.heading_rad, 1e-8));
        }
    }

    #[test]
    fn projection_beyond_the_ends_clamps() {
        let line = EdgeGeometry::new(
            Pose2::new(YardPoint::new(0.0, 0.0), 0.0),
            &[Segment::Straight { length_mm: 100.0 }],
        );
        let foot = line.project(YardPoint::new(150.0, 10.0));
        assert_eq!(foot.s_mm, 100.0);
        assert!(close(foot.lateral_mm, 10.0, 1e-12));
        assert!(close(
            foot.distance_mm,
            (50.0f64 * 50.0 + 100.0).sqrt(),
            1e-9
        ));
    }

    fn geometries() -> Vec<EdgeGeometry> {
        vec![
            EdgeGeometry::new(
                Pose2::new(YardPoint::new(10.0, 20.0), 1.0),
                &[Segment::Straight { length_mm: 800.0 }],
            ),
            EdgeGeometry::new(
                Pose2::new(YardPoint::new(0.0, 0.0), -2.0),
                &[Segment::Arc {
                    radius_mm: 600.0,
                    angle_rad: -PI / 6.0,
                }],
            ),
            EdgeGeometry::new(
                Pose2::new(YardPoint::new(500.0, -40.0), 2.5),
                &[Segment::Arc {
                    radius_mm: 1195.0,
                    angle_rad: PI / 8.0,
                }],
            ),
            clothoid_edge(),
        ]
    }

    proptest! {
        #[test]
        fn a_point_on_the_curve_projects_to_itself(which in 0usize..4, frac in 0.0f64..=1.0) {
            let edge = &geometries()[which];
            let s = frac * edge.length_mm();
            let p = edge.pose_at(s).at;
            let foot = edge.project(p);
            prop_assert!(foot.distance_mm < 1e-6, "distance {}", foot.distance_mm);
            prop_assert!(foot.lateral_mm.abs() < 1e-6);
            prop_assert!(close(foot.s_mm, s, 1e-5), "s {} vs {}", foot.s_mm, s);
        }

        #[test]
        fn a_point_off_the_curve_projects_back_with_its_lateral(
            which in 0usize..4, frac in 0.001f64..0.999, d in -80.0f64..80.0,
        ) {
            let edge = &geometries()[which];
            let s = frac * edge.length_mm();
            let pose = edge.pose_at(s);
            let q = pose.at + pose.tangent().left_normal() * d;
            let foot = edge.project(q);
            prop_assert!(close(foot.lateral_mm, d, 1e-6), "lateral {} vs {}", foot.lateral_mm, d);
            prop_assert!(close(foot.s_mm, s, 1e-5), "s {} vs {}", foot.s_mm, s);
        }
    }
}
