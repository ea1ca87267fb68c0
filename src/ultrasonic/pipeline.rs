//! Marvelmind bytes → locomotive measurements: decode, convert the sensor's clock to the run's,
//! register into the yard frame, pre-filter per hedge, combine each locomotive's two hedges.
//!
//! The same code reads the live serial stream and the emulator's; it is pure (bytes and arrival
//! times in, measurements out). It follows the IMU-fused 100 Hz stream by default, as the seed's
//! reader did; the fusion issue decides how to weigh it against the fresh 16 Hz fixes.

use std::collections::BTreeMap;

use serde::Serialize;

use super::codec::{Counters, Decoder};
use super::packet::Packet;
use super::prefilter::{
    HedgeFix, HedgePair, LocoFix, PreFilter, PreFilterConfig, PreFilterConfigError,
    PreFilterCounts, Rejections, Verdict,
};
use super::registration::Registration;
use crate::geom::YardPoint;
use crate::hardware::ByteChunk;
use crate::measure::{Cov2, LocoId, Measurement, MeasurementKind, SensorId, SensorSystem};
use crate::time::{Duration, NS_PER_MS, Timestamp};

/// Fixes of a locomotive's two hedges combine only this close in time.
pub const MAX_PAIR_SKEW: Duration = Duration::from_ms(100);
/// Standard deviation given to a Marvelmind fix: the published ~20 mm mean dynamic error.
pub const FIX_SIGMA_MM: f64 = 20.0;

/// A hedge position of the followed stream, in the Marvelmind frame.
struct StreamPosition {
    address: u8,
    xyz_mm: [f64; 3],
    sensor_time: super::packet::SensorTime,
    fix_available: bool,
    pair_heading_rad: Option<f64>,
    is_pair_centre: bool,
}

/// Consecutive jump rejections of the 100 Hz IMU-fused stream (one second) before the pre-filter
/// reacquires.
pub const FUSED_STREAM_REACQUIRE_AFTER: u32 = 100;

/// Which position stream the pipeline follows.
#[derive(Clone, Copy, Debug, Default, PartialEq, Eq, Serialize)]
#[serde(rename_all = "snake_case")]
pub enum Stream {
    /// The hedges' IMU-fused positions (0x0005/0x0085, 100 Hz).
    #[default]
    FusedImu,
    /// The ultrasonic fixes only (0x0001/0x0011/0x0081, 16 Hz).
    Ultrasonic,
}

/// How sensor timestamps map to the run's clock.
#[derive(Clone, Copy, Debug, PartialEq, Eq)]
pub enum SensorClock {
    /// Real-time packets carry Unix ms; the run started at this Unix time.
    UnixMs { run_start_unix_ms: i64 },
    /// Old-family packets count ms since each hedge woke up. Each hedge's offset to the run's
    /// clock is the smallest `arrival − sensor time` seen so far: the capture time it gives is late
    /// by the fastest packet's latency, and a hedge that wakes again (its clock restarts) is placed
    /// afresh once its packets arrive earlier than the offset allows.
    HedgeLocal,
}

/// A locomotive's hedges.
#[derive(Clone, Copy, Debug, PartialEq)]
pub struct LocoHedges {
    pub loco: LocoId,
    pub pair: HedgePair,
}

/// Counts of what the pipeline did.
#[derive(Clone, Debug, Default, PartialEq, Serialize)]
pub struct PipelineCounts {
    /// Position packets of the followed stream.
    pub positions: u64,
    /// Positions from hedges no locomotive is configured with.
    pub unknown_hedges: u64,
    /// Positions whose timestamp cannot be placed on the run's clock (e.g. old-family packets
    /// while the clock expects Unix ms).
    pub unplaceable_times: u64,
    pub loco_fixes: u64,
    /// Summed over the hedges' pre-filters.
    pub rejections: Rejections,
}

