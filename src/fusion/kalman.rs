//! The along-track Kalman filter of one hypothesis: state `x = [s, v]` (arc length along an edge,
//! mm, and its rate, mm/s), a constant-velocity model driven by white acceleration noise, and the two
//! measurement models fusion uses — a 2-D fix through the track's tangent, and a speed.
//!
//! Updates use the Joseph form `P⁺ = (I − KH) P (I − KH)ᵀ + K R Kᵀ`, which keeps `P` symmetric
//! positive semi-definite for any gain, and `P` is re-symmetrised after every step (Bar-Shalom, Li
//! and Kirubarajan, *Estimation with Applications to Tracking and Navigation*, § 5.2.3).

use serde::{Deserialize, Serialize};

use crate::geom::Vec2;

/// The state `[s, v]` and its covariance.
#[derive(Clone, Copy, Debug, PartialEq, Serialize, Deserialize)]
pub struct AlongState {
    /// Arc length along the edge, mm.
    pub s_mm: f64,
    /// Rate of `s`, mm/s (negative when running towards decreasing s).
    pub v_mm_per_s: f64,
    /// Covariance `[[P_ss, P_sv], [P_sv, P_vv]]` (mm², mm²/s, mm²/s²).
    pub p: [[f64; 2]; 2],
}

/// What an update did: the squared Mahalanobis distance of the innovation and the log-likelihood
/// of the measurement under this hypothesis.
#[derive(Clone, Copy, Debug, PartialEq)]
pub struct Innovation {
    /// Normalised innovation squared `yᵀ S⁻¹ y`.
    pub nis: f64,
    /// `ln N(y; 0, S)`.
    pub log_likelihood: f64,
}

impl AlongState {
    /// A state at `s_mm` standing still, with standard deviations `sigma_s_mm` and `sigma_v_mm_per_s`.
    pub fn new(s_mm: f64, v_mm_per_s: f64, sigma_s_mm: f64, sigma_v_mm_per_s: f64) -> Self {
        Self {
            s_mm,
            v_mm_per_s,
            p: [
                [sigma_s_mm * sigma_s_mm, 0.0],
                [0.0, sigma_v_mm_per_s * sigma_v_mm_per_s],
            ],
        }
    }

    /// Propagates by `dt_s` under white acceleration noise of spectral density `q` (mm²/s³):
    /// `F = [[1, dt], [0, 1]]`, `Q = q [[dt³/3, dt²/2], [dt²/2, dt]]`.
    pub fn predict(&mut self, dt_s: f64, q_mm2_per_s3: f64) {
        if dt_s <= 0.0 {
            return;
        }
        let [[pss, psv], [_, pvv]] = self.p;
        self.s_mm += self.v_mm_per_s * dt_s;
        let dt2 = dt_s * dt_s;
        let pss = pss + 2.0 * dt_s * psv + dt2 * pvv + q_mm2_per_s3 * dt2 * dt_s / 3.0;
        let psv = psv + dt_s * pvv + q_mm2_per_s3 * dt2 / 2.0;
        let pvv = pvv + q_mm2_per_s3 * dt_s;
        self.p = [[pss, psv], [psv, pvv]];
    }

    /// The innovation of a 2-D fix `residual = z − p(s)` (mm) taken where the track's unit tangent
    /// is `tangent` (`H = [tangent, 0]`), with the fix's covariance `r` (mm²): `(nis, S)` without
    /// changing the state, for gating.
    pub fn fix_innovation(&self, residual: Vec2, tangent: Vec2, r: [[f64; 2]; 2]) -> Innovation {
        let s = self.fix_innovation_cov(tangent, r);
        gaussian_2d(residual, s)
    }

    fn fix_innovation_cov(&self, tangent: Vec2, r: [[f64; 2]; 2]) -> [[f64; 2]; 2] {
        let pss = self.p[0][0];
        let (tx, ty) = (tangent.x, tangent.y);
        [
            [pss * tx * tx + r[0][0], pss * tx * ty + r[0][1]],
            [pss * tx * ty + r[1][0], pss * ty * ty + r[1][1]],
        ]
    }

    /// Fuses a 2-D fix (see [`Self::fix_innovation`]) in Joseph form.
    pub fn update_fix(&mut self, residual: Vec2, tangent: Vec2, r: [[f64; 2]; 2]) -> Innovation {
        let s = self.fix_innovation_cov(tangent, r);
        let innovation = gaussian_2d(residual, s);
        let Some(s_inv) = inverse_2x2(s) else {
            return innovation;
        };
        let [[pss, psv], _] = self.p;
        let (tx, ty) = (tangent.x, tangent.y);
        // P Hᵀ: rows (s, v), columns (x, y).
        let pht = [[pss * tx, pss * ty], [psv * tx, psv * ty]];
        let k = mul_2x2(pht, s_inv);
        self.s_mm += k[0][0] * residual.x + k[0][1] * residual.y;
        self.v_mm_per_s += k[1][0] * residual.x + k[1][1] * residual.y;
        // I − K H, where H = [[tx, 0], [ty, 0]].
        let a = [
            [1.0 - (k[0][0] * tx + k[0][1] * ty), 0.0],
            [-(k[1][0] * tx + k[1][1] * ty), 1.0],
        ];
        self.p = add_2x2(sandwich(a, self.p), sandwich(k, r));
        self.symmetrise();
        innovation
    }

