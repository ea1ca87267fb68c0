//! Yard-frame geometry: points, vectors, poses and outlines, in millimetres and radians.
//!
//! The yard frame is right-handed: x along the long side of the plate, y across, z up, origin at a
//! plate corner. Transforms between frames are named `a_from_b`: they map coordinates in frame `b`
//! to frame `a`.

use std::f64::consts::{PI, TAU};
use std::ops::{Add, Mul, Neg, Sub};

use serde::{Deserialize, Serialize};

/// A position on the plate in the yard frame, mm.
#[derive(Clone, Copy, Debug, Default, PartialEq, Serialize, Deserialize, schemars::JsonSchema)]
pub struct YardPoint {
    pub x_mm: f64,
    pub y_mm: f64,
}

/// A displacement or direction in the yard frame, mm.
#[derive(Clone, Copy, Debug, Default, PartialEq, Serialize, Deserialize)]
pub struct Vec2 {
    pub x: f64,
    pub y: f64,
}

/// A position with a heading (radians, counter-clockwise from +x).
#[derive(Clone, Copy, Debug, Default, PartialEq, Serialize, Deserialize)]
pub struct Pose2 {
    pub at: YardPoint,
    pub heading_rad: f64,
}

/// A 3-D position in the yard frame (z up from the plate surface), mm.
#[derive(Clone, Copy, Debug, Default, PartialEq, Serialize, Deserialize)]
pub struct YardPoint3 {
    pub x_mm: f64,
    pub y_mm: f64,
    pub z_mm: f64,
}

impl YardPoint {
    pub const fn new(x_mm: f64, y_mm: f64) -> Self {
        Self { x_mm, y_mm }
    }

    pub fn distance_to(self, other: YardPoint) -> f64 {
        (self - other).norm()
    }

    pub fn is_finite(self) -> bool {
        self.x_mm.is_finite() && self.y_mm.is_finite()
    }
}

impl Vec2 {
    pub const fn new(x: f64, y: f64) -> Self {
        Self { x, y }
    }

    /// The unit vector at `angle_rad` from +x.
    pub fn from_angle(angle_rad: f64) -> Self {
        let (sin, cos) = angle_rad.sin_cos();
        Self { x: cos, y: sin }
    }

    pub fn dot(self, other: Vec2) -> f64 {
        self.x * other.x + self.y * other.y
    }

    /// The z component of the 3-D cross product: positive when `other` lies to the left of `self`.
    pub fn cross(self, other: Vec2) -> f64 {
        self.x * other.y - self.y * other.x
    }

    pub fn norm(self) -> f64 {
        self.x.hypot(self.y)
    }

    pub fn norm_squared(self) -> f64 {
        self.dot(self)
    }

    /// This vector turned 90° counter-clockwise (to the left).
    pub fn left_normal(self) -> Vec2 {
        Vec2 {
            x: -self.y,
            y: self.x,
        }
    }

    pub fn angle_rad(self) -> f64 {
        self.y.atan2(self.x)
    }
}

impl Pose2 {
    pub const fn new(at: YardPoint, heading_rad: f64) -> Self {
        Self { at, heading_rad }
    }

    pub fn tangent(&self) -> Vec2 {
        Vec2::from_angle(self.heading_rad)
    }
}

impl Add<Vec2> for YardPoint {
    type Output = YardPoint;
    fn add(self, v: Vec2) -> YardPoint {
        YardPoint::new(self.x_mm + v.x, self.y_mm + v.y)
    }
}

impl Sub<Vec2> for YardPoint {
    type Output = YardPoint;
    fn sub(self, v: Vec2) -> YardPoint {
        YardPoint::new(self.x_mm - v.x, self.y_mm - v.y)
    }
}

impl Sub for YardPoint {
    type Output = Vec2;
    fn sub(self, other: YardPoint) -> Vec2 {
        Vec2::new(self.x_mm - other.x_mm, self.y_mm - other.y_mm)
    }
}

impl Add for Vec2 {
    type Output = Vec2;
    fn add(self, other: Vec2) -> Vec2 {
        Vec2::new(self.x + other.x, self.y + other.y)
    }
}

impl Sub for Vec2 {
    type Output = Vec2;
    fn sub(self, other: Vec2) -> Vec2 {
        Vec2::new(self.x - other.x, self.y - other.y)
    }
}

impl Mul<f64> for Vec2 {
    type Output = Vec2;
    fn mul(self, k: f64) -> Vec2 {
        Vec2::new(self.x * k, self.y * k)
    }
}

impl Neg for Vec2 {
    type Output = Vec2;
    fn neg(self) -> Vec2 {
        Vec2::new(-self.x, -self.y)
    }
}

