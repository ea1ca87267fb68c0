//! The emulated Marvelmind system: the world's stationary beacons and the locomotives' hedges
//! produce the real byte stream.
//!
//! Every ultrasonic fix (16 Hz per hedge) starts from the true hedge position: the distances to the
//! true beacons get ranging noise, the scale error of a wrong air temperature and, near the walls,
//! now and then a reflection; the position is then trilaterated from them (Gauss–Newton), so the
//! error follows the beacons' geometry as the real system's does. Some fixes are shadowed (sent with
//! the no-fix flag) and some jump. Between fixes the hedge's IMU interpolates at 100 Hz from the
//! last fix. Every few seconds the system reports its own map of the beacons. Positions are in the
//! system's own frame ([`MarvelmindFrame`]), packets are encoded with the same codec the reader
//! decodes, and each arrives after its latency. Defaults come from docs/lab.md and are written out in
//! the world file.

use std::collections::BTreeMap;

use nalgebra::{Matrix3, Vector3};
use rand::{RngExt, SeedableRng};
use rand_chacha::ChaCha8Rng;
use serde::Deserialize;

use super::scenario::LocoSpec;
use super::world::{MarvelmindFrame, TrueBeacon};
use super::yard::TruthSample;
use crate::config::plausible;
use crate::geom::{Outline, Vec2, YardPoint, YardPoint3, wrap_angle};
use crate::hardware::ByteChunk;
use crate::measure::LocoId;
use crate::noise::standard_normal;
use crate::source::BadValue;
use crate::time::{Duration, NS_PER_MS, Timestamp};
use crate::ultrasonic::codec::encode;
use crate::ultrasonic::packet::{
    BeaconMm, FusedImu, Packet, PositionMm, PositionMmRealtime, SensorTime, fused_flag,
    orientation, position_flag,
};

/// Unix time of the simulated run's t = 0, ms (2026-01-01T00:00:00Z): what the modem's real-time
/// clock reads at the start.
pub const SIM_UNIX_EPOCH_MS: i64 = 1_767_225_600_000;
/// How long each simulated hedge has been awake at t = 0 (its old-family clock), ms.
const HEDGE_AWAKE_MS: i64 = 37_000;
/// Scale error of the speed of sound per °C of air temperature error.
const RANGE_SCALE_PER_C: f64 = 0.0017;
/// Gauss–Newton iterations of the trilateration.
const TRILATERATION_STEPS: usize = 6;
/// Quaternion components on the wire are × 10000.
const QUATERNION_SCALE: f64 = 10_000.0;
/// Hedges sit this far in from the locomotive's ends.
const HEDGE_INSET_MM: f64 = 80.0;
/// Seed of the installation's own errors (the system's map of its beacons): a property of the
/// simulated lab, the same in every run, so the committed registration fits every run.
const INSTALLATION_SEED: u64 = 0x4D41_5245_4749_5354;
/// Fixes averaged per surveyed mark when registering.
const SURVEY_FIXES_PER_MARK: usize = 32;
/// 1 σ of the yard survey of a beacon or mark, mm.
const SURVEY_NOISE_MM: f64 = 1.0;

/// The packet family the system streams.
#[derive(Clone, Copy, Debug, Default, PartialEq, Eq, Deserialize)]
#[serde(rename_all = "snake_case")]
pub enum Family {
    /// Firmware v7.200 and later: 0x0081 positions, 0x0085 fused IMU, Unix-ms timestamps.
    #[default]
    Realtime,
    /// 0x0011 positions and 0x0005 fused IMU with hedge-local ms timestamps.
    Old,
}

impl Family {
    /// The name the world file (and a recording's settings) gives the family.
    pub fn name(self) -> &'static str {
        match self {
            Family::Realtime => "realtime",
            Family::Old => "old",
        }
    }

    /// The family of [`Self::name`].
    pub fn named(name: &str) -> Option<Family> {
        [Family::Realtime, Family::Old]
            .into_iter()
            .find(|f| f.name() == name)
    }
}

