//! Automatic train operation on board: braking curves, speed supervision, the speed controller,
//! dead reckoning and the fail-safe reactions, sans-IO (time is `now_ns`, passed in).
//!
//! # Method
//! The model is ETCS supervision (UNISIG Subset-026 §3.13) cut down to a shunting locomotive:
//!
//! - **Targets.** A move ends at the tightest of its stopping point, the end of authority less
//!   [`AtoConfig::eoa_margin_mm`], and the nearest standing vehicle less
//!   [`AtoConfig::obstacle_margin_mm`]. A coupling move instead reaches its wagon at the approach
//!   speed and runs on to the stopping point. Every lower speed limit ahead is a target too.
//! - **Braking curves.** The motor follows a demanded acceleration with a first-order lag `τ`
//!   ([`AtoConfig::motor_lag_s`]); after a step of the demand to `−a` the speed runs as if the brake
//!   came on a dead time `τ` late. The speed from which the locomotive comes down to `v_end` within
//!   `d` is therefore the root of `(v² − v_end²)/2a + (v − v_end)·τ = d`,
//!   `v = −aτ + √((aτ + v_end)² + 2ad)` ([`curve_speed_mm_per_s`]), and its slope gives the
//!   deceleration along it, `a·v/(v + aτ)`, which the controller feeds forward.
//!   The controller plans with [`PLANNED_DECEL_SHARE`] of the service deceleration, leaving the
//!   rest for trimming against the disturbance; the supervision uses the full service deceleration.
//! - **Speed supervision.** Above the supervised speed (the profile's limit and the full-service
//!   curves to the hard targets: the end of authority itself, the obstacle itself) by more than
//!   [`AtoConfig::overspeed_tolerance_mm_per_s`], the ATO has failed: emergency brake,
//!   [`StopCause::Overspeed`].
//! - **Speed controller.** A proportional speed loop with the curve's deceleration fed forward
//!   (as the stand-in driver of yardmaster's `sim/driver.rs`), a creep at the end that converges on
//!   the stopping point, and the brake held once there.
//! - **Speed and position from the encoder.** The encoder counts whole ticks (≈ 1.57 mm for a 32 mm
//!   wheel at 64 ticks per revolution), read every 10 ms: differencing ticks gives a useless speed at
//!   shunting speeds. A three-state Kalman filter (position, speed, an unmodelled acceleration such
//!   as a gradient) predicts with the known demanded acceleration through the motor's lag and corrects
//!   with each reading (tick centre, quantisation variance `q²/12`), timestamped with the
//!   Arduino's own clock. Its position is the dead reckoning along the move.
//! - **Fail-safe.** The controller's position updates are only compared with the dead reckoning
//!   (after compensating their age × speed); beyond the limit: stop and report a fault. No message
//!   from the controller for the link timeout: service brake to a stand, and wait for new authority
//!   once it speaks again. An emergency stop from any session: emergency brake, held until the
//!   controller sends `Resume`. No encoder reading for the Arduino timeout: emergency brake
//!   (without an order the fault is only reported, so that an Arduino still booting needs no
//!   `Resume`). A fail-safe stop other than the link's is cleared by the controller's `Resume`
//!   (at a stand), after which every authority must be granted anew.
//!
//! - **Cancel.** The controller's `Cancel`: no later move starts and no authority is taken for
//!   the order; the service brake to a stand, still supervised against the current end of
//!   authority; standing, the order is over (Idle, no order in the status). Stopped by a fail-safe
//!   reaction, it ends after the `Resume`.
//!
//! Moves run in index order; a move starts when it has authority beyond where it stands and the
//! previous one has arrived, and `along_mm` restarts at 0 for it. The heading is the yard's affair:
//! the ATO only knows speed along the move, never negative.

use serde::{Deserialize, Serialize};

use crate::arduino::MotorCommand;
use crate::protocol::{
    AtoState, Envelope, Fault, LocoNumber, LocoStatus, Move, MoveKind, Order, PROTOCOL_VERSION,
    PositionUpdate, Refusal, StopCause, ToLoco,
};

/// The share of the service deceleration the controller's braking curves plan with; the rest is
/// headroom for the speed loop against the disturbance and the estimate's errors.
pub const PLANNED_DECEL_SHARE: f64 = 0.75;
/// Gain from a speed error to a demanded acceleration, 1/s (with τ = 0.15 s a damping of 0.65).
const SPEED_GAIN_PER_S: f64 = 4.0;
/// Within this distance of the target, and this slow, the brake is applied to hold at a stand.
pub const STOP_WINDOW_MM: f64 = 0.5;
const STOP_CREEP_MM_PER_S: f64 = 6.0;
/// Speed the controller creeps at near the target, once the braking curve is slower.
const CREEP_MM_PER_S: f64 = 15.0;
/// Near the target the creep speed is this rate times the distance left, 1/s, so it converges.
const CREEP_GAIN_PER_S: f64 = 4.0;
/// Standing short of its target, a move sets off again only for more than this distance, mm: the
/// hysteresis that keeps a locomotive held at a stand from creeping after every tick of the
/// estimate (half a tick is 0.8 mm).
const SET_OFF_MM: f64 = 5.0;
/// Slower than this, by the estimate, the locomotive counts as standing.
pub const STANDSTILL_MM_PER_S: f64 = 2.0;
/// A coupling move reaches its approach speed this far before the wagon.
pub const COUPLING_RUN_MM: f64 = 50.0;
/// A position update is judged against the limit plus this many of its standard deviations.
const POSITION_SIGMAS: f64 = 3.0;
/// Position updates older than this (by the controller's clock offset) are ignored, ns.
const MAX_POSITION_AGE_NS: i64 = 1_000_000_000;
const NS_PER_MS: i64 = 1_000_000;
const NS_PER_S: f64 = 1e9;
const US_PER_S: f64 = 1e6;
/// The encoder filter never predicts across a gap longer than this (the Arduino has been silent).
const MAX_PREDICT_S: f64 = 0.5;

