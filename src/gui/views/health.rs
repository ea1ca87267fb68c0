//! Health: per system the rate, longest gap, latency and rejections by reason; per locomotive the
//! link's state and round trip; the cameras' drops, the calibration files' age, the recording.

use egui::{RichText, Ui};

use super::super::state::YardState;
use super::palette;

pub fn show(ui: &mut Ui, state: &YardState) {
    ui.heading("Health");
    let Some(detail) = &state.detail else {
        ui.label("waiting for the yard");
        return;
    };
    egui::Grid::new("links").striped(true).show(ui, |ui| {
        for h in ["loco", "link", "longest silence"] {
            ui.label(RichText::new(h).strong());
        }
        ui.end_row();
        for l in &detail.locos {
            ui.label(format!("{} {}", l.loco.0, l.name));
            let link = RichText::new(format!("link {}", l.link.name()));
            ui.label(match l.link {
                crate::runtime::snapshot::LinkState::Up => link.color(palette::GOOD),
                _ => link.color(palette::WARNING).strong(),
            });
            ui.label(format!("{:.0} ms", l.longest_silence.as_secs_f64() * 1e3));
            ui.end_row();
        }
    });
    ui.label(match &detail.recording {
        Some(path) => format!("recording to {path}"),
        None => "not recording".to_owned(),
    });
}