/// How the emulated system behaves (the world file's `[marvelmind.emulator]`).
#[derive(Clone, Debug, PartialEq, Deserialize)]
#[serde(deny_unknown_fields, default)]
pub struct EmulatorConfig {
    pub family: Family,
    pub ultrasonic_rate_hz: f64,
    pub imu_rate_hz: f64,
    pub beacons_period_s: f64,
    /// 1 σ per beacon distance.
    pub range_noise_mm: f64,
    /// Scales every distance by 0.17 % per °C.
    pub air_temperature_error_c: f64,
    /// Per fix, for a hedge within the wall zone.
    pub multipath_probability: f64,
    pub multipath_wall_zone_mm: f64,
    /// One distance comes out longer by an amount in this range.
    pub multipath_extra_mm: [f64; 2],
    /// Per fix: shadowed, sent with the no-fix flag.
    pub dropout_probability: f64,
    /// Per fix: the point jumps by an amount in `jump_mm`.
    pub jump_probability: f64,
    pub jump_mm: [f64; 2],
    /// Capture to arrival of an ultrasonic fix.
    pub latency_ms: f64,
    pub latency_jitter_ms: f64,
    pub imu_latency_ms: f64,
    /// Of the IMU-interpolated points between fixes.
    pub imu_noise_mm: f64,
    /// Error of the system's own map of its beacons.
    pub map_noise_mm: f64,
}

impl Default for EmulatorConfig {
    /// The published figures of docs/lab.md.
    fn default() -> Self {
        Self {
            family: Family::Realtime,
            ultrasonic_rate_hz: 16.0,
            imu_rate_hz: 100.0,
            beacons_period_s: 10.0,
            range_noise_mm: 8.0,
            air_temperature_error_c: 1.0,
            multipath_probability: 0.05,
            multipath_wall_zone_mm: 1400.0,
            multipath_extra_mm: [80.0, 400.0],
            dropout_probability: 0.03,
            jump_probability: 0.004,
            jump_mm: [150.0, 600.0],
            latency_ms: 60.0,
            latency_jitter_ms: 5.0,
            imu_latency_ms: 15.0,
            imu_noise_mm: 1.5,
            map_noise_mm: 10.0,
        }
    }
}

impl EmulatorConfig {
    /// This system with every random fault and noise off: what is left of a fix's error is the
    /// installation's (beacon placement, registration), as tests that pin a figure need.
    pub fn without_faults(&self) -> Self {
        Self {
            range_noise_mm: 0.0,
            air_temperature_error_c: 0.0,
            multipath_probability: 0.0,
            dropout_probability: 0.0,
            jump_probability: 0.0,
            latency_jitter_ms: 0.0,
            imu_noise_mm: 0.0,
            ..self.clone()
        }
    }

    pub(crate) fn check(&self) -> Result<(), BadValue> {
        BadValue::positive_within(
            "ultrasonic_rate_hz",
            self.ultrasonic_rate_hz,
            plausible::SENSOR_RATE_HZ,
        )?;
        BadValue::positive_within("imu_rate_hz", self.imu_rate_hz, plausible::SENSOR_RATE_HZ)?;
        BadValue::positive_within(
            "beacons_period_s",
            self.beacons_period_s,
            plausible::REPORT_PERIOD_S,
        )?;
        for (field, value, range) in [
            (
                "range_noise_mm",
                self.range_noise_mm,
                plausible::SENSOR_ERROR_MM,
            ),
            (
                "multipath_wall_zone_mm",
                self.multipath_wall_zone_mm,
                plausible::ROOM_DISTANCE_MM,
            ),
            ("latency_ms", self.latency_ms, plausible::LATENCY_MS),
            (
                "latency_jitter_ms",
                self.latency_jitter_ms,
                plausible::LATENCY_MS,
            ),
            ("imu_latency_ms", self.imu_latency_ms, plausible::LATENCY_MS),
            (
                "imu_noise_mm",
                self.imu_noise_mm,
                plausible::SENSOR_ERROR_MM,
            ),
            (
                "map_noise_mm",
                self.map_noise_mm,
                plausible::SENSOR_ERROR_MM,
            ),
            (
                "multipath_extra_mm",
                self.multipath_extra_mm[0],
                plausible::ROOM_DISTANCE_MM,
            ),
            ("jump_mm", self.jump_mm[0], plausible::ROOM_DISTANCE_MM),
            (
                "air_temperature_error_c",
                self.air_temperature_error_c,
                plausible::TEMPERATURE_ERROR_C,
            ),
        ] {
            BadValue::within(field, value, range)?;
        }
        for (field, p) in [
            ("multipath_probability", self.multipath_probability),
            ("dropout_probability", self.dropout_probability),
            ("jump_probability", self.jump_probability),
        ] {
            if !(0.0..=1.0).contains(&p) {
                return Err(BadValue {
                    field,
                    value: p,
                    expected: "must be a probability from 0 to 1".into(),
                });
            }
        }
        for (field, [lo, hi]) in [
            ("multipath_extra_mm", self.multipath_extra_mm),
            ("jump_mm", self.jump_mm),
        ] {
            if !(hi >= lo && plausible::ROOM_DISTANCE_MM.contains(hi)) {
                return Err(BadValue {
                    field,
                    value: hi,
                    expected:
                        "the range's upper end must be at least its lower end and at most 20000 mm"
                            .into(),
                });
            }
        }
        Ok(())
    }
}

