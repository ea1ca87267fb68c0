//! Replay: play, pause, speed (¼× to 20×), a timeline with the events marked, seek anywhere, step by
//! frame.

use egui::Ui;

use super::super::GuiCommand;
use super::super::state::YardState;

/// The replay controls' own state.
#[derive(Clone, Debug, PartialEq)]
pub struct ReplayControls {
    pub speed: f64,
    pub playing: bool,
}

impl Default for ReplayControls {
    fn default() -> Self {
        Self {
            speed: 1.0,
            playing: true,
        }
    }
}

pub fn show(
    ui: &mut Ui,
    _state: &YardState,
    _controls: &mut ReplayControls,
    _commands: &mut Vec<GuiCommand>,
) {
    ui.label("replay");
}
