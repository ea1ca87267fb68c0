//! The seed's pre-filter of Marvelmind fixes, made explicit and counted, and the combination of a
//! locomotive's two hedges into one position and heading.
//!
//! The seed's reader dropped fixes for packet loss, plausibility (inside the room) and consistency
//! (a jump against the speed), which left about 85 Hz of the 100 Hz stream (docs/lab.md). Here each
//! of those is a [`Reason`] with its numbers, and a [`PreFilter`] counts every verdict.
//!
//! Fixes are in the yard frame: the caller applies the registration
//! (`registration::Registration::apply_xy`) before the filter. One [`PreFilter`] runs per hedge
//! address.

use serde::{Deserialize, Serialize};

use crate::geom::{Outline, Vec2, YardPoint};
use crate::time::{Duration, Timestamp};

/// Default for [`PreFilterConfig::outside_margin_mm`]: a hedge rides above the locomotive's body,
/// which overhangs the track, and a sound fix is off by up to the seed's measured 60 mm
/// ([`DEFAULT_JUMP_TOLERANCE_MM`]); 100 mm covers both with room for the plate outline's own
/// picking error, while a wall reflection or doubled echo, which lands metres away, is still caught.
pub const DEFAULT_OUTSIDE_MARGIN_MM: f64 = 100.0;

/// Default for [`PreFilterConfig::max_speed_mm_per_s`]: the locomotives' configured top speed
/// (`max_speed_mm_per_s = 350.0` for both in lab.example.toml). Set it from the locomotive.
pub const DEFAULT_MAX_SPEED_MM_PER_S: f64 = 350.0;

/// Default for [`PreFilterConfig::jump_tolerance_mm`]: how far two fixes of a standing hedge may
/// lie apart. docs/lab.md gives ±20 mm ranging and a ~20 mm mean dynamic error; the difference of
/// two fixes adds the errors of both, 20 + 20 + 20 mm = 60 mm, which is also the largest dynamic
/// lateral deviation the seed measured with Marvelmind (60 mm).
pub const DEFAULT_JUMP_TOLERANCE_MM: f64 = 60.0;

/// Default for [`PreFilterConfig::reacquire_after`]: eight consecutive jump rejections are one
/// second of an unpaired hedge's ultrasonic fixes (two hedges share 16 Hz, so about 8 Hz each,
/// docs/marvelmind-protocol.md) and half a second of a paired one. A reflection rarely persists that
/// long; a real displacement (a locomotive lifted and set down, or a bad first fix) is accepted
/// after it. Counted in fixes: for the 100 Hz IMU-interpolated stream, scale it up (about 100).
pub const DEFAULT_REACQUIRE_AFTER: u32 = 8;

/// Default `max_skew` of [`HedgePair::combine`]: unpaired hedges alternate in the 16 Hz cycle, so
/// the latest fixes of the two are one slot (62.5 ms) apart; 100 ms admits that slot with jitter but
/// not a missed one (125 ms). At 350 mm/s the hedges move 35 mm in 100 ms, which shifts the midpoint
/// by at most 17.5 mm along the track, below the fixes' own error.
pub const DEFAULT_MAX_SKEW: Duration = Duration::from_ms(100);

/// Closest two unpaired hedges may be measured to each other and still give a heading, mm.
pub const MIN_HEDGE_SEPARATION_MM: f64 = 1.0;

/// One hedge fix in the yard frame.
#[derive(Clone, Copy, Debug, PartialEq, Serialize, Deserialize)]
pub struct HedgeFix {
    /// Capture time on the run's clock.
    pub t: Timestamp,
    pub address: u8,
    pub xy: YardPoint,
    pub z_mm: f64,
    pub fix_available: bool,
    /// Yard heading (counter-clockwise from +x) of the line from the rear hedge to the front hedge
    /// of a paired hedge pair, its zero direction calibrated; `None` without pairing.
    pub pair_heading_rad: Option<f64>,
    /// `xy` is the centre of a paired hedge pair (the midpoint of its two hedges).
    pub is_pair_centre: bool,
}

impl HedgeFix {
    fn coordinates_are_finite(&self) -> bool {
        self.xy.is_finite() && self.z_mm.is_finite()
    }
}

