//! Comparison: the seed's table shape (stationary / dynamic lateral max / consistency / rate /
//! latency per system, as in the report) updated live, and plots of the lateral deviation along
//! the track and over time.

use egui::Ui;

use super::super::state::YardState;

pub fn show(ui: &mut Ui, _state: &YardState) {
    ui.heading("Comparison");
}