/// What the ATO knows of its locomotive, and its limits. Defaults: a G-gauge shunting locomotive at
/// the test field's figures (yardmaster's default scenario: 350 mm/s, 120 mm/s², 180 mm/s²).
#[derive(Clone, Copy, Debug, PartialEq, Serialize, Deserialize)]
#[serde(default, deny_unknown_fields)]
pub struct AtoConfig {
    /// The deceleration of normal braking, mm/s².
    pub service_decel_mm_per_s2: f64,
    /// The deceleration of the emergency brake, mm/s² (the plant's brake headroom, 1.25 × service).
    pub emergency_decel_mm_per_s2: f64,
    pub max_accel_mm_per_s2: f64,
    pub max_speed_mm_per_s: f64,
    /// How far short of the end of authority a move stops, mm.
    pub eoa_margin_mm: f64,
    /// How far short of a standing vehicle a move (other than coupling to it) stops, mm.
    pub obstacle_margin_mm: f64,
    /// Above the supervised speed by this much: emergency brake, [`StopCause::Overspeed`], mm/s.
    pub overspeed_tolerance_mm_per_s: f64,
    /// No message from the controller for this long: brake to a stand, ms.
    pub link_timeout_ms: u32,
    /// The controller's position and dead reckoning may differ by this much (plus three of the
    /// update's standard deviations), mm.
    pub position_disagreement_limit_mm: f64,
    /// No encoder reading for this long: the Arduino is silent, ms.
    pub arduino_timeout_ms: u32,
    pub wheel_diameter_mm: f64,
    pub encoder_ticks_per_rev: u32,
    /// Time constant of the motor's response to the demanded acceleration, s.
    pub motor_lag_s: f64,
}

impl Default for AtoConfig {
    fn default() -> Self {
        Self {
            service_decel_mm_per_s2: 180.0,
            emergency_decel_mm_per_s2: 225.0,
            max_accel_mm_per_s2: 120.0,
            max_speed_mm_per_s: 350.0,
            eoa_margin_mm: 20.0,
            obstacle_margin_mm: 40.0,
            overspeed_tolerance_mm_per_s: 20.0,
            link_timeout_ms: 300,
            position_disagreement_limit_mm: 60.0,
            arduino_timeout_ms: 100,
            wheel_diameter_mm: 32.0,
            encoder_ticks_per_rev: 64,
            motor_lag_s: 0.15,
        }
    }
}

/// A configuration that cannot drive a locomotive.
#[derive(Clone, Debug, PartialEq, thiserror::Error)]
pub enum AtoConfigError {
    #[error("{field} is {value}; it must be a positive number")]
    NotPositive { field: &'static str, value: f64 },
    #[error(
        "emergency deceleration {emergency} mm/s² is below the service deceleration {service} mm/s²"
    )]
    WeakEmergencyBrake { emergency: f64, service: f64 },
}

impl AtoConfig {
    /// Distance per encoder tick, mm: the wheel's circumference over the ticks per revolution.
    pub fn mm_per_tick(&self) -> f64 {
        std::f64::consts::PI * self.wheel_diameter_mm / f64::from(self.encoder_ticks_per_rev.max(1))
    }

    /// Distance to a stand from `speed_mm_per_s` at the service deceleration, the motor lag included.
    pub fn braking_distance_mm(&self, speed_mm_per_s: f64) -> f64 {
        let v = speed_mm_per_s.max(0.0);
        v * self.motor_lag_s + v * v / (2.0 * self.service_decel_mm_per_s2)
    }

    /// Whether every figure is usable.
    pub fn check(&self) -> Result<(), AtoConfigError> {
        let positive = [
            ("service_decel_mm_per_s2", self.service_decel_mm_per_s2),
            ("emergency_decel_mm_per_s2", self.emergency_decel_mm_per_s2),
            ("max_accel_mm_per_s2", self.max_accel_mm_per_s2),
            ("max_speed_mm_per_s", self.max_speed_mm_per_s),
            ("wheel_diameter_mm", self.wheel_diameter_mm),
            ("motor_lag_s", self.motor_lag_s),
            ("link_timeout_ms", f64::from(self.link_timeout_ms)),
            ("arduino_timeout_ms", f64::from(self.arduino_timeout_ms)),
            (
                "encoder_ticks_per_rev",
                f64::from(self.encoder_ticks_per_rev),
            ),
        ];
        let non_negative = [
            ("eoa_margin_mm", self.eoa_margin_mm),
            ("obstacle_margin_mm", self.obstacle_margin_mm),
            (
                "overspeed_tolerance_mm_per_s",
                self.overspeed_tolerance_mm_per_s,
            ),
            (
                "position_disagreement_limit_mm",
                self.position_disagreement_limit_mm,
            ),
        ];
        for (field, value) in positive {
            if !(value.is_finite() && value > 0.0) {
                return Err(AtoConfigError::NotPositive { field, value });
            }
        }
        for (field, value) in non_negative {
            if !(value.is_finite() && value >= 0.0) {
                return Err(AtoConfigError::NotPositive { field, value });
            }
        }
        if self.emergency_decel_mm_per_s2 < self.service_decel_mm_per_s2 {
            return Err(AtoConfigError::WeakEmergencyBrake {
                emergency: self.emergency_decel_mm_per_s2,
                service: self.service_decel_mm_per_s2,
            });
        }
        Ok(())
    }

    fn link_timeout_ns(&self) -> i64 {
        i64::from(self.link_timeout_ms) * NS_PER_MS
    }

    fn arduino_timeout_ns(&self) -> i64 {
        i64::from(self.arduino_timeout_ms) * NS_PER_MS
    }
}

/// The highest speed from which the locomotive comes down to `end_speed_mm_per_s` within
/// `distance_mm`, braking at `decel_mm_per_s2` through a motor lag of `lag_s`:
/// the root of `(v² − v_end²)/2a + (v − v_end)·τ = d`. At `d ≤ 0` it is `v_end`.
pub fn curve_speed_mm_per_s(
    distance_mm: f64,
    end_speed_mm_per_s: f64,
    decel_mm_per_s2: f64,
    lag_s: f64,
) -> f64 {
    let a_tau = decel_mm_per_s2 * lag_s;
    let d = distance_mm.max(0.0);
    -a_tau + ((a_tau + end_speed_mm_per_s).powi(2) + 2.0 * decel_mm_per_s2 * d).sqrt()
}