/// A hedge mounted on a locomotive.
#[derive(Clone, Copy, Debug, PartialEq)]
pub struct SimHedge {
    pub loco: LocoId,
    pub address: u8,
    /// Along the locomotive from its reference point, positive towards the front, mm.
    pub along_mm: f64,
    /// Across, positive to the left, mm.
    pub across_mm: f64,
    /// Above the plate, mm.
    pub height_mm: f64,
}

/// The hedges of each locomotive: two on the roof, `10·id + 1` at the front and `10·id + 2` at the
/// rear, [`HEDGE_INSET_MM`] in from the ends, at the marker height.
pub fn default_hedges(locos: &[LocoSpec]) -> Vec<SimHedge> {
    locos
        .iter()
        .flat_map(|l| {
            let along = (l.length_mm / 2.0 - HEDGE_INSET_MM).max(0.0);
            let base = (l.id.0 % 25) as u8 * 10;
            [(1, along), (2, -along)].map(|(n, along_mm)| SimHedge {
                loco: l.id,
                address: base + n,
                along_mm,
                across_mm: 0.0,
                height_mm: l.marker_height_mm,
            })
        })
        .collect()
}

/// What the emulator did, for tests and reports.
#[derive(Clone, Copy, Debug, Default, PartialEq, Eq)]
pub struct EmulatorCounts {
    pub fixes: u64,
    pub dropouts: u64,
    pub reflections: u64,
    pub jumps: u64,
    pub imu_packets: u64,
    pub beacon_reports: u64,
}

#[derive(Clone, Debug)]
struct HedgeState {
    hedge: SimHedge,
    next_fix: Timestamp,
    next_imu: Timestamp,
    /// The last fix: its capture time, the system's estimate (its frame) and the true yard position.
    last_fix: Option<(Timestamp, YardPoint3, YardPoint3)>,
    /// The latest fix was shadowed: until the next one the IMU stream flags its position n/a.
    shadowed: bool,
}

/// The emulated Marvelmind system of the simulated yard.
#[derive(Clone, Debug)]
pub struct Emulator {
    config: EmulatorConfig,
    frame: MarvelmindFrame,
    beacons: Vec<TrueBeacon>,
    /// The beacons as the system's own map has them (its frame, with its error).
    map: Vec<BeaconMm>,
    room: Outline,
    hedges: Vec<HedgeState>,
    rng: ChaCha8Rng,
    next_beacons: Timestamp,
    /// Encoded frames by (arrival, sequence): drained in arrival order.
    pending: BTreeMap<(Timestamp, u64), Vec<u8>>,
    sequence: u64,
    /// The last arrival per (hedge, stream): one source's packets leave the modem in order.
    last_arrival: BTreeMap<(u8, bool), Timestamp>,
    counts: EmulatorCounts,
}