/// The Marvelmind pipeline of one modem.
#[derive(Clone, Debug)]
pub struct MarvelmindPipeline {
    decoder: Decoder,
    registration: Registration,
    clock: SensorClock,
    stream: Stream,
    locos: Vec<LocoHedges>,
    filters: BTreeMap<u8, PreFilter>,
    latest: BTreeMap<u8, HedgeFix>,
    /// Per hedge, the smallest arrival − sensor time seen, ns ([`SensorClock::HedgeLocal`]).
    hedge_offsets_ns: BTreeMap<u8, i64>,
    /// Added to a paired hedge pair's heading before registration: the orientation word's zero
    /// direction is not documented and must be calibrated on the track.
    heading_zero_rad: f64,
    /// Everything but the rejections, which the filters count.
    counts: PipelineCounts,
}

/// A locomotive fix with its arrival, as the pipeline hands it on.
#[derive(Clone, Copy, Debug, PartialEq)]
pub struct Output {
    pub loco: LocoId,
    pub fix: LocoFix,
    pub measurement: Measurement,
}

impl MarvelmindPipeline {
    pub fn new(
        registration: Registration,
        clock: SensorClock,
        stream: Stream,
        locos: Vec<LocoHedges>,
        prefilter: &PreFilterConfig,
    ) -> Result<Self, PreFilterConfigError> {
        let mut filters = BTreeMap::new();
        for l in &locos {
            for address in [l.pair.front(), l.pair.rear()] {
                filters.insert(address, PreFilter::new(prefilter.clone())?);
            }
        }
        Ok(Self {
            decoder: Decoder::new(),
            registration,
            clock,
            stream,
            locos,
            filters,
            latest: BTreeMap::new(),
            hedge_offsets_ns: BTreeMap::new(),
            heading_zero_rad: 0.0,
            counts: PipelineCounts::default(),
        })
    }

    /// Calibrates the zero direction of paired hedge pairs' headings.
    pub fn with_heading_zero_rad(mut self, heading_zero_rad: f64) -> Self {
        self.heading_zero_rad = heading_zero_rad;
        self
    }

    pub fn decoder_counters(&self) -> &Counters {
        self.decoder.counters()
    }

    pub fn counts(&self) -> PipelineCounts {
        let rejections = self.filters.values().map(|f| f.counts().rejections).fold(
            Rejections::default(),
            |sum, r| Rejections {
                no_fix: sum.no_fix + r.no_fix,
                outside_plate: sum.outside_plate + r.outside_plate,
                jump: sum.jump + r.jump,
                out_of_order: sum.out_of_order + r.out_of_order,
            },
        );
        PipelineCounts {
            rejections,
            ..self.counts.clone()
        }
    }

    /// The pre-filter counts of one hedge.
    pub fn hedge_counts(&self, address: u8) -> Option<PreFilterCounts> {
        self.filters.get(&address).map(|f| *f.counts())
    }

    /// Feeds one chunk; returns the locomotive fixes it completes, in order.
    pub fn push(&mut self, chunk: &ByteChunk) -> Vec<Output> {
        self.decoder.push(&chunk.bytes);
        let mut out = Vec::new();
        while let Some(decoded) = self.decoder.next_frame() {
            if let Some(o) = self.position(&decoded.packet, chunk.t_arrival) {
                out.push(o);
            }
        }
        out
    }

    fn place_on_run_clock(
        &mut self,
        address: u8,
        time: super::packet::SensorTime,
        t_arrival: Timestamp,
    ) -> Option<Timestamp> {
        use super::packet::SensorTime as Sensor;
        match (self.clock, time) {
            (SensorClock::UnixMs { run_start_unix_ms }, Sensor::UnixMs(ms)) => Some(
                Timestamp::from_ns(ms.checked_sub(run_start_unix_ms)?.checked_mul(NS_PER_MS)?),
            ),
            (SensorClock::HedgeLocal, Sensor::HedgeMs(ms)) => {
                let sensor_ns = i64::from(ms) * NS_PER_MS;
                let seen = t_arrival.t_ns.checked_sub(sensor_ns)?;
                let offset = self.hedge_offsets_ns.entry(address).or_insert(seen);
                *offset = (*offset).min(seen);
                Some(Timestamp::from_ns(sensor_ns + *offset))
            }
            (SensorClock::UnixMs { .. }, Sensor::HedgeMs(_))
            | (SensorClock::HedgeLocal, Sensor::UnixMs(_)) => None,
        }
    }

