//! The ATO in closed loop with a locomotive plant: the one of yardmaster's `sim/plant.rs`, restated
//! here (the bridge cannot depend on yardmaster): a first-order motor lag τ = 0.15 s, the brake
//! limited to 1.25 × the service deceleration, a slowly varying disturbance of 2 % of the maximum
//! acceleration, 1 ms integration steps, and an encoder of `floor(odometer / mm_per_tick)` ticks read
//! every 10 ms with the Arduino's microsecond timestamp. The controller's heartbeats come at 20 Hz.
//!
//! The stopping-error distribution is printed by
//! `cargo test -p firmware-bridge --test ato_plant -- --nocapture stops_at_the_stopping_point`.

#![allow(
    clippy::unwrap_used,
    reason = "a test fails loudly on the first surprise"
)]

use firmware_bridge::arduino::MotorCommand;
use firmware_bridge::ato::{Ato, AtoConfig};
use firmware_bridge::protocol::{
    AtoState, Envelope, Fault, Heading, Move, MoveKind, MovementAuthority, Obstacle, Order,
    PROTOCOL_VERSION, PeerRole, PositionUpdate, Refusal, RouteStep, SpeedSection, StopCause,
    ToLoco,
};
use rand::{RngExt, SeedableRng};
use rand_chacha::ChaCha8Rng;

const LOCO: u16 = 1;
const CONTROL_PERIOD_NS: i64 = 10_000_000;
const PLANT_SUBSTEPS: u32 = 10;
const HEARTBEAT_EVERY_TICKS: u64 = 5;
const MOTOR_LAG_S: f64 = 0.15;
const BRAKE_HEADROOM: f64 = 1.25;
const DISTURBANCE_CORRELATION_S: f64 = 1.0;
/// The Arduino's clock runs from its own power-up, some time before the Pi's.
const ARDUINO_CLOCK_OFFSET_US: u64 = 7_654_321;

/// yardmaster's `sim::plant::LocoPlant`, step for step.
struct Plant {
    config: AtoConfig,
    disturbance_mm_per_s2: f64,
    speed_mm_per_s: f64,
    accel_mm_per_s2: f64,
    disturbance_state_mm_per_s2: f64,
    odometer_mm: f64,
}

impl Plant {
    fn new(config: AtoConfig, odometer_mm: f64) -> Self {
        Self {
            config,
            disturbance_mm_per_s2: 0.02 * config.max_accel_mm_per_s2,
            speed_mm_per_s: 0.0,
            accel_mm_per_s2: 0.0,
            disturbance_state_mm_per_s2: 0.0,
            odometer_mm,
        }
    }

    fn ticks(&self) -> u64 {
        (self.odometer_mm / self.config.mm_per_tick()).floor() as u64
    }

    fn step(&mut self, demanded_mm_per_s2: f64, dt_s: f64, rng: &mut ChaCha8Rng) {
        let c = self.config;
        let demanded = demanded_mm_per_s2.clamp(
            -c.service_decel_mm_per_s2 * BRAKE_HEADROOM,
            c.max_accel_mm_per_s2,
        );
        let follow = 1.0 - (-dt_s / MOTOR_LAG_S).exp();
        self.accel_mm_per_s2 += (demanded - self.accel_mm_per_s2) * follow;
        if self.speed_mm_per_s > 0.0 || self.accel_mm_per_s2 > 0.0 {
            let keep = (-dt_s / DISTURBANCE_CORRELATION_S).exp();
            let kick = gaussian(rng) * self.disturbance_mm_per_s2 * (1.0 - keep * keep).sqrt();
            self.disturbance_state_mm_per_s2 = self.disturbance_state_mm_per_s2 * keep + kick;
        }
        let accel = self.accel_mm_per_s2 + self.disturbance_state_mm_per_s2;
        let v0 = self.speed_mm_per_s;
        let v1 = (v0 + accel * dt_s).clamp(0.0, c.max_speed_mm_per_s);
        let ds = if v1 == 0.0 && v0 > 0.0 && accel < 0.0 {
            v0 * v0 / (2.0 * -accel)
        } else {
            0.5 * (v0 + v1) * dt_s
        };
        self.speed_mm_per_s = v1;
        if v1 == 0.0 && self.accel_mm_per_s2 < 0.0 {
            self.accel_mm_per_s2 = 0.0;
            self.disturbance_state_mm_per_s2 = 0.0;
        }
        self.odometer_mm += ds;
    }

    fn hold(&mut self) {
        self.speed_mm_per_s = 0.0;
        self.accel_mm_per_s2 = 0.0;
        self.disturbance_state_mm_per_s2 = 0.0;
    }

    /// What the simulated Arduino does with a command for one control period.
    fn apply(&mut self, command: MotorCommand, rng: &mut ChaCha8Rng) {
        let dt_s = CONTROL_PERIOD_NS as f64 / 1e9 / f64::from(PLANT_SUBSTEPS);
        for _ in 0..PLANT_SUBSTEPS {
            match command {
                // The brake holds a standing locomotive; a moving one it brakes as hard as it can
                // (as yardmaster's simulated Arduino does).
                MotorCommand::Hold if self.speed_mm_per_s == 0.0 => self.hold(),
                MotorCommand::Hold | MotorCommand::EmergencyBrake => {
                    self.step(f64::NEG_INFINITY, dt_s, rng);
                }
                MotorCommand::Accelerate { mm_per_s2 } => self.step(mm_per_s2, dt_s, rng),
            }
        }
    }
}