/// The deceleration of a train that follows a braking curve of [`curve_speed_mm_per_s`] at
/// `speed_mm_per_s`: `a·v/(v + aτ)`, mm/s² (positive).
pub fn curve_decel_mm_per_s2(speed_mm_per_s: f64, decel_mm_per_s2: f64, lag_s: f64) -> f64 {
    let v = speed_mm_per_s.max(0.0);
    decel_mm_per_s2 * v / (v + decel_mm_per_s2 * lag_s)
}

/// Where a move is to end, and why.
#[derive(Clone, Copy, Debug, PartialEq)]
struct MoveTarget {
    at_mm: f64,
    /// Whether it is the move's stopping point (standing there is arriving).
    is_stopping_point: bool,
}

/// The locomotive's state from the encoder filter, at one instant.
#[derive(Clone, Copy, Debug, PartialEq)]
struct Estimate {
    odometer_mm: f64,
    speed_mm_per_s: f64,
}

/// The three-state Kalman filter on the encoder: position, speed and an unmodelled acceleration,
/// predicted with the demanded acceleration through the motor lag.
#[derive(Clone, Debug, PartialEq)]
struct EncoderFilter {
    /// State: odometer mm, speed mm/s, unmodelled acceleration mm/s².
    x: [f64; 3],
    p: [[f64; 3]; 3],
    /// The motor's acceleration by the lag model, mm/s².
    motor_accel_mm_per_s2: f64,
    last: Option<(u64, u64)>,
    /// When the last reading arrived, on the Pi's clock.
    last_arrival_ns: Option<i64>,
    mm_per_tick: f64,
}

/// Spectral density of the speed's process noise, (mm/s)²/s: motor model errors.
const SPEED_NOISE_MM2_PER_S3: f64 = 50.0;
/// Spectral density of the unmodelled acceleration's random walk, (mm/s²)²/s (a 2.4 mm/s²
/// disturbance with a 1 s correlation time: 2σ²/T ≈ 12, rounded up).
const ACCEL_NOISE_MM2_PER_S5: f64 = 20.0;
/// Initial standard deviation of the unmodelled acceleration, mm/s².
const ACCEL_PRIOR_MM_PER_S2: f64 = 10.0;

impl EncoderFilter {
    fn new(mm_per_tick: f64) -> Self {
        Self {
            x: [0.0; 3],
            p: [[0.0; 3]; 3],
            motor_accel_mm_per_s2: 0.0,
            last: None,
            last_arrival_ns: None,
            mm_per_tick,
        }
    }

    /// The position a tick count stands for: the middle of its tick.
    fn tick_centre_mm(&self, ticks: u64) -> f64 {
        (ticks as f64 + 0.5) * self.mm_per_tick
    }

    fn restart(&mut self, ticks: u64, t_us: u64) {
        let q = self.mm_per_tick;
        self.x = [self.tick_centre_mm(ticks), 0.0, 0.0];
        self.p = [
            [q * q / 12.0, 0.0, 0.0],
            [0.0, 1.0, 0.0],
            [0.0, 0.0, ACCEL_PRIOR_MM_PER_S2 * ACCEL_PRIOR_MM_PER_S2],
        ];
        self.motor_accel_mm_per_s2 = 0.0;
        self.last = Some((ticks, t_us));
    }

    /// Takes one reading; `demand_mm_per_s2` is what the motor was asked for since the last one.
    /// Returns the position jump, mm, when the
    /// Arduino restarted (its counter or clock went back), so dead reckoning can keep its origin.
    fn reading(
        &mut self,
        now_ns: i64,
        ticks: u64,
        t_us: u64,
        demand_mm_per_s2: f64,
        lag_s: f64,
    ) -> Option<f64> {
        self.last_arrival_ns = Some(now_ns);
        let Some((last_ticks, last_t_us)) = self.last else {
            self.restart(ticks, t_us);
            return None;
        };
        if ticks < last_ticks || t_us <= last_t_us {
            let before = self.x[0];
            self.restart(ticks, t_us);
            return Some(self.x[0] - before);
        }
        let dt_s = ((t_us - last_t_us) as f64 / US_PER_S).min(MAX_PREDICT_S);
        self.predict(dt_s, demand_mm_per_s2, lag_s);
        self.correct(self.tick_centre_mm(ticks));
        self.last = Some((ticks, t_us));
        None
    }

    fn predict(&mut self, dt_s: f64, demand_mm_per_s2: f64, lag_s: f64) {
        let follow = 1.0 - (-dt_s / lag_s).exp();
        self.motor_accel_mm_per_s2 += (demand_mm_per_s2 - self.motor_accel_mm_per_s2) * follow;
        let [p, v, b] = self.x;
        let accel = self.motor_accel_mm_per_s2 + b;
        let v1 = v + accel * dt_s;
        if v1 <= 0.0 && accel <= 0.0 {
            // The brake holds the locomotive at a stand: nothing moves, nothing is learnt of `b`.
            let ds = if v > 0.0 && accel < 0.0 {
                (v * v / (2.0 * -accel)).min(v * dt_s)
            } else {
                0.0
            };
            self.x = [p + ds, 0.0, b];
            self.motor_accel_mm_per_s2 = self.motor_accel_mm_per_s2.max(0.0);
        } else {
            self.x = [p + 0.5 * (v + v1.max(0.0)) * dt_s, v1.max(0.0), b];
        }
        // P ← F P Fᵀ + Q with F the constant-acceleration transition.
        let f = [
            [1.0, dt_s, 0.5 * dt_s * dt_s],
            [0.0, 1.0, dt_s],
            [0.0, 0.0, 1.0],
        ];
        let fp = mat_mul(&f, &self.p);
        let mut p_next = mat_mul(&fp, &transpose(&f));
        p_next[1][1] += SPEED_NOISE_MM2_PER_S3 * dt_s;
        p_next[2][2] += ACCEL_NOISE_MM2_PER_S5 * dt_s;
        self.p = p_next;
    }

