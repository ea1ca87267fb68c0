//! `yardmaster order --loco ID --from PLACE --to PLACE [--couple] [--plan FILE] [--scenario NAME]
//! [--speed MM_PER_S] [--json] [--lab lab.toml]`
//!
//! Plans a shunting order and prints it: each move's route, switch positions, speed profile,
//! stopping point, end of authority and the wagons in the way, as the bridge receives it. The wagons
//! standing in the yard come from a scenario (the built-in default unless `--scenario` names
//! another). With `--lab`, the plan and the locomotive's length come from the lab's set-up, and the
//! request goes to the live controller (`run --lab`) on the lab's control port, which plans it again,
//! locks it and dispatches it, or refuses it with the reason. For `--wait-s` (default 10 s) the
//! client retries a controller that is not listening yet, and the controller holds the request
//! while the locomotive's link comes up; an order whose link is still down then is refused with
//! the link's state.

use std::path::PathBuf;
use std::sync::Arc;
use yardmaster::config::plausible;
use yardmaster::source::BadValue;

use anyhow::anyhow;
use clap::Args;
use serde::Serialize;
use tracing::warn;

use crate::cli::run::load_scenario;
use crate::cli::{Failure, InputContext, load_plan, route_edges};
use yardmaster::io::control_port::{MAX_LINK_WAIT_MS, OrderCommand, OrderReply, send_order};
use yardmaster::io::lab_files::read_lab;
use yardmaster::measure::LocoId;
use yardmaster::orders::{OrderRequest, Origin, ParkedWagon, PlanConfig, PlannedMove, plan_order};
use yardmaster::plan::TrackGraph;
use yardmaster::time::{Clock, Duration, MonotonicClock};

/// How long to wait for the live controller's answer, beyond the wait for the link.
const CONTROL_TIMEOUT: std::time::Duration = std::time::Duration::from_secs(3);
/// How long `--lab` waits for the controller and the locomotive's link when not told, s.
const DEFAULT_WAIT_S: f64 = 10.0;
/// Between attempts to reach a controller that is not listening yet.
const RETRY_PERIOD: std::time::Duration = std::time::Duration::from_millis(100);
/// Line speed of an order when none is given, mm/s.
const DEFAULT_SPEED_MM_PER_S: f64 = 250.0;
/// A locomotive's length when neither the lab nor the scenario names it, mm.
const DEFAULT_LOCO_LENGTH_MM: f64 = 420.0;

#[derive(Debug, Args)]
pub struct OrderArgs {
    /// The locomotive, by its number.
    #[arg(long)]
    loco: u16,
    /// Where it stands: a place, a track or TRACK@S_MM.
    #[arg(long)]
    from: String,
    /// Where it goes: a place, a track or TRACK@S_MM; with --couple, or a wagon's name.
    #[arg(long)]
    to: String,
    /// Couple to the first wagon met on the way (or to the wagon --to names).
    #[arg(long)]
    couple: bool,
    /// Line speed, mm/s.
    #[arg(long, default_value_t = DEFAULT_SPEED_MM_PER_S)]
    speed: f64,
    /// The track plan (a file or a built-in name; default: the lab's, else `test-field`).
    #[arg(long)]
    plan: Option<PathBuf>,
    /// The scenario whose wagons stand in the yard (a file or a built-in name; default `default`).
    #[arg(long)]
    scenario: Option<PathBuf>,
    /// The lab's set-up: its plan and the locomotive's length.
    #[arg(long)]
    lab: Option<PathBuf>,
    /// Print the order as JSON (the wire order, with the route's names beside it).
    #[arg(long)]
    json: bool,
    /// With --lab: how long to wait for the controller to listen and the locomotive's link to be
    /// up before the order is refused, s (0 to 60).
    #[arg(long, default_value_t = DEFAULT_WAIT_S)]
    wait_s: f64,
}

#[derive(Debug, Serialize)]
struct MoveOut {
    kind: String,
    heading: String,
    target: String,
    length_mm: f64,
    stop_mm: f64,
    /// With the whole route locked.
    eoa_mm: f64,
    /// Edges in driving order, `+` for increasing s.
    edges: Vec<String>,
    switches: Vec<String>,
    speed_profile: Vec<String>,
    obstacles: Vec<String>,
    dwell_s: f64,
}