    /// The innovation of a measurement of `v` scaled by `sign` (the speed along the locomotive's
    /// forward direction): `H = [0, sign]`, variance `r` (mm²/s²).
    pub fn speed_innovation(&self, z_mm_per_s: f64, sign: f64, r: f64) -> (f64, Innovation) {
        let y = z_mm_per_s - sign * self.v_mm_per_s;
        let s = self.p[1][1] + r;
        (y, gaussian_1d(y, s))
    }

    /// Fuses a speed measurement (see [`Self::speed_innovation`]) in Joseph form.
    pub fn update_speed(&mut self, z_mm_per_s: f64, sign: f64, r: f64) -> Innovation {
        let (y, innovation) = self.speed_innovation(z_mm_per_s, sign, r);
        let s = self.p[1][1] + r;
        if s <= 0.0 {
            return innovation;
        }
        let [[_, psv], [_, pvv]] = self.p;
        let k = [psv * sign / s, pvv * sign / s];
        self.s_mm += k[0] * y;
        self.v_mm_per_s += k[1] * y;
        // I − K H with H = [0, sign].
        let a = [[1.0, -k[0] * sign], [0.0, 1.0 - k[1] * sign]];
        let krk = [
            [k[0] * k[0] * r, k[0] * k[1] * r],
            [k[0] * k[1] * r, k[1] * k[1] * r],
        ];
        self.p = add_2x2(sandwich(a, self.p), krk);
        self.symmetrise();
        innovation
    }

    /// Mirrors the state onto an edge that runs the other way (`s → offset − s`, `v → −v`); the
    /// Jacobian `−I` leaves `P` as it is.
    pub fn mirrored(&self, offset_mm: f64) -> Self {
        Self {
            s_mm: offset_mm - self.s_mm,
            v_mm_per_s: -self.v_mm_per_s,
            p: self.p,
        }
    }

    /// Standard deviation of `s`, mm.
    pub fn sigma_s_mm(&self) -> f64 {
        self.p[0][0].max(0.0).sqrt()
    }

    /// Whether `P` is symmetric positive semi-definite with finite entries.
    pub fn is_psd(&self) -> bool {
        let [[a, b], [c, d]] = self.p;
        [a, b, c, d, self.s_mm, self.v_mm_per_s]
            .iter()
            .all(|x| x.is_finite())
            && b == c
            && a >= 0.0
            && d >= 0.0
            && a * d - b * c >= -1e-9 * (a * d).abs()
    }

    fn symmetrise(&mut self) {
        let off = 0.5 * (self.p[0][1] + self.p[1][0]);
        self.p[0][1] = off;
        self.p[1][0] = off;
        self.p[0][0] = self.p[0][0].max(0.0);
        self.p[1][1] = self.p[1][1].max(0.0);
    }
}

/// `ln 2π`.
const LN_2PI: f64 = 1.837_877_066_409_345_5;

fn gaussian_2d(y: Vec2, s: [[f64; 2]; 2]) -> Innovation {
    let det = s[0][0] * s[1][1] - s[0][1] * s[1][0];
    let Some(s_inv) = inverse_2x2(s) else {
        return Innovation {
            nis: f64::INFINITY,
            log_likelihood: f64::NEG_INFINITY,
        };
    };
    let (yx, yy) = (y.x, y.y);
    let nis =
        yx * (s_inv[0][0] * yx + s_inv[0][1] * yy) + yy * (s_inv[1][0] * yx + s_inv[1][1] * yy);
    Innovation {
        nis,
        log_likelihood: -0.5 * (nis + det.ln()) - LN_2PI,
    }
}

fn gaussian_1d(y: f64, s: f64) -> Innovation {
    if s <= 0.0 || !s.is_finite() {
        return Innovation {
            nis: f64::INFINITY,
            log_likelihood: f64::NEG_INFINITY,
        };
    }
    let nis = y * y / s;
    Innovation {
        nis,
        log_likelihood: -0.5 * (nis + s.ln() + LN_2PI),
    }
}

fn inverse_2x2(m: [[f64; 2]; 2]) -> Option<[[f64; 2]; 2]> {
    let det = m[0][0] * m[1][1] - m[0][1] * m[1][0];
    (det > 0.0 && det.is_finite()).then(|| {
        [
            [m[1][1] / det, -m[0][1] / det],
            [-m[1][0] / det, m[0][0] / det],
        ]
    })
}