    fn correct(&mut self, measured_mm: f64) {
        let r = self.mm_per_tick * self.mm_per_tick / 12.0;
        let s = self.p[0][0] + r;
        if s <= 0.0 {
            return;
        }
        let gain = [self.p[0][0] / s, self.p[1][0] / s, self.p[2][0] / s];
        let innovation = measured_mm - self.x[0];
        for (x, k) in self.x.iter_mut().zip(gain) {
            *x += k * innovation;
        }
        self.x[1] = self.x[1].max(0.0);
        let row0 = self.p[0];
        for (i, k) in gain.iter().enumerate() {
            for (j, &p0j) in row0.iter().enumerate() {
                self.p[i][j] -= k * p0j;
            }
        }
    }

    /// The state extrapolated to `now_ns` from the last reading.
    fn estimate(&self, now_ns: i64) -> Estimate {
        let dt_s = self.last_arrival_ns.map_or(0.0, |t| {
            ((now_ns - t) as f64 / NS_PER_S).clamp(0.0, MAX_PREDICT_S)
        });
        let [p, v, _] = self.x;
        Estimate {
            odometer_mm: p + v * dt_s,
            speed_mm_per_s: v,
        }
    }

    fn ticks(&self) -> u64 {
        self.last.map_or(0, |(ticks, _)| ticks)
    }
}

fn mat_mul(a: &[[f64; 3]; 3], b: &[[f64; 3]; 3]) -> [[f64; 3]; 3] {
    let mut out = [[0.0; 3]; 3];
    for (i, row) in out.iter_mut().enumerate() {
        for (j, cell) in row.iter_mut().enumerate() {
            *cell = (0..3).map(|k| a[i][k] * b[k][j]).sum();
        }
    }
    out
}

fn transpose(a: &[[f64; 3]; 3]) -> [[f64; 3]; 3] {
    let mut out = [[0.0; 3]; 3];
    for (i, row) in out.iter_mut().enumerate() {
        for (j, cell) in row.iter_mut().enumerate() {
            *cell = a[j][i];
        }
    }
    out
}

/// The order being run, and where in it.
#[derive(Clone, Debug, PartialEq)]
struct Running {
    order: Order,
    /// Index of the current move.
    current: usize,
    /// The authority granted on each move, mm along it.
    authority_mm: Vec<Option<f64>>,
    /// The odometer where the current move started, mm.
    origin_mm: f64,
    /// The controller cancelled the order: brake to a stand, then the order is over.
    cancelled: bool,
}

impl Running {
    fn current_move(&self) -> Option<&Move> {
        self.order.moves.get(self.current)
    }

    fn current_eoa_mm(&self) -> Option<f64> {
        self.authority_mm.get(self.current).copied().flatten()
    }
}

/// How far back the heartbeats' clock offsets are kept: long enough for the least latency to
/// show (a hundred heartbeats at 20 Hz), ns.
pub const CLOCK_OFFSET_WINDOW_NS: i64 = 5_000_000_000;
/// How fast the estimate may rise, parts per million of the time since it was last set: twice two
/// crystals' 50 ppm, so it follows the clocks' drift but a latency that rises and stays (a busy
/// network) is taken in only at this rate, not as soon as the window forgets the fast heartbeats.
pub const CLOCK_OFFSET_RISE_PPM: i64 = 200;

/// The heartbeats' (loco time − controller time) of the last [`CLOCK_OFFSET_WINDOW_NS`], by arrival,
/// the smallest at the front (a monotonic queue), and the estimate made of them: their least, or
/// the last estimate raised by at most [`CLOCK_OFFSET_RISE_PPM`] of the time since, whichever is
/// smaller. A falling offset (a faster heartbeat, the clocks drifting) is taken at once.
#[derive(Clone, Debug, Default)]
struct ClockOffsets {
    /// (arrival, offset), arrivals increasing, offsets increasing: a sample with a later arrival
    /// and a smaller offset makes every earlier larger one useless.
    samples: std::collections::VecDeque<(i64, i64)>,
    /// The estimate and when it was made.
    estimate: Option<(i64, i64)>,
}

impl ClockOffsets {
    fn observe(&mut self, now_ns: i64, controller_t_ns: i64) {
        let offset = now_ns.saturating_sub(controller_t_ns);
        while self.samples.back().is_some_and(|&(_, o)| o >= offset) {
            self.samples.pop_back();
        }
        self.samples.push_back((now_ns, offset));
        let horizon = now_ns.saturating_sub(CLOCK_OFFSET_WINDOW_NS);
        while self.samples.front().is_some_and(|&(t, _)| t < horizon) {
            self.samples.pop_front();
        }
        let least = self.samples.front().map_or(offset, |&(_, o)| o);
        let estimate = match self.estimate {
            Some((then, previous)) => {
                let rise = now_ns.saturating_sub(then).max(0) / 1_000_000 * CLOCK_OFFSET_RISE_PPM;
                least.min(previous.saturating_add(rise))
            }
            None => least,
        };
        self.estimate = Some((now_ns, estimate));
    }

    fn estimate(&self) -> Option<i64> {
        self.estimate.map(|(_, offset)| offset)
    }
}

/// The on-board ATO controller of one locomotive. Feed it messages, encoder readings and a tick at
/// 100 Hz; it answers each tick with the motor command.
#[derive(Clone, Debug)]
pub struct Ato {
    loco: LocoNumber,
    config: AtoConfig,
    state: AtoState,
    running: Option<Running>,
    filter: EncoderFilter,
    /// The last command sent to the motor, which the encoder filter predicts with.
    last_command: MotorCommand,
    /// When the controller last spoke.
    controller_heard_ns: Option<i64>,
    /// (loco time − controller time) of the heartbeats of the last [`CLOCK_OFFSET_WINDOW_NS`]:
    /// their smallest is the clocks' offset plus the least latency.
    controller_offsets: ClockOffsets,
    first_tick_ns: Option<i64>,
    faults: Vec<Fault>,
}