/// The pose of a locomotive between two truth samples, `frac` of the way.
fn interpolate(a: &TruthSample, b: &TruthSample, frac: f64) -> (YardPoint, f64, Vec2) {
    let xy = a.xy + (b.xy - a.xy) * frac;
    let heading =
        a.front_heading_rad + wrap_angle(b.front_heading_rad - a.front_heading_rad) * frac;
    let dt_s = (b.t - a.t).as_secs_f64();
    let velocity = if dt_s > 0.0 {
        (b.xy - a.xy) * (1.0 / dt_s)
    } else {
        Vec2::default()
    };
    (xy, heading, velocity)
}

impl Emulator {
    pub fn new(
        config: EmulatorConfig,
        frame: MarvelmindFrame,
        beacons: Vec<TrueBeacon>,
        hedges: Vec<SimHedge>,
        room: Outline,
        seed: u64,
    ) -> Self {
        let rng = ChaCha8Rng::seed_from_u64(seed ^ 0x4D41_5256_454C_4D49);
        let map = beacon_map(&config, &frame, &beacons);
        let fix_period = Duration::from_secs_f64(1.0 / config.ultrasonic_rate_hz);
        let count = hedges.len().max(1) as f64;
        let hedges = hedges
            .into_iter()
            .enumerate()
            .map(|(i, hedge)| {
                // Spread the hedges' slots over the fix period.
                let phase = Duration::from_secs_f64(fix_period.as_secs_f64() * i as f64 / count);
                HedgeState {
                    hedge,
                    next_fix: Timestamp::ZERO + phase,
                    next_imu: Timestamp::ZERO + phase,
                    last_fix: None,
                    shadowed: false,
                }
            })
            .collect();
        Self {
            config,
            frame,
            beacons,
            map,
            room,
            hedges,
            rng,
            next_beacons: Timestamp::ZERO,
            pending: BTreeMap::new(),
            sequence: 0,
            last_arrival: BTreeMap::new(),
            counts: EmulatorCounts::default(),
        }
    }

    pub fn counts(&self) -> EmulatorCounts {
        self.counts
    }

    /// The hedges and the locomotives they ride on.
    pub fn hedges(&self) -> impl Iterator<Item = &SimHedge> {
        self.hedges.iter().map(|h| &h.hedge)
    }

    /// Produces every packet captured in `(before, after]`, the locomotives' truth at both ends
    /// (same order, one sample per locomotive).
    pub fn step(&mut self, before: &[TruthSample], after: &[TruthSample]) {
        let (Some(t0), Some(t1)) = (before.first().map(|s| s.t), after.first().map(|s| s.t)) else {
            return;
        };
        while self.next_beacons <= t1 {
            let t = self.next_beacons;
            self.queue(
                t + Duration::from_secs_f64(self.config.latency_ms / 1000.0),
                Packet::BeaconsMm(self.map.clone()),
            );
            self.counts.beacon_reports += 1;
            self.next_beacons = t + Duration::from_secs_f64(self.config.beacons_period_s);
        }
        let fix_period = Duration::from_secs_f64(1.0 / self.config.ultrasonic_rate_hz);
        let imu_period = Duration::from_secs_f64(1.0 / self.config.imu_rate_hz);
        for i in 0..self.hedges.len() {
            let hedge = self.hedges[i].hedge;
            let Some((a, b)) = before.iter().zip(after).find(|(a, _)| a.loco == hedge.loco) else {
                continue;
            };
            let at = |t: Timestamp| {
                let span = (t1 - t0).as_secs_f64();
                let frac = if span > 0.0 {
                    ((t - t0).as_secs_f64() / span).clamp(0.0, 1.0)
                } else {
                    1.0
                };
                let (xy, heading, velocity) = interpolate(a, b, frac);
                let mount = Vec2::from_angle(heading) * hedge.along_mm
                    + Vec2::from_angle(heading).left_normal() * hedge.across_mm;
                let p = xy + mount;
                (
                    YardPoint3 {
                        x_mm: p.x_mm,
                        y_mm: p.y_mm,
                        z_mm: hedge.height_mm,
                    },
                    heading,
                    velocity,
                )
            };
            while self.hedges[i].next_fix <= t1 {
                let t = self.hedges[i].next_fix;
                if t > t0 || t == Timestamp::ZERO {
                    let (truth, _, _) = at(t);
                    self.fix(i, t, truth);
                }
                self.hedges[i].next_fix = t + fix_period;
            }
            while self.hedges[i].next_imu <= t1 {
                let t = self.hedges[i].next_imu;
                if t > t0 || t == Timestamp::ZERO {
                    let (truth, heading, velocity) = at(t);
                    self.imu(i, t, truth, heading, velocity);
                }
                self.hedges[i].next_imu = t + imu_period;
            }
        }
    }

