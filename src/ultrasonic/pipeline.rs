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
    pub rejections: Rejections,
    pub loco_fixes: u64,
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
            counts: PipelineCounts::default(),
        })
    }

    pub fn decoder_counters(&self) -> &Counters {
        self.decoder.counters()
    }

    pub fn counts(&self) -> PipelineCounts {
        let mut counts = self.counts.clone();
        counts.rejections = Rejections::default();
        for filter in self.filters.values() {
            let r = filter.counts().rejections;
            counts.rejections.no_fix += r.no_fix;
            counts.rejections.outside_plate += r.outside_plate;
            counts.rejections.jump += r.jump;
            counts.rejections.out_of_order += r.out_of_order;
        }
        counts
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

    fn to_run_clock(&self, time: super::packet::Timestamp) -> Option<Timestamp> {
        match (self.clock, time) {
            (SensorClock::UnixMs { run_start_unix_ms }, super::packet::Timestamp::UnixMs(ms)) => {
                Some(Timestamp::from_ns(
                    ms.checked_sub(run_start_unix_ms)?.checked_mul(NS_PER_MS)?,
                ))
            }
            (SensorClock::UnixMs { .. }, super::packet::Timestamp::HedgeMs(_)) => None,
        }
    }

    /// The hedge position a packet of the followed stream carries: (address, Marvelmind xyz,
    /// sensor time, fix available).
    fn stream_position(
        &self,
        packet: &Packet,
    ) -> Option<(u8, [f64; 3], super::packet::Timestamp, bool)> {
        use super::packet::Timestamp as Sensor;
        use super::packet::position_flag::NO_FIX;
        match (self.stream, packet) {
            (Stream::FusedImu, Packet::FusedImu(p)) => Some((
                p.address,
                [p.x_mm, p.y_mm, p.z_mm].map(f64::from),
                p.timestamp,
                p.flags & 1 == 0,
            )),
            (Stream::Ultrasonic, Packet::PositionMmRealtime(p)) => Some((
                p.address,
                [p.x_mm, p.y_mm, p.z_mm].map(f64::from),
                Sensor::UnixMs(p.unix_ms),
                p.flags & NO_FIX == 0,
            )),
            (Stream::Ultrasonic, Packet::PositionMm(p)) => Some((
                p.address,
                [p.x_mm, p.y_mm, p.z_mm].map(f64::from),
                Sensor::HedgeMs(p.timestamp),
                p.flags & NO_FIX == 0,
            )),
            _ => None,
        }
    }

    fn position(&mut self, packet: &Packet, t_arrival: Timestamp) -> Option<Output> {
        let (address, xyz, sensor_time, fix_available) = self.stream_position(packet)?;
        self.counts.positions += 1;
        let Some(t) = self.to_run_clock(sensor_time) else {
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
            pair_heading_rad: None,
            is_pair_centre: false,
        };
        if filter.accept(&fix) != Verdict::Accepted {
            return None;
        }
        self.latest.insert(address, fix);
        // A locomotive fix comes with each accepted fix of its front hedge.
        let loco = *self.locos.iter().find(|l| l.pair.front() == address)?;
        let rear = self.latest.get(&loco.pair.rear())?;
        let loco_fix = loco.pair.combine(&fix, rear, MAX_PAIR_SKEW)?;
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