impl Ato {
    /// An ATO at rest with no order, at the locomotive's number and figures.
    pub fn new(loco: LocoNumber, config: AtoConfig) -> Self {
        Self {
            loco,
            config,
            state: AtoState::Idle,
            running: None,
            filter: EncoderFilter::new(config.mm_per_tick()),
            last_command: MotorCommand::Hold,
            controller_heard_ns: None,
            controller_offsets: ClockOffsets::default(),
            first_tick_ns: None,
            faults: Vec::new(),
        }
    }

    pub fn config(&self) -> &AtoConfig {
        &self.config
    }

    pub fn state(&self) -> AtoState {
        self.state
    }

    /// An envelope from an authenticated session: refused if of another protocol version, else
    /// [`Ato::on_message`].
    pub fn on_envelope(
        &mut self,
        now_ns: i64,
        envelope: &Envelope<ToLoco>,
        from_controller: bool,
    ) -> Result<(), Refusal> {
        if envelope.version != PROTOCOL_VERSION {
            return Err(Refusal::Version {
                got: envelope.version,
                expected: PROTOCOL_VERSION,
            });
        }
        self.on_message(now_ns, &envelope.message, from_controller)
    }

    /// A message from an authenticated session; Ok = acknowledge, Err = refuse with the reason.
    /// `from_controller` says whether the session is the controller's (else a tool's, which may
    /// only stop the locomotive).
    pub fn on_message(
        &mut self,
        now_ns: i64,
        message: &ToLoco,
        from_controller: bool,
    ) -> Result<(), Refusal> {
        if let ToLoco::EmergencyStop { .. } = message {
            self.state = AtoState::Stopping(StopCause::EmergencyStop);
            return Ok(());
        }
        if !from_controller {
            return match message {
                ToLoco::Hello { .. } | ToLoco::Heartbeat { .. } => Ok(()),
                ToLoco::Order(_) => Err(not_controller("give orders")),
                ToLoco::Authority(_) => Err(not_controller("grant authority")),
                ToLoco::Position(_) => Err(not_controller("send positions")),
                ToLoco::Resume => Err(not_controller("resume after a stop")),
                ToLoco::Cancel { .. } => Err(not_controller("cancel orders")),
                ToLoco::EmergencyStop { .. } => Ok(()),
            };
        }
        self.controller_heard(now_ns);
        match message {
            ToLoco::Hello { .. } => {
                self.controller_offsets = ClockOffsets::default();
                Ok(())
            }
            ToLoco::Heartbeat { t_ns } => {
                self.observe_controller_clock(now_ns, *t_ns);
                Ok(())
            }
            ToLoco::Order(order) => self.take_order(now_ns, order),
            ToLoco::Authority(authority) => self.take_authority(
                now_ns,
                authority.order,
                authority.move_index,
                authority.eoa_mm,
            ),
            ToLoco::Position(update) => self.check_position(now_ns, update),
            ToLoco::Resume => self.resume(now_ns),
            ToLoco::Cancel { order } => self.cancel(*order),
            ToLoco::EmergencyStop { .. } => Ok(()),
        }
    }

    /// An encoder reading from the Arduino: cumulative `ticks` at the Arduino's `t_us`.
    pub fn on_encoder(&mut self, now_ns: i64, ticks: u64, t_us: u64) {
        let demand = self.motor_demand_mm_per_s2();
        let jump = self
            .filter
            .reading(now_ns, ticks, t_us, demand, self.config.motor_lag_s);
        if self.state == AtoState::Idle {
            self.faults
                .retain(|f| !matches!(f, Fault::ArduinoSilent { .. }));
        }
        if let (Some(jump_mm), Some(running)) = (jump, self.running.as_mut()) {
            // The Arduino restarted: keep the position along the move where it was.
            running.origin_mm += jump_mm;
        }
    }

    /// One control step (at 100 Hz): the watchdogs, the state machine, the motor command.
    pub fn tick(&mut self, now_ns: i64) -> MotorCommand {
        self.first_tick_ns.get_or_insert(now_ns);
        self.watch_arduino(now_ns);
        self.watch_link(now_ns);
        let command = self.control(now_ns);
        self.last_command = command;
        command
    }

    /// The locomotive's report at `now_ns`.
    pub fn status(&self, now_ns: i64) -> LocoStatus {
        let estimate = self.filter.estimate(now_ns);
        LocoStatus {
            loco: self.loco,
            t_ns: now_ns,
            state: self.state,
            order: self.running.as_ref().map(|r| r.order.id),
            move_index: self
                .running
                .as_ref()
                .and_then(|r| r.current_move())
                .map(|m| m.index),
            along_mm: self.along_mm(now_ns),
            speed_mm_per_s: estimate.speed_mm_per_s,
            odometer_mm: estimate.odometer_mm,
            encoder_ticks: self.filter.ticks(),
            eoa_mm: self
                .running
                .as_ref()
                .and_then(Running::current_eoa_mm)
                .unwrap_or(0.0),
            faults: self.faults.clone(),
            clock_offset_ns: self.controller_offset_ns(),
        }
    }

    /// Dead-reckoned position along the current move, mm (0 without an order).
    pub fn along_mm(&self, now_ns: i64) -> f64 {
        self.running.as_ref().map_or(0.0, |r| {
            self.filter.estimate(now_ns).odometer_mm - r.origin_mm
        })
    }

    fn is_standing(&self, now_ns: i64) -> bool {
        self.filter.estimate(now_ns).speed_mm_per_s <= STANDSTILL_MM_PER_S
    }

    /// What the motor has been asked for, as the encoder filter models it, mm/s². `Hold` brakes
    /// as hard as the brake can and then holds at a stand.
    fn motor_demand_mm_per_s2(&self) -> f64 {
        let c = &self.config;
        match self.last_command {
            MotorCommand::Accelerate { mm_per_s2 } => {
                mm_per_s2.clamp(-c.emergency_decel_mm_per_s2, c.max_accel_mm_per_s2)
            }
            MotorCommand::Hold | MotorCommand::EmergencyBrake => -c.emergency_decel_mm_per_s2,
        }
    }