    /// Chunks that have arrived by `now`, in arrival order.
    pub fn drain_arrived(&mut self, now: Timestamp) -> Vec<ByteChunk> {
        let later = self.pending.split_off(&(now + Duration::from_ns(1), 0));
        let arrived = std::mem::replace(&mut self.pending, later);
        arrived
            .into_iter()
            .map(|((t_arrival, _), bytes)| ByteChunk { t_arrival, bytes })
            .collect()
    }

    fn queue(&mut self, arrival: Timestamp, packet: Packet) {
        let mut bytes = Vec::new();
        // Every packet the emulator makes fits its frame; one that did not would be a bug here,
        // and losing it is what the real system does with a broken frame.
        if encode(&packet, &mut bytes).is_ok() {
            self.sequence += 1;
            self.pending.insert((arrival, self.sequence), bytes);
        }
    }

    fn jittered(&mut self, latency_ms: f64) -> Duration {
        let jitter = standard_normal(&mut self.rng) * self.config.latency_jitter_ms;
        Duration::from_secs_f64((latency_ms + jitter).max(1.0) / 1000.0)
    }

    /// The arrival of a packet of `address`'s fixes (`ultrasonic`) or IMU stream captured at `t`:
    /// jittered, but never before the stream's previous packet.
    fn arrival(
        &mut self,
        address: u8,
        ultrasonic: bool,
        t: Timestamp,
        latency_ms: f64,
    ) -> Timestamp {
        let candidate = t + self.jittered(latency_ms);
        let key = (address, ultrasonic);
        let arrival = self.last_arrival.get(&key).map_or(candidate, |&last| {
            candidate.max(last + Duration::from_ns(1))
        });
        self.last_arrival.insert(key, arrival);
        arrival
    }

    /// The ranges to every beacon as the hedge measures them at `truth`.
    fn ranges(&mut self, truth: YardPoint3) -> Vec<(YardPoint3, f64)> {
        let scale = 1.0 + RANGE_SCALE_PER_C * self.config.air_temperature_error_c;
        let near_wall = self
            .room
            .distance_to_boundary(YardPoint::new(truth.x_mm, truth.y_mm))
            < self.config.multipath_wall_zone_mm;
        let reflected = if near_wall && self.rng.random_bool(self.config.multipath_probability) {
            self.counts.reflections += 1;
            Some(self.rng.random_range(0..self.beacons.len().max(1)))
        } else {
            None
        };
        let [lo, hi] = self.config.multipath_extra_mm;
        let beacons = self.beacons.clone();
        beacons
            .iter()
            .enumerate()
            .map(|(k, b)| {
                let d = distance3(truth, b.at);
                let mut measured =
                    d * scale + standard_normal(&mut self.rng) * self.config.range_noise_mm;
                if reflected == Some(k) {
                    measured += self.rng.random_range(lo..=hi);
                }
                (b.at, measured)
            })
            .collect()
    }