/// The pre-filter's settings for one hedge.
#[derive(Clone, Debug, PartialEq, Serialize, Deserialize)]
#[serde(deny_unknown_fields)]
pub struct PreFilterConfig {
    /// The plate (or room) outline fixes must lie in.
    pub plate: Outline,
    /// How far outside `plate` a fix may lie, mm.
    pub outside_margin_mm: f64,
    /// The fastest the hedge can move, mm/s.
    pub max_speed_mm_per_s: f64,
    /// Distance two fixes may lie apart beyond what `max_speed_mm_per_s` explains, mm.
    pub jump_tolerance_mm: f64,
    /// Consecutive jump rejections after which the next fix is accepted whatever its jump, and
    /// becomes the reference of later checks. 0 turns the jump check off.
    pub reacquire_after: u32,
}

impl PreFilterConfig {
    /// The defaults above, for `plate`.
    pub fn with_defaults(plate: Outline) -> Self {
        Self {
            plate,
            outside_margin_mm: DEFAULT_OUTSIDE_MARGIN_MM,
            max_speed_mm_per_s: DEFAULT_MAX_SPEED_MM_PER_S,
            jump_tolerance_mm: DEFAULT_JUMP_TOLERANCE_MM,
            reacquire_after: DEFAULT_REACQUIRE_AFTER,
        }
    }
}

/// A pre-filter setting that cannot work.
#[derive(Clone, Debug, PartialEq, thiserror::Error)]
pub enum PreFilterConfigError {
    #[error("the plate outline has {found} vertices; at least {needed} are needed")]
    PlateTooSmall { found: usize, needed: usize },
    #[error("plate vertex {index} is not finite")]
    PlateNotFinite { index: usize },
    #[error("{field} = {value}: {expected}")]
    BadValue {
        field: &'static str,
        value: f64,
        expected: &'static str,
    },
}

/// Why a fix was rejected.
#[derive(Clone, Copy, Debug, PartialEq, Serialize)]
#[serde(rename_all = "snake_case")]
pub enum Reason {
    /// The hedge reported no fix, or a coordinate is not a finite number (NaN or infinite): either
    /// way there is no position.
    NoFix,
    /// The fix lies `distance_mm` outside the plate, more than the margin.
    OutsidePlate { distance_mm: f64 },
    /// The fix lies `jump_mm` from the last accepted one, more than the `allowed_mm` that the
    /// elapsed time at top speed plus the tolerance explain.
    Jump { jump_mm: f64, allowed_mm: f64 },
    /// The fix was captured `behind` before the last accepted one: a reordered or restamped packet.
    /// It is dropped rather than checked against a future position.
    OutOfOrder { behind: Duration },
}

/// The pre-filter's decision on one fix.
#[derive(Clone, Copy, Debug, PartialEq, Serialize)]
#[serde(rename_all = "snake_case")]
pub enum Verdict {
    Accepted,
    Rejected(Reason),
}

/// Rejected fixes by reason.
#[derive(Clone, Copy, Debug, Default, PartialEq, Eq, Serialize)]
#[serde(rename_all = "snake_case")]
pub struct Rejections {
    pub no_fix: u64,
    pub outside_plate: u64,
    pub jump: u64,
    pub out_of_order: u64,
}

impl Rejections {
    pub fn total(&self) -> u64 {
        self.no_fix + self.outside_plate + self.jump + self.out_of_order
    }
}

/// Every verdict of one pre-filter, counted.
#[derive(Clone, Copy, Debug, Default, PartialEq, Eq, Serialize)]
#[serde(rename_all = "snake_case")]
pub struct PreFilterCounts {
    /// Accepted fixes, reacquisitions included.
    pub accepted: u64,
    /// Fixes accepted despite a jump, after `reacquire_after` consecutive jump rejections.
    pub reacquisitions: u64,
    pub rejections: Rejections,
}

/// The pre-filter of one hedge's fixes.
#[derive(Clone, Debug)]
pub struct PreFilter {
    config: PreFilterConfig,
    last_accepted: Option<HedgeFix>,
    /// Jump rejections since the last accepted fix. Other rejections neither add to it nor reset it.
    consecutive_jumps: u32,
    counts: PreFilterCounts,
}

/// Vertices a plate outline needs.
const MIN_PLATE_VERTICES: usize = 3;

