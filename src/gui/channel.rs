//! The GUI's link to the runtime: snapshots one way (the newest wins), commands and replies the
//! other, both bounded, neither ever blocking the runtime.

use std::sync::mpsc::{Receiver, SyncSender, TryRecvError, TrySendError, sync_channel};
use std::sync::{Arc, Mutex, PoisonError};

use crate::runtime::RuntimeSnapshot;

use super::{GuiCommand, GuiReply};

/// Commands and replies in flight at most; an operator clicks far slower than the runtime reads.
pub const CHANNEL_BOUND: usize = 64;

/// The newest snapshot, replaced by each newer one: a GUI that falls behind skips the ones in
/// between. The lock is held only to swap an `Arc`.
#[derive(Clone, Default)]
pub struct SnapshotSlot {
    newest: Arc<Mutex<Option<Arc<RuntimeSnapshot>>>>,
    /// Woken when a snapshot arrives (the window's repaint), if set.
    wake: Arc<Mutex<Option<Box<dyn Fn() + Send>>>>,
}

impl SnapshotSlot {
    /// Puts `snapshot` in the slot, dropping one not yet taken.
    pub fn publish(&self, snapshot: Arc<RuntimeSnapshot>) {
        *self.newest.lock().unwrap_or_else(PoisonError::into_inner) = Some(snapshot);
        if let Some(wake) = self
            .wake
            .lock()
            .unwrap_or_else(PoisonError::into_inner)
            .as_ref()
        {
            wake();
        }
    }

    /// The newest snapshot since the last call, if one came.
    pub fn take(&self) -> Option<Arc<RuntimeSnapshot>> {
        self.newest
            .lock()
            .unwrap_or_else(PoisonError::into_inner)
            .take()
    }

    /// Calls `wake` whenever a snapshot is published.
    pub fn on_publish(&self, wake: impl Fn() + Send + 'static) {
        *self.wake.lock().unwrap_or_else(PoisonError::into_inner) = Some(Box::new(wake));
    }
}

/// The GUI's end: snapshots in, commands out, replies in.
pub struct GuiLink {
    pub snapshots: SnapshotSlot,
    commands: SyncSender<GuiCommand>,
    replies: Receiver<GuiReply>,
}

/// The runtime's end: snapshots out, commands in, replies out.
pub struct RuntimeLink {
    pub snapshots: SnapshotSlot,
    commands: Receiver<GuiCommand>,
    replies: SyncSender<GuiReply>,
}

/// A linked pair of ends.
pub fn gui_link() -> (GuiLink, RuntimeLink) {
    let snapshots = SnapshotSlot::default();
    let (command_tx, command_rx) = sync_channel(CHANNEL_BOUND);
    let (reply_tx, reply_rx) = sync_channel(CHANNEL_BOUND);
    (
        GuiLink {
            snapshots: snapshots.clone(),
            commands: command_tx,
            replies: reply_rx,
        },
        RuntimeLink {
            snapshots,
            commands: command_rx,
            replies: reply_tx,
        },
    )
}

impl GuiLink {
    /// Sends `command`; false when the runtime has gone or has not read the last
    /// [`CHANNEL_BOUND`] commands.
    pub fn send(&self, command: GuiCommand) -> bool {
        self.commands.try_send(command).is_ok()
    }

    /// The replies that came since the last call.
    pub fn replies(&self) -> Vec<GuiReply> {
        std::iter::from_fn(|| self.replies.try_recv().ok()).collect()
    }
}

impl RuntimeLink {
    /// The commands that came since the last call; `None` once the GUI has closed.
    pub fn commands(&self) -> Option<Vec<GuiCommand>> {
        let mut commands = Vec::new();
        loop {
            match self.commands.try_recv() {
                Ok(command) => commands.push(command),
                Err(TryRecvError::Empty) => return Some(commands),
                Err(TryRecvError::Disconnected) => {
                    return if commands.is_empty() {
                        None
                    } else {
                        Some(commands)
                    };
                }
            }
        }
    }

    /// Sends `reply`, dropping it when the GUI is not reading (it then cannot show it anyway).
    pub fn reply(&self, reply: GuiReply) {
        match self.replies.try_send(reply) {
            Ok(()) | Err(TrySendError::Full(_) | TrySendError::Disconnected(_)) => {}
        }
    }
}

#[cfg(test)]
mod tests {
    use super::*;
    use crate::time::Timestamp;

    fn snapshot(t_s: i64) -> Arc<RuntimeSnapshot> {
        Arc::new(RuntimeSnapshot {
            t: Timestamp::from_ms(t_s * 1000),
            end: Timestamp::from_ms(60_000),
            moves_total: 0,
            moves_completed: 0,
            truth: Vec::new(),
            bridges: Vec::new(),
            detail: None,
        })
    }

    #[test]
    fn the_newest_snapshot_wins_and_a_slow_reader_skips_the_rest() {
        let (gui, runtime) = gui_link();
        for t in 1..=5 {
            runtime.snapshots.publish(snapshot(t));
        }
        assert_eq!(
            gui.snapshots.take().map(|s| s.t),
            Some(Timestamp::from_ms(5000))
        );
        assert_eq!(gui.snapshots.take(), None);
    }

    #[test]
    fn commands_are_bounded_and_a_closed_gui_is_seen() {
        let (gui, runtime) = gui_link();
        for _ in 0..CHANNEL_BOUND {
            assert!(gui.send(GuiCommand::EmergencyStop));
        }
        assert!(!gui.send(GuiCommand::EmergencyStop), "past the bound");
        assert_eq!(runtime.commands().map(|c| c.len()), Some(CHANNEL_BOUND));
        drop(gui);
        assert_eq!(runtime.commands(), None);
        runtime.reply(GuiReply::Released);
    }
}