fn gaussian(rng: &mut ChaCha8Rng) -> f64 {
    let u1: f64 = 1.0 - rng.random::<f64>();
    let u2: f64 = rng.random::<f64>();
    (-2.0 * u1.ln()).sqrt() * (std::f64::consts::TAU * u2).cos()
}

/// The ATO, the plant and a controller that sends heartbeats, stepped at 100 Hz.
struct Rig {
    ato: Ato,
    plant: Plant,
    rng: ChaCha8Rng,
    now_ns: i64,
    ticks: u64,
    command: MotorCommand,
    /// Whether the controller's heartbeats get through.
    link_up: bool,
    /// Whether the Arduino's readings get through.
    arduino_up: bool,
    /// Odometer where the current move started, mm (the truth the ATO's `along_mm` estimates).
    origin_mm: f64,
    current_move: Option<u32>,
    last_heard_odometer_mm: f64,
}

impl Rig {
    fn new(seed: u64) -> Self {
        Self::with_config(seed, AtoConfig::default())
    }

    fn with_config(seed: u64, config: AtoConfig) -> Self {
        let mut rng = ChaCha8Rng::seed_from_u64(seed);
        let odometer_mm = 1000.0 + 100.0 * rng.random::<f64>();
        let mut rig = Self {
            ato: Ato::new(LOCO, config),
            plant: Plant::new(config, odometer_mm),
            rng,
            now_ns: 1_000_000_000,
            ticks: 0,
            command: MotorCommand::Hold,
            link_up: true,
            arduino_up: true,
            origin_mm: odometer_mm,
            current_move: None,
            last_heard_odometer_mm: odometer_mm,
        };
        rig.send(&ToLoco::Hello {
            role: PeerRole::Controller,
            name: "test".to_owned(),
        })
        .unwrap();
        rig.run_s(0.1);
        rig
    }

    fn send(&mut self, message: &ToLoco) -> Result<(), Refusal> {
        self.last_heard_odometer_mm = self.plant.odometer_mm;
        self.ato.on_message(self.now_ns, message, true)
    }

    fn step(&mut self) {
        self.plant.apply(self.command, &mut self.rng);
        self.now_ns += CONTROL_PERIOD_NS;
        self.ticks += 1;
        if self.arduino_up {
            let t_us = u64::try_from(self.now_ns / 1000).unwrap() + ARDUINO_CLOCK_OFFSET_US;
            self.ato.on_encoder(self.now_ns, self.plant.ticks(), t_us);
        }
        if self.link_up && self.ticks.is_multiple_of(HEARTBEAT_EVERY_TICKS) {
            let t_ns = self.now_ns;
            self.send(&ToLoco::Heartbeat { t_ns }).unwrap();
        }
        self.command = self.ato.tick(self.now_ns);
        let status = self.ato.status(self.now_ns);
        if status.move_index != self.current_move && status.state == AtoState::Driving {
            self.current_move = status.move_index;
            self.origin_mm = self.plant.odometer_mm;
        }
    }

    fn run_s(&mut self, seconds: f64) {
        for _ in 0..(seconds * 100.0).round() as u32 {
            self.step();
        }
    }

    /// Steps until `done` holds (true) or `limit_s` has passed (false).
    fn run_until(&mut self, limit_s: f64, mut done: impl FnMut(&Self) -> bool) -> bool {
        for _ in 0..(limit_s * 100.0).round() as u32 {
            self.step();
            if done(self) {
                return true;
            }
        }
        false
    }

    fn state(&self) -> AtoState {
        self.ato.status(self.now_ns).state
    }

    /// The true distance along the current move, mm.
    fn true_along_mm(&self) -> f64 {
        self.plant.odometer_mm - self.origin_mm
    }

    /// Gives an order and authority on its first move; the move's origin is where it stands.
    fn start(&mut self, order: &Order, eoa_mm: f64) {
        self.send(&ToLoco::Order(order.clone())).unwrap();
        self.origin_mm = self.plant.odometer_mm;
        self.current_move = Some(0);
        self.authorise(order.id, 0, eoa_mm).unwrap();
    }

    fn authorise(&mut self, order: u32, move_index: u32, eoa_mm: f64) -> Result<(), Refusal> {
        self.send(&ToLoco::Authority(MovementAuthority {
            order,
            move_index,
            eoa_mm,
        }))
    }
}

fn drive_move(length_mm: f64, stop_mm: f64, sections: &[(f64, f64)]) -> Move {
    Move {
        index: 0,
        kind: MoveKind::Drive,
        heading: Heading::FrontFirst,
        route: vec![RouteStep {
            edge: 0,
            reversed: false,
            length_mm,
        }],
        switches: Vec::new(),
        speed_profile: sections
            .iter()
            .map(|&(from_mm, limit_mm_per_s)| SpeedSection {
                from_mm,
                limit_mm_per_s,
            })
            .collect(),
        stop_mm,
        obstacles: Vec::new(),
        approach_mm_per_s: None,
    }
}

fn order_of(id: u32, moves: Vec<Move>) -> Order {
    Order {
        id,
        loco: LOCO,
        moves,
    }
}