    /// The hedge position a packet of the followed stream carries, in the Marvelmind frame.
    fn stream_position(&self, packet: &Packet) -> Option<StreamPosition> {
        use super::packet::SensorTime as Sensor;
        match (self.stream, packet) {
            (Stream::FusedImu, Packet::FusedImu(p)) => Some(StreamPosition {
                address: p.address,
                xyz_mm: [p.x_mm, p.y_mm, p.z_mm].map(f64::from),
                sensor_time: p.timestamp,
                fix_available: p.flags & super::packet::fused_flag::POSITION_UNAVAILABLE == 0,
                pair_heading_rad: None,
                is_pair_centre: false,
            }),
            (
                Stream::Ultrasonic,
                Packet::PositionMmRealtime(_) | Packet::PositionMm(_) | Packet::PositionCm(_),
            ) => {
                let p = packet.hedge_position()?;
                let sensor_time = match packet {
                    Packet::PositionMmRealtime(r) => Sensor::UnixMs(r.unix_ms),
                    // Old-family hedge time, converted from 1/64 s ticks where needed.
                    _ => Sensor::HedgeMs(
                        p.sensor_time_ms.round().clamp(0.0, f64::from(u32::MAX)) as u32
                    ),
                };
                Some(StreamPosition {
                    address: p.address,
                    xyz_mm: [p.x_mm, p.y_mm, p.z_mm],
                    sensor_time,
                    fix_available: p.fix_available,
                    pair_heading_rad: p.pair_heading_rad,
                    is_pair_centre: p.is_pair_centre,
                })
            }
            _ => None,
        }
    }

    fn position(&mut self, packet: &Packet, t_arrival: Timestamp) -> Option<Output> {
        let StreamPosition {
            address,
            xyz_mm: xyz,
            sensor_time,
            fix_available,
            pair_heading_rad,
            is_pair_centre,
        } = self.stream_position(packet)?;
        self.counts.positions += 1;
        let Some(t) = self.place_on_run_clock(address, sensor_time, t_arrival) else {
            self.counts.unplaceable_times += 1;
            return None;
        };
        let Some(filter) = self.filters.get_mut(&address) else {
            self.counts.unknown_hedges += 1;
            return None;
        };
        let yard = self.registration.apply(xyz);
        let fix = HedgeFix {
            t,
            address,
            xy: YardPoint::new(yard[0], yard[1]),
            z_mm: yard[2],
            fix_available,
            // The heading's zero direction is undocumented: `heading_zero_rad` calibrates it.
            pair_heading_rad: pair_heading_rad.map(|h| {
                self.registration
                    .apply_heading_rad(h + self.heading_zero_rad)
            }),
            is_pair_centre,
        };
        if filter.accept(&fix) != Verdict::Accepted {
            return None;
        }
        self.latest.insert(address, fix);
        let loco_fix = if fix.is_pair_centre {
            // A paired hedge pair reports its centre and heading itself.
            let loco = *self
                .locos
                .iter()
                .find(|l| l.pair.front() == address || l.pair.rear() == address)?;
            (loco, loco.pair.from_pair_centre(&fix)?)
        } else {
            // Unpaired, a locomotive fix comes with each accepted fix of its front hedge.
            let loco = *self.locos.iter().find(|l| l.pair.front() == address)?;
            let rear = self.latest.get(&loco.pair.rear())?;
            (loco, loco.pair.combine(&fix, rear, MAX_PAIR_SKEW)?)
        };
        let (loco, loco_fix) = loco_fix;
        self.counts.loco_fixes += 1;
        Some(Output {
            loco: loco.loco,
            fix: loco_fix,
            measurement: Measurement {
                loco: loco.loco,
                sensor: SensorId {
                    system: SensorSystem::Marvelmind,
                    instance: address,
                },
                t_capture: loco_fix.t,
                t_arrival: t_arrival.max(loco_fix.t),
                kind: MeasurementKind::Fix2d {
                    xy: loco_fix.xy,
                    cov: Cov2::isotropic(FIX_SIGMA_MM),
                },
            },
        })
    }
}

