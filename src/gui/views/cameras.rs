//! Cameras: each ceiling camera's newest frame (a downscaled preview) side by side, the foreground
//! mask and the blobs with their fixes overlaid; frame rate, drops and processing time per frame.
//! In the stitched modes the panorama comes last, as one more preview.
//!
//! A preview becomes a texture once per new frame (a camera's frame count changing), not once per
//! window frame: the snapshots come at 10 Hz, the window repaints at up to 60.

use std::fmt;

use egui::{
    Color32, ColorImage, CornerRadius, Pos2, Rect, RichText, Sense, Stroke, StrokeKind,
    TextureHandle, TextureOptions, Ui, Vec2,
};

use super::super::state::YardState;
use super::palette;
use crate::runtime::snapshot::{CameraDetail, GrayPreview};

/// What the view says when the run has no camera.
pub const NO_CAMERA: &str = "No camera in this run.";
/// The mask toggle's label.
pub const MASK_LABEL: &str = "foreground mask";
/// The mask's colour over the frame (its alpha is how much of the frame shows through).
const MASK_COLOUR: Color32 = Color32::from_rgba_premultiplied(140, 0, 110, 140);
/// A blob that became no fix.
const BLOB_COLOUR: Color32 = Color32::from_rgb(250, 250, 250);
/// Radius of a fix's centroid mark, points.
const CENTROID_RADIUS: f32 = 4.0;

/// The cameras view's own state.
#[derive(Clone, Debug, Default, PartialEq)]
pub struct CamerasView {
    /// Show the foreground mask over the frame.
    pub mask: bool,
    /// Per camera (by name), its preview as a texture, made when a newer frame came.
    textures: Vec<CameraTextures>,
}

impl CamerasView {
    /// How many times a preview was turned into a texture (each new frame once, the mask once
    /// more while it shows): for the tests and the frame-time bench.
    pub fn uploads(&self) -> u64 {
        self.textures.iter().map(|t| t.uploads).sum()
    }
}

/// One camera's textures, with the frame count they were made from.
#[derive(Clone, PartialEq)]
struct CameraTextures {
    name: String,
    frames: u64,
    frame: Option<TextureHandle>,
    /// The mask's texture and the frame count it was made from.
    mask: Option<(u64, TextureHandle)>,
    uploads: u64,
}

impl fmt::Debug for CameraTextures {
    fn fmt(&self, f: &mut fmt::Formatter<'_>) -> fmt::Result {
        f.debug_struct("CameraTextures")
            .field("name", &self.name)
            .field("frames", &self.frames)
            .field("frame", &self.frame.as_ref().map(TextureHandle::id))
            .field("mask", &self.mask.as_ref().map(|(n, t)| (n, t.id())))
            .field("uploads", &self.uploads)
            .finish()
    }
}

/// A preview's pixels as an image, unless its size and its pixels disagree.
fn gray_image(preview: &GrayPreview) -> Option<ColorImage> {
    let size = [preview.width_px as usize, preview.height_px as usize];
    (size[0] > 0 && size[0] * size[1] == preview.pixels.len())
        .then(|| ColorImage::from_gray(size, &preview.pixels))
}

/// A mask's set pixels in [`MASK_COLOUR`], the rest transparent.
fn mask_image(mask: &GrayPreview) -> Option<ColorImage> {
    let size = [mask.width_px as usize, mask.height_px as usize];
    (size[0] > 0 && size[0] * size[1] == mask.pixels.len()).then(|| {
        ColorImage::new(
            size,
            mask.pixels
                .iter()
                .map(|&p| {
                    if p > 0 {
                        MASK_COLOUR
                    } else {
                        Color32::TRANSPARENT
                    }
                })
                .collect(),
        )
    })
}

impl CameraTextures {
    /// Brings the textures up to `camera`'s newest frame (the mask only when it shows).
    fn update(&mut self, ctx: &egui::Context, camera: &CameraDetail, with_mask: bool) {
        if self.frame.is_none() || self.frames != camera.frames {
            self.frames = camera.frames;
            match (gray_image(&camera.preview), self.frame.as_mut()) {
                (Some(image), Some(texture)) => texture.set(image, TextureOptions::LINEAR),
                (Some(image), None) => {
                    self.frame = Some(ctx.load_texture(
                        format!("camera {}", camera.name),
                        image,
                        TextureOptions::LINEAR,
                    ));
                }
                (None, _) => self.frame = None,
            }
            self.uploads += 1;
        }
        if !with_mask || self.mask.as_ref().is_some_and(|(n, _)| *n == camera.frames) {
            return;
        }
        let Some(image) = camera.mask.as_ref().and_then(mask_image) else {
            self.mask = None;
            return;
        };
        match self.mask.as_mut() {
            Some((frames, texture)) => {
                texture.set(image, TextureOptions::NEAREST);
                *frames = camera.frames;
            }
            None => {
                let texture = ctx.load_texture(
                    format!("mask {}", camera.name),
                    image,
                    TextureOptions::NEAREST,
                );
                self.mask = Some((camera.frames, texture));
            }
        }
        self.uploads += 1;
    }
}