/// A random single-move profile: 300–4000 mm, one to three sections of 100–350 mm/s.
fn random_move(rng: &mut ChaCha8Rng) -> Move {
    let length_mm = 300.0 + 3700.0 * rng.random::<f64>();
    let sections = 1 + (rng.random::<f64>() * 3.0).floor() as usize;
    let mut profile = vec![(0.0, 100.0 + 250.0 * rng.random::<f64>())];
    for i in 1..sections {
        let from = length_mm * (i as f64 / sections as f64) * (0.8 + 0.2 * rng.random::<f64>());
        profile.push((from, 100.0 + 250.0 * rng.random::<f64>()));
    }
    drive_move(length_mm, length_mm, &profile)
}

struct Distribution {
    errors_mm: Vec<f64>,
}

impl Distribution {
    fn summary(&self) -> String {
        let n = self.errors_mm.len() as f64;
        let mean = self.errors_mm.iter().sum::<f64>() / n;
        let sd = (self
            .errors_mm
            .iter()
            .map(|e| (e - mean).powi(2))
            .sum::<f64>()
            / n)
            .sqrt();
        let mut abs: Vec<f64> = self.errors_mm.iter().map(|e| e.abs()).collect();
        abs.sort_by(f64::total_cmp);
        let p95 = abs[((abs.len() as f64 * 0.95).ceil() as usize).saturating_sub(1)];
        let min = self.errors_mm.iter().copied().fold(f64::INFINITY, f64::min);
        let max = self
            .errors_mm
            .iter()
            .copied()
            .fold(f64::NEG_INFINITY, f64::max);
        format!(
            "{} stops: mean {mean:+.2} mm, sd {sd:.2} mm, min {min:+.2}, max {max:+.2}, |e| p95 {p95:.2} mm",
            self.errors_mm.len()
        )
    }
}

#[test]
fn stops_at_the_stopping_point_within_10_mm_over_many_profiles() {
    let mut profiles = ChaCha8Rng::seed_from_u64(42);
    let mut distribution = Distribution {
        errors_mm: Vec::new(),
    };
    for seed in 0..120 {
        let m = random_move(&mut profiles);
        let stop_mm = m.stop_mm;
        let mut rig = Rig::new(seed);
        rig.start(&order_of(seed as u32, vec![m]), stop_mm + 200.0);
        let arrived = rig.run_until(60.0, |r| r.state() == AtoState::Arrived);
        assert!(arrived, "seed {seed}: {:?}", rig.ato.status(rig.now_ns));
        rig.run_s(0.5);
        assert_eq!(rig.plant.speed_mm_per_s, 0.0);
        let error_mm = rig.true_along_mm() - stop_mm;
        assert!(
            error_mm.abs() <= 10.0,
            "seed {seed}: stopped {error_mm:+.2} mm from {stop_mm:.1}"
        );
        // The ATO's own idea of where it stands is as good as a tick.
        let along = rig.ato.status(rig.now_ns).along_mm;
        assert!((along - rig.true_along_mm()).abs() < 2.0, "seed {seed}");
        distribution.errors_mm.push(error_mm);
    }
    eprintln!("stopping error: {}", distribution.summary());
}

#[test]
fn never_passes_an_end_of_authority_short_of_the_stopping_point() {
    let mut profiles = ChaCha8Rng::seed_from_u64(7);
    let margin_mm = AtoConfig::default().eoa_margin_mm;
    let mut errors = Distribution {
        errors_mm: Vec::new(),
    };
    for seed in 0..60 {
        let m = random_move(&mut profiles);
        let eoa_mm = m.stop_mm - 50.0 - (m.stop_mm - 200.0) * profiles.random::<f64>();
        let mut rig = Rig::new(1000 + seed);
        rig.start(&order_of(1, vec![m]), eoa_mm);
        let mut furthest: f64 = 0.0;
        let stood = rig.run_until(60.0, |r| {
            furthest = furthest.max(r.true_along_mm());
            r.state() == AtoState::WaitingForAuthority
        });
        assert!(stood, "seed {seed}");
        rig.run_s(1.0);
        furthest = furthest.max(rig.true_along_mm());
        assert!(
            furthest < eoa_mm,
            "seed {seed}: {furthest:.1} past {eoa_mm:.1}"
        );
        assert_eq!(rig.state(), AtoState::WaitingForAuthority);
        errors
            .errors_mm
            .push(rig.true_along_mm() - (eoa_mm - margin_mm));
    }
    assert!(errors.errors_mm.iter().all(|e| e.abs() <= 10.0));
    eprintln!("error at EoA − margin: {}", errors.summary());
}

#[test]
fn an_extended_authority_drives_on_to_the_stopping_point() {
    let mut rig = Rig::new(3);
    rig.start(
        &order_of(1, vec![drive_move(2000.0, 1800.0, &[(0.0, 250.0)])]),
        900.0,
    );
    assert!(
        rig.run_until(30.0, |r| r.state() == AtoState::WaitingForAuthority
            && r.plant.speed_mm_per_s == 0.0)
    );
    assert!((rig.true_along_mm() - 880.0).abs() < 10.0);
    rig.authorise(1, 0, 2000.0).unwrap();
    assert!(rig.run_until(30.0, |r| r.state() == AtoState::Arrived));
    assert!((rig.true_along_mm() - 1800.0).abs() < 10.0);
}