#[cfg(test)]
mod tests {
    use super::*;
    use crate::geom::{Outline, YardPoint3};
    use crate::plan::{Direction, TrackPos};
    use crate::sim::TruthSample;
    use crate::sim::marvelmind::{Emulator, EmulatorConfig, Family, SIM_UNIX_EPOCH_MS, SimHedge};
    use crate::sim::world::MarvelmindFrame;
    use crate::ultrasonic::prefilter::BodyOffset;
    use crate::ultrasonic::registration::{PointPair, RegistrationKind};

    const FRAME: MarvelmindFrame = MarvelmindFrame {
        origin_x_mm: -950.0,
        origin_y_mm: 2300.0,
        yaw_deg: -38.7,
    };

    fn square(lo: f64, hi: f64) -> Outline {
        Outline {
            vertices: vec![
                YardPoint::new(lo, lo),
                YardPoint::new(hi, lo),
                YardPoint::new(hi, hi),
                YardPoint::new(lo, hi),
            ],
        }
    }

    /// The exact registration of `FRAME`, from noiseless pairs.
    fn registration() -> Registration {
        let pairs: Vec<PointPair> = [
            [0.0, 0.0, 0.0],
            [3000.0, 0.0, 100.0],
            [0.0, 2000.0, 1700.0],
            [2500.0, 1500.0, 150.0],
        ]
        .into_iter()
        .map(|[x, y, z]| {
            let yard = YardPoint3 {
                x_mm: x,
                y_mm: y,
                z_mm: z,
            };
            let m = FRAME.marvelmind_from_yard(yard);
            PointPair::new([m.x_mm, m.y_mm, m.z_mm], [x, y, z])
        })
        .collect();
        Registration::fit(&pairs, RegistrationKind::Rigid).unwrap()
    }

    fn standing(t_ms: i64) -> TruthSample {
        TruthSample {
            t: Timestamp::from_ms(t_ms),
            loco: LocoId(1),
            pos: TrackPos {
                edge: crate::plan::EdgeId(0),
                s_mm: 0.0,
            },
            travel: Direction::Increasing,
            speed_mm_per_s: 0.0,
            accel_mm_per_s2: 0.0,
            xy: YardPoint::new(3000.0, 1500.0),
            heading_rad: 0.0,
            front_heading_rad: 0.0,
            moving: false,
            odometer_mm: 0.0,
        }
    }

    /// The pipeline of locomotive 1 with hedges 11 (front) and 12 (rear), 130 mm each side.
    fn loco_one_pipeline(
        registration: Registration,
        clock: SensorClock,
        stream: Stream,
    ) -> MarvelmindPipeline {
        let pair = HedgePair::new(
            11,
            12,
            BodyOffset::new(130.0, 0.0),
            BodyOffset::new(-130.0, 0.0),
        )
        .unwrap();
        MarvelmindPipeline::new(
            registration,
            clock,
            stream,
            vec![LocoHedges {
                loco: LocoId(1),
                pair,
            }],
            &PreFilterConfig::with_defaults(square(0.0, 6200.0)),
        )
        .unwrap()
    }

    fn run(family: Family, seconds: i64) -> (Vec<Output>, MarvelmindPipeline) {
        let config = EmulatorConfig {
            family,
            jump_probability: 0.0,
            multipath_probability: 0.0,
            ..EmulatorConfig::default()
        };
        let hedges = vec![
            SimHedge {
                loco: LocoId(1),
                address: 11,
                along_mm: 130.0,
                across_mm: 0.0,
                height_mm: 150.0,
            },
            SimHedge {
                loco: LocoId(1),
                address: 12,
                along_mm: -130.0,
                across_mm: 0.0,
                height_mm: 150.0,
            },
            // A hedge no locomotive is configured with.
            SimHedge {
                loco: LocoId(1),
                address: 99,
                along_mm: 0.0,
                across_mm: 0.0,
                height_mm: 150.0,
            },
        ];
        let mut emulator = Emulator::new(
            config,
            FRAME,
            crate::sim::marvelmind::test_beacons(),
            hedges,
            square(-1000.0, 7000.0),
            5,
        );
        let clock = match family {
            Family::Realtime => SensorClock::UnixMs {
                run_start_unix_ms: SIM_UNIX_EPOCH_MS,
            },
            Family::Old => SensorClock::HedgeLocal,
        };
        let mut pipeline = loco_one_pipeline(registration(), clock, Stream::FusedImu);
        let mut outputs = Vec::new();
        for step in 0..seconds * 100 {
            emulator.step(&[standing(step * 10)], &[standing(step * 10 + 10)]);
            for chunk in emulator.drain_arrived(Timestamp::from_ms(step * 10 + 10)) {
                outputs.extend(pipeline.push(&chunk));
            }
        }
        (outputs, pipeline)
    }

