//! The messages between layers: what every sensor adapter produces and fusion consumes.

use std::fmt;

use serde::{Deserialize, Serialize};

use crate::geom::YardPoint;
use crate::time::Timestamp;

/// A locomotive, by the number the lab gives it.
#[derive(
    Clone,
    Copy,
    Debug,
    PartialEq,
    Eq,
    PartialOrd,
    Ord,
    Hash,
    Serialize,
    Deserialize,
    schemars::JsonSchema,
)]
#[serde(transparent)]
pub struct LocoId(pub u16);

impl fmt::Display for LocoId {
    fn fmt(&self, f: &mut fmt::Formatter<'_>) -> fmt::Result {
        write!(f, "loco {}", self.0)
    }
}

/// The positioning systems of the lab.
#[derive(
    Clone,
    Copy,
    Debug,
    PartialEq,
    Eq,
    PartialOrd,
    Ord,
    Hash,
    Serialize,
    Deserialize,
    schemars::JsonSchema,
)]
#[serde(rename_all = "snake_case")]
pub enum SensorSystem {
    /// A ceiling camera.
    Camera,
    /// The Marvelmind ultrasonic system (a hedge, or a locomotive's pair of hedges).
    Marvelmind,
    /// The locomotive's wheel encoders, reported in its status.
    Odometry,
}

impl SensorSystem {
    pub fn name(self) -> &'static str {
        match self {
            SensorSystem::Camera => "camera",
            SensorSystem::Marvelmind => "marvelmind",
            SensorSystem::Odometry => "odometry",
        }
    }
}

/// One sensor: its system and which instance of it (camera 0 or 1, hedge address, …).
#[derive(
    Clone,
    Copy,
    Debug,
    PartialEq,
    Eq,
    PartialOrd,
    Ord,
    Hash,
    Serialize,
    Deserialize,
    schemars::JsonSchema,
)]
pub struct SensorId {
    pub system: SensorSystem,
    pub instance: u8,
}

impl fmt::Display for SensorId {
    fn fmt(&self, f: &mut fmt::Formatter<'_>) -> fmt::Result {
        write!(f, "{}/{}", self.system.name(), self.instance)
    }
}

/// A symmetric 2×2 covariance in the yard frame, mm².
#[derive(Clone, Copy, Debug, Default, PartialEq, Serialize, Deserialize, schemars::JsonSchema)]
pub struct Cov2 {
    pub xx_mm2: f64,
    pub xy_mm2: f64,
    pub yy_mm2: f64,
}

impl Cov2 {
    /// An isotropic covariance of standard deviation `sigma_mm`.
    pub fn isotropic(sigma_mm: f64) -> Self {
        let var = sigma_mm * sigma_mm;
        Self {
            xx_mm2: var,
            xy_mm2: 0.0,
            yy_mm2: var,
        }
    }

    /// Symmetric positive semi-definite with finite entries.
    pub fn is_valid(&self) -> bool {
        let finite = self.xx_mm2.is_finite() && self.xy_mm2.is_finite() && self.yy_mm2.is_finite();
        finite
            && self.xx_mm2 >= 0.0
            && self.yy_mm2 >= 0.0
            && self.xx_mm2 * self.yy_mm2 - self.xy_mm2 * self.xy_mm2 >= 0.0
    }
}

/// What a measurement says.
#[derive(Clone, Copy, Debug, PartialEq, Serialize, Deserialize, schemars::JsonSchema)]
#[serde(rename_all = "snake_case")]
pub enum MeasurementKind {
    /// A position fix in the yard frame.
    Fix2d { xy: YardPoint, cov: Cov2 },
    /// Speed along the track (signed: positive in the locomotive's forward direction) and the
    /// distance travelled since the previous odometry measurement.
    Odometry { speed_mm_per_s: f64, ds_mm: f64 },
}

/// One measurement of one locomotive by one sensor.
#[derive(Clone, Copy, Debug, PartialEq, Serialize, Deserialize, schemars::JsonSchema)]
pub struct Measurement {
    pub loco: LocoId,
    pub sensor: SensorId,
    /// When the sensor captured it, on the run's clock.
    pub t_capture: Timestamp,
    /// When it reached the controller, on the run's clock.
    pub t_arrival: Timestamp,
    pub kind: MeasurementKind,
}

/// Why a measurement is refused before it reaches fusion.
#[derive(Clone, Copy, Debug, PartialEq, Eq, thiserror::Error)]
pub enum MeasurementFault {
    #[error("a value is NaN or infinite")]
    NotFinite,
    #[error("the covariance is not symmetric positive semi-definite")]
    BadCovariance,
    #[error("captured after it arrived")]
    CapturedAfterArrival,
}

impl Measurement {
    /// Checks what fusion relies on: finite values, a valid covariance, capture before arrival.
    pub fn check(&self) -> Result<(), MeasurementFault> {
        if self.t_capture > self.t_arrival {
            return Err(MeasurementFault::CapturedAfterArrival);
        }
        match self.kind {
            MeasurementKind::Fix2d { xy, cov } => {
                if !xy.is_finite() {
                    return Err(MeasurementFault::NotFinite);
                }
                if !cov.is_valid() {
                    return Err(MeasurementFault::BadCovariance);
                }
            }
            MeasurementKind::Odometry {
                speed_mm_per_s,
                ds_mm,
            } => {
                if !(speed_mm_per_s.is_finite() && ds_mm.is_finite()) {
                    return Err(MeasurementFault::NotFinite);
                }
            }
        }
        Ok(())
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    fn fix(x: f64, cov: Cov2) -> Measurement {
        Measurement {
            loco: LocoId(1),
            sensor: SensorId {
                system: SensorSystem::Marvelmind,
                instance: 7,
            },
            t_capture: Timestamp::from_ms(100),
            t_arrival: Timestamp::from_ms(160),
            kind: MeasurementKind::Fix2d {
                xy: YardPoint::new(x, 20.0),
                cov,
            },
        }
    }

    #[test]
    fn check_refuses_what_fusion_cannot_use() {
        assert_eq!(fix(10.0, Cov2::isotropic(20.0)).check(), Ok(()));
        assert_eq!(
            fix(f64::NAN, Cov2::isotropic(20.0)).check(),
            Err(MeasurementFault::NotFinite)
        );
        let bad = Cov2 {
            xx_mm2: 1.0,
            xy_mm2: 5.0,
            yy_mm2: 1.0,
        };
        assert_eq!(fix(10.0, bad).check(), Err(MeasurementFault::BadCovariance));
        let mut late = fix(10.0, Cov2::isotropic(1.0));
        late.t_capture = Timestamp::from_ms(200);
        assert_eq!(late.check(), Err(MeasurementFault::CapturedAfterArrival));
    }

    #[test]
    fn serde_round_trip() {
        let m = fix(12.5, Cov2::isotropic(3.0));
        let json = serde_json::to_string(&m).unwrap();
        assert_eq!(serde_json::from_str::<Measurement>(&json).unwrap(), m);
        assert_eq!(m.sensor.to_string(), "marvelmind/7");
    }
}