impl PreFilter {
    pub fn new(config: PreFilterConfig) -> Result<Self, PreFilterConfigError> {
        let found = config.plate.vertices.len();
        if found < MIN_PLATE_VERTICES {
            return Err(PreFilterConfigError::PlateTooSmall {
                found,
                needed: MIN_PLATE_VERTICES,
            });
        }
        if let Some(index) = config.plate.vertices.iter().position(|v| !v.is_finite()) {
            return Err(PreFilterConfigError::PlateNotFinite { index });
        }
        let checks = [
            ("outside_margin_mm", config.outside_margin_mm, false),
            ("max_speed_mm_per_s", config.max_speed_mm_per_s, true),
            ("jump_tolerance_mm", config.jump_tolerance_mm, false),
        ];
        for (field, value, must_be_positive) in checks {
            let ok = value.is_finite()
                && if must_be_positive {
                    value > 0.0
                } else {
                    value >= 0.0
                };
            if !ok {
                return Err(PreFilterConfigError::BadValue {
                    field,
                    value,
                    expected: if must_be_positive {
                        "must be positive and finite"
                    } else {
                        "must be zero or more and finite"
                    },
                });
            }
        }
        Ok(Self {
            config,
            last_accepted: None,
            consecutive_jumps: 0,
            counts: PreFilterCounts::default(),
        })
    }

    pub fn config(&self) -> &PreFilterConfig {
        &self.config
    }

    pub fn counts(&self) -> &PreFilterCounts {
        &self.counts
    }

    /// The fix later fixes are checked against.
    pub fn last_accepted(&self) -> Option<&HedgeFix> {
        self.last_accepted.as_ref()
    }

    /// Judges `fix` and counts the verdict. Checks run in order: no fix, outside the plate, out of
    /// order, jump; the first that fails is the reason.
    pub fn accept(&mut self, fix: &HedgeFix) -> Verdict {
        let verdict = self.judge(fix);
        match verdict {
            Verdict::Accepted => {
                self.counts.accepted += 1;
                self.last_accepted = Some(*fix);
                self.consecutive_jumps = 0;
            }
            Verdict::Rejected(reason) => {
                let r = &mut self.counts.rejections;
                match reason {
                    Reason::NoFix => r.no_fix += 1,
                    Reason::OutsidePlate { .. } => r.outside_plate += 1,
                    Reason::Jump { .. } => {
                        r.jump += 1;
                        self.consecutive_jumps += 1;
                    }
                    Reason::OutOfOrder { .. } => r.out_of_order += 1,
                }
            }
        }
        verdict
    }

    fn judge(&mut self, fix: &HedgeFix) -> Verdict {
        if !fix.fix_available || !fix.coordinates_are_finite() {
            return Verdict::Rejected(Reason::NoFix);
        }
        let plate = &self.config.plate;
        if !plate.contains(fix.xy) {
            let distance_mm = plate.distance_to_boundary(fix.xy);
            if distance_mm > self.config.outside_margin_mm {
                return Verdict::Rejected(Reason::OutsidePlate { distance_mm });
            }
        }
        let Some(last) = self.last_accepted else {
            return Verdict::Accepted;
        };
        if fix.t < last.t {
            return Verdict::Rejected(Reason::OutOfOrder {
                behind: last.t - fix.t,
            });
        }
        let elapsed_s = (fix.t - last.t).as_secs_f64();
        let allowed_mm = self.config.max_speed_mm_per_s * elapsed_s + self.config.jump_tolerance_mm;
        let jump_mm = fix.xy.distance_to(last.xy);
        if jump_mm > allowed_mm {
            if self.consecutive_jumps >= self.config.reacquire_after {
                self.counts.reacquisitions += 1;
                return Verdict::Accepted;
            }
            return Verdict::Rejected(Reason::Jump {
                jump_mm,
                allowed_mm,
            });
        }
        Verdict::Accepted
    }
}

/// Where a hedge sits on the locomotive's body, relative to the locomotive's reference point, mm.
#[derive(Clone, Copy, Debug, Default, PartialEq, Serialize, Deserialize)]
pub struct BodyOffset {
    /// Towards the locomotive's front.
    pub along_mm: f64,
    /// To the left, looking towards the front.
    pub across_mm: f64,
}

impl BodyOffset {
    pub const fn new(along_mm: f64, across_mm: f64) -> Self {
        Self {
            along_mm,
            across_mm,
        }
    }

