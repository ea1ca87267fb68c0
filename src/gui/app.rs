//! The operator's window: the emergency stop and the run's clock always on top, the orders, health
//! and log on the left, the map, cameras and comparison in the middle, the timeline of a replay at
//! the bottom.
//!
//! [`YardmasterApp::frame`] draws one frame into a `Ui`, so the same code runs in the real window
//! (eframe) and in the tests (egui_kittest).

use std::sync::Arc;

use egui::{Key, KeyboardShortcut, Modifiers, RichText, Ui};

use crate::plan::TrackGraph;

use super::GuiCommand;
use super::channel::GuiLink;
use super::comparison::Comparison;
use super::state::YardState;
use super::views::cameras::CamerasView;
use super::views::map::{MapView, PlanDrawing};
use super::views::orders::OrderForm;
use super::views::replay::ReplayControls;
use super::views::{cameras, comparison, health, map, orders, palette, replay};

/// The emergency stop's keyboard shortcut: Escape, anywhere in the window.
pub const ESTOP_SHORTCUT: KeyboardShortcut = KeyboardShortcut::new(Modifiers::NONE, Key::Escape);
/// The emergency stop button's label (the tests find it by it).
pub const ESTOP_LABEL: &str = "EMERGENCY STOP (Esc)";
/// The release button's label.
pub const RELEASE_LABEL: &str = "Release stop";

/// What the window shows.
#[derive(Clone, Debug, PartialEq, Eq)]
pub enum GuiSource {
    /// The simulated yard, a scenario by name.
    Simulated { scenario: String },
    /// The live lab, from lab.toml.
    Lab { lab: String },
    /// A recording.
    Replay { recording: String },
}

impl GuiSource {
    pub fn title(&self) -> String {
        match self {
            GuiSource::Simulated { scenario } => format!("simulated yard · {scenario}"),
            GuiSource::Lab { lab } => format!("live lab · {lab}"),
            GuiSource::Replay { recording } => format!("replay · {recording}"),
        }
    }

    pub fn is_replay(&self) -> bool {
        matches!(self, GuiSource::Replay { .. })
    }
}

/// The central area's views.
#[derive(Clone, Copy, Debug, Default, PartialEq, Eq)]
pub enum CentralView {
    #[default]
    Map,
    Cameras,
    Comparison,
}

/// The operator's UI state: what each view remembers between frames.
#[derive(Clone, Debug, Default, PartialEq)]
pub struct UiState {
    pub central: CentralView,
    pub map: MapView,
    pub form: OrderForm,
    pub cameras: CamerasView,
    pub replay: ReplayControls,
}

/// The operator's application.
pub struct YardmasterApp {
    source: GuiSource,
    graph: Option<(Arc<TrackGraph>, PlanDrawing)>,
    link: Option<GuiLink>,
    /// Why the run could not start (a missing or broken lab.toml, recording or scenario): shown in
    /// the window instead of the yard.
    error: Option<String>,
    pub state: YardState,
    pub ui: UiState,
    /// The comparison's figures, folded from every snapshot taken.
    pub comparison: Comparison,
    /// The commands sent, newest last (for the tests and the log).
    pub sent: Vec<GuiCommand>,
}

impl YardmasterApp {
    /// The window over a running backend.
    pub fn new(source: GuiSource, graph: Arc<TrackGraph>, link: GuiLink) -> Self {
        let plan = PlanDrawing::new(&graph);
        Self {
            source,
            graph: Some((graph, plan)),
            link: Some(link),
            error: None,
            state: YardState::default(),
            ui: UiState::default(),
            comparison: Comparison::default(),
            sent: Vec::new(),
        }
    }

    /// The window showing why the run could not start.
    pub fn failed(source: GuiSource, error: String) -> Self {
        Self {
            source,
            graph: None,
            link: None,
            error: Some(error),
            state: YardState::default(),
            ui: UiState::default(),
            comparison: Comparison::default(),
            sent: Vec::new(),
        }
    }

    pub fn error(&self) -> Option<&str> {
        self.error.as_deref()
    }

    /// Shows `error` above the yard (the live controller could not start; the map and the
    /// emergency stop still work).
    pub fn set_error(&mut self, error: String) {
        self.error = Some(error);
    }

    /// Calls `wake` whenever the runtime publishes a snapshot (the window's repaint).
    pub fn on_snapshot(&self, wake: impl Fn() + Send + 'static) {
        if let Some(link) = &self.link {
            link.snapshots.on_publish(wake);
        }
    }

    fn send(&mut self, command: GuiCommand) {
        if command == GuiCommand::EmergencyStop {
            self.state.estop_pressed();
        }
        if let Some(link) = &self.link
            && !link.send(command.clone())
        {
            self.state.order_answer = Some("the runtime is not answering".to_owned());
        }
        self.sent.push(command);
    }

    /// Takes what the runtime sent since the last frame.
    pub fn poll(&mut self) {
        let Some(link) = &self.link else {
            return;
        };
        if let Some(snapshot) = link.snapshots.take() {
            if let Some((graph, _)) = &self.graph {
                self.comparison.take_snapshot(graph, &snapshot);
            }
            self.state.take_snapshot(snapshot);
        }
        for reply in link.replies() {
            self.state.take_reply(reply);
        }
    }

