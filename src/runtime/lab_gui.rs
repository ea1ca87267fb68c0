//! The operator's window in the lab: the live controller runs on a thread of its own and shows
//! itself through a [`ControllerObserver`]; a router thread ([`route_lab_commands`]) takes the
//! window's commands and sends the emergency stop to every bridge on sessions of its own
//! (`io::estop`, as `yardmaster estop` does) — answered per locomotive as each acknowledges —
//! whether the controller runs or not, and the rest to the controller.

use std::sync::Arc;
use std::sync::atomic::{AtomicBool, Ordering};
use std::sync::mpsc::{Receiver, SyncSender};

use tracing::warn;

use crate::config::LocoConfig;
use crate::gui::channel::{Replier, RuntimeLink, SnapshotSlot};
use crate::io::estop::stop_all;
use crate::measure::LocoId;
use crate::runtime::control::{GuiCommand, GuiReply};
use crate::runtime::{Observer, RuntimeSnapshot};
use crate::time::{Clock, MonotonicClock};

/// The emergency stop's session name in the bridges' logs, and the reason they record.
const ESTOP_TOOL: &str = "yardmaster gui";
const ESTOP_REASON: &str = "the operator's emergency stop (yardmaster gui)";

/// The window's commands in the lab: the emergency stop to every bridge on sessions of its own
/// (answered per locomotive as each acknowledges), the rest to the controller; until the window
/// closes.
pub fn route_lab_commands(
    runtime: &RuntimeLink,
    controller: &SyncSender<GuiCommand>,
    locos: Vec<LocoConfig>,
    stop: &AtomicBool,
) {
    while !stop.load(Ordering::Relaxed) {
        let Some(commands) = runtime.commands() else {
            return;
        };
        for command in commands {
            match command {
                GuiCommand::EmergencyStop => {
                    let replier = runtime.replier();
                    let locos = locos.clone();
                    let spawned = std::thread::Builder::new()
                        .name("emergency stop".to_owned())
                        .spawn(move || emergency_stop(locos, &replier));
                    if let Err(e) = spawned {
                        warn!("cannot start the emergency stop: {e}");
                    }
                }
                command => {
                    if controller.try_send(command).is_err() {
                        warn!("the live controller is not taking commands");
                    }
                }
            }
        }
        std::thread::sleep(std::time::Duration::from_millis(5));
    }
}

/// Stops every locomotive on its own session, each answer sent to the window as it comes.
pub fn emergency_stop(locos: Vec<LocoConfig>, replier: &Replier) {
    let clock = MonotonicClock::start();
    let runtime = match tokio::runtime::Builder::new_current_thread()
        .enable_all()
        .build()
    {
        Ok(runtime) => runtime,
        Err(e) => {
            for loco in &locos {
                replier.send(GuiReply::Estop {
                    loco: loco.id,
                    name: loco.name.clone(),
                    outcome: Err(format!("cannot start the stop: {e}")),
                    after_ms: 0.0,
                });
            }
            return;
        }
    };
    runtime.block_on(stop_all(locos, ESTOP_TOOL, ESTOP_REASON, &mut |outcome| {
        replier.send(GuiReply::Estop {
            loco: LocoId(outcome.loco),
            name: outcome.name.clone(),
            outcome: outcome.result.clone(),
            after_ms: clock.now().as_secs_f64() * 1e3,
        });
    }));
}

/// The live controller's observer: snapshots to the window, the commands the router passed on.
pub struct ControllerObserver {
    pub snapshots: SnapshotSlot,
    pub commands: Receiver<GuiCommand>,
    pub replies: Replier,
}

impl Observer for ControllerObserver {
    fn snapshot(&mut self, snapshot: &RuntimeSnapshot) {
        self.snapshots.publish(Arc::new(snapshot.clone()));
    }

    fn wants_detail(&self) -> bool {
        true
    }

    fn commands(&mut self) -> Vec<GuiCommand> {
        self.commands.try_iter().collect()
    }

    fn answer(&mut self, reply: GuiReply) {
        self.replies.send(reply);
    }
}