    fn as_vec(self) -> Vec2 {
        Vec2::new(self.along_mm, self.across_mm)
    }
}

/// A hedge-pair configuration that cannot work.
#[derive(Clone, Debug, PartialEq, thiserror::Error)]
pub enum HedgePairError {
    #[error("front and rear hedge have the same address {address}")]
    SameAddress { address: u8 },
    #[error("the {hedge} hedge's offset ({along_mm}, {across_mm}) mm is not finite")]
    NonFiniteOffset {
        hedge: &'static str,
        along_mm: f64,
        across_mm: f64,
    },
    #[error(
        "the hedges sit {baseline_mm} mm apart on the body; they must be apart to give a heading"
    )]
    ZeroBaseline { baseline_mm: f64 },
}

/// A locomotive's position and heading from its hedges.
#[derive(Clone, Copy, Debug, PartialEq, Serialize)]
pub struct LocoFix {
    /// Capture time: midway between the two fixes' times (the midpoint of positions taken at two
    /// times is, at steady speed, the position at the mean time); a single pair-centre fix's time.
    pub t: Timestamp,
    /// The locomotive's reference point.
    pub xy: YardPoint,
    /// The locomotive's heading, counter-clockwise from +x, towards its front, in (−π, π].
    pub heading_rad: f64,
    /// From a paired hedge pair's centre and heading, not from two separate hedges.
    pub from_pair: bool,
}

/// Which two hedges belong to a locomotive and where they sit on its body.
#[derive(Clone, Copy, Debug, PartialEq, Serialize)]
pub struct HedgePair {
    front: u8,
    rear: u8,
    front_offset: BodyOffset,
    rear_offset: BodyOffset,
}

impl HedgePair {
    pub fn new(
        front: u8,
        rear: u8,
        front_offset: BodyOffset,
        rear_offset: BodyOffset,
    ) -> Result<Self, HedgePairError> {
        if front == rear {
            return Err(HedgePairError::SameAddress { address: front });
        }
        for (hedge, o) in [("front", front_offset), ("rear", rear_offset)] {
            if !(o.along_mm.is_finite() && o.across_mm.is_finite()) {
                return Err(HedgePairError::NonFiniteOffset {
                    hedge,
                    along_mm: o.along_mm,
                    across_mm: o.across_mm,
                });
            }
        }
        let baseline_mm = (front_offset.as_vec() - rear_offset.as_vec()).norm();
        if baseline_mm == 0.0 {
            return Err(HedgePairError::ZeroBaseline { baseline_mm });
        }
        Ok(Self {
            front,
            rear,
            front_offset,
            rear_offset,
        })
    }

    pub fn front(&self) -> u8 {
        self.front
    }

    pub fn rear(&self) -> u8 {
        self.rear
    }

    pub fn front_offset(&self) -> BodyOffset {
        self.front_offset
    }

    pub fn rear_offset(&self) -> BodyOffset {
        self.rear_offset
    }

    /// The angle of the rear-to-front hedge line against the body's forward axis, rad.
    fn baseline_angle_rad(&self) -> f64 {
        (self.front_offset.as_vec() - self.rear_offset.as_vec()).angle_rad()
    }

    /// The reference point, given the midpoint of the hedges and the body heading.
    fn reference_from_midpoint(&self, midpoint: YardPoint, heading_rad: f64) -> YardPoint {
        let mean_offset = (self.front_offset.as_vec() + self.rear_offset.as_vec()) * 0.5;
        let forward = Vec2::from_angle(heading_rad);
        midpoint - (forward * mean_offset.x + forward.left_normal() * mean_offset.y)
    }

