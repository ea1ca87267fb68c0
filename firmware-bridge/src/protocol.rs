//! The messages of the locomotive link, both ways, version [`PROTOCOL_VERSION`].
//!
//! Every frame carries one [`Envelope`]: the protocol version, the sender's sequence number and one
//! message. Distances are millimetres along the current move's route (0 at the move's start), speeds
//! mm/s, times nanoseconds on the sender's clock. The link below (framing and the Noise session)
//! delivers envelopes authenticated and in order; the protocol itself never trusts a field to be
//! sane, so [`Move::check`] refuses an order whose geometry does not add up.

use serde::{Deserialize, Serialize};

/// The version both ends speak; an envelope of another version is refused.
/// Version 2 added [`ToLoco::Cancel`]; version 3 [`LocoStatus::clock_offset_ns`].
pub const PROTOCOL_VERSION: u16 = 3;

/// A locomotive, by the number the lab gives it.
pub type LocoNumber = u16;

/// One frame's content.
#[derive(Clone, Debug, PartialEq, Serialize, Deserialize)]
#[cfg_attr(feature = "schemars", derive(schemars::JsonSchema))]
pub struct Envelope<M> {
    pub version: u16,
    /// The sender's count of envelopes sent in this session, from 0.
    pub seq: u32,
    pub message: M,
}

impl<M> Envelope<M> {
    pub fn new(seq: u32, message: M) -> Self {
        Self {
            version: PROTOCOL_VERSION,
            seq,
            message,
        }
    }
}

/// From the controller (or an emergency-stop tool) to the locomotive.
#[derive(Clone, Debug, PartialEq, Serialize, Deserialize)]
#[cfg_attr(feature = "schemars", derive(schemars::JsonSchema))]
pub enum ToLoco {
    /// The first message of every session: who is speaking. A new controller session takes over
    /// from an older one; tool sessions may only stop the locomotive.
    Hello { role: PeerRole, name: String },
    /// A new shunting order; it replaces an order not yet started and is refused while moving.
    Order(Order),
    /// Grants or extends (or shortens, while standing) the authority on a move of the current order.
    Authority(MovementAuthority),
    /// The controller's fused position of the locomotive.
    Position(PositionUpdate),
    /// Keeps the link alive when there is nothing else to say.
    Heartbeat { t_ns: i64 },
    /// Stop now, at the emergency deceleration; any authenticated session may send it.
    EmergencyStop { reason: String },
    /// Clears an emergency stop or a fault stop; the locomotive then waits for authority.
    Resume,
    /// Ends order `order`: no later move starts and no more authority is taken for it; the
    /// locomotive brakes to a stand at the service deceleration (supervised against the current
    /// move's end of authority, which stays in force meanwhile) and the order is over once it
    /// stands (its status then names no order). Stopped, the order ends after the Resume. An order
    /// it is not running is acknowledged: there is nothing left to cancel.
    Cancel { order: u32 },
}

/// Who opened a session to the locomotive.
#[derive(Clone, Copy, Debug, PartialEq, Eq, Serialize, Deserialize)]
#[cfg_attr(feature = "schemars", derive(schemars::JsonSchema))]
pub enum PeerRole {
    /// The yard's controller: orders, authority, positions, heartbeats.
    Controller,
    /// An emergency-stop tool (or an operator's panel): emergency stops only.
    Tool,
}

/// From the locomotive to whoever holds the session.
#[derive(Clone, Debug, PartialEq, Serialize, Deserialize)]
#[cfg_attr(feature = "schemars", derive(schemars::JsonSchema))]
pub enum FromLoco {
    Status(LocoStatus),
    /// A message was taken: the envelope's sequence number.
    Ack {
        seq: u32,
    },
    /// A message was refused, with why.
    Refused {
        seq: u32,
        reason: Refusal,
    },
}

