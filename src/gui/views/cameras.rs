//! Cameras: each ceiling camera's newest frame (a downscaled preview), the foreground mask and the
//! blobs with their fixes overlaid; frame rate, drops and processing time per frame.

use egui::Ui;

use super::super::state::YardState;

/// The cameras view's own state.
#[derive(Clone, Debug, Default, PartialEq)]
pub struct CamerasView {
    /// Show the foreground mask over the frame.
    pub mask: bool,
}

pub fn show(ui: &mut Ui, state: &YardState, _view: &mut CamerasView) {
    let cameras = state.detail.as_ref().map_or(&[][..], |d| &d.cameras[..]);
    if cameras.is_empty() {
        ui.label("No camera in this run.");
    }
    for camera in cameras {
        ui.label(format!(
            "{}: {} × {} px, {:.1} Hz, {} dropped",
            camera.name, camera.width_px, camera.height_px, camera.rate_hz, camera.dropped
        ));
    }
}