/// The Cameras view of the newest detail: every camera side by side, or [`NO_CAMERA`].
pub fn show(ui: &mut Ui, state: &YardState, view: &mut CamerasView) {
    let cameras = state.detail.as_ref().map_or(&[][..], |d| &d.cameras[..]);
    if cameras.is_empty() {
        ui.label(NO_CAMERA);
        view.textures.clear();
        return;
    }
    ui.checkbox(&mut view.mask, MASK_LABEL);
    view.textures
        .retain(|t| cameras.iter().any(|c| c.name == t.name));
    for camera in cameras {
        let index = match view.textures.iter().position(|t| t.name == camera.name) {
            Some(index) => index,
            None => {
                view.textures.push(CameraTextures {
                    name: camera.name.clone(),
                    frames: 0,
                    frame: None,
                    mask: None,
                    uploads: 0,
                });
                view.textures.len() - 1
            }
        };
        view.textures[index].update(ui.ctx(), camera, view.mask);
    }
    let show_mask = view.mask;
    let textures = &view.textures;
    ui.columns(cameras.len(), |columns| {
        for (column, camera) in columns.iter_mut().zip(cameras) {
            let texture = textures.iter().find(|t| t.name == camera.name);
            show_camera(column, camera, texture, show_mask);
        }
    });
}

/// One camera: its name, its preview with the overlays, its figures.
fn show_camera(ui: &mut Ui, camera: &CameraDetail, texture: Option<&CameraTextures>, mask: bool) {
    ui.label(RichText::new(&camera.name).strong());
    let preview = &camera.preview;
    match texture.and_then(|t| t.frame.as_ref()) {
        Some(frame) if preview.width_px > 0 => {
            let aspect = preview.height_px as f32 / preview.width_px as f32;
            let width = ui.available_width().max(1.0);
            let (rect, _) =
                ui.allocate_exact_size(Vec2::new(width, width * aspect), Sense::hover());
            let painter = ui.painter_at(rect);
            let uv = Rect::from_min_max(Pos2::ZERO, Pos2::new(1.0, 1.0));
            painter.image(frame.id(), rect, uv, Color32::WHITE);
            if mask && let Some((_, mask)) = texture.and_then(|t| t.mask.as_ref()) {
                painter.image(mask.id(), rect, uv, Color32::WHITE);
            }
            // Full-resolution pixels to the screen: through the preview's scale, then the
            // preview's pixels to the rectangle drawn.
            let points_per_px = preview.scale as f32 * rect.width() / preview.width_px as f32;
            let to_screen = |x: f64, y: f64| {
                rect.min + Vec2::new(x as f32 * points_per_px, y as f32 * points_per_px)
            };
            for blob in &camera.blobs {
                let [x, y, w, h] = blob.rect_px.map(f64::from);
                let colour = match blob.loco {
                    Some(loco) if blob.fixed => palette::loco(loco),
                    _ => BLOB_COLOUR,
                };
                painter.rect_stroke(
                    Rect::from_min_max(to_screen(x, y), to_screen(x + w, y + h)),
                    CornerRadius::ZERO,
                    Stroke::new(if blob.fixed { 2.0 } else { 1.0 }, colour),
                    StrokeKind::Middle,
                );
                if blob.fixed {
                    let [cx, cy] = blob.centroid_px;
                    painter.circle(
                        to_screen(cx, cy),
                        CENTROID_RADIUS,
                        colour,
                        Stroke::new(1.0, Color32::BLACK),
                    );
                }
            }
        }
        _ => {
            ui.label("no frame yet");
        }
    }
    ui.label(figures(camera));
    if camera.dropped > 0 {
        ui.label(
            RichText::new(format!("{} frames dropped", camera.dropped)).color(palette::WARNING),
        );
    }
}

/// A camera's rate, frames, drops and processing time, in one line.
pub fn figures(camera: &CameraDetail) -> String {
    let fixes = camera.blobs.iter().filter(|b| b.fixed).count();
    format!(
        "{:.1} Hz · {} × {} px · {} frames, {} dropped · {:.1} ms per frame · {} blob{}, {} fix{}",
        camera.rate_hz,
        camera.width_px,
        camera.height_px,
        camera.frames,
        camera.dropped,
        camera.processing.as_ms_f64(),
        camera.blobs.len(),
        if camera.blobs.len() == 1 { "" } else { "s" },
        fixes,
        if fixes == 1 { "" } else { "es" },
    )
}