#[test]
fn moves_run_in_order_and_each_restarts_along_at_zero() {
    let mut rig = Rig::new(4);
    let mut second = drive_move(800.0, 600.0, &[(0.0, 150.0)]);
    second.index = 1;
    let order = order_of(9, vec![drive_move(1200.0, 1000.0, &[(0.0, 300.0)]), second]);
    rig.start(&order, 1200.0);
    assert!(rig.run_until(30.0, |r| r.state() == AtoState::Arrived));
    let first_end = rig.plant.odometer_mm;
    assert!((rig.true_along_mm() - 1000.0).abs() < 10.0);
    // Arrived, and no authority yet on the second move: it stays.
    rig.run_s(1.0);
    assert_eq!(rig.state(), AtoState::Arrived);
    assert_eq!(rig.ato.status(rig.now_ns).move_index, Some(0));
    rig.authorise(9, 1, 800.0).unwrap();
    rig.step();
    let status = rig.ato.status(rig.now_ns);
    assert_eq!(
        (status.state, status.move_index),
        (AtoState::Driving, Some(1))
    );
    assert!(status.along_mm.abs() < 1.0);
    assert!(rig.run_until(30.0, |r| r.state() == AtoState::Arrived));
    assert!((rig.plant.odometer_mm - first_end - 600.0).abs() < 10.0);
}

/// Accelerates on a long move to `speed_mm_per_s`, steady.
fn at_full_speed(seed: u64, speed_mm_per_s: f64) -> Rig {
    let mut rig = Rig::new(seed);
    rig.start(
        &order_of(
            1,
            vec![drive_move(20_000.0, 19_000.0, &[(0.0, speed_mm_per_s)])],
        ),
        20_000.0,
    );
    assert!(rig.run_until(20.0, |r| r.plant.speed_mm_per_s > speed_mm_per_s - 2.0));
    rig.run_s(1.0);
    rig
}

#[test]
fn a_silent_link_brakes_to_a_stand_within_the_braking_distance_plus_300_ms() {
    for (seed, speed) in [(10, 350.0), (11, 300.0), (12, 200.0), (13, 100.0)] {
        let mut rig = at_full_speed(seed, speed);
        let config = *rig.ato.config();
        rig.link_up = false;
        let silent_from_mm = rig.last_heard_odometer_mm;
        let v = rig.plant.speed_mm_per_s;
        assert!(rig.run_until(10.0, |r| r.state()
            == AtoState::Stopping(StopCause::LinkSilent)));
        assert!(rig.run_until(10.0, |r| r.plant.speed_mm_per_s == 0.0));
        let run_mm = rig.plant.odometer_mm - silent_from_mm;
        // v²/2b at the service deceleration, 300 ms of travel before the watchdog bites, and the
        // motor lag: with a first-order lag the brake comes on as if τ late (v·τ), plus one 10 ms
        // control period for the watchdog to be looked at, plus 1 % of the braking distance for the
        // disturbance (2.4 mm/s² at 2σ against 180 mm/s²).
        let braking_mm = v * v / (2.0 * config.service_decel_mm_per_s2);
        let bound_mm = braking_mm * 1.03 + v * (0.3 + config.motor_lag_s + 0.01);
        assert!(
            run_mm <= bound_mm,
            "{speed}: ran {run_mm:.1} mm, bound {bound_mm:.1}"
        );
        assert!(
            run_mm >= braking_mm + v * 0.29,
            "{speed}: ran {run_mm:.1} mm"
        );
        // Standing, the brake held; the controller back: it waits for new authority.
        rig.run_s(1.0);
        assert_eq!(rig.command, MotorCommand::Hold);
        rig.link_up = true;
        rig.run_s(0.1);
        assert_eq!(rig.state(), AtoState::WaitingForAuthority);
        let along = rig.ato.status(rig.now_ns).along_mm;
        assert!((rig.ato.status(rig.now_ns).eoa_mm - along).abs() < 1.0);
        rig.run_s(1.0);
        assert_eq!(rig.plant.speed_mm_per_s, 0.0);
        rig.authorise(1, 0, 20_000.0).unwrap();
        rig.run_s(1.0);
        assert_eq!(rig.state(), AtoState::Driving);
    }
}

#[test]
fn an_emergency_stop_from_a_tool_brakes_at_once_and_holds_until_the_controller_resumes() {
    let mut rig = at_full_speed(20, 300.0);
    let stop = ToLoco::EmergencyStop {
        reason: "operator".to_owned(),
    };
    rig.ato.on_message(rig.now_ns, &stop, false).unwrap();
    rig.step();
    assert_eq!(rig.command, MotorCommand::EmergencyBrake);
    let v = rig.plant.speed_mm_per_s;
    let from_mm = rig.plant.odometer_mm;
    assert!(rig.run_until(5.0, |r| r.plant.speed_mm_per_s == 0.0));
    // At the emergency deceleration (1.25 × service) through the motor lag.
    let emergency = 1.25 * rig.ato.config().service_decel_mm_per_s2;
    let run_mm = rig.plant.odometer_mm - from_mm;
    assert!(
        run_mm <= v * v / (2.0 * emergency) * 1.03 + v * 0.15,
        "{run_mm}"
    );
    rig.run_s(5.0);
    assert_eq!(rig.command, MotorCommand::EmergencyBrake);
    assert_eq!(rig.state(), AtoState::Stopping(StopCause::EmergencyStop));
    // Authority and a tool's resume change nothing.
    assert_eq!(
        rig.authorise(1, 0, 30_000.0),
        Err(Refusal::Stopped(StopCause::EmergencyStop))
    );
    assert!(matches!(
        rig.ato.on_message(rig.now_ns, &ToLoco::Resume, false),
        Err(Refusal::NotController(_))
    ));
    rig.run_s(1.0);
    assert_eq!(rig.command, MotorCommand::EmergencyBrake);
    rig.send(&ToLoco::Resume).unwrap();
    rig.step();
    assert_eq!(rig.state(), AtoState::WaitingForAuthority);
    assert_eq!(rig.command, MotorCommand::Hold);
    rig.authorise(1, 0, 20_000.0).unwrap();
    rig.run_s(1.0);
    assert_eq!(rig.state(), AtoState::Driving);
    assert!(rig.plant.speed_mm_per_s > 0.0);
}