    fn fix(&mut self, i: usize, t: Timestamp, truth: YardPoint3) {
        self.counts.fixes += 1;
        let hedge = self.hedges[i].hedge;
        let shadowed = self.rng.random_bool(self.config.dropout_probability);
        let ranges = self.ranges(truth);
        let estimate = if shadowed {
            None
        } else {
            trilaterate(&ranges, truth).map(|mut p| {
                if self.rng.random_bool(self.config.jump_probability) {
                    self.counts.jumps += 1;
                    let [lo, hi] = self.config.jump_mm;
                    let size = self.rng.random_range(lo..=hi);
                    let direction =
                        Vec2::from_angle(self.rng.random_range(0.0..std::f64::consts::TAU));
                    p.x_mm += direction.x * size;
                    p.y_mm += direction.y * size;
                }
                self.frame.marvelmind_from_yard(p)
            })
        };
        if estimate.is_none() {
            self.counts.dropouts += 1;
        }
        let arrival = self.arrival(hedge.address, true, t, self.config.latency_ms);
        let since_emission_ms = (arrival - t)
            .as_ms_f64()
            .round()
            .clamp(0.0, f64::from(u16::MAX)) as u16;
        let (flags, p) = match estimate {
            Some(p) => (position_flag::TIMESTAMP_MS, p),
            None => (
                position_flag::TIMESTAMP_MS | position_flag::NO_FIX,
                YardPoint3::default(),
            ),
        };
        let [x_mm, y_mm, z_mm] = [p.x_mm, p.y_mm, p.z_mm].map(|v| v.round() as i32);
        let packet = match self.config.family {
            Family::Realtime => Packet::PositionMmRealtime(PositionMmRealtime {
                unix_ms: unix_ms(t),
                x_mm,
                y_mm,
                z_mm,
                flags,
                address: hedge.address,
                orientation: orientation::NOT_APPLICABLE,
                since_emission_ms,
                trailing: Vec::new(),
            }),
            Family::Old => Packet::PositionMm(PositionMm {
                timestamp: hedge_ms(t),
                x_mm,
                y_mm,
                z_mm,
                flags,
                address: hedge.address,
                orientation: orientation::NOT_APPLICABLE,
                since_emission_ms,
                trailing: Vec::new(),
            }),
        };
        self.hedges[i].shadowed = estimate.is_none();
        if let Some(estimate) = estimate {
            self.hedges[i].last_fix = Some((t, estimate, truth));
        }
        self.queue(arrival, packet);
    }

    fn imu(&mut self, i: usize, t: Timestamp, truth: YardPoint3, heading: f64, velocity: Vec2) {
        let Some((_, estimate, truth_at_fix)) = self.hedges[i].last_fix else {
            return;
        };
        self.counts.imu_packets += 1;
        // The IMU carries the last fix forward by the true motion since, with its own small noise.
        let moved = self.frame.marvelmind_from_yard(YardPoint3 {
            x_mm: self.frame.origin_x_mm + truth.x_mm - truth_at_fix.x_mm,
            y_mm: self.frame.origin_y_mm + truth.y_mm - truth_at_fix.y_mm,
            z_mm: 0.0,
        });
        let noise = self.config.imu_noise_mm;
        let x = estimate.x_mm + moved.x_mm + standard_normal(&mut self.rng) * noise;
        let y = estimate.y_mm + moved.y_mm + standard_normal(&mut self.rng) * noise;
        let z = estimate.z_mm;
        let yaw = heading - self.frame.yaw_deg.to_radians();
        let half = yaw / 2.0;
        let quaternion =
            [half.cos(), 0.0, 0.0, half.sin()].map(|q| (q * QUATERNION_SCALE).round() as i16);
        let (sin, cos) = self.frame.yaw_deg.to_radians().sin_cos();
        let v = [
            cos * velocity.x + sin * velocity.y,
            -sin * velocity.x + cos * velocity.y,
            0.0,
        ]
        .map(|c| c.round().clamp(f64::from(i16::MIN), f64::from(i16::MAX)) as i16);
        let timestamp = match self.config.family {
            Family::Realtime => SensorTime::UnixMs(unix_ms(t)),
            Family::Old => SensorTime::HedgeMs(hedge_ms(t)),
        };
        let packet = Packet::FusedImu(FusedImu {
            x_mm: x.round() as i32,
            y_mm: y.round() as i32,
            z_mm: z.round() as i32,
            quaternion,
            velocity_mm_per_s: v,
            accel_mm_per_s2: [0; 3],
            address: self.hedges[i].hedge.address,
            timestamp,
            flags: if self.hedges[i].shadowed {
                fused_flag::POSITION_UNAVAILABLE
            } else {
                0
            },
        });
        let arrival = self.arrival(
            self.hedges[i].hedge.address,
            false,
            t,
            self.config.imu_latency_ms,
        );
        self.queue(arrival, packet);
    }
}