    /// The locomotive's reference point and heading from its hedges' latest accepted fixes.
    ///
    /// Unpaired hedges share the 16 Hz update rate and alternate, so their fixes never coincide:
    /// the caller keeps the latest accepted fix of each and passes both. Paired mode (either fix
    /// [`HedgeFix::is_pair_centre`] with a heading) uses that fix's centre and heading, the later one
    /// if both are; unpaired mode uses the midpoint and the rear-to-front direction. Both correct
    /// for the hedges' offsets on the body.
    ///
    /// `None` when the fixes are more than `max_skew` apart, carry other addresses than this pair's,
    /// report no fix or a non-finite value, or (unpaired) lie closer than
    /// [`MIN_HEDGE_SEPARATION_MM`] to each other.
    pub fn combine(
        &self,
        front: &HedgeFix,
        rear: &HedgeFix,
        max_skew: Duration,
    ) -> Option<LocoFix> {
        if front.address != self.front || rear.address != self.rear {
            return None;
        }
        let (earlier, later) = if front.t <= rear.t {
            (front, rear)
        } else {
            (rear, front)
        };
        let skew = later.t - earlier.t;
        if skew > max_skew {
            return None;
        }
        let is_paired = |f: &HedgeFix| f.is_pair_centre && f.pair_heading_rad.is_some();
        if let Some(centre) = [later, earlier].into_iter().find(|f| is_paired(f)) {
            return self.from_pair_centre(centre);
        }
        if !(usable(front) && usable(rear)) {
            return None;
        }
        let line = front.xy - rear.xy;
        if line.norm() < MIN_HEDGE_SEPARATION_MM {
            return None;
        }
        let heading_rad = crate::geom::wrap_angle(line.angle_rad() - self.baseline_angle_rad());
        let midpoint = rear.xy + line * 0.5;
        Some(LocoFix {
            t: earlier.t + Duration::from_ns(skew.ns / 2),
            xy: self.reference_from_midpoint(midpoint, heading_rad),
            heading_rad,
            from_pair: false,
        })
    }

    /// The locomotive's reference point and heading from one pair-centre fix of this pair's hedges;
    /// `None` if it is not one, or reports no fix or a non-finite value.
    pub fn from_pair_centre(&self, centre: &HedgeFix) -> Option<LocoFix> {
        if centre.address != self.front && centre.address != self.rear {
            return None;
        }
        let line_heading_rad = centre.pair_heading_rad.filter(|h| h.is_finite())?;
        if !centre.is_pair_centre || !usable(centre) {
            return None;
        }
        let heading_rad = crate::geom::wrap_angle(line_heading_rad - self.baseline_angle_rad());
        Some(LocoFix {
            t: centre.t,
            xy: self.reference_from_midpoint(centre.xy, heading_rad),
            heading_rad,
            from_pair: true,
        })
    }
}

fn usable(fix: &HedgeFix) -> bool {
    fix.fix_available && fix.xy.is_finite()
}

#[cfg(test)]
#[allow(clippy::unwrap_used)]
mod tests {
    use super::*;
    use std::f64::consts::{FRAC_PI_2, PI};

    /// Fixes of one hedge at 16 Hz.
    const PERIOD: Duration = Duration::from_ns(62_500_000);

    /// A 2 m square plate.
    fn square_plate() -> Outline {
        Outline {
            vertices: vec![
                YardPoint::new(0.0, 0.0),
                YardPoint::new(2000.0, 0.0),
                YardPoint::new(2000.0, 2000.0),
                YardPoint::new(0.0, 2000.0),
            ],
        }
    }

    fn filter() -> PreFilter {
        PreFilter::new(PreFilterConfig::with_defaults(square_plate())).unwrap()
    }

    fn fix_at(i: i64, x_mm: f64, y_mm: f64) -> HedgeFix {
        HedgeFix {
            t: Timestamp::ZERO + Duration::from_ns(PERIOD.ns * i),
            address: 7,
            xy: YardPoint::new(x_mm, y_mm),
            z_mm: 120.0,
            fix_available: true,
            pair_heading_rad: None,
            is_pair_centre: false,
        }
    }

    struct XorShift(u64);

    impl XorShift {
        /// Uniform in [−1, 1).
        fn next_signed(&mut self) -> f64 {
            self.0 ^= self.0 << 13;
            self.0 ^= self.0 >> 7;
            self.0 ^= self.0 << 17;
            (self.0 >> 11) as f64 / (1u64 << 52) as f64 - 1.0
        }
    }

    #[test]
    fn defaults_follow_the_lab_figures() {
        let c = PreFilterConfig::with_defaults(square_plate());
        assert_eq!(c.outside_margin_mm, 100.0);
        assert_eq!(c.jump_tolerance_mm, 60.0);
        assert_eq!(c.max_speed_mm_per_s, 350.0);
        assert_eq!(c.reacquire_after, 8);
    }

