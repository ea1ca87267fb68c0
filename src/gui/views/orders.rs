//! Orders: pick a locomotive and a destination (from the list, or a click on the map), optionally
//! couple; preview the route, its switches, the conflicts the interlocking would name and the speed
//! profile; dispatch. Below, each locomotive's order under way (with its cancel button), ATO
//! state, speed, authority, distance to go and last stop's error.

use egui::{Color32, RichText, Ui};

use crate::io::control_port::OrderCommand;
use crate::measure::LocoId;
use crate::plan::TrackGraph;

use super::super::GuiCommand;
use super::super::state::YardState;
use super::palette;

/// The line speed an order asks for unless the operator says otherwise, mm/s.
pub const DEFAULT_SPEED_MM_PER_S: f64 = 200.0;

/// The order form.
#[derive(Clone, Debug, PartialEq)]
pub struct OrderForm {
    pub loco: u16,
    /// Where it starts: empty for where it stands (the simulated yard), or a place.
    pub from: String,
    pub to: String,
    pub couple: bool,
    pub speed_mm_per_s: f64,
}

impl Default for OrderForm {
    fn default() -> Self {
        Self {
            loco: 1,
            from: String::new(),
            to: String::new(),
            couple: false,
            speed_mm_per_s: DEFAULT_SPEED_MM_PER_S,
        }
    }
}

impl OrderForm {
    pub fn command(&self) -> OrderCommand {
        OrderCommand {
            loco: self.loco,
            from: self.from.clone(),
            to: self.to.clone(),
            couple: self.couple,
            speed_mm_per_s: self.speed_mm_per_s,
            wait_for_link_ms: 0,
        }
    }
}

/// The orders panel; the commands the operator gave are pushed onto `commands`.
pub fn show(
    ui: &mut Ui,
    graph: &TrackGraph,
    state: &YardState,
    form: &mut OrderForm,
    commands: &mut Vec<GuiCommand>,
) {
    ui.heading("Orders");
    let locos: Vec<(LocoId, String)> = state
        .detail
        .as_ref()
        .map(|d| d.locos.iter().map(|l| (l.loco, l.name.clone())).collect())
        .unwrap_or_default();
    egui::Grid::new("order-form").num_columns(2).show(ui, |ui| {
        let label = ui.label("Locomotive");
        egui::ComboBox::from_id_salt("order-loco")
            .selected_text(format!("loco {}", form.loco))
            .show_ui(ui, |ui| {
                for (id, name) in &locos {
                    ui.selectable_value(&mut form.loco, id.0, format!("{} {name}", id.0));
                }
            })
            .response
            .labelled_by(label.id);
        ui.end_row();
        ui.label("From");
        ui.add(egui::TextEdit::singleline(&mut form.from).hint_text("where it stands"));
        ui.end_row();
        let label = ui.label("Destination");
        egui::ComboBox::from_id_salt("order-to")
            .selected_text(if form.to.is_empty() {
                "pick a place"
            } else {
                form.to.as_str()
            })
            .show_ui(ui, |ui| {
                for place in graph.places() {
                    ui.selectable_value(&mut form.to, place.name.clone(), &place.name);
                }
            })
            .response
            .labelled_by(label.id);
        ui.end_row();
        ui.label("Couple");
        ui.checkbox(&mut form.couple, "to the first wagon on the way");
        ui.end_row();
        ui.label("Speed");
        ui.add(
            egui::DragValue::new(&mut form.speed_mm_per_s)
                .range(20.0..=600.0)
                .suffix(" mm/s"),
        );
        ui.end_row();
    });
    ui.horizontal(|ui| {
        let ready = !form.to.is_empty();
        if ui.add_enabled(ready, egui::Button::new("Preview")).clicked() {
            commands.push(GuiCommand::Preview(form.command()));
        }
        let dispatchable = ready
            && matches!(&state.preview, Some(Ok(p)) if p.conflict.is_none() && p.loco.0 == form.loco);
        if ui
            .add_enabled(dispatchable && !state.estop.active, egui::Button::new("Dispatch"))
            .clicked()
        {
            commands.push(GuiCommand::Dispatch(form.command()));
        }
    });
    match &state.preview {
        Some(Ok(preview)) => {
            if let Some(conflict) = &preview.conflict {
                ui.label(RichText::new(format!("Conflict: {conflict}")).color(palette::ESTOP));
            }
            for (i, mv) in preview.moves.iter().enumerate() {
                ui.label(format!(
                    "move {} to {}: {:.0} mm",
                    i + 1,
                    mv.target,
                    mv.length_mm
                ));
                if !mv.switches.is_empty() {
                    let switches: Vec<String> = mv
                        .switches
                        .iter()
                        .map(|(name, leg)| format!("{name} {}", leg.name()))
                        .collect();
                    ui.label(format!("  switches: {}", switches.join(", ")));
                }
                let profile: Vec<String> = mv
                    .speed_profile
                    .iter()
                    .map(|(from, v)| format!("{v:.0} mm/s from {from:.0} mm"))
                    .collect();
                ui.label(format!("  speeds: {}", profile.join(", ")));
            }
        }
        Some(Err(reason)) => {
            ui.label(RichText::new(format!("Cannot plan: {reason}")).color(palette::ESTOP));
        }
        None => {}
    }
    if let Some(answer) = &state.order_answer {
        ui.label(answer);
    }
    ui.separator();
    under_way(ui, state, commands);
}

/// The button that cancels `order` (one per locomotive with an order under way).
pub fn cancel_label(order: u32) -> String {
    format!("Cancel order {order}")
}

/// Each locomotive's order under way, with its cancel button.
fn under_way(ui: &mut Ui, state: &YardState, commands: &mut Vec<GuiCommand>) {
    let Some(detail) = &state.detail else {
        ui.label("waiting for the yard");
        return;
    };
    egui::Grid::new("under-way").striped(true).show(ui, |ui| {
        for h in [
            "loco",
            "order",
            "to",
            "ATO",
            "speed",
            "to go",
            "last stop",
            "",
        ] {
            ui.label(RichText::new(h).strong());
        }
        ui.end_row();
        for l in &detail.locos {
            ui.label(RichText::new(format!("{} {}", l.loco.0, l.name)).color(Color32::BLACK));
            ui.label(l.order.map_or_else(|| "-".to_owned(), |o| o.to_string()));
            ui.label(l.destination.clone().unwrap_or_else(|| "-".to_owned()));
            ui.label(l.ato.map_or_else(|| "-".to_owned(), |a| a.to_string()));
            ui.label(
                l.speed_mm_per_s
                    .map_or_else(|| "-".to_owned(), |v| format!("{v:.0} mm/s")),
            );
            ui.label(
                l.to_go_mm
                    .map_or_else(|| "-".to_owned(), |d| format!("{d:.0} mm")),
            );
            ui.label(
                l.last_stop_error_mm
                    .map_or_else(|| "-".to_owned(), |e| format!("{e:+.1} mm")),
            );
            match l.order {
                Some(_) if l.cancelling => {
                    ui.label("cancelling");
                }
                Some(order) => {
                    if ui.button(cancel_label(order)).clicked() {
                        commands.push(GuiCommand::Cancel(l.loco));
                    }
                }
                None => {
                    ui.label("");
                }
            }
            ui.end_row();
        }
    });
}