/// The system's own map of its beacons: the true positions in its frame, with the installation's
/// error.
fn beacon_map(
    config: &EmulatorConfig,
    frame: &MarvelmindFrame,
    beacons: &[TrueBeacon],
) -> Vec<BeaconMm> {
    let mut rng = ChaCha8Rng::seed_from_u64(INSTALLATION_SEED);
    beacons
        .iter()
        .map(|b| {
            let at = frame.marvelmind_from_yard(b.at);
            let mut noisy =
                |v: f64| (v + standard_normal(&mut rng) * config.map_noise_mm).round() as i32;
            BeaconMm {
                address: b.address,
                x_mm: noisy(at.x_mm),
                y_mm: noisy(at.y_mm),
                z_mm: noisy(at.z_mm),
                flags: 0,
            }
        })
        .collect()
}

/// The point pairs a lab operator collects to register the system: every beacon as the system's map
/// has it ↔ as surveyed in the yard, and a hedge held still on each surveyed mark, its fixes
/// averaged ↔ the mark. Seeded by the installation, so the simulated lab has one registration.
pub fn survey_pairs(
    config: &EmulatorConfig,
    frame: &MarvelmindFrame,
    beacons: &[TrueBeacon],
    marks: &[YardPoint3],
) -> Vec<crate::ultrasonic::registration::PointPair> {
    use crate::ultrasonic::registration::PointPair;
    let mut rng = ChaCha8Rng::seed_from_u64(INSTALLATION_SEED ^ 1);
    let surveyed = |p: YardPoint3, rng: &mut ChaCha8Rng| {
        [p.x_mm, p.y_mm, p.z_mm].map(|v| v + standard_normal(rng) * SURVEY_NOISE_MM)
    };
    let mut pairs: Vec<PointPair> = beacon_map(config, frame, beacons)
        .iter()
        .zip(beacons)
        .map(|(m, b)| {
            PointPair::new(
                [m.x_mm, m.y_mm, m.z_mm].map(f64::from),
                surveyed(b.at, &mut rng),
            )
        })
        .collect();
    let scale = 1.0 + RANGE_SCALE_PER_C * config.air_temperature_error_c;
    for &mark in marks {
        let mut sum = [0.0; 3];
        let mut count = 0.0;
        for _ in 0..SURVEY_FIXES_PER_MARK {
            let ranges: Vec<_> = beacons
                .iter()
                .map(|b| {
                    (
                        b.at,
                        distance3(mark, b.at) * scale
                            + standard_normal(&mut rng) * config.range_noise_mm,
                    )
                })
                .collect();
            if let Some(p) = trilaterate(&ranges, mark) {
                let m = frame.marvelmind_from_yard(p);
                sum = [sum[0] + m.x_mm, sum[1] + m.y_mm, sum[2] + m.z_mm];
                count += 1.0;
            }
        }
        if count > 0.0 {
            pairs.push(PointPair::new(
                sum.map(|v| v / count),
                surveyed(mark, &mut rng),
            ));
        }
    }
    pairs
}

/// Height of a hedge held on a surveyed mark, mm.
const MARK_HEIGHT_MM: f64 = 150.0;

/// The survey of the simulated lab: its beacons, and a hedge held on every place of `graph`.
pub fn sim_survey(
    world: &super::World,
    graph: &crate::plan::TrackGraph,
) -> Vec<crate::ultrasonic::registration::PointPair> {
    let marks: Vec<YardPoint3> = graph
        .places()
        .iter()
        .map(|p| {
            let at = graph.pose_at(graph.track_position(p.track, p.s_mm).pos).at;
            YardPoint3 {
                x_mm: at.x_mm,
                y_mm: at.y_mm,
                z_mm: MARK_HEIGHT_MM,
            }
        })
        .collect();
    survey_pairs(
        &world.marvelmind.emulator,
        &world.marvelmind.frame,
        &world.beacons,
        &marks,
    )
}