    /// One frame of the whole window into `ui`.
    pub fn frame(&mut self, ui: &mut Ui) {
        self.poll();
        let mut commands = Vec::new();
        if ui.input_mut(|i| i.consume_shortcut(&ESTOP_SHORTCUT)) {
            commands.push(GuiCommand::EmergencyStop);
        }
        egui::Panel::top("top").show(ui, |ui| self.top_bar(ui, &mut commands));
        if let (Some(error), Some(_)) = (&self.error, &self.graph) {
            egui::Panel::top("error").show(ui, |ui| {
                ui.label(RichText::new(error).color(palette::ESTOP).strong());
            });
        }
        if let (Some(error), None) = (&self.error, &self.graph) {
            egui::CentralPanel::default().show(ui, |ui| {
                ui.heading("yardmaster could not start");
                ui.label(RichText::new(error).color(palette::ESTOP));
            });
        } else if let Some((graph, plan)) = &self.graph {
            if self.source.is_replay() {
                egui::Panel::bottom("timeline").show(ui, |ui| {
                    replay::show(ui, &self.state, &mut self.ui.replay, &mut commands);
                });
            }
            egui::Panel::left("side")
                .default_size(420.0)
                .show(ui, |ui| {
                    egui::ScrollArea::vertical().show(ui, |ui| {
                        if !self.source.is_replay() {
                            orders::show(ui, graph, &self.state, &mut self.ui.form, &mut commands);
                            ui.separator();
                        }
                        let recordable = !self.source.is_replay();
                        health::show(ui, &self.state, recordable, &mut commands);
                        ui.separator();
                        ui.heading("Log");
                        for (_, line) in self.state.log.iter().rev().take(40) {
                            ui.label(line);
                        }
                    });
                });
            egui::CentralPanel::default().show(ui, |ui| {
                ui.horizontal(|ui| {
                    ui.selectable_value(&mut self.ui.central, CentralView::Map, "Map");
                    ui.selectable_value(&mut self.ui.central, CentralView::Cameras, "Cameras");
                    ui.selectable_value(
                        &mut self.ui.central,
                        CentralView::Comparison,
                        "Comparison",
                    );
                });
                match self.ui.central {
                    CentralView::Map => map::show(ui, graph, plan, &self.state, &mut self.ui.map),
                    CentralView::Cameras => cameras::show(ui, &self.state, &mut self.ui.cameras),
                    CentralView::Comparison => comparison::show_figures(ui, &self.comparison),
                }
            });
            if let Some(place) = self.ui.map.clicked_place.take() {
                self.ui.form.to = place;
            }
        }
        for command in commands {
            self.send(command);
        }
    }

    fn top_bar(&mut self, ui: &mut Ui, commands: &mut Vec<GuiCommand>) {
        ui.horizontal(|ui| {
            let estop = egui::Button::new(
                RichText::new(ESTOP_LABEL)
                    .size(18.0)
                    .strong()
                    .color(egui::Color32::WHITE),
            )
            .fill(palette::ESTOP);
            if ui.add(estop).clicked() {
                commands.push(GuiCommand::EmergencyStop);
            }
            if self.state.estop.active && ui.button(RELEASE_LABEL).clicked() {
                commands.push(GuiCommand::Release);
            }
            ui.separator();
            ui.label(RichText::new(self.source.title()).strong());
            if let Some((what, done, total)) = &self.state.setup {
                ui.label(format!("preparing: {what} ({done} of {total})"));
            }
            if let Some(snapshot) = &self.state.snapshot {
                ui.label(format!(
                    "t = {:.1} s of {:.0} s · moves {}/{}",
                    snapshot.t.as_secs_f64(),
                    snapshot.end.as_secs_f64(),
                    snapshot.moves_completed,
                    snapshot.moves_total
                ));
            }
        });
        if self.state.estop.active {
            ui.horizontal_wrapped(|ui| {
                ui.label(RichText::new("STOPPED").strong().color(palette::ESTOP));
                if self.state.estop.answers.is_empty() {
                    ui.label("waiting for the bridges' acknowledgements…");
                }
                for (loco, (name, outcome, after_ms)) in &self.state.estop.answers {
                    match outcome {
                        Ok(()) => ui.label(
                            RichText::new(format!(
                                "loco {} {name}: stop acknowledged ({after_ms:.0} ms)",
                                loco.0
                            ))
                            .color(palette::GOOD),
                        ),
                        Err(reason) => ui.label(
                            RichText::new(format!("loco {} {name}: NOT STOPPED: {reason}", loco.0))
                                .color(palette::ESTOP)
                                .strong(),
                        ),
                    };
                }
            });
        }
    }
}

impl eframe::App for YardmasterApp {
    fn ui(&mut self, ui: &mut Ui, _frame: &mut eframe::Frame) {
        self.frame(ui);
    }
}