    fn controller_heard(&mut self, now_ns: i64) {
        self.controller_heard_ns = Some(now_ns);
        if self.state == AtoState::Stopping(StopCause::LinkSilent) && self.is_standing(now_ns) {
            self.await_new_authority(now_ns);
        }
    }

    fn observe_controller_clock(&mut self, now_ns: i64, controller_t_ns: i64) {
        self.controller_offsets.observe(now_ns, controller_t_ns);
    }

    /// The loco's clock minus the controller's, as the heartbeats of the last
    /// [`CLOCK_OFFSET_WINDOW_NS`] give it (their least latency included); `None` before the
    /// first heartbeat of the session.
    pub fn controller_offset_ns(&self) -> Option<i64> {
        self.controller_offsets.estimate()
    }

    /// After a link-silent stop: every authority is withdrawn; the controller grants it anew.
    fn await_new_authority(&mut self, now_ns: i64) {
        let along = self.along_mm(now_ns);
        match self.running.as_mut() {
            Some(running) => {
                for (i, eoa) in running.authority_mm.iter_mut().enumerate() {
                    *eoa = (i == running.current).then_some(along);
                }
                self.state = AtoState::WaitingForAuthority;
            }
            None => self.state = AtoState::Idle,
        }
    }

    fn stop(&mut self, cause: StopCause) {
        if self.state != AtoState::Stopping(StopCause::EmergencyStop) {
            self.state = AtoState::Stopping(cause);
        }
    }

    fn refuse_if_stopped(&self) -> Result<(), Refusal> {
        match self.state {
            AtoState::Stopping(cause) => Err(Refusal::Stopped(cause)),
            _ => Ok(()),
        }
    }

    fn take_order(&mut self, now_ns: i64, order: &Order) -> Result<(), Refusal> {
        if order.loco != self.loco {
            return Err(Refusal::WrongLoco {
                got: order.loco,
                expected: self.loco,
            });
        }
        self.refuse_if_stopped()?;
        if self.state == AtoState::Driving || !self.is_standing(now_ns) {
            return Err(Refusal::Moving);
        }
        order.check().map_err(Refusal::BadOrder)?;
        self.running = Some(Running {
            order: order.clone(),
            current: 0,
            authority_mm: vec![None; order.moves.len()],
            origin_mm: self.filter.estimate(now_ns).odometer_mm,
            cancelled: false,
        });
        self.state = AtoState::WaitingForAuthority;
        Ok(())
    }

    /// Cancels `order`: the later moves' authorities are withdrawn and no more is taken; the
    /// control step then brakes to a stand and ends it. An order not running (over already, or
    /// never received: a cancel sent again crosses the end) is acknowledged: nothing is left to do.
    fn cancel(&mut self, order: u32) -> Result<(), Refusal> {
        let Some(running) = self.running.as_mut().filter(|r| r.order.id == order) else {
            return Ok(());
        };
        running.cancelled = true;
        for eoa in running.authority_mm.iter_mut().skip(running.current + 1) {
            *eoa = None;
        }
        Ok(())
    }

    fn take_authority(
        &mut self,
        now_ns: i64,
        order: u32,
        move_index: u32,
        eoa_mm: f64,
    ) -> Result<(), Refusal> {
        self.refuse_if_stopped()?;
        let along = self.along_mm(now_ns);
        let moving = !self.is_standing(now_ns);
        let speed = self.filter.estimate(now_ns).speed_mm_per_s;
        let min_mm = along + self.config.braking_distance_mm(speed);
        let no_such_move = Refusal::NoSuchMove {
            order,
            index: move_index,
        };
        let Some(running) = self.running.as_mut().filter(|r| !r.cancelled) else {
            return Err(no_such_move);
        };
        let index = usize::try_from(move_index).unwrap_or(usize::MAX);
        if running.order.id != order
            || index < running.current
            || index >= running.authority_mm.len()
        {
            return Err(no_such_move);
        }
        if !eoa_mm.is_finite() {
            return Err(Refusal::BadOrder(format!(
                "the authority on move {move_index} is not a finite number"
            )));
        }
        if index == running.current && moving && eoa_mm < min_mm {
            return Err(Refusal::ShortenedWhileMoving {
                asked_mm: eoa_mm,
                min_mm,
            });
        }
        if let Some(slot) = running.authority_mm.get_mut(index) {
            *slot = Some(eoa_mm);
        }
        Ok(())
    }

    fn check_position(&mut self, now_ns: i64, update: &PositionUpdate) -> Result<(), Refusal> {
        let fields = [update.along_mm, update.speed_mm_per_s, update.sigma_mm];
        if fields.iter().any(|v| !v.is_finite()) {
            return Err(Refusal::BadOrder(
                "a position update with a field that is not a finite number".to_owned(),
            ));
        }
        self.observe_controller_clock(now_ns, update.t_ns);
        let Some(running) = self.running.as_ref() else {
            return Ok(());
        };
        let is_current = running.order.id == update.order
            && running
                .current_move()
                .is_some_and(|m| m.index == update.move_index);
        if !is_current
            || !matches!(
                self.state,
                AtoState::Driving | AtoState::WaitingForAuthority | AtoState::Arrived
            )
        {
            return Ok(());
        }
        let offset = self.controller_offset_ns().unwrap_or(0);
        let age_ns = now_ns
            .saturating_sub(update.t_ns)
            .saturating_sub(offset)
            .max(0);
        if age_ns > MAX_POSITION_AGE_NS {
            return Ok(());
        }
        let estimate = self.filter.estimate(now_ns);
        let along_then = self.along_mm(now_ns) - estimate.speed_mm_per_s * age_ns as f64 / NS_PER_S;
        let difference_mm = update.along_mm - along_then;
        let limit =
            self.config.position_disagreement_limit_mm + POSITION_SIGMAS * update.sigma_mm.abs();
        if difference_mm.abs() > limit {
            self.faults
                .retain(|f| !matches!(f, Fault::PositionDisagreement { .. }));
            self.faults
                .push(Fault::PositionDisagreement { difference_mm });
            self.stop(StopCause::PositionDisagreement);
        }
        Ok(())
    }

