//! The one locomotive plant: longitudinal dynamics and wheel encoders.
//!
//! The motor follows the demanded acceleration with a first-order lag, limited by the traction
//! and brake limits; a slowly varying disturbance (motor ripple, gradients, rail joints) comes in from
//! a seeded random source the caller owns. The plant never moves backwards: it models speed along the
//! current direction of travel, which the yard reverses between moves.

use rand_chacha::ChaCha8Rng;

use crate::noise::standard_normal;

/// Time constant of the motor's response to a demanded acceleration.
pub const MOTOR_LAG_S: f64 = 0.15;
/// Correlation time of the disturbance.
const DISTURBANCE_CORRELATION_S: f64 = 1.0;
/// Emergency brake deceleration relative to the service deceleration.
pub const BRAKE_HEADROOM: f64 = 1.25;

#[derive(Clone, Copy, Debug, PartialEq)]
pub struct PlantParams {
    pub max_speed_mm_per_s: f64,
    pub max_accel_mm_per_s2: f64,
    pub service_decel_mm_per_s2: f64,
    /// Standard deviation of the disturbance acceleration.
    pub disturbance_mm_per_s2: f64,
    pub wheel_diameter_mm: f64,
    pub encoder_ticks_per_rev: u32,
}

impl PlantParams {
    /// Typical G-gauge figures around the given limits: 2 % disturbance, 32 mm wheels, 64 ticks.
    pub fn with_limits(
        max_speed_mm_per_s: f64,
        max_accel_mm_per_s2: f64,
        service_decel_mm_per_s2: f64,
    ) -> Self {
        Self {
            max_speed_mm_per_s,
            max_accel_mm_per_s2,
            service_decel_mm_per_s2,
            disturbance_mm_per_s2: 0.02 * max_accel_mm_per_s2,
            wheel_diameter_mm: 32.0,
            encoder_ticks_per_rev: 64,
        }
    }

    pub fn mm_per_tick(&self) -> f64 {
        std::f64::consts::PI * self.wheel_diameter_mm / f64::from(self.encoder_ticks_per_rev)
    }
}

/// The state of one locomotive's drive.
#[derive(Clone, Debug, PartialEq)]
pub struct LocoPlant {
    pub params: PlantParams,
    pub speed_mm_per_s: f64,
    pub accel_mm_per_s2: f64,
    disturbance_mm_per_s2: f64,
    /// Distance driven since the plant was made, mm (never decreases).
    pub odometer_mm: f64,
    /// Encoder ticks since the plant was made.
    pub encoder_ticks: u64,
}

impl LocoPlant {
    pub fn new(params: PlantParams) -> Self {
        Self {
            params,
            speed_mm_per_s: 0.0,
            accel_mm_per_s2: 0.0,
            disturbance_mm_per_s2: 0.0,
            odometer_mm: 0.0,
            encoder_ticks: 0,
        }
    }

    pub fn is_standing(&self) -> bool {
        self.speed_mm_per_s == 0.0
    }

    /// Advances `dt_s` under `demanded_mm_per_s2`; returns the distance driven, mm.
    pub fn step(&mut self, demanded_mm_per_s2: f64, dt_s: f64, rng: &mut ChaCha8Rng) -> f64 {
        let p = self.params;
        let demanded = demanded_mm_per_s2.clamp(
            -p.service_decel_mm_per_s2 * BRAKE_HEADROOM,
            p.max_accel_mm_per_s2,
        );
        let follow = 1.0 - (-dt_s / MOTOR_LAG_S).exp();
        self.accel_mm_per_s2 += (demanded - self.accel_mm_per_s2) * follow;
        if self.speed_mm_per_s > 0.0 || self.accel_mm_per_s2 > 0.0 {
            let keep = (-dt_s / DISTURBANCE_CORRELATION_S).exp();
            let kick = standard_normal(rng) * p.disturbance_mm_per_s2 * (1.0 - keep * keep).sqrt();
            self.disturbance_mm_per_s2 = self.disturbance_mm_per_s2 * keep + kick;
        }
        let accel = self.accel_mm_per_s2 + self.disturbance_mm_per_s2;
        let v0 = self.speed_mm_per_s;
        let v1 = (v0 + accel * dt_s).clamp(0.0, p.max_speed_mm_per_s);
        let ds = if v1 == 0.0 && v0 > 0.0 && accel < 0.0 {
            // Comes to a stand within the step.
            v0 * v0 / (2.0 * -accel)
        } else {
            0.5 * (v0 + v1) * dt_s
        };
        self.speed_mm_per_s = v1;
        if v1 == 0.0 && self.accel_mm_per_s2 < 0.0 {
            self.accel_mm_per_s2 = 0.0;
            self.disturbance_mm_per_s2 = 0.0;
        }
        self.odometer_mm += ds;
        self.encoder_ticks = (self.odometer_mm / p.mm_per_tick()).floor() as u64;
        ds
    }

    /// Holds the locomotive at a stand (the brake is applied).
    pub fn hold(&mut self) {
        self.speed_mm_per_s = 0.0;
        self.accel_mm_per_s2 = 0.0;
        self.disturbance_mm_per_s2 = 0.0;
    }
}

#[cfg(test)]
mod tests {
    use super::*;
    use rand::SeedableRng;

    #[test]
    fn accelerates_to_the_speed_limit_and_brakes_to_a_stand() {
        let mut rng = ChaCha8Rng::seed_from_u64(1);
        let mut plant = LocoPlant::new(PlantParams::with_limits(300.0, 150.0, 200.0));
        for _ in 0..10_000 {
            plant.step(150.0, 0.001, &mut rng);
        }
        assert_eq!(plant.speed_mm_per_s, 300.0);
        let mut braking = 0.0;
        for _ in 0..10_000 {
            braking += plant.step(-200.0, 0.001, &mut rng);
        }
        assert!(plant.is_standing());
        // v²/2b = 225 mm, plus the distance the motor lag adds (≈ v·τ).
        assert!((225.0..300.0).contains(&braking), "{braking}");
        assert_eq!(
            plant.encoder_ticks,
            (plant.odometer_mm / plant.params.mm_per_tick()).floor() as u64
        );
    }
}