/// A shunting order: the moves one locomotive makes, in order.
#[derive(Clone, Debug, PartialEq, Serialize, Deserialize)]
#[cfg_attr(feature = "schemars", derive(schemars::JsonSchema))]
pub struct Order {
    pub id: u32,
    pub loco: LocoNumber,
    pub moves: Vec<Move>,
}

/// What a move is for.
#[derive(Clone, Copy, Debug, PartialEq, Eq, Serialize, Deserialize)]
#[cfg_attr(feature = "schemars", derive(schemars::JsonSchema))]
pub enum MoveKind {
    /// Drive to a place and stop there.
    Drive,
    /// Approach a standing wagon at the approach speed and couple to it.
    Couple,
    /// Push coupled wagons ahead.
    Push,
    /// Stand and uncouple.
    Uncouple,
    /// Push over the hump at the humping speed.
    Hump,
}

impl std::fmt::Display for MoveKind {
    fn fmt(&self, f: &mut std::fmt::Formatter<'_>) -> std::fmt::Result {
        f.write_str(match self {
            MoveKind::Drive => "drive",
            MoveKind::Couple => "couple",
            MoveKind::Push => "push",
            MoveKind::Uncouple => "uncouple",
            MoveKind::Hump => "hump",
        })
    }
}

/// Which end of the locomotive leads.
#[derive(Clone, Copy, Debug, PartialEq, Eq, Serialize, Deserialize)]
#[cfg_attr(feature = "schemars", derive(schemars::JsonSchema))]
pub enum Heading {
    FrontFirst,
    RearFirst,
}

/// One edge of a move's route, in the order driven.
#[derive(Clone, Debug, PartialEq, Serialize, Deserialize)]
#[cfg_attr(feature = "schemars", derive(schemars::JsonSchema))]
pub struct RouteStep {
    /// The edge's index in the track plan.
    pub edge: u32,
    /// Whether the edge is driven against its direction.
    pub reversed: bool,
    pub length_mm: f64,
}

/// The position a switch on the route is set to.
#[derive(Clone, Debug, PartialEq, Serialize, Deserialize)]
#[cfg_attr(feature = "schemars", derive(schemars::JsonSchema))]
pub struct SwitchSetting {
    pub switch: u32,
    pub leg: Leg,
    /// Where along the route the switch's fouling point is passed, mm.
    pub at_mm: f64,
}

#[derive(Clone, Copy, Debug, PartialEq, Eq, Serialize, Deserialize)]
#[cfg_attr(feature = "schemars", derive(schemars::JsonSchema))]
pub enum Leg {
    Left,
    Straight,
    Right,
}

/// A speed limit from `from_mm` on, until the next section's start (or the end of the route).
#[derive(Clone, Copy, Debug, PartialEq, Serialize, Deserialize)]
#[cfg_attr(feature = "schemars", derive(schemars::JsonSchema))]
pub struct SpeedSection {
    pub from_mm: f64,
    pub limit_mm_per_s: f64,
}

/// A standing vehicle on the route: from `from_mm` to `from_mm + length_mm` along it.
#[derive(Clone, Debug, PartialEq, Serialize, Deserialize)]
#[cfg_attr(feature = "schemars", derive(schemars::JsonSchema))]
pub struct Obstacle {
    pub name: String,
    pub from_mm: f64,
    pub length_mm: f64,
}

/// One move of an order.
#[derive(Clone, Debug, PartialEq, Serialize, Deserialize)]
#[cfg_attr(feature = "schemars", derive(schemars::JsonSchema))]
pub struct Move {
    /// Index of the move in its order, from 0.
    pub index: u32,
    pub kind: MoveKind,
    pub heading: Heading,
    pub route: Vec<RouteStep>,
    pub switches: Vec<SwitchSetting>,
    /// Speed limits along the route; the first starts at 0.
    pub speed_profile: Vec<SpeedSection>,
    /// Where the locomotive's reference point is to stop, mm along the route.
    pub stop_mm: f64,
    pub obstacles: Vec<Obstacle>,
    /// Speed of the last stretch of a coupling approach, mm/s.
    pub approach_mm_per_s: Option<f64>,
}