#[test]
fn a_cancelled_order_brakes_at_the_service_deceleration_and_ends_standing() {
    for (seed, speed) in [(40, 350.0), (41, 200.0)] {
        let mut rig = at_full_speed(seed, speed);
        let config = *rig.ato.config();
        let v = rig.plant.speed_mm_per_s;
        let from_mm = rig.plant.odometer_mm;
        rig.send(&ToLoco::Cancel { order: 1 }).unwrap();
        rig.step();
        assert_eq!(
            rig.command,
            MotorCommand::Accelerate {
                mm_per_s2: -config.service_decel_mm_per_s2
            }
        );
        // Braking, the order is still named; no authority is taken for it any more.
        assert_eq!(rig.ato.status(rig.now_ns).order, Some(1));
        assert_eq!(
            rig.authorise(1, 0, 30_000.0),
            Err(Refusal::NoSuchMove { order: 1, index: 0 })
        );
        assert!(rig.run_until(10.0, |r| r.state() == AtoState::Idle));
        let run_mm = rig.plant.odometer_mm - from_mm;
        // The braking distance at the service deceleration through the motor lag, with the
        // disturbance's 3 % and one control period.
        let bound_mm = config.braking_distance_mm(v) * 1.03 + v * 0.01;
        assert!(
            run_mm <= bound_mm,
            "{speed}: ran {run_mm:.1} mm, bound {bound_mm:.1}"
        );
        assert!(
            rig.plant.speed_mm_per_s.abs() < 3.0,
            "{}",
            rig.plant.speed_mm_per_s
        );
        let status = rig.ato.status(rig.now_ns);
        assert_eq!((status.order, status.move_index), (None, None));
        rig.run_s(1.0);
        assert_eq!(rig.command, MotorCommand::Hold);
        assert_eq!(rig.plant.speed_mm_per_s, 0.0);
        // A new order is taken at the stand, and runs.
        rig.start(
            &order_of(2, vec![drive_move(2000.0, 1500.0, &[(0.0, 200.0)])]),
            2000.0,
        );
        assert!(rig.run_until(20.0, |r| r.state() == AtoState::Arrived));
    }
}

/// The motor runs away: it ignores the ATO's demands and accelerates flat out, the controller's
/// heartbeats still coming. Steps for at most 3 s until the ATO commands the emergency brake; the
/// true speed then.
fn run_away_until_the_emergency_brake(rig: &mut Rig) -> Option<f64> {
    let dt_s = CONTROL_PERIOD_NS as f64 / 1e9 / f64::from(PLANT_SUBSTEPS);
    for _ in 0..300 {
        for _ in 0..PLANT_SUBSTEPS {
            rig.plant.step(1e9, dt_s, &mut rig.rng);
        }
        rig.now_ns += CONTROL_PERIOD_NS;
        let t_us = u64::try_from(rig.now_ns / 1000).unwrap() + ARDUINO_CLOCK_OFFSET_US;
        rig.ato.on_encoder(rig.now_ns, rig.plant.ticks(), t_us);
        rig.ato
            .on_message(rig.now_ns, &ToLoco::Heartbeat { t_ns: rig.now_ns }, true)
            .unwrap();
        if rig.ato.tick(rig.now_ns) == MotorCommand::EmergencyBrake {
            return Some(rig.plant.speed_mm_per_s);
        }
    }
    None
}

#[test]
fn braking_for_a_cancel_is_still_supervised() {
    let mut rig = at_full_speed(43, 150.0);
    rig.send(&ToLoco::Cancel { order: 1 }).unwrap();
    // The brake does not bite: the motor runs away whatever the ATO demands.
    let tripped = run_away_until_the_emergency_brake(&mut rig).is_some();
    assert!(
        tripped,
        "no emergency brake at {} mm/s",
        rig.plant.speed_mm_per_s
    );
    assert_eq!(rig.state(), AtoState::Stopping(StopCause::Overspeed));
    let trip_mm_per_s = 150.0 + rig.ato.config().overspeed_tolerance_mm_per_s;
    assert!(rig.ato.status(rig.now_ns).speed_mm_per_s > trip_mm_per_s);
}