fn mul_2x2(a: [[f64; 2]; 2], b: [[f64; 2]; 2]) -> [[f64; 2]; 2] {
    [
        [
            a[0][0] * b[0][0] + a[0][1] * b[1][0],
            a[0][0] * b[0][1] + a[0][1] * b[1][1],
        ],
        [
            a[1][0] * b[0][0] + a[1][1] * b[1][0],
            a[1][0] * b[0][1] + a[1][1] * b[1][1],
        ],
    ]
}

fn transpose(a: [[f64; 2]; 2]) -> [[f64; 2]; 2] {
    [[a[0][0], a[1][0]], [a[0][1], a[1][1]]]
}

/// `A M Aᵀ`.
fn sandwich(a: [[f64; 2]; 2], m: [[f64; 2]; 2]) -> [[f64; 2]; 2] {
    mul_2x2(mul_2x2(a, m), transpose(a))
}

fn add_2x2(a: [[f64; 2]; 2], b: [[f64; 2]; 2]) -> [[f64; 2]; 2] {
    [
        [a[0][0] + b[0][0], a[0][1] + b[0][1]],
        [a[1][0] + b[1][0], a[1][1] + b[1][1]],
    ]
}

#[cfg(test)]
#[allow(
    clippy::unwrap_used,
    reason = "a test fails loudly on the first surprise"
)]
mod tests {
    use proptest::prelude::*;

    use super::*;

    const EAST: Vec2 = Vec2 { x: 1.0, y: 0.0 };

    #[test]
    fn a_fix_on_a_straight_moves_s_by_the_along_residual_only() {
        let mut x = AlongState::new(100.0, 0.0, 10.0, 1.0);
        let r = [[100.0, 0.0], [0.0, 100.0]];
        // 10 mm ahead and 30 mm to the side: the lateral part says nothing about s.
        x.update_fix(Vec2::new(10.0, 30.0), EAST, r);
        assert!((x.s_mm - 105.0).abs() < 1e-12, "{}", x.s_mm);
        assert!((x.p[0][0] - 50.0).abs() < 1e-9);
    }

    #[test]
    fn the_joseph_form_equals_the_simple_form_with_the_optimal_gain() {
        let mut x = AlongState::new(0.0, 50.0, 8.0, 20.0);
        x.predict(0.1, 4.0e4);
        let before = x;
        x.update_speed(55.0, 1.0, 4.0);
        // (I − KH) P for the 1-D speed update.
        let s = before.p[1][1] + 4.0;
        let k = [before.p[0][1] / s, before.p[1][1] / s];
        let simple_pvv = (1.0 - k[1]) * before.p[1][1];
        let simple_pss = before.p[0][0] - k[0] * before.p[1][0];
        assert!((x.p[1][1] - simple_pvv).abs() < 1e-9);
        assert!((x.p[0][0] - simple_pss).abs() < 1e-9);
    }

    #[test]
    fn a_measurement_far_outside_the_covariance_has_a_large_nis() {
        let x = AlongState::new(0.0, 0.0, 1.0, 1.0);
        let near = x.fix_innovation(Vec2::new(1.0, 0.0), EAST, [[1.0, 0.0], [0.0, 1.0]]);
        let far = x.fix_innovation(Vec2::new(0.0, 50.0), EAST, [[1.0, 0.0], [0.0, 1.0]]);
        assert!((near.nis - 0.5).abs() < 1e-12);
        assert!((far.nis - 2500.0).abs() < 1e-9);
        assert!(far.log_likelihood < near.log_likelihood);
    }

    #[test]
    fn mirroring_keeps_the_covariance() {
        let x = AlongState::new(30.0, 40.0, 3.0, 2.0);
        let m = x.mirrored(100.0);
        assert_eq!((m.s_mm, m.v_mm_per_s, m.p), (70.0, -40.0, x.p));
    }

    fn step() -> impl Strategy<Value = (u8, f64, f64, f64, f64)> {
        (
            0u8..3,
            1e-3f64..0.5,
            -200.0f64..200.0,
            -200.0f64..200.0,
            -1.0f64..1.0,
        )
    }

    proptest! {
        /// Whatever the sequence of predictions and updates, `P` stays symmetric positive
        /// semi-definite.
        #[test]
        fn covariance_stays_symmetric_positive_semi_definite(
            steps in proptest::collection::vec(step(), 1..60),
            sigma in 0.01f64..100.0,
        ) {
            let mut x = AlongState::new(0.0, 0.0, sigma, sigma);
            for (kind, dt, a, b, angle) in steps {
                match kind {
                    0 => x.predict(dt, 1e4 * dt),
                    1 => {
                        let r = [[1.0 + a.abs(), 0.3], [0.3, 1.0 + b.abs()]];
                        x.update_fix(Vec2::new(a, b), Vec2::from_angle(angle * 3.0), r);
                    }
                    _ => {
                        x.update_speed(a, if b > 0.0 { 1.0 } else { -1.0 }, dt * 10.0);
                    }
                }
                prop_assert!(x.is_psd(), "{x:?}");
            }
        }
    }
}