    #[test]
    fn a_plausible_series_is_all_accepted() {
        // 300 mm/s along a quarter circle of 780 mm radius, ±14 mm noise on each axis, 5 s.
        let mut f = filter();
        let mut rng = XorShift(0x00c0_ffee);
        let radius_mm = 780.0;
        let n = 80;
        for i in 0..n {
            let angle = 300.0 * PERIOD.as_secs_f64() * i as f64 / radius_mm;
            let x = 1000.0 + radius_mm * angle.cos() + 14.0 * rng.next_signed();
            let y = 1000.0 + radius_mm * angle.sin() + 14.0 * rng.next_signed();
            assert_eq!(f.accept(&fix_at(i, x, y)), Verdict::Accepted, "fix {i}");
        }
        assert_eq!(f.counts().accepted, n as u64);
        assert_eq!(f.counts().rejections, Rejections::default());
    }

    #[test]
    fn no_fix_flag_and_non_finite_coordinates_are_no_fix() {
        let mut f = filter();
        let mut no_fix = fix_at(0, 500.0, 500.0);
        no_fix.fix_available = false;
        assert_eq!(f.accept(&no_fix), Verdict::Rejected(Reason::NoFix));
        assert_eq!(
            f.accept(&fix_at(1, f64::NAN, 500.0)),
            Verdict::Rejected(Reason::NoFix)
        );
        let mut bad_z = fix_at(2, 500.0, 500.0);
        bad_z.z_mm = f64::INFINITY;
        assert_eq!(f.accept(&bad_z), Verdict::Rejected(Reason::NoFix));
        assert_eq!(f.counts().rejections.no_fix, 3);
        assert!(f.last_accepted().is_none());
        assert_eq!(f.accept(&fix_at(3, 500.0, 500.0)), Verdict::Accepted);
    }

    #[test]
    fn a_point_200_mm_outside_the_plate_is_rejected() {
        let mut f = filter();
        assert_eq!(
            f.accept(&fix_at(0, 2200.0, 1000.0)),
            Verdict::Rejected(Reason::OutsidePlate { distance_mm: 200.0 })
        );
        // Within the margin: accepted.
        assert_eq!(f.accept(&fix_at(1, 2080.0, 1000.0)), Verdict::Accepted);
        assert_eq!(f.counts().rejections.outside_plate, 1);
    }

    #[test]
    fn a_jump_of_500_mm_in_one_period_is_rejected() {
        let mut f = filter();
        assert_eq!(f.accept(&fix_at(0, 1000.0, 1000.0)), Verdict::Accepted);
        let Verdict::Rejected(Reason::Jump {
            jump_mm,
            allowed_mm,
        }) = f.accept(&fix_at(1, 1500.0, 1000.0))
        else {
            panic!("expected a jump");
        };
        assert_eq!(jump_mm, 500.0);
        assert!((allowed_mm - (350.0 * 0.0625 + 60.0)).abs() < 1e-9);
        // The next fix is checked against the last accepted one, not the rejected one.
        assert_eq!(f.accept(&fix_at(2, 1030.0, 1000.0)), Verdict::Accepted);
        assert_eq!(f.counts().rejections.jump, 1);
    }

    #[test]
    fn the_allowance_grows_with_the_time_since_the_last_accepted_fix() {
        let mut f = filter();
        assert_eq!(f.accept(&fix_at(0, 1000.0, 1000.0)), Verdict::Accepted);
        // 500 mm after 2 s: 350 × 2 + 60 = 760 mm allowed.
        assert_eq!(f.accept(&fix_at(32, 1500.0, 1000.0)), Verdict::Accepted);
    }