/// Why an order, authority or command was refused.
#[derive(Clone, Debug, PartialEq, Serialize, Deserialize, thiserror::Error)]
#[cfg_attr(feature = "schemars", derive(schemars::JsonSchema))]
pub enum Refusal {
    #[error("protocol version {got}, this bridge speaks {expected}")]
    Version { got: u16, expected: u16 },
    #[error("order for locomotive {got}, this is locomotive {expected}")]
    WrongLoco {
        got: LocoNumber,
        expected: LocoNumber,
    },
    #[error("a move is under way; new orders are taken at a stand")]
    Moving,
    #[error("stopped by {0}; send Resume first")]
    Stopped(StopCause),
    #[error("no order {order} move {index} to grant authority on")]
    NoSuchMove { order: u32, index: u32 },
    #[error(
        "authority cannot be shortened below {min_mm:.1} mm while moving (asked {asked_mm:.1} mm)"
    )]
    ShortenedWhileMoving { asked_mm: f64, min_mm: f64 },
    #[error("bad order: {0}")]
    BadOrder(String),
    #[error("only the controller's session may {0}")]
    NotController(String),
}

/// The authority to run a move of the current order up to `eoa_mm` along its route.
#[derive(Clone, Copy, Debug, PartialEq, Serialize, Deserialize)]
#[cfg_attr(feature = "schemars", derive(schemars::JsonSchema))]
pub struct MovementAuthority {
    pub order: u32,
    pub move_index: u32,
    /// The end of authority, mm along the move's route; never passed.
    pub eoa_mm: f64,
}

/// The controller's estimate of where the locomotive is.
#[derive(Clone, Copy, Debug, PartialEq, Serialize, Deserialize)]
#[cfg_attr(feature = "schemars", derive(schemars::JsonSchema))]
pub struct PositionUpdate {
    pub order: u32,
    pub move_index: u32,
    /// Controller time the estimate is for, ns.
    pub t_ns: i64,
    pub along_mm: f64,
    pub speed_mm_per_s: f64,
    /// One standard deviation of `along_mm`.
    pub sigma_mm: f64,
}

/// What the ATO controller is doing.
#[derive(Clone, Copy, Debug, PartialEq, Eq, Serialize, Deserialize)]
#[cfg_attr(feature = "schemars", derive(schemars::JsonSchema))]
pub enum AtoState {
    /// No order, or the order is done.
    Idle,
    /// An order, but no authority beyond where it stands.
    WaitingForAuthority,
    /// Running under supervision.
    Driving,
    /// Standing at the move's stopping point.
    Arrived,
    /// Braking or standing after a fail-safe reaction.
    Stopping(StopCause),
}

impl std::fmt::Display for AtoState {
    fn fmt(&self, f: &mut std::fmt::Formatter<'_>) -> std::fmt::Result {
        match self {
            AtoState::Idle => f.write_str("idle"),
            AtoState::WaitingForAuthority => f.write_str("waiting for movement authority"),
            AtoState::Driving => f.write_str("driving"),
            AtoState::Arrived => f.write_str("arrived"),
            AtoState::Stopping(cause) => write!(f, "stopping after {cause}"),
        }
    }
}

/// Why the locomotive stopped on its own.
#[derive(Clone, Copy, Debug, PartialEq, Eq, Serialize, Deserialize, thiserror::Error)]
#[cfg_attr(feature = "schemars", derive(schemars::JsonSchema))]
pub enum StopCause {
    #[error("an emergency stop")]
    EmergencyStop,
    #[error("a silent link")]
    LinkSilent,
    #[error("a position disagreement")]
    PositionDisagreement,
    #[error("overspeed")]
    Overspeed,
    #[error("a silent Arduino")]
    ArduinoSilent,
}