    #[test]
    fn the_emulated_stream_gives_fixes_near_the_truth() {
        let (outputs, pipeline) = run(Family::Realtime, 5);
        assert!(outputs.len() > 400, "{} fixes in 5 s", outputs.len());
        let truth = YardPoint::new(3000.0, 1500.0);
        let mean_error = outputs
            .iter()
            .map(|o| o.fix.xy.distance_to(truth))
            .sum::<f64>()
            / outputs.len() as f64;
        assert!(mean_error < 30.0, "{mean_error}");
        for o in &outputs {
            assert!(o.fix.heading_rad.abs() < 0.5, "{}", o.fix.heading_rad);
            assert!(o.measurement.check().is_ok());
            assert!(o.measurement.t_arrival >= o.measurement.t_capture);
        }
        let counts = pipeline.counts();
        assert!(counts.unknown_hedges > 0, "{counts:?}");
        assert_eq!(pipeline.decoder_counters().crc_failures, 0);
    }

    #[test]
    fn old_family_times_are_placed_on_the_run_clock() {
        let (outputs, pipeline) = run(Family::Old, 3);
        assert!(outputs.len() > 200, "{}", outputs.len());
        assert_eq!(pipeline.counts().unplaceable_times, 0);
        // Captures land within the run, a little late by the fastest packet's latency at most.
        for o in &outputs {
            let t = o.measurement.t_capture;
            assert!(t >= Timestamp::ZERO && t <= Timestamp::from_ms(3000), "{t}");
        }
    }

    #[test]
    fn a_paired_hedge_pair_gives_its_centre_and_heading() {
        use crate::ultrasonic::codec::encode;
        use crate::ultrasonic::packet::{PositionMmRealtime, orientation};
        let identity: Vec<PointPair> = [
            [0.0, 0.0, 0.0],
            [1000.0, 0.0, 0.0],
            [0.0, 1000.0, 0.0],
            [0.0, 0.0, 1000.0],
        ]
        .into_iter()
        .map(|p| PointPair::new(p, p))
        .collect();
        let mut pipeline = loco_one_pipeline(
            Registration::fit(&identity, RegistrationKind::Rigid).unwrap(),
            SensorClock::UnixMs {
                run_start_unix_ms: SIM_UNIX_EPOCH_MS,
            },
            Stream::Ultrasonic,
        );
        let mut bytes = Vec::new();
        let packet = Packet::PositionMmRealtime(PositionMmRealtime {
            unix_ms: SIM_UNIX_EPOCH_MS + 500,
            x_mm: 2000,
            y_mm: 1000,
            z_mm: 150,
            flags: 0,
            address: 12,
            orientation: orientation::PAIR_CENTRE | 900,
            since_emission_ms: 40,
            trailing: Vec::new(),
        });
        encode(&packet, &mut bytes).unwrap();
        let chunk = ByteChunk {
            t_arrival: Timestamp::from_ms(560),
            bytes,
        };
        let outputs = pipeline.push(&chunk);
        assert_eq!(outputs.len(), 1);
        let fix = outputs[0].fix;
        assert!(fix.from_pair);
        assert!(
            (fix.heading_rad - std::f64::consts::FRAC_PI_2).abs() < 1e-9,
            "{}",
            fix.heading_rad
        );
        assert!(
            fix.xy.distance_to(YardPoint::new(2000.0, 1000.0)) < 1e-6,
            "{:?}",
            fix.xy
        );
        assert_eq!(outputs[0].measurement.t_capture, Timestamp::from_ms(500));
    }
}