#[test]
fn a_cancel_at_a_stand_ends_the_order_at_once_and_waits_for_a_resume_when_stopped() {
    let mut rig = Rig::new(42);
    let order = order_of(3, vec![drive_move(2000.0, 1500.0, &[(0.0, 200.0)])]);
    rig.send(&ToLoco::Order(order.clone())).unwrap();
    rig.send(&ToLoco::Cancel { order: 3 }).unwrap();
    rig.step();
    assert_eq!(rig.state(), AtoState::Idle);
    assert_eq!(rig.command, MotorCommand::Hold);
    // Sent again after the order ended, a cancel is acknowledged and changes nothing.
    assert_eq!(rig.send(&ToLoco::Cancel { order: 3 }), Ok(()));
    assert_eq!(rig.state(), AtoState::Idle);
    // Only the controller cancels.
    rig.send(&ToLoco::Order(order)).unwrap();
    assert!(matches!(
        rig.ato
            .on_message(rig.now_ns, &ToLoco::Cancel { order: 3 }, false),
        Err(Refusal::NotController(_))
    ));
    assert_eq!(rig.ato.status(rig.now_ns).order, Some(3));
    // Emergency-stopped, a cancelled order stays stopped until the Resume, then ends.
    let stop = ToLoco::EmergencyStop {
        reason: "operator".to_owned(),
    };
    rig.send(&stop).unwrap();
    rig.send(&ToLoco::Cancel { order: 3 }).unwrap();
    rig.run_s(0.5);
    assert_eq!(rig.state(), AtoState::Stopping(StopCause::EmergencyStop));
    rig.send(&ToLoco::Resume).unwrap();
    rig.step();
    assert_eq!(rig.state(), AtoState::Idle);
    assert_eq!(rig.ato.status(rig.now_ns).order, None);
}

#[test]
fn a_position_disagreement_stops_and_is_reported() {
    let mut rig = at_full_speed(30, 250.0);
    let order = 1;
    // An update 100 ms old that agrees with where it was then: no reaction.
    let age_ns = 100_000_000;
    let true_then = rig.true_along_mm() - rig.plant.speed_mm_per_s * 0.1;
    let update = |along_mm: f64, t_ns: i64| {
        ToLoco::Position(PositionUpdate {
            order,
            move_index: 0,
            t_ns,
            along_mm,
            speed_mm_per_s: 250.0,
            sigma_mm: 5.0,
        })
    };
    rig.send(&update(true_then, rig.now_ns - age_ns)).unwrap();
    rig.run_s(0.5);
    assert_eq!(rig.state(), AtoState::Driving);
    assert!(rig.ato.status(rig.now_ns).faults.is_empty());
    // 150 mm off: stop, and the fault stays in every status.
    let off = rig.true_along_mm() + 150.0;
    rig.send(&update(off, rig.now_ns)).unwrap();
    rig.step();
    assert_eq!(
        rig.state(),
        AtoState::Stopping(StopCause::PositionDisagreement)
    );
    assert!(rig.run_until(5.0, |r| r.plant.speed_mm_per_s == 0.0));
    rig.run_s(1.0);
    let status = rig.ato.status(rig.now_ns);
    let [Fault::PositionDisagreement { difference_mm }] = status.faults[..] else {
        panic!("{:?}", status.faults);
    };
    assert!((difference_mm - 150.0).abs() < 5.0, "{difference_mm}");
    assert_eq!(rig.command, MotorCommand::Hold);
    rig.send(&ToLoco::Resume).unwrap();
    assert!(rig.ato.status(rig.now_ns).faults.is_empty());
}

#[test]
fn an_approach_to_a_parked_wagon_stops_short_of_it_by_the_margin() {
    let margin_mm = AtoConfig::default().obstacle_margin_mm;
    for (seed, wagon_mm) in [(40, 1500.0), (41, 700.0), (42, 3100.0)] {
        let mut rig = Rig::new(seed);
        let mut m = drive_move(4000.0, 3800.0, &[(0.0, 300.0)]);
        m.obstacles.push(Obstacle {
            name: "flat-1".to_owned(),
            from_mm: wagon_mm,
            length_mm: 300.0,
        });
        rig.start(&order_of(1, vec![m]), 4000.0);
        let mut furthest: f64 = 0.0;
        assert!(rig.run_until(40.0, |r| {
            furthest = furthest.max(r.true_along_mm());
            r.state() == AtoState::WaitingForAuthority && r.plant.speed_mm_per_s == 0.0
        }));
        let short_mm = wagon_mm - rig.true_along_mm();
        assert!(
            (short_mm - margin_mm).abs() <= 10.0,
            "{wagon_mm}: {short_mm:.1} short"
        );
        assert!(furthest < wagon_mm - margin_mm + 10.0);
    }
}

#[test]
fn a_coupling_approach_reaches_the_wagon_at_the_approach_speed() {
    let mut rig = Rig::new(50);
    let wagon_mm = 1500.0;
    let approach = 40.0;
    let mut m = drive_move(2500.0, wagon_mm + 30.0, &[(0.0, 300.0)]);
    m.kind = MoveKind::Couple;
    m.approach_mm_per_s = Some(approach);
    m.obstacles.push(Obstacle {
        name: "flat-1".to_owned(),
        from_mm: wagon_mm,
        length_mm: 300.0,
    });
    rig.start(&order_of(1, vec![m]), 2500.0);
    let mut at_contact = None;
    let mut fastest_in_approach: f64 = 0.0;
    assert!(rig.run_until(40.0, |r| {
        let along = r.true_along_mm();
        if along >= wagon_mm - 20.0 {
            fastest_in_approach = fastest_in_approach.max(r.plant.speed_mm_per_s);
        }
        if along >= wagon_mm && at_contact.is_none() {
            at_contact = Some(r.plant.speed_mm_per_s);
        }
        r.state() == AtoState::Arrived
    }));
    let contact = at_contact.unwrap();
    assert!((contact - approach).abs() <= 4.0, "{contact}");
    assert!(
        fastest_in_approach <= approach + 4.0,
        "{fastest_in_approach}"
    );
    assert!((rig.true_along_mm() - (wagon_mm + 30.0)).abs() <= 10.0);
}