#[derive(Debug, Serialize)]
struct OrderOut {
    loco: u16,
    from: String,
    to: String,
    moves: Vec<MoveOut>,
    wire: firmware_bridge::protocol::Order,
}

pub fn run(args: OrderArgs) -> Result<(), Failure> {
    BadValue::positive_within("--speed", args.speed, plausible::SPEED_MM_PER_S).input()?;
    let max_wait_s = MAX_LINK_WAIT_MS as f64 / 1000.0;
    if !(0.0..=max_wait_s).contains(&args.wait_s) {
        return Err(anyhow!(
            "--wait-s {} is outside 0 to {max_wait_s} s",
            args.wait_s
        ))
        .input();
    }
    let lab = match &args.lab {
        Some(path) => Some(read_lab(path).input()?.0),
        None => None,
    };
    let graph = match (&args.plan, &lab) {
        (Some(plan), _) => load_plan(plan)?,
        (None, Some(lab)) => load_plan(&lab.layout)?,
        (None, None) => load_plan(&PathBuf::from("test-field"))?,
    };
    let graph = Arc::new(graph);
    let (wagons, scenario_length) = scenario_wagons(&graph, args.scenario.as_ref(), args.loco)?;
    let loco_length_mm = lab
        .as_ref()
        .and_then(|l| l.locos.iter().find(|c| c.id.0 == args.loco))
        .map(|c| c.length_mm)
        .or(scenario_length)
        .unwrap_or(DEFAULT_LOCO_LENGTH_MM);
    if let Some(lab) = &lab
        && !lab.locos.iter().any(|c| c.id.0 == args.loco)
    {
        return Err(anyhow!(
            "loco {} is not in {}",
            args.loco,
            args.lab
                .as_ref()
                .map_or_else(String::new, |p| p.display().to_string())
        ))
        .input();
    }
    let request = OrderRequest {
        loco: LocoId(args.loco),
        loco_length_mm,
        coupled_length_mm: 0.0,
        from: Origin::Place(args.from.clone()),
        to: args.to.clone(),
        couple: args.couple,
        speed_mm_per_s: args.speed,
        dwell: Duration::ZERO,
    };
    let order = plan_order(&graph, &request, &wagons, &PlanConfig::default()).input()?;
    let out = OrderOut {
        loco: args.loco,
        from: args.from.clone(),
        to: args.to.clone(),
        moves: order.moves.iter().map(|m| describe(&graph, m)).collect(),
        wire: order.to_wire(1),
    };
    if args.json {
        let text = serde_json::to_string_pretty(&out)
            .map_err(anyhow::Error::from)
            .input()?;
        println!("{text}");
    } else {
        print!("{}", render(&out));
    }
    if let Some(lab) = &lab {
        let command = OrderCommand {
            loco: args.loco,
            from: args.from.clone(),
            to: args.to.clone(),
            couple: args.couple,
            speed_mm_per_s: args.speed,
            wait_for_link_ms: 0,
        };
        match send_waiting(lab.control, command, args.wait_s)? {
            OrderReply::Accepted { order, moves } => {
                eprintln!("sent: the controller took it as order {order} ({moves} moves)");
            }
            OrderReply::Refused { reason } => {
                return Err(Failure::Other(anyhow!(
                    "the controller refused it: {reason}"
                )));
            }
        }
    }
    Ok(())
}

/// Sends `command` to the controller on `control`: while nothing listens there, tries again until
/// `wait_s` has passed; the controller may hold it for the rest of the wait while the link comes
/// up.
fn send_waiting(
    control: std::net::SocketAddr,
    mut command: OrderCommand,
    wait_s: f64,
) -> Result<OrderReply, Failure> {
    let clock = MonotonicClock::start();
    let deadline = clock.now() + Duration::from_secs_f64(wait_s);
    let mut said_waiting = false;
    loop {
        let left = deadline - clock.now();
        command.wait_for_link_ms = u64::try_from(left.ns / 1_000_000).unwrap_or(0);
        match send_order(control, &command, CONTROL_TIMEOUT) {
            Ok(reply) => return Ok(reply),
            Err(e) if e.kind() == std::io::ErrorKind::ConnectionRefused && left.ns > 0 => {
                if !said_waiting {
                    warn!("no controller on {control} yet; trying again for up to {wait_s} s");
                    said_waiting = true;
                }
                std::thread::sleep(RETRY_PERIOD);
            }
            Err(e) => {
                let waited = if said_waiting {
                    format!(" for {wait_s} s")
                } else {
                    String::new()
                };
                return Err(Failure::Other(anyhow!(
                    "not sent: no controller answers on {control}{waited} ({e}); start it with \
                     `yardmaster run --lab`"
                )));
            }
        }
    }
}