    fn resume(&mut self, now_ns: i64) -> Result<(), Refusal> {
        if !matches!(self.state, AtoState::Stopping(_)) {
            return Ok(());
        }
        if !self.is_standing(now_ns) {
            return Err(Refusal::Moving);
        }
        self.faults.clear();
        self.await_new_authority(now_ns);
        Ok(())
    }

    fn watch_link(&mut self, now_ns: i64) {
        let silent = self
            .controller_heard_ns
            .is_none_or(|t| now_ns - t >= self.config.link_timeout_ns());
        if !silent {
            return;
        }
        match self.state {
            AtoState::Driving | AtoState::WaitingForAuthority => self.stop(StopCause::LinkSilent),
            AtoState::Arrived => {
                // Standing at a stopping point: nothing to brake, but no later move starts on an
                // authority granted before the silence.
                if let Some(running) = self.running.as_mut() {
                    let current = running.current;
                    for (i, eoa) in running.authority_mm.iter_mut().enumerate() {
                        if i > current {
                            *eoa = None;
                        }
                    }
                }
            }
            AtoState::Idle | AtoState::Stopping(_) => {}
        }
    }

    fn watch_arduino(&mut self, now_ns: i64) {
        let since_ns = self
            .filter
            .last_arrival_ns
            .or(self.first_tick_ns)
            .unwrap_or(now_ns);
        let silent_ns = now_ns - since_ns;
        if silent_ns < self.config.arduino_timeout_ns() {
            return;
        }
        let for_ms = u32::try_from(silent_ns / NS_PER_MS).unwrap_or(u32::MAX);
        self.faults
            .retain(|f| !matches!(f, Fault::ArduinoSilent { .. }));
        self.faults.push(Fault::ArduinoSilent { for_ms });
        // Without an order there is nothing to stop (an Arduino still booting must not need a
        // Resume); the fault is reported until readings come again.
        if self.state != AtoState::Idle {
            self.stop(StopCause::ArduinoSilent);
        }
    }

    fn control(&mut self, now_ns: i64) -> MotorCommand {
        let standing = self.is_standing(now_ns);
        match self.state {
            AtoState::Idle => MotorCommand::Hold,
            AtoState::Stopping(StopCause::EmergencyStop | StopCause::ArduinoSilent) => {
                MotorCommand::EmergencyBrake
            }
            AtoState::Stopping(StopCause::Overspeed) if !standing => MotorCommand::EmergencyBrake,
            AtoState::Stopping(cause) => {
                if !standing {
                    return self.service_brake();
                }
                let link_back = self
                    .controller_heard_ns
                    .is_some_and(|t| now_ns - t < self.config.link_timeout_ns());
                if cause == StopCause::LinkSilent && link_back {
                    self.await_new_authority(now_ns);
                }
                MotorCommand::Hold
            }
            AtoState::Arrived | AtoState::WaitingForAuthority | AtoState::Driving
                if self.running.as_ref().is_some_and(|r| r.cancelled) =>
            {
                if standing {
                    self.running = None;
                    self.state = AtoState::Idle;
                    return MotorCommand::Hold;
                }
                if self.overspeed_while_cancelling(now_ns) {
                    self.stop(StopCause::Overspeed);
                    return MotorCommand::EmergencyBrake;
                }
                self.service_brake()
            }
            AtoState::Arrived => {
                self.start_next_move(now_ns);
                if self.state == AtoState::Driving {
                    self.drive(now_ns)
                } else {
                    MotorCommand::Hold
                }
            }
            AtoState::WaitingForAuthority | AtoState::Driving => self.drive(now_ns),
        }
    }

    /// Braking for a cancel, faster than the supervision lets pass against the current move's end
    /// of authority (the brake is not biting: wheel slip, a gradient).
    fn overspeed_while_cancelling(&self, now_ns: i64) -> bool {
        let along_mm = self.along_mm(now_ns);
        let Some(running) = self.running.as_ref() else {
            return false;
        };
        let Some(m) = running.current_move() else {
            return false;
        };
        let eoa_mm = running.current_eoa_mm().unwrap_or(along_mm);
        let speed = self.filter.estimate(now_ns).speed_mm_per_s;
        speed
            > self.supervised_speed(m, eoa_mm, along_mm) + self.config.overspeed_tolerance_mm_per_s
    }

    fn service_brake(&self) -> MotorCommand {
        MotorCommand::Accelerate {
            mm_per_s2: -self.config.service_decel_mm_per_s2,
        }
    }

    /// After an arrival: the next move, if it has authority.
    fn start_next_move(&mut self, now_ns: i64) {
        let odometer = self.filter.estimate(now_ns).odometer_mm;
        let Some(running) = self.running.as_mut() else {
            return;
        };
        let next = running.current + 1;
        let has_authority = running
            .authority_mm
            .get(next)
            .copied()
            .flatten()
            .is_some_and(|eoa| eoa > 0.0);
        if has_authority {
            running.current = next;
            running.origin_mm = odometer;
            self.state = AtoState::Driving;
        }
    }

    /// Where the current move is to end: the tightest of its stopping point, the end of authority
    /// less its margin and the nearest obstacle less its margin (not the wagon a coupling move is
    /// after).
    fn move_target(&self, m: &Move, eoa_mm: f64, along_mm: f64) -> MoveTarget {
        let mut target = MoveTarget {
            at_mm: m.stop_mm,
            is_stopping_point: true,
        };
        let mut tighten = |at_mm: f64| {
            if at_mm < target.at_mm {
                target = MoveTarget {
                    at_mm,
                    is_stopping_point: false,
                };
            }
        };
        tighten(eoa_mm - self.config.eoa_margin_mm);
        let coupled = coupling_wagon(m, along_mm);
        for (i, obstacle) in m.obstacles.iter().enumerate() {
            if Some(i) != coupled {
                tighten(obstacle.from_mm - self.config.obstacle_margin_mm);
            }
        }
        target
    }