#[test]
fn overspeed_beyond_the_tolerance_brakes_as_an_emergency() {
    let mut rig = at_full_speed(60, 150.0);
    // The motor runs away: it ignores the ATO's demands and accelerates flat out.
    let tripped_at = run_away_until_the_emergency_brake(&mut rig);
    let tripped = tripped_at.unwrap();
    let config = *rig.ato.config();
    let trip_mm_per_s = 150.0 + config.overspeed_tolerance_mm_per_s;
    // By its own estimate past the tolerance; the truth ahead of the estimate by at most the
    // runaway's acceleration over the motor lag (the filter learns the unmodelled acceleration).
    assert!(rig.ato.status(rig.now_ns).speed_mm_per_s > trip_mm_per_s);
    let lag_mm_per_s = config.max_accel_mm_per_s2 * config.motor_lag_s;
    assert!(
        (trip_mm_per_s..trip_mm_per_s + lag_mm_per_s).contains(&tripped),
        "{tripped}"
    );
    assert_eq!(rig.state(), AtoState::Stopping(StopCause::Overspeed));
    // Braked to a stand, it holds until resumed.
    rig.command = MotorCommand::EmergencyBrake;
    assert!(rig.run_until(5.0, |r| r.plant.speed_mm_per_s == 0.0));
    rig.run_s(1.0);
    assert_eq!(rig.command, MotorCommand::Hold);
    assert_eq!(rig.state(), AtoState::Stopping(StopCause::Overspeed));
}

#[test]
fn a_silent_arduino_stops_the_locomotive() {
    let mut rig = at_full_speed(70, 200.0);
    rig.arduino_up = false;
    rig.run_s(0.09);
    assert_eq!(rig.state(), AtoState::Driving);
    rig.run_s(0.02);
    assert_eq!(rig.state(), AtoState::Stopping(StopCause::ArduinoSilent));
    assert_eq!(rig.command, MotorCommand::EmergencyBrake);
    assert!(matches!(
        rig.ato.status(rig.now_ns).faults[..],
        [Fault::ArduinoSilent { for_ms: 100.. }]
    ));
}

#[test]
fn an_arduino_still_booting_is_reported_but_needs_no_resume() {
    let mut rig = Rig::new(71);
    rig.arduino_up = false;
    rig.run_s(0.5);
    let status = rig.ato.status(rig.now_ns);
    assert_eq!(status.state, AtoState::Idle);
    assert!(matches!(status.faults[..], [Fault::ArduinoSilent { .. }]));
    rig.arduino_up = true;
    rig.run_s(0.1);
    assert!(rig.ato.status(rig.now_ns).faults.is_empty());
    rig.start(
        &order_of(1, vec![drive_move(1000.0, 800.0, &[(0.0, 200.0)])]),
        1000.0,
    );
    assert!(rig.run_until(20.0, |r| r.state() == AtoState::Arrived));
}

#[test]
fn noisy_late_position_updates_that_agree_raise_no_fault() {
    // The controller's fused position: 80 ms old when it arrives (camera latency), σ = 8 mm, at
    // 20 Hz, all through a move.
    let mut rig = Rig::new(90);
    let mut noise = ChaCha8Rng::seed_from_u64(91);
    rig.start(
        &order_of(1, vec![drive_move(3000.0, 2900.0, &[(0.0, 350.0)])]),
        3000.0,
    );
    let latency_ns = 80_000_000;
    let mut history: Vec<(i64, f64)> = Vec::new();
    for tick in 0..2000 {
        rig.step();
        history.push((rig.now_ns, rig.true_along_mm()));
        if tick % 5 == 0 && history.len() > 8 {
            let (t_ns, along_mm) = history[history.len() - 9];
            assert_eq!(rig.now_ns - t_ns, latency_ns);
            let update = ToLoco::Position(PositionUpdate {
                order: 1,
                move_index: 0,
                t_ns,
                along_mm: along_mm + 8.0 * gaussian(&mut noise),
                speed_mm_per_s: rig.plant.speed_mm_per_s,
                sigma_mm: 8.0,
            });
            rig.send(&update).unwrap();
        }
    }
    let status = rig.ato.status(rig.now_ns);
    assert_eq!(status.state, AtoState::Arrived);
    assert!(status.faults.is_empty(), "{:?}", status.faults);
    assert!((rig.true_along_mm() - 2900.0).abs() <= 10.0);
}

