//! A stand-in train driver for the first layer of the simulation: follows a braking curve to the
//! stopping point. The shunting-orders issue replaces it with the firmware bridge's own ATO code.

use super::plant::{MOTOR_LAG_S, PlantParams};

/// The share of the service deceleration the braking curve plans with; the rest absorbs the motor
/// lag and the disturbance.
const PLANNED_DECEL_SHARE: f64 = 0.75;
/// Gain from a speed error to a demanded acceleration, 1/s.
const SPEED_GAIN_PER_S: f64 = 4.0;
/// Within this distance of the stopping point, and this slow, the brake is applied to stand.
pub const STOP_WINDOW_MM: f64 = 0.5;
const STOP_CREEP_MM_PER_S: f64 = 6.0;
/// Speed the driver creeps at when standing short of the stopping point.
const CREEP_MM_PER_S: f64 = 15.0;

/// What the driver asks of the plant.
#[derive(Clone, Copy, Debug, PartialEq)]
pub enum DriverCommand {
    /// Demand this acceleration (negative brakes).
    Accelerate { mm_per_s2: f64 },
    /// Apply the brake and hold at a stand.
    Hold,
}

/// The speed allowed `remaining_mm` before the stopping point under `speed_limit_mm_per_s`, and
/// whether it is the braking curve (rather than a limit) that sets it.
///
/// The curve starts braking early by the distance the motor lag takes to bring the brake on.
pub fn curve_speed_mm_per_s(
    params: &PlantParams,
    remaining_mm: f64,
    speed_mm_per_s: f64,
    speed_limit_mm_per_s: f64,
) -> (f64, bool) {
    let decel = PLANNED_DECEL_SHARE * params.service_decel_mm_per_s2;
    let braking_room = (remaining_mm - speed_mm_per_s * MOTOR_LAG_S).max(0.0);
    let curve = (2.0 * decel * braking_room).sqrt();
    let creep = CREEP_MM_PER_S.min(remaining_mm.max(0.0) * SPEED_GAIN_PER_S);
    let limit = speed_limit_mm_per_s.min(params.max_speed_mm_per_s);
    let target = curve.max(creep).min(limit);
    (target, curve < limit && curve > creep)
}

/// One control decision, `remaining_mm` before the stopping point (negative when past it).
pub fn drive(
    params: &PlantParams,
    remaining_mm: f64,
    speed_mm_per_s: f64,
    speed_limit_mm_per_s: f64,
) -> DriverCommand {
    if remaining_mm <= STOP_WINDOW_MM && speed_mm_per_s <= STOP_CREEP_MM_PER_S {
        return DriverCommand::Hold;
    }
    if remaining_mm <= 0.0 {
        return DriverCommand::Accelerate {
            mm_per_s2: -params.service_decel_mm_per_s2,
        };
    }
    let (target, on_curve) =
        curve_speed_mm_per_s(params, remaining_mm, speed_mm_per_s, speed_limit_mm_per_s);
    // On the curve its deceleration is fed forward (in proportion, so a train below the curve is
    // not braked); the gain only trims.
    let feed_forward = if on_curve && target > 0.0 {
        -PLANNED_DECEL_SHARE
            * params.service_decel_mm_per_s2
            * (speed_mm_per_s / target).clamp(0.0, 1.0)
    } else {
        0.0
    };
    let demanded = feed_forward + SPEED_GAIN_PER_S * (target - speed_mm_per_s);
    DriverCommand::Accelerate {
        mm_per_s2: demanded.clamp(-params.service_decel_mm_per_s2, params.max_accel_mm_per_s2),
    }
}
