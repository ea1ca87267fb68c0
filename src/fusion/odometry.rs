//! A locomotive's status as fusion's odometry, from the link's messages alone.
//!
//! A bridge reports its wheel encoder's speed along the heading of the move it runs, never
//! negative, and its odometer, the distance run since power-up. Fusion wants the speed along the
//! locomotive's own forward direction and the distance since the previous status: the speed's sign
//! comes from the heading of the move the status names, which only the orders sent to that bridge
//! say. [`StatusOdometry`] therefore watches both directions of a link — the orders going out, the
//! statuses coming in — and nothing else, so a replay that feeds it the recorded messages derives
//! the same measurements, bit for bit, as the run that sent and received them.

use std::collections::{BTreeMap, VecDeque};

use firmware_bridge::protocol::{Heading, LocoStatus, ToLoco};

use crate::measure::{LocoId, Measurement, MeasurementKind, SensorId, SensorSystem};
use crate::time::Timestamp;

/// Orders remembered per locomotive: a status names the order being run, and a bridge takes a new
/// order only at a stand, so only the newest few can still be named.
const ORDERS_KEPT: usize = 4;

/// The headings of a locomotive's recent orders, and its last status's odometer.
#[derive(Clone, Debug, Default)]
struct LinkMemory {
    /// (order id, the heading of each of its moves), oldest first.
    orders: VecDeque<(u32, Vec<Heading>)>,
    odometer_mm: Option<f64>,
}

/// Odometry measurements from the statuses of every locomotive's link (see the module's
/// documentation).
#[derive(Clone, Debug, Default)]
pub struct StatusOdometry {
    links: BTreeMap<LocoId, LinkMemory>,
}

impl StatusOdometry {
    pub fn new() -> Self {
        Self::default()
    }

    /// A message sent to `loco`'s bridge: an order's move headings are remembered.
    pub fn sent(&mut self, loco: LocoId, message: &ToLoco) {
        let ToLoco::Order(order) = message else {
            return;
        };
        let memory = self.links.entry(loco).or_default();
        memory.orders.retain(|(id, _)| *id != order.id);
        memory
            .orders
            .push_back((order.id, order.moves.iter().map(|m| m.heading).collect()));
        while memory.orders.len() > ORDERS_KEPT {
            memory.orders.pop_front();
        }
    }

    /// A status received at `now` from a bridge on a clock other than ours (the lab's: a bridge
    /// stamps its status with its own clock): as [`Self::received`], captured at the status's time
    /// placed on our clock by the offset the bridge reports (`clock_offset_ns`: its clock minus
    /// ours, the heartbeats' least latency included), never later than its arrival; a status that
    /// reports no offset (before the session's first heartbeat, or version 2) is taken as captured
    /// when it arrived, one network hop late.
    pub fn received_on_bridge_clock(
        &mut self,
        loco: LocoId,
        status: &LocoStatus,
        now: Timestamp,
    ) -> Measurement {
        let t_capture = status.clock_offset_ns.map_or(now, |offset| {
            Timestamp::from_ns(status.t_ns.saturating_sub(offset)).min(now)
        });
        Measurement {
            t_capture,
            ..self.received(loco, status, now)
        }
    }

    /// A status received from `loco`'s bridge at `now`: its speed along the locomotive's forward
    /// direction, captured at the status's time (never later than its arrival), and the distance
    /// since the previous status.
    pub fn received(&mut self, loco: LocoId, status: &LocoStatus, now: Timestamp) -> Measurement {
        let memory = self.links.entry(loco).or_default();
        let heading = status.order.and_then(|order| {
            let (_, headings) = memory.orders.iter().find(|(id, _)| *id == order)?;
            headings
                .get(usize::try_from(status.move_index?).ok()?)
                .copied()
        });
        let forward = match heading {
            Some(Heading::RearFirst) => -1.0,
            Some(Heading::FrontFirst) | None => 1.0,
        };
        let ds_mm = memory
            .odometer_mm
            .map_or(0.0, |previous| status.odometer_mm - previous);
        memory.odometer_mm = Some(status.odometer_mm);
        Measurement {
            loco,
            sensor: SensorId {
                system: SensorSystem::Odometry,
                instance: u8::try_from(loco.0).unwrap_or(u8::MAX),
            },
            t_capture: Timestamp::from_ns(status.t_ns).min(now),
            t_arrival: now,
            kind: MeasurementKind::Odometry {
                speed_mm_per_s: forward * status.speed_mm_per_s,
                ds_mm,
            },
        }
    }
}

#[cfg(test)]
#[allow(
    clippy::unwrap_used,
    reason = "a test fails loudly on the first surprise"
)]
mod tests {
    use firmware_bridge::protocol::{AtoState, Move, MoveKind, Order};

    use super::*;

    const LOCO: LocoId = LocoId(2);