/// `angle_rad` wrapped into (−π, π].
pub fn wrap_angle(angle_rad: f64) -> f64 {
    let wrapped = angle_rad.rem_euclid(TAU);
    if wrapped > PI { wrapped - TAU } else { wrapped }
}

/// The smallest angle between two directions, ignoring which way along the line they point: in [0, π/2].
pub fn axis_angle_between(a_rad: f64, b_rad: f64) -> f64 {
    let d = wrap_angle(a_rad - b_rad).abs();
    d.min(PI - d)
}

/// A simple polygon in the yard frame (the plate's or the room's outline).
#[derive(Clone, Debug, PartialEq, Serialize, Deserialize)]
pub struct Outline {
    pub vertices: Vec<YardPoint>,
}

impl Outline {
    /// Whether `p` lies inside or on the outline (even-odd rule).
    pub fn contains(&self, p: YardPoint) -> bool {
        let n = self.vertices.len();
        let mut inside = false;
        for i in 0..n {
            let a = self.vertices[i];
            let b = self.vertices[(i + 1) % n];
            if distance_to_segment(p, a, b) == 0.0 {
                return true;
            }
            if (a.y_mm > p.y_mm) != (b.y_mm > p.y_mm) {
                let x_cross = a.x_mm + (p.y_mm - a.y_mm) / (b.y_mm - a.y_mm) * (b.x_mm - a.x_mm);
                if p.x_mm < x_cross {
                    inside = !inside;
                }
            }
        }
        inside
    }

    /// The distance from `p` to the outline's boundary, mm.
    pub fn distance_to_boundary(&self, p: YardPoint) -> f64 {
        let n = self.vertices.len();
        (0..n)
            .map(|i| distance_to_segment(p, self.vertices[i], self.vertices[(i + 1) % n]))
            .fold(f64::INFINITY, f64::min)
    }

    /// The axis-aligned bounds `(min, max)`; `None` for an empty outline.
    pub fn bounds(&self) -> Option<(YardPoint, YardPoint)> {
        let first = *self.vertices.first()?;
        Some(self.vertices.iter().fold((first, first), |(lo, hi), v| {
            (
                YardPoint::new(lo.x_mm.min(v.x_mm), lo.y_mm.min(v.y_mm)),
                YardPoint::new(hi.x_mm.max(v.x_mm), hi.y_mm.max(v.y_mm)),
            )
        }))
    }

    /// The enclosed area, mm² (shoelace formula).
    pub fn area_mm2(&self) -> f64 {
        let n = self.vertices.len();
        let twice: f64 = (0..n)
            .map(|i| {
                let a = self.vertices[i];
                let b = self.vertices[(i + 1) % n];
                a.x_mm * b.y_mm - b.x_mm * a.y_mm
            })
            .sum();
        twice.abs() / 2.0
    }
}

/// The distance from `p` to the segment `a`–`b`, mm.
pub fn distance_to_segment(p: YardPoint, a: YardPoint, b: YardPoint) -> f64 {
    let ab = b - a;
    let len2 = ab.norm_squared();
    let t = if len2 > 0.0 {
        ((p - a).dot(ab) / len2).clamp(0.0, 1.0)
    } else {
        0.0
    };
    p.distance_to(a + ab * t)
}

#[cfg(test)]
mod tests {
    use super::*;

    fn square() -> Outline {
        Outline {
            vertices: vec![
                YardPoint::new(0.0, 0.0),
                YardPoint::new(10.0, 0.0),
                YardPoint::new(10.0, 10.0),
                YardPoint::new(0.0, 10.0),
            ],
        }
    }

    #[test]
    fn outline_contains_and_distance() {
        let sq = square();
        assert!(sq.contains(YardPoint::new(5.0, 5.0)));
        assert!(sq.contains(YardPoint::new(10.0, 5.0)));
        assert!(!sq.contains(YardPoint::new(11.0, 5.0)));
        assert_eq!(sq.distance_to_boundary(YardPoint::new(13.0, 5.0)), 3.0);
        assert_eq!(sq.area_mm2(), 100.0);
    }

    #[test]
    fn angles_wrap() {
        assert!((wrap_angle(3.0 * PI) - PI).abs() < 1e-12);
        assert!((wrap_angle(-PI / 2.0 - TAU) + PI / 2.0).abs() < 1e-12);
        assert!(axis_angle_between(0.0, PI) < 1e-12);
        assert!((axis_angle_between(0.0, PI / 2.0) - PI / 2.0).abs() < 1e-12);
    }

    #[test]
    fn left_normal_points_left() {
        let t = Vec2::from_angle(0.3);
        assert!(t.cross(t.left_normal()) > 0.0);
    }
}