/// Something wrong on board, reported in every status until cleared.
#[derive(Clone, Copy, Debug, PartialEq, Serialize, Deserialize)]
#[cfg_attr(feature = "schemars", derive(schemars::JsonSchema))]
pub enum Fault {
    /// The controller's position and dead reckoning differ by this much, mm.
    PositionDisagreement { difference_mm: f64 },
    /// The Arduino has sent no encoder reading for this long, ms.
    ArduinoSilent { for_ms: u32 },
    /// Frames dropped by the link since the session began.
    LinkDrops { unauthenticated: u32, replayed: u32 },
}

/// The locomotive's report, sent at the controller's rate.
#[derive(Clone, Debug, PartialEq, Serialize, Deserialize)]
#[cfg_attr(feature = "schemars", derive(schemars::JsonSchema))]
pub struct LocoStatus {
    pub loco: LocoNumber,
    /// Locomotive time, ns.
    pub t_ns: i64,
    pub state: AtoState,
    /// The order and move being run, if any.
    pub order: Option<u32>,
    pub move_index: Option<u32>,
    /// Dead-reckoned position along the move's route, mm.
    pub along_mm: f64,
    /// Speed from the encoder, mm/s (never negative: it runs along the move's heading).
    pub speed_mm_per_s: f64,
    /// Distance run since power-up, mm.
    pub odometer_mm: f64,
    pub encoder_ticks: u64,
    /// The end of authority it supervises, mm along the route.
    pub eoa_mm: f64,
    pub faults: Vec<Fault>,
    /// The loco's clock minus the controller's, as the controller's heartbeats give it (the least
    /// of the last 5 s, their one-way latency included, rising by at most 200 ppm), ns: the controller places `t_ns` on its
    /// own clock at `t_ns − clock_offset_ns`. `None` before the session's first heartbeat.
    /// (Version 3; a recording made with version 2 has none.)
    #[serde(default)]
    pub clock_offset_ns: Option<i64>,
}

impl Move {
    pub fn length_mm(&self) -> f64 {
        self.route.iter().map(|s| s.length_mm).sum()
    }

    /// The speed limit at `along_mm`, mm/s; a locomotive standing a hair behind the move's start
    /// (dead reckoning settles either side of 0) is under the first section's limit.
    pub fn limit_at(&self, along_mm: f64) -> f64 {
        let along_mm = along_mm.max(0.0);
        self.speed_profile
            .iter()
            .take_while(|s| s.from_mm <= along_mm)
            .last()
            .map_or(0.0, |s| s.limit_mm_per_s)
    }

    /// Whether the move's geometry is consistent: positive lengths, a profile that starts at 0 and
    /// rises, the stopping point on the route, finite numbers everywhere.
    pub fn check(&self) -> Result<(), String> {
        let finite = |what: &str, v: f64| {
            if v.is_finite() {
                Ok(())
            } else {
                Err(format!(
                    "move {}: {what} is not a finite number",
                    self.index
                ))
            }
        };
        if self.route.is_empty() {
            return Err(format!("move {}: the route is empty", self.index));
        }
        for step in &self.route {
            finite("a route step's length", step.length_mm)?;
            if step.length_mm <= 0.0 {
                return Err(format!(
                    "move {}: edge {} has length {} mm",
                    self.index, step.edge, step.length_mm
                ));
            }
        }
        let length = self.length_mm();
        finite("the stopping point", self.stop_mm)?;
        if !(0.0..=length).contains(&self.stop_mm) {
            return Err(format!(
                "move {}: stopping point {:.1} mm is off the {length:.1} mm route",
                self.index, self.stop_mm
            ));
        }
        match self.speed_profile.first() {
            Some(first) if first.from_mm == 0.0 => {}
            _ => {
                return Err(format!(
                    "move {}: the speed profile does not start at 0 mm",
                    self.index
                ));
            }
        }
        for pair in self.speed_profile.windows(2) {
            if pair[1].from_mm <= pair[0].from_mm || pair[1].from_mm.is_nan() {
                return Err(format!(
                    "move {}: speed sections are not in rising order",
                    self.index
                ));
            }
        }
        for section in &self.speed_profile {
            finite("a speed section", section.from_mm)?;
            finite("a speed limit", section.limit_mm_per_s)?;
            if section.limit_mm_per_s < 0.0 {
                return Err(format!("move {}: a negative speed limit", self.index));
            }
        }
        for obstacle in &self.obstacles {
            finite("an obstacle's position", obstacle.from_mm)?;
            finite("an obstacle's length", obstacle.length_mm)?;
            if obstacle.length_mm < 0.0 {
                return Err(format!(
                    "move {}: obstacle {} has a negative length",
                    self.index, obstacle.name
                ));
            }
        }
        if let Some(v) = self.approach_mm_per_s {
            finite("the approach speed", v)?;
            if v <= 0.0 {
                return Err(format!(
                    "move {}: the approach speed is not positive",
                    self.index
                ));
            }
        }
        for s in &self.switches {
            finite("a switch's position", s.at_mm)?;
        }
        Ok(())
    }
}