    #[test]
    fn reacquires_after_n_consecutive_jump_rejections() {
        let mut config = PreFilterConfig::with_defaults(square_plate());
        config.reacquire_after = 3;
        let mut f = PreFilter::new(config).unwrap();
        assert_eq!(f.accept(&fix_at(0, 300.0, 300.0)), Verdict::Accepted);
        let mut i = 1;
        for _ in 0..3 {
            assert!(matches!(
                f.accept(&fix_at(i, 1500.0, 1500.0)),
                Verdict::Rejected(Reason::Jump { .. })
            ));
            i += 1;
        }
        // A no-fix in between neither counts as a jump nor resets the count.
        let mut no_fix = fix_at(i, 0.0, 0.0);
        no_fix.fix_available = false;
        assert_eq!(f.accept(&no_fix), Verdict::Rejected(Reason::NoFix));
        i += 1;
        assert_eq!(f.accept(&fix_at(i, 1500.0, 1500.0)), Verdict::Accepted);
        assert_eq!(
            f.last_accepted().unwrap().xy,
            YardPoint::new(1500.0, 1500.0)
        );
        i += 1;
        assert_eq!(f.accept(&fix_at(i, 1510.0, 1500.0)), Verdict::Accepted);
        // The count restarted: the next jump is rejected again.
        i += 1;
        assert!(matches!(
            f.accept(&fix_at(i, 300.0, 300.0)),
            Verdict::Rejected(Reason::Jump { .. })
        ));
        assert_eq!(
            *f.counts(),
            PreFilterCounts {
                accepted: 3,
                reacquisitions: 1,
                rejections: Rejections {
                    no_fix: 1,
                    outside_plate: 0,
                    jump: 4,
                    out_of_order: 0,
                },
            }
        );
    }

    #[test]
    fn time_going_backwards_is_its_own_rejection() {
        let mut f = filter();
        assert_eq!(f.accept(&fix_at(10, 1000.0, 1000.0)), Verdict::Accepted);
        assert_eq!(
            f.accept(&fix_at(8, 1000.0, 1000.0)),
            Verdict::Rejected(Reason::OutOfOrder {
                behind: Duration::from_ms(125)
            })
        );
        // A repeated timestamp is not out of order: it is checked with zero elapsed time.
        assert_eq!(f.accept(&fix_at(10, 1040.0, 1000.0)), Verdict::Accepted);
        let mut extreme = fix_at(0, 1000.0, 1000.0);
        extreme.t = Timestamp::from_ns(i64::MIN);
        assert!(matches!(
            f.accept(&extreme),
            Verdict::Rejected(Reason::OutOfOrder { .. })
        ));
        assert_eq!(f.counts().rejections.out_of_order, 2);
    }

    #[test]
    fn counters_serialise_with_snake_case_names() {
        let mut f = filter();
        f.accept(&fix_at(0, 1000.0, 1000.0));
        f.accept(&fix_at(1, 5000.0, 1000.0));
        let text = toml::to_string(f.counts()).unwrap();
        assert_eq!(
            text,
            "accepted = 1\nreacquisitions = 0\n\n[rejections]\nno_fix = 0\noutside_plate = 1\n\
             jump = 0\nout_of_order = 0\n"
        );
        assert_eq!(f.counts().rejections.total(), 1);
    }

    #[test]
    fn bad_settings_are_refused() {
        let mut c = PreFilterConfig::with_defaults(square_plate());
        c.max_speed_mm_per_s = 0.0;
        assert!(matches!(
            PreFilter::new(c),
            Err(PreFilterConfigError::BadValue {
                field: "max_speed_mm_per_s",
                ..
            })
        ));
        let mut c = PreFilterConfig::with_defaults(square_plate());
        c.plate.vertices.truncate(2);
        assert_eq!(
            PreFilter::new(c).unwrap_err(),
            PreFilterConfigError::PlateTooSmall {
                found: 2,
                needed: 3
            }
        );
    }

    /// Hedges 150 mm ahead of and 130 mm behind the reference point, the front one 10 mm left.
    fn pair() -> HedgePair {
        HedgePair::new(
            11,
            12,
            BodyOffset::new(150.0, 10.0),
            BodyOffset::new(-130.0, 0.0),
        )
        .unwrap()
    }

    /// Where a hedge at `offset` is with the reference point at `at`, heading `heading_rad`.
    fn hedge_at(at: YardPoint, heading_rad: f64, offset: BodyOffset) -> YardPoint {
        let forward = Vec2::from_angle(heading_rad);
        at + forward * offset.along_mm + forward.left_normal() * offset.across_mm
    }

    fn hedge_fix(address: u8, t_ms: i64, xy: YardPoint) -> HedgeFix {
        HedgeFix {
            t: Timestamp::from_ms(t_ms),
            address,
            xy,
            z_mm: 120.0,
            fix_available: true,
            pair_heading_rad: None,
            is_pair_centre: false,
        }
    }

    fn assert_near(got: &LocoFix, at: YardPoint, heading_rad: f64) {
        assert!(got.xy.distance_to(at) < 1e-9, "{got:?}");
        assert!(
            crate::geom::wrap_angle(got.heading_rad - heading_rad).abs() < 1e-12,
            "{got:?}"
        );
    }