/// The modem's Unix-ms clock at `t`.
pub fn unix_ms(t: Timestamp) -> i64 {
    SIM_UNIX_EPOCH_MS + t.t_ns.div_euclid(NS_PER_MS)
}

/// A hedge's own ms clock at `t`.
fn hedge_ms(t: Timestamp) -> u32 {
    (HEDGE_AWAKE_MS + t.t_ns.div_euclid(NS_PER_MS)).clamp(0, i64::from(u32::MAX)) as u32
}

fn distance3(a: YardPoint3, b: YardPoint3) -> f64 {
    ((a.x_mm - b.x_mm).powi(2) + (a.y_mm - b.y_mm).powi(2) + (a.z_mm - b.z_mm).powi(2)).sqrt()
}

/// The point whose distances to the beacons best match `ranges`, by Gauss–Newton from `start`
/// (the hedge's side of the beacons' plane); `None` if the geometry is singular.
fn trilaterate(ranges: &[(YardPoint3, f64)], start: YardPoint3) -> Option<YardPoint3> {
    let mut p = Vector3::new(start.x_mm, start.y_mm, start.z_mm);
    for _ in 0..TRILATERATION_STEPS {
        let mut jtj = Matrix3::zeros();
        let mut jtr = Vector3::zeros();
        for (beacon, measured) in ranges {
            let b = Vector3::new(beacon.x_mm, beacon.y_mm, beacon.z_mm);
            let diff = p - b;
            let d = diff.norm();
            if d == 0.0 {
                return None;
            }
            let row = diff / d;
            jtj += row * row.transpose();
            jtr += row * (d - measured);
        }
        // Three beacons at one height leave z weakly determined: a small damping keeps the step sane.
        jtj += Matrix3::identity() * 1e-6;
        let step = jtj.try_inverse()? * jtr;
        p -= step;
        if step.norm() < 1e-6 {
            break;
        }
    }
    p.iter().all(|v| v.is_finite()).then(|| YardPoint3 {
        x_mm: p.x,
        y_mm: p.y,
        z_mm: p.z,
    })
}

/// The test field's three beacons, for tests here and in the pipeline.
#[cfg(test)]
pub(crate) fn test_beacons() -> Vec<TrueBeacon> {
    [
        (1, -950.0, 2300.0),
        (2, 3100.0, -950.0),
        (3, 7150.0, 2300.0),
    ]
    .into_iter()
    .map(|(address, x_mm, y_mm)| TrueBeacon {
        address,
        at: YardPoint3 {
            x_mm,
            y_mm,
            z_mm: 1700.0,
        },
    })
    .collect()
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn exact_ranges_trilaterate_to_the_point() {
        let truth = YardPoint3 {
            x_mm: 2500.0,
            y_mm: 800.0,
            z_mm: 150.0,
        };
        let ranges: Vec<_> = test_beacons()
            .iter()
            .map(|b| (b.at, distance3(truth, b.at)))
            .collect();
        let start = YardPoint3 {
            x_mm: 2400.0,
            y_mm: 900.0,
            z_mm: 100.0,
        };
        let p = trilaterate(&ranges, start).unwrap();
        assert!(distance3(p, truth) < 1e-3, "{p:?}");
    }

    #[test]
    fn the_default_config_is_valid_and_the_frame_maps_beacon_one_to_its_origin() {
        assert_eq!(EmulatorConfig::default().check(), Ok(()));
        let frame = MarvelmindFrame {
            origin_x_mm: -950.0,
            origin_y_mm: 2300.0,
            yaw_deg: -38.745967256,
        };
        let b = test_beacons();
        let one = frame.marvelmind_from_yard(b[0].at);
        assert!(one.x_mm.abs() < 1e-9 && one.y_mm.abs() < 1e-9);
        let two = frame.marvelmind_from_yard(b[1].at);
        assert!(two.y_mm.abs() < 1e-6 && two.x_mm > 0.0, "{two:?}");
    }
}
