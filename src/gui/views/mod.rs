//! The views: each a function of the [`super::state::YardState`] plus its own UI state, drawing
//! into an [`egui::Ui`] and saying what the operator asked for as [`super::GuiCommand`]s.

pub mod cameras;
pub mod comparison;
pub mod health;
pub mod map;
pub mod orders;
pub mod replay;

/// The colours every view uses for the same thing.
pub mod palette {
    use egui::Color32;

    use crate::measure::{LocoId, SensorSystem};

    pub const BACKGROUND: Color32 = Color32::from_rgb(236, 236, 232);
    pub const PLATE: Color32 = Color32::from_rgb(214, 200, 170);
    /// The track: the rendered check under Xvfb looks for this colour along the plan's edges.
    pub const TRACK: Color32 = Color32::from_rgb(60, 60, 72);
    pub const SET_LEG: Color32 = Color32::from_rgb(40, 160, 70);
    pub const SWITCH: Color32 = Color32::from_rgb(30, 30, 30);
    pub const BUFFER_STOP: Color32 = Color32::from_rgb(180, 40, 40);
    pub const LABEL: Color32 = Color32::from_rgb(40, 40, 40);
    pub const PLACE: Color32 = Color32::from_rgb(90, 60, 150);
    pub const WAGON: Color32 = Color32::from_rgb(150, 110, 70);
    pub const FINDING: Color32 = Color32::from_rgb(230, 30, 160);
    pub const ELLIPSE: Color32 = Color32::from_rgb(20, 20, 20);
    pub const ESTOP: Color32 = Color32::from_rgb(210, 20, 20);
    pub const WARNING: Color32 = Color32::from_rgb(200, 120, 0);
    pub const GOOD: Color32 = Color32::from_rgb(30, 140, 60);

    /// One colour per positioning system, as in the report's plots.
    pub fn system(system: SensorSystem) -> Color32 {
        match system {
            SensorSystem::Marvelmind => Color32::from_rgb(230, 120, 20),
            SensorSystem::Camera => Color32::from_rgb(30, 110, 220),
            SensorSystem::Odometry => Color32::from_rgb(120, 120, 120),
        }
    }

    /// One colour per locomotive.
    pub fn loco(loco: LocoId) -> Color32 {
        const COLOURS: [Color32; 6] = [
            Color32::from_rgb(220, 190, 40),
            Color32::from_rgb(60, 180, 200),
            Color32::from_rgb(200, 80, 160),
            Color32::from_rgb(120, 200, 80),
            Color32::from_rgb(240, 140, 90),
            Color32::from_rgb(150, 140, 230),
        ];
        COLOURS[usize::from(loco.0) % COLOURS.len()]
    }
}