    #[test]
    fn combines_two_unpaired_hedges_with_their_offsets() {
        let p = pair();
        for heading_rad in [0.0, 0.7, FRAC_PI_2, PI, -2.5] {
            let at = YardPoint::new(1200.0, 800.0);
            let front = hedge_fix(11, 1000, hedge_at(at, heading_rad, p.front_offset()));
            let rear = hedge_fix(12, 1062, hedge_at(at, heading_rad, p.rear_offset()));
            let loco = p.combine(&front, &rear, DEFAULT_MAX_SKEW).unwrap();
            assert_near(&loco, at, heading_rad);
            assert!(!loco.from_pair);
            assert_eq!(loco.t, Timestamp::from_ms(1031));
        }
    }

    #[test]
    fn a_symmetric_pair_gives_the_midpoint_and_the_rear_to_front_heading() {
        let p = HedgePair::new(
            1,
            2,
            BodyOffset::new(100.0, 0.0),
            BodyOffset::new(-100.0, 0.0),
        )
        .unwrap();
        let front = hedge_fix(1, 0, YardPoint::new(1100.0, 1100.0));
        let rear = hedge_fix(2, 50, YardPoint::new(1000.0, 1000.0));
        let loco = p.combine(&front, &rear, DEFAULT_MAX_SKEW).unwrap();
        assert_near(&loco, YardPoint::new(1050.0, 1050.0), PI / 4.0);
    }

    #[test]
    fn combines_a_paired_centre_and_heading() {
        let p = pair();
        let at = YardPoint::new(900.0, 400.0);
        let heading_rad = 2.0;
        let f = hedge_at(at, heading_rad, p.front_offset());
        let r = hedge_at(at, heading_rad, p.rear_offset());
        let mut centre = hedge_fix(11, 2000, r + (f - r) * 0.5);
        centre.is_pair_centre = true;
        centre.pair_heading_rad = Some((f - r).angle_rad());
        // The partner's fix is stale in position but within the skew: the centre fix decides.
        let partner = hedge_fix(12, 1950, YardPoint::new(0.0, 0.0));
        let loco = p.combine(&centre, &partner, DEFAULT_MAX_SKEW).unwrap();
        assert_near(&loco, at, heading_rad);
        assert!(loco.from_pair);
        assert_eq!(loco.t, Timestamp::from_ms(2000));
        assert_eq!(p.from_pair_centre(&centre), Some(loco));
    }

    #[test]
    fn fixes_too_far_apart_in_time_do_not_combine() {
        let p = pair();
        let at = YardPoint::new(1200.0, 800.0);
        let front = hedge_fix(11, 1000, hedge_at(at, 0.0, p.front_offset()));
        let in_time = hedge_fix(12, 1100, hedge_at(at, 0.0, p.rear_offset()));
        let late = hedge_fix(12, 1125, hedge_at(at, 0.0, p.rear_offset()));
        assert!(p.combine(&front, &in_time, DEFAULT_MAX_SKEW).is_some());
        assert_eq!(p.combine(&front, &late, DEFAULT_MAX_SKEW), None);
        assert_eq!(
            p.combine(&late, &front, DEFAULT_MAX_SKEW),
            None,
            "addresses swapped"
        );
        let mut paired = front;
        paired.is_pair_centre = true;
        paired.pair_heading_rad = Some(0.0);
        assert_eq!(p.combine(&paired, &late, DEFAULT_MAX_SKEW), None);
    }

    #[test]
    fn bad_hedge_pairs_and_coincident_fixes() {
        assert_eq!(
            HedgePair::new(3, 3, BodyOffset::new(1.0, 0.0), BodyOffset::default()),
            Err(HedgePairError::SameAddress { address: 3 })
        );
        assert!(matches!(
            HedgePair::new(3, 4, BodyOffset::new(5.0, 1.0), BodyOffset::new(5.0, 1.0)),
            Err(HedgePairError::ZeroBaseline { .. })
        ));
        let p = pair();
        let same = YardPoint::new(500.0, 500.0);
        assert_eq!(
            p.combine(
                &hedge_fix(11, 0, same),
                &hedge_fix(12, 10, same),
                DEFAULT_MAX_SKEW
            ),
            None
        );
    }
}