#[test]
fn refusals_carry_their_reasons() {
    let mut rig = Rig::new(80);
    let good = order_of(1, vec![drive_move(3000.0, 2800.0, &[(0.0, 300.0)])]);
    // Wrong locomotive, bad order, another version, a tool's order.
    let mut wrong = good.clone();
    wrong.loco = 2;
    assert_eq!(
        rig.send(&ToLoco::Order(wrong)),
        Err(Refusal::WrongLoco {
            got: 2,
            expected: LOCO
        })
    );
    let mut bad = good.clone();
    bad.moves[0].stop_mm = 5000.0;
    assert!(
        matches!(rig.send(&ToLoco::Order(bad)), Err(Refusal::BadOrder(why)) if why.contains("off the"))
    );
    let mut old = Envelope::new(0, ToLoco::Order(good.clone()));
    old.version = 0;
    assert_eq!(
        rig.ato.on_envelope(rig.now_ns, &old, true),
        Err(Refusal::Version {
            got: 0,
            expected: PROTOCOL_VERSION
        })
    );
    assert!(matches!(
        rig.ato
            .on_message(rig.now_ns, &ToLoco::Order(good.clone()), false),
        Err(Refusal::NotController(_))
    ));
    // Authority on an order it does not have.
    assert_eq!(
        rig.authorise(5, 0, 100.0),
        Err(Refusal::NoSuchMove { order: 5, index: 0 })
    );
    rig.start(&good, 3000.0);
    assert_eq!(
        rig.authorise(1, 1, 100.0),
        Err(Refusal::NoSuchMove { order: 1, index: 1 })
    );
    assert!(rig.run_until(20.0, |r| r.plant.speed_mm_per_s > 290.0));
    // Moving: no new order, and no authority short of the braking distance.
    assert_eq!(rig.send(&ToLoco::Order(good.clone())), Err(Refusal::Moving));
    let along = rig.ato.status(rig.now_ns).along_mm;
    let speed = rig.ato.status(rig.now_ns).speed_mm_per_s;
    let min_mm = along + rig.ato.config().braking_distance_mm(speed);
    match rig.authorise(1, 0, along + 50.0) {
        Err(Refusal::ShortenedWhileMoving {
            asked_mm,
            min_mm: m,
        }) => {
            assert_eq!(asked_mm, along + 50.0);
            assert!((m - min_mm).abs() < 1.0, "{m} {min_mm}");
        }
        other => panic!("{other:?}"),
    }
    // Shortened to just beyond the braking distance: taken, and not passed.
    let eoa_mm = min_mm + 30.0;
    rig.authorise(1, 0, eoa_mm).unwrap();
    let mut furthest: f64 = 0.0;
    assert!(rig.run_until(20.0, |r| {
        furthest = furthest.max(r.true_along_mm());
        r.plant.speed_mm_per_s == 0.0 && r.state() == AtoState::WaitingForAuthority
    }));
    assert!(furthest < eoa_mm, "{furthest} {eoa_mm}");
    rig.run_s(0.5);
    // At a stand, shortening is fine, and a new order is taken.
    rig.authorise(1, 0, 10.0).unwrap();
    rig.send(&ToLoco::Order(good)).unwrap();
    assert_eq!(rig.state(), AtoState::WaitingForAuthority);
}

#[test]
fn the_status_reports_the_clock_offset_the_heartbeats_give_over_the_last_five_seconds() {
    use firmware_bridge::ato::{CLOCK_OFFSET_RISE_PPM, CLOCK_OFFSET_WINDOW_NS};

    let mut ato = Ato::new(LOCO, AtoConfig::default());
    let hello = ToLoco::Hello {
        role: PeerRole::Controller,
        name: "test".to_owned(),
    };
    ato.on_message(0, &hello, true).unwrap();
    assert_eq!(ato.status(0).clock_offset_ns, None);
    // The loco's clock runs 7 s ahead of the controller's; each heartbeat takes 1 to 3 ms.
    let ahead_ns = 7_000_000_000;
    let heartbeat = |ato: &mut Ato, controller_ns: i64, delay_ns: i64| {
        let beat = ToLoco::Heartbeat {
            t_ns: controller_ns,
        };
        ato.on_message(controller_ns + ahead_ns + delay_ns, &beat, true)
            .unwrap();
    };
    for (i, delay_ms) in [3, 1, 2, 3, 2].into_iter().enumerate() {
        heartbeat(&mut ato, 50_000_000 * i as i64, delay_ms * 1_000_000);
    }
    // The least latency's: 1 ms.
    assert_eq!(ato.status(0).clock_offset_ns, Some(ahead_ns + 1_000_000));
    // Five seconds on, the earlier heartbeats are forgotten and the newest is 2.5 ms late: the
    // estimate rises towards it at 200 ppm of the time since it was set (5 s: 1 ms), no faster.
    let later = 50_000_000 * 4 + CLOCK_OFFSET_WINDOW_NS;
    heartbeat(&mut ato, later, 2_500_000);
    assert_eq!(
        ato.status(0).clock_offset_ns,
        Some(ahead_ns + 1_000_000 + CLOCK_OFFSET_WINDOW_NS / 1_000_000 * CLOCK_OFFSET_RISE_PPM)
    );
    // A faster heartbeat brings it down at once.
    heartbeat(&mut ato, later + 50_000_000, 500_000);
    assert_eq!(ato.status(0).clock_offset_ns, Some(ahead_ns + 500_000));
    // A latency that rises and stays (0.5 s more) is taken in at 200 ppm: after a minute of it,
    // 12 ms of the 500.
    let congested = later + 100_000_000;
    for i in 0..=1200 {
        heartbeat(&mut ato, congested + 50_000_000 * i, 500_500_000);
    }
    let raised = ato.status(0).clock_offset_ns.unwrap() - ahead_ns;
    assert!((11_000_000..13_000_000).contains(&raised), "{raised} ns");
    // A new session starts over.
    ato.on_message(congested + ahead_ns + 70_000_000_000, &hello, true)
        .unwrap();
    assert_eq!(ato.status(0).clock_offset_ns, None);
}