    /// The speed the controller aims for and the deceleration of the curve that sets it (0 when
    /// a limit, not a curve, sets it).
    fn target_speed(&self, m: &Move, along_mm: f64, remaining_mm: f64) -> (f64, f64) {
        let c = &self.config;
        let decel = PLANNED_DECEL_SHARE * c.service_decel_mm_per_s2;
        let curve = |distance_mm: f64, end: f64| {
            curve_speed_mm_per_s(distance_mm, end, decel, c.motor_lag_s)
        };
        let mut limit = m.limit_at(along_mm).min(c.max_speed_mm_per_s);
        let mut curves = f64::INFINITY;
        for section in m.speed_profile.iter().filter(|s| s.from_mm > along_mm) {
            curves = curves.min(curve(section.from_mm - along_mm, section.limit_mm_per_s));
        }
        if let Some((at_mm, approach)) = coupling_approach(m, along_mm) {
            if along_mm >= at_mm {
                limit = limit.min(approach);
            } else {
                curves = curves.min(curve(at_mm - along_mm, approach));
            }
        }
        let creep = CREEP_MM_PER_S.min(remaining_mm.max(0.0) * CREEP_GAIN_PER_S);
        let stop_curve = curve(remaining_mm, 0.0).max(creep);
        let on_curve = stop_curve.min(curves);
        if on_curve < limit && on_curve > creep {
            (
                on_curve,
                curve_decel_mm_per_s2(on_curve, decel, c.motor_lag_s),
            )
        } else {
            (on_curve.min(limit), 0.0)
        }
    }

    /// The highest speed the supervision lets pass at `along_mm`: the profile's limit and the
    /// full-service curves to the end of authority and to the obstacles themselves.
    fn supervised_speed(&self, m: &Move, eoa_mm: f64, along_mm: f64) -> f64 {
        let c = &self.config;
        let curve = |distance_mm: f64, end: f64| {
            curve_speed_mm_per_s(distance_mm, end, c.service_decel_mm_per_s2, c.motor_lag_s)
        };
        let mut speed = m.limit_at(along_mm).min(c.max_speed_mm_per_s);
        for section in m.speed_profile.iter().filter(|s| s.from_mm > along_mm) {
            speed = speed.min(curve(section.from_mm - along_mm, section.limit_mm_per_s));
        }
        speed = speed.min(curve(eoa_mm - along_mm, 0.0));
        let coupled = coupling_wagon(m, along_mm);
        for (i, obstacle) in m.obstacles.iter().enumerate() {
            let end = match (Some(i) == coupled, m.approach_mm_per_s) {
                (true, Some(approach)) => approach,
                _ => 0.0,
            };
            if obstacle.from_mm + obstacle.length_mm >= along_mm {
                speed = speed.min(curve(obstacle.from_mm - along_mm, end).max(end));
            }
        }
        speed
    }

    fn drive(&mut self, now_ns: i64) -> MotorCommand {
        let estimate = self.filter.estimate(now_ns);
        let along_mm = self.along_mm(now_ns);
        let Some(running) = self.running.as_ref() else {
            self.state = AtoState::Idle;
            return MotorCommand::Hold;
        };
        let Some(m) = running.current_move() else {
            self.state = AtoState::Idle;
            return MotorCommand::Hold;
        };
        let eoa_mm = running.current_eoa_mm().unwrap_or(along_mm);
        let speed = estimate.speed_mm_per_s;
        let c = self.config;
        if speed > self.supervised_speed(m, eoa_mm, along_mm) + c.overspeed_tolerance_mm_per_s {
            self.stop(StopCause::Overspeed);
            return MotorCommand::EmergencyBrake;
        }
        let target = self.move_target(m, eoa_mm, along_mm);
        let remaining_mm = target.at_mm - along_mm;
        if self.state == AtoState::WaitingForAuthority && remaining_mm <= SET_OFF_MM {
            return if speed <= STOP_CREEP_MM_PER_S {
                MotorCommand::Hold
            } else {
                self.service_brake()
            };
        }
        if remaining_mm <= STOP_WINDOW_MM && speed <= STOP_CREEP_MM_PER_S {
            self.state = if target.is_stopping_point {
                AtoState::Arrived
            } else {
                AtoState::WaitingForAuthority
            };
            return MotorCommand::Hold;
        }
        self.state = AtoState::Driving;
        if remaining_mm <= 0.0 {
            return self.service_brake();
        }
        let (target_speed, curve_decel) = self.target_speed(m, along_mm, remaining_mm);
        // On a curve its deceleration is fed forward, in proportion, so that a train below the
        // curve is not braked; the gain only trims.
        let feed_forward = if target_speed > 0.0 {
            -curve_decel * (speed / target_speed).clamp(0.0, 1.0)
        } else {
            0.0
        };
        let demand = feed_forward + SPEED_GAIN_PER_S * (target_speed - speed);
        MotorCommand::Accelerate {
            mm_per_s2: demand.clamp(-c.service_decel_mm_per_s2, c.max_accel_mm_per_s2),
        }
    }
}

/// The obstacle a coupling move couples to: the first one not yet passed.
fn coupling_wagon(m: &Move, along_mm: f64) -> Option<usize> {
    if m.kind != MoveKind::Couple {
        return None;
    }
    m.obstacles
        .iter()
        .enumerate()
        .filter(|(_, o)| o.from_mm + o.length_mm >= along_mm)
        .min_by(|a, b| a.1.from_mm.total_cmp(&b.1.from_mm))
        .map(|(i, _)| i)
}

/// Where a coupling move is to be down to its approach speed, and that speed.
fn coupling_approach(m: &Move, along_mm: f64) -> Option<(f64, f64)> {
    let wagon = m.obstacles.get(coupling_wagon(m, along_mm)?)?;
    let approach = m.approach_mm_per_s?;
    Some((wagon.from_mm - COUPLING_RUN_MM, approach))
}

fn not_controller(what: &str) -> Refusal {
    Refusal::NotController(what.to_owned())
}
