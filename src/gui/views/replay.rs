//! Replay: play, pause, speed (¼× to 20×), a timeline with the events marked, seek anywhere, step by
//! frame.
//!
//! The controls show how the player says it plays ([`Playback`] in each snapshot's detail) and say
//! what the operator asks for as [`GuiCommand::Speed`] (0 pauses), [`GuiCommand::Seek`] and
//! [`GuiCommand::Step`]. The timeline spans the recording ([`Timeline`]): a tick per event on its
//! track (hovering near one shows its words), the handle at the time shown; a click or a drag seeks.

use egui::{Color32, Pos2, Rect, RichText, Sense, Stroke, Ui, Vec2};

use crate::runtime::snapshot::{Playback, Timeline};
use crate::time::{Duration, Timestamp};

use super::super::GuiCommand;
use super::super::state::YardState;
use super::palette;

/// The buttons' labels (the tests find them by these).
pub const PLAY_LABEL: &str = "Play";
pub const PAUSE_LABEL: &str = "Pause";
pub const STEP_LABEL: &str = "Step";
/// The timeline's accessible label.
pub const TIMELINE_LABEL: &str = "Timeline";
/// The speeds offered, recording seconds per wall second, with their labels.
pub const SPEEDS: [(f64, &str); 7] = [
    (0.25, "¼×"),
    (0.5, "½×"),
    (1.0, "1×"),
    (2.0, "2×"),
    (5.0, "5×"),
    (10.0, "10×"),
    (20.0, "20×"),
];
/// The timeline's height, points.
const TIMELINE_HEIGHT: f32 = 28.0;
/// How close to an event's tick the pointer must be to show its words, points.
const MARK_HOVER: f32 = 4.0;
/// The most events one hover lists (ticks a few points apart may stand for many).
const MAX_HOVERED_MARKS: usize = 8;
/// The timeline's narrowest, points.
const MIN_TIMELINE_WIDTH: f32 = 200.0;
const TICK: Color32 = Color32::from_rgb(200, 120, 0);

/// The replay controls' own state.
#[derive(Clone, Debug, PartialEq)]
pub struct ReplayControls {
    pub speed: f64,
    pub playing: bool,
    /// The snapshot count the controls last took the player's state at
    /// ([`YardState::snapshots_seen`]).
    pub synced: u64,
}

impl Default for ReplayControls {
    fn default() -> Self {
        Self {
            speed: 1.0,
            playing: true,
            synced: 0,
        }
    }
}

impl ReplayControls {
    /// Takes how the player plays from a snapshot not seen before.
    fn sync(&mut self, state: &YardState, playback: Option<Playback>) {
        if state.snapshots_seen == self.synced {
            return;
        }
        self.synced = state.snapshots_seen;
        if let Some(playback) = playback {
            self.speed = playback.speed;
            self.playing = playback.playing;
        }
    }
}

/// A time into the recording as minutes, seconds and tenths: `1:02.5`.
pub fn clock_text(into: Duration) -> String {
    let tenths = (into.as_secs_f64() * 10.0).round().max(0.0) as u64;
    format!("{}:{:02}.{}", tenths / 600, tenths / 10 % 60, tenths % 10)
}

pub fn show(
    ui: &mut Ui,
    state: &YardState,
    controls: &mut ReplayControls,
    commands: &mut Vec<GuiCommand>,
) {
    let detail = state.detail.as_deref();
    controls.sync(state, detail.and_then(|d| d.playback));
    let Some(timeline) = detail.and_then(|d| d.timeline.as_deref()) else {
        ui.label("replay: opening the recording…");
        return;
    };
    let t = state.t().unwrap_or(timeline.start);
    ui.horizontal(|ui| {
        if controls.playing {
            if ui.button(PAUSE_LABEL).clicked() {
                controls.playing = false;
                commands.push(GuiCommand::Speed(0.0));
            }
        } else if ui.button(PLAY_LABEL).clicked() {
            controls.playing = true;
            commands.push(GuiCommand::Speed(controls.speed));
        }
        if ui.button(STEP_LABEL).clicked() {
            controls.playing = false;
            commands.push(GuiCommand::Step);
        }
        ui.separator();
        for (speed, label) in SPEEDS {
            if ui
                .selectable_label((controls.speed - speed).abs() < 1e-9, label)
                .clicked()
            {
                controls.speed = speed;
                if controls.playing {
                    commands.push(GuiCommand::Speed(speed));
                }
            }
        }
        ui.separator();
        ui.label(
            RichText::new(format!(
                "{} / {}",
                clock_text(t - timeline.start),
                clock_text(timeline.end - timeline.start)
            ))
            .monospace(),
        );
        ui.label(format!("{} events", timeline.marks.len()));
    });
    timeline_bar(ui, timeline, t, commands);
}

/// The timeline: the recording's span, a tick per event, the handle at `t`; a click or drag seeks.
fn timeline_bar(ui: &mut Ui, timeline: &Timeline, t: Timestamp, commands: &mut Vec<GuiCommand>) {
    let width = ui.available_width().max(MIN_TIMELINE_WIDTH);
    let (rect, response) =
        ui.allocate_exact_size(Vec2::new(width, TIMELINE_HEIGHT), Sense::click_and_drag());
    response
        .widget_info(|| egui::WidgetInfo::slider(ui.is_enabled(), t.as_secs_f64(), TIMELINE_LABEL));
    let track = rect.shrink2(Vec2::new(8.0, 0.0));
    let span_s = (timeline.end - timeline.start).as_secs_f64();
    let x_of = |u: Timestamp| {
        let f = if span_s > 0.0 {
            ((u - timeline.start).as_secs_f64() / span_s).clamp(0.0, 1.0)
        } else {
            0.0
        };
        track.left() + f as f32 * track.width()
    };
    let t_of = |x: f32| {
        let f = ((x - track.left()) / track.width().max(1.0)).clamp(0.0, 1.0);
        timeline.start + Duration::from_secs_f64(f64::from(f) * span_s)
    };
    let moved = response.clicked()
        || response.drag_started()
        || (response.dragged() && response.drag_delta().x != 0.0);
    if moved && let Some(pos) = response.interact_pointer_pos() {
        commands.push(GuiCommand::Seek(t_of(pos.x)));
    }
    let painter = ui.painter_at(rect);
    let y = rect.center().y;
    painter.line_segment(
        [Pos2::new(track.left(), y), Pos2::new(track.right(), y)],
        Stroke::new(4.0, palette::TRACK),
    );
    for (u, _) in &timeline.marks {
        let x = x_of(*u);
        painter.line_segment(
            [Pos2::new(x, y - 8.0), Pos2::new(x, y + 8.0)],
            Stroke::new(1.5, TICK),
        );
    }
    let handle = Rect::from_center_size(Pos2::new(x_of(t), y), Vec2::new(6.0, TIMELINE_HEIGHT));
    painter.rect_filled(handle, 2.0, palette::LABEL);
    if let Some(pointer) = response.hover_pos() {
        let near: Vec<&str> = timeline
            .marks
            .iter()
            .filter(|(u, _)| (x_of(*u) - pointer.x).abs() <= MARK_HOVER)
            .take(MAX_HOVERED_MARKS)
            .map(|(_, text)| text.as_str())
            .collect();
        let at = clock_text(t_of(pointer.x) - timeline.start);
        response.on_hover_ui_at_pointer(|ui| {
            ui.label(at);
            for text in near {
                ui.label(text);
            }
        });
    }
}