/// The wagons standing in `scenario` (the built-in default when none is named) and the length it
/// gives locomotive `loco`.
fn scenario_wagons(
    graph: &TrackGraph,
    scenario: Option<&PathBuf>,
    loco: u16,
) -> Result<(Vec<ParkedWagon>, Option<f64>), Failure> {
    let (scenario, _) = load_scenario(scenario.map(PathBuf::as_path))?;
    if scenario.layout != graph.name() && !scenario.layout.ends_with(".toml") {
        // Another plan's wagons would stand on tracks this plan does not have.
        return Ok((Vec::new(), None));
    }
    let resolved = scenario.resolve(graph).input()?;
    let wagons = resolved.wagons.iter().map(ParkedWagon::from).collect();
    let length = resolved
        .locos
        .iter()
        .find(|l| l.spec.id.0 == loco)
        .map(|l| l.spec.length_mm);
    Ok((wagons, length))
}

fn describe(graph: &TrackGraph, m: &PlannedMove) -> MoveOut {
    MoveOut {
        kind: m.kind.to_string(),
        heading: match m.heading {
            firmware_bridge::protocol::Heading::FrontFirst => "front first".to_owned(),
            firmware_bridge::protocol::Heading::RearFirst => "rear first".to_owned(),
        },
        target: m.target.clone(),
        length_mm: m.route.length_mm,
        stop_mm: m.stop_mm,
        eoa_mm: m.end_of_authority_mm(m.units.len()),
        edges: route_edges(graph, &m.route),
        switches: m
            .switches
            .iter()
            .map(|s| {
                format!(
                    "{} {} (fouling point at {:.0} mm)",
                    graph.switch(s.switch).name,
                    s.leg,
                    s.at_mm
                )
            })
            .collect(),
        speed_profile: m
            .speed_profile
            .iter()
            .map(|s| format!("{:.0} mm/s from {:.0} mm", s.limit_mm_per_s, s.from_mm))
            .collect(),
        obstacles: m
            .obstacles
            .iter()
            .map(|o| {
                format!(
                    "{} from {:.0} mm ({:.0} mm long)",
                    o.name, o.from_mm, o.length_mm
                )
            })
            .collect(),
        dwell_s: m.dwell.as_secs_f64(),
    }
}

fn render(out: &OrderOut) -> String {
    use std::fmt::Write as _;
    let mut text = String::new();
    let _ = writeln!(
        text,
        "order for loco {}: {} → {}, {} move(s)",
        out.loco,
        out.from,
        out.to,
        out.moves.len()
    );
    for (i, m) in out.moves.iter().enumerate() {
        let _ = writeln!(
            text,
            "move {i}: {} to {}, {}, {:.0} mm; stop at {:.1} mm, authority to {:.1} mm{}",
            m.kind,
            m.target,
            m.heading,
            m.length_mm,
            m.stop_mm,
            m.eoa_mm,
            if m.dwell_s > 0.0 {
                format!(", then stand {:.1} s", m.dwell_s)
            } else {
                String::new()
            }
        );
        let _ = writeln!(text, "  route: {}", m.edges.join(" "));
        if !m.switches.is_empty() {
            let _ = writeln!(text, "  switches: {}", m.switches.join(", "));
        }
        let _ = writeln!(text, "  speeds: {}", m.speed_profile.join(", "));
        if !m.obstacles.is_empty() {
            let _ = writeln!(text, "  wagons: {}", m.obstacles.join(", "));
        }
    }
    text
}
