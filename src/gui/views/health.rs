//! Health: per system the rate, longest gap, latency and rejections by reason; per locomotive the
//! link's state, round trip and longest silence; the cameras' drops, the calibration files' age,
//! the recording. Whatever needs the operator's eye is in [`palette::WARNING`].

use egui::{RichText, Ui};

use super::super::GuiCommand;
use super::super::state::YardState;
use super::palette;
use crate::runtime::snapshot::{
    CalibrationAge, CalibrationFile, LinkState, SnapshotDetail, SystemHealth,
};
use crate::time::Duration;

/// The button that starts a recording, and the one that finishes it.
pub const RECORD_LABEL: &str = "Record";
pub const STOP_RECORDING_LABEL: &str = "Stop recording";

/// The Health view of the newest detail; with `recordable` (a running yard, not a replay) the
/// recording's button, which asks for [`GuiCommand::Record`].
pub fn show(ui: &mut Ui, state: &YardState, recordable: bool, commands: &mut Vec<GuiCommand>) {
    ui.heading("Health");
    let Some(detail) = &state.detail else {
        ui.label("waiting for the yard");
        return;
    };
    systems(ui, &detail.health);
    ui.add_space(4.0);
    links(ui, detail);
    ui.add_space(4.0);
    cameras(ui, detail);
    calibration(ui, &detail.calibration);
    recording(ui, state, detail, recordable, commands);
}

/// Each calibration file and its age, one that needs a look (older than
/// [`CALIBRATION_WARN_AGE`](crate::runtime::snapshot::CALIBRATION_WARN_AGE), or of an unknown
/// age) highlighted.
fn calibration(ui: &mut Ui, files: &[CalibrationFile]) {
    for file in files {
        let text = format!("{}: {}", file.name, calibration_age_text(&file.age));
        if file.needs_a_look() {
            ui.label(warning(text));
        } else {
            ui.label(text);
        }
    }
}

/// A calibration file's age in words: "built in", "3 min old", "5 h old", "12 days old".
pub fn calibration_age_text(age: &CalibrationAge) -> String {
    match age {
        CalibrationAge::BuiltIn => "built in (the simulated yard's)".to_owned(),
        CalibrationAge::Since(d) => {
            let s = d.as_secs_f64();
            if s < 3600.0 {
                format!("{:.0} min old", (s / 60.0).floor())
            } else if s < 2.0 * 86_400.0 {
                format!("{:.0} h old", (s / 3600.0).floor())
            } else {
                format!("{:.0} days old", (s / 86_400.0).floor())
            }
        }
        CalibrationAge::Unknown(why) => format!("age unknown ({why})"),
    }
}

/// The recording: its file or "not recording", the button, and the answer to the last press.
fn recording(
    ui: &mut Ui,
    state: &YardState,
    detail: &SnapshotDetail,
    recordable: bool,
    commands: &mut Vec<GuiCommand>,
) {
    ui.horizontal_wrapped(|ui| match &detail.recording {
        // A replay's file is the one replayed.
        Some(path) if !recordable => {
            ui.label(format!("replaying {path}"));
        }
        Some(path) => {
            ui.label(RichText::new(format!("recording to {path}")).color(palette::ESTOP));
            if recordable && ui.button(STOP_RECORDING_LABEL).clicked() {
                commands.push(GuiCommand::Record(false));
            }
        }
        None => {
            ui.label("not recording");
            if recordable && ui.button(RECORD_LABEL).clicked() {
                commands.push(GuiCommand::Record(true));
            }
        }
    });
    if recordable && let Some(answer) = &state.recording_answer {
        ui.label(answer);
    }
}

fn warning(text: impl Into<String>) -> RichText {
    RichText::new(text).color(palette::WARNING).strong()
}

fn ms(d: Duration) -> String {
    format!("{:.0} ms", d.as_ms_f64())
}

/// A link's round trip: to a hundredth of a millisecond below 10 ms (a loopback link's is a
/// tenth of one), whole milliseconds above.
pub fn round_trip_text(d: Duration) -> String {
    let ms = d.as_ms_f64();
    if ms < 10.0 {
        format!("{ms:.2} ms")
    } else {
        format!("{ms:.0} ms")
    }
}

/// A system's refusals that happened, `reason n` each, or "none".
pub fn rejections_text(health: &SystemHealth) -> String {
    let happened: Vec<String> = health
        .rejections
        .iter()
        .filter(|(_, n)| *n > 0)
        .map(|(reason, n)| format!("{} {n}", reason.replace('_', " ")))
        .collect();
    if happened.is_empty() {
        "none".to_owned()
    } else {
        happened.join(", ")
    }
}

/// The table of the positioning systems, their warnings beneath it.
fn systems(ui: &mut Ui, health: &[SystemHealth]) {
    if health.is_empty() {
        ui.label("no positioning figures yet");
        return;
    }
    egui::Grid::new("systems").striped(true).show(ui, |ui| {
        for h in [
            "system",
            "fixes",
            "rate",
            "longest gap",
            "latency",
            "rejected",
        ] {
            ui.label(RichText::new(h).strong());
        }
        ui.end_row();
        for h in health {
            let name = RichText::new(&h.system);
            ui.label(if h.warning.is_some() {
                name.color(palette::WARNING).strong()
            } else {
                name
            });
            ui.label(h.fixes.to_string());
            ui.label(format!("{:.1} Hz", h.rate_hz));
            ui.label(ms(h.longest_gap));
            ui.label(h.latency.map_or_else(|| "–".to_owned(), ms));
            ui.label(rejections_text(h));
            ui.end_row();
        }
    });
    for h in health {
        if let Some(w) = &h.warning {
            ui.label(warning(format!("{}: {w}", h.system)));
        }
    }
}

/// The table of the locomotives' links.
fn links(ui: &mut Ui, detail: &SnapshotDetail) {
    egui::Grid::new("links").striped(true).show(ui, |ui| {
        for h in ["loco", "link", "round trip", "longest silence"] {
            ui.label(RichText::new(h).strong());
        }
        ui.end_row();
        for l in &detail.locos {
            ui.label(format!("{} {}", l.loco.0, l.name));
            let link = format!("link {}", l.link.name());
            ui.label(match l.link {
                LinkState::Up => RichText::new(link).color(palette::GOOD),
                LinkState::Connecting | LinkState::Down => warning(link),
            });
            ui.label(l.round_trip.map_or_else(|| "–".to_owned(), round_trip_text));
            ui.label(ms(l.longest_silence));
            ui.end_row();
        }
    });
}

/// Each camera's frames and drops.
fn cameras(ui: &mut Ui, detail: &SnapshotDetail) {
    if detail.cameras.is_empty() {
        ui.label("no camera");
        return;
    }
    for c in &detail.cameras {
        let line = format!(
            "camera {}: {} frames, {} dropped, {:.1} Hz",
            c.name, c.frames, c.dropped, c.rate_hz
        );
        ui.label(if c.dropped > 0 {
            warning(line)
        } else {
            RichText::new(line)
        });
    }
}