impl Order {
    /// Whether every move is consistent and numbered in order.
    pub fn check(&self) -> Result<(), String> {
        if self.moves.is_empty() {
            return Err(format!("order {} has no moves", self.id));
        }
        for (i, m) in self.moves.iter().enumerate() {
            if m.index as usize != i {
                return Err(format!(
                    "order {}: move {} is numbered {}",
                    self.id, i, m.index
                ));
            }
            m.check()?;
        }
        Ok(())
    }
}

#[cfg(test)]
pub(crate) mod tests {
    use super::*;

    /// A two-edge move with a slow section, a wagon and a coupling approach.
    pub(crate) fn sample_move(index: u32) -> Move {
        Move {
            index,
            kind: MoveKind::Couple,
            heading: Heading::RearFirst,
            route: vec![
                RouteStep {
                    edge: 3,
                    reversed: false,
                    length_mm: 1200.0,
                },
                RouteStep {
                    edge: 7,
                    reversed: true,
                    length_mm: 800.0,
                },
            ],
            switches: vec![SwitchSetting {
                switch: 2,
                leg: Leg::Right,
                at_mm: 1150.0,
            }],
            speed_profile: vec![
                SpeedSection {
                    from_mm: 0.0,
                    limit_mm_per_s: 250.0,
                },
                SpeedSection {
                    from_mm: 1100.0,
                    limit_mm_per_s: 120.0,
                },
            ],
            stop_mm: 1700.0,
            obstacles: vec![Obstacle {
                name: "flat-1".to_owned(),
                from_mm: 1790.0,
                length_mm: 300.0,
            }],
            approach_mm_per_s: Some(40.0),
        }
    }

    #[test]
    fn limits_follow_the_profile() {
        let m = sample_move(0);
        assert_eq!(m.limit_at(0.0), 250.0);
        assert_eq!(m.limit_at(-0.2), 250.0);
        assert_eq!(m.limit_at(1099.9), 250.0);
        assert_eq!(m.limit_at(1100.0), 120.0);
        assert_eq!(m.length_mm(), 2000.0);
        assert_eq!(m.check(), Ok(()));
    }

    #[test]
    fn inconsistent_moves_are_refused_with_the_reason() {
        let mut m = sample_move(0);
        m.stop_mm = 2500.0;
        assert!(m.check().unwrap_err().contains("off the 2000.0 mm route"));
        let mut m = sample_move(0);
        m.speed_profile[0].from_mm = 5.0;
        assert!(m.check().unwrap_err().contains("does not start at 0"));
        let mut m = sample_move(0);
        m.route[1].length_mm = f64::NAN;
        assert!(m.check().unwrap_err().contains("not a finite number"));
        let order = Order {
            id: 4,
            loco: 1,
            moves: vec![sample_move(1)],
        };
        assert!(order.check().unwrap_err().contains("is numbered 1"));
    }
}