    fn order(id: u32, headings: &[Heading]) -> ToLoco {
        ToLoco::Order(Order {
            id,
            loco: LOCO.0,
            moves: headings
                .iter()
                .zip(0..)
                .map(|(&heading, index)| Move {
                    index,
                    kind: MoveKind::Drive,
                    heading,
                    route: Vec::new(),
                    switches: Vec::new(),
                    speed_profile: Vec::new(),
                    stop_mm: 0.0,
                    obstacles: Vec::new(),
                    approach_mm_per_s: None,
                })
                .collect(),
        })
    }

    fn status(order: Option<u32>, move_index: u32, speed: f64, odometer_mm: f64) -> LocoStatus {
        LocoStatus {
            loco: LOCO.0,
            t_ns: 1_000,
            state: AtoState::Driving,
            order,
            move_index: order.map(|_| move_index),
            along_mm: 0.0,
            speed_mm_per_s: speed,
            odometer_mm,
            encoder_ticks: 0,
            eoa_mm: 0.0,
            faults: Vec::new(),
            clock_offset_ns: None,
        }
    }

    fn speed_and_ds(m: &Measurement) -> (f64, f64) {
        match m.kind {
            MeasurementKind::Odometry {
                speed_mm_per_s,
                ds_mm,
            } => (speed_mm_per_s, ds_mm),
            _ => panic!("not odometry: {m:?}"),
        }
    }

    #[test]
    fn a_move_run_rear_first_gives_a_negative_speed_and_the_odometer_gives_the_distance() {
        let mut odometry = StatusOdometry::new();
        odometry.sent(LOCO, &order(7, &[Heading::FrontFirst, Heading::RearFirst]));
        let now = Timestamp::from_ns(5_000);
        let first = odometry.received(LOCO, &status(Some(7), 0, 120.0, 1000.0), now);
        assert_eq!(speed_and_ds(&first), (120.0, 0.0));
        assert_eq!(first.t_capture, Timestamp::from_ns(1_000));
        assert_eq!(first.t_arrival, now);
        let second = odometry.received(LOCO, &status(Some(7), 1, 80.0, 1012.5), now);
        assert_eq!(speed_and_ds(&second), (-80.0, 12.5));
    }

    #[test]
    fn a_status_naming_no_known_order_counts_forward() {
        let mut odometry = StatusOdometry::new();
        odometry.sent(LOCO, &order(1, &[Heading::RearFirst]));
        let now = Timestamp::from_ns(5_000);
        for unknown in [None, Some(9)] {
            let m = odometry.received(LOCO, &status(unknown, 0, 50.0, 0.0), now);
            assert_eq!(speed_and_ds(&m).0, 50.0);
        }
        // A move index beyond the order's moves is not a heading either.
        let m = odometry.received(LOCO, &status(Some(1), 3, 50.0, 0.0), now);
        assert_eq!(speed_and_ds(&m).0, 50.0);
    }

    #[test]
    fn only_the_newest_orders_are_remembered_and_a_status_is_never_captured_after_it_arrived() {
        let mut odometry = StatusOdometry::new();
        for id in 0..10 {
            odometry.sent(LOCO, &order(id, &[Heading::RearFirst]));
        }
        let early = Timestamp::from_ns(500);
        let oldest = odometry.received(LOCO, &status(Some(0), 0, 10.0, 0.0), early);
        assert_eq!(speed_and_ds(&oldest).0, 10.0, "order 0 was forgotten");
        assert_eq!(oldest.t_capture, early);
        let newest = odometry.received(LOCO, &status(Some(9), 0, 10.0, 0.0), early);
        assert_eq!(speed_and_ds(&newest).0, -10.0);
    }

    #[test]
    fn a_status_on_another_clock_is_placed_on_ours_by_the_offset_it_reports() {
        let mut odometry = StatusOdometry::new();
        let now = Timestamp::from_ns(9_000_000);
        // The bridge's clock is far ahead of ours, and it does not say by how much yet: taken as
        // captured on arrival.
        let mut ahead = status(None, 0, 30.0, 5.0);
        ahead.t_ns = 1_000_000_000_000;
        let m = odometry.received_on_bridge_clock(LOCO, &ahead, now);
        assert_eq!((m.t_capture, m.t_arrival), (now, now));
        assert_eq!(speed_and_ds(&m), (30.0, 0.0));
        // Now it does: captured 4 ms before it arrived.
        ahead.clock_offset_ns = Some(1_000_000_000_000 - 5_000_000);
        let m = odometry.received_on_bridge_clock(LOCO, &ahead, now);
        assert_eq!(m.t_capture, Timestamp::from_ns(5_000_000));
        // An offset that would put the capture after the arrival is held at the arrival.
        ahead.clock_offset_ns = Some(1_000_000_000_000 - 20_000_000);
        let m = odometry.received_on_bridge_clock(LOCO, &ahead, now);
        assert_eq!(m.t_capture, now);
    }
}
