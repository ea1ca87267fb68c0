//! Pictures for people: the track plan with its names (`yardmaster plan render`), and later the
//! reports' plots. Drawn with plotters into memory and encoded as PNG; writing the file is the
//! caller's business.

use std::sync::Once;

use image::ImageEncoder;
use plotters::prelude::*;
use plotters::style::{FontStyle, register_font};

use crate::geom::YardPoint;
use crate::plan::TrackGraph;

/// The bundled font (DejaVu Sans Mono, Bitstream Vera licence: fonts/DejaVu-LICENSE.txt).
const FONT_TTF: &[u8] = include_bytes!("fonts/DejaVuSansMono.ttf");
/// The family the bundled font is registered under (every plot of `stats` draws with it).
pub(super) const FONT_FAMILY: &str = "sans-serif";
/// Spacing of the points drawn along each edge.
const DRAW_STEP_MM: f64 = 20.0;
/// Space around the room outline (`stats::document` places its samples on the same frame).
pub(super) const MARGIN_MM: f64 = 150.0;

const PLATE_FILL: RGBColor = RGBColor(240, 228, 205);
const PLATE_EDGE: RGBColor = RGBColor(160, 130, 90);
const ROOM_WALL: RGBColor = RGBColor(90, 90, 90);
const RAIL: RGBColor = RGBColor(40, 40, 40);
const BUFFER_STOP: RGBColor = RGBColor(200, 40, 40);
const SWITCH_MARK: RGBColor = RGBColor(210, 60, 30);
const SWITCH_LABEL: RGBColor = RGBColor(180, 40, 20);
const TRACK_LABEL: RGBColor = RGBColor(20, 60, 170);
const PLACE_MARK: RGBColor = RGBColor(30, 150, 60);

#[derive(Debug, thiserror::Error)]
pub enum PlotError {
    #[error("the picture size {width_px}×{height_px} px is out of range")]
    Size { width_px: u32, height_px: u32 },
    #[error("drawing failed: {0}")]
    Draw(String),
    #[error("PNG encoding failed: {0}")]
    Encode(#[from] image::ImageError),
}

/// Registers the bundled font with plotters, once per process.
pub(super) fn register_bundled_font() {
    static REGISTER: Once = Once::new();
    REGISTER.call_once(|| {
        // The bundled bytes are a valid TrueType font; a failure would only lose the labels.
        let _ = register_font(FONT_FAMILY, FontStyle::Normal, FONT_TTF);
    });
}

pub(super) fn draw_error<E: std::fmt::Debug>(e: E) -> PlotError {
    PlotError::Draw(format!("{e:?}"))
}

/// The plan as a PNG `width_px` wide: plate, room, edges, switch ids, track names and places.
pub fn render_plan_png(graph: &TrackGraph, width_px: u32) -> Result<Vec<u8>, PlotError> {
    register_bundled_font();
    let (lo, hi) = graph.room().bounds().ok_or(PlotError::Size {
        width_px,
        height_px: 0,
    })?;
    let (x0, x1) = (lo.x_mm - MARGIN_MM, hi.x_mm + MARGIN_MM);
    let (y0, y1) = (lo.y_mm - MARGIN_MM, hi.y_mm + MARGIN_MM);
    let height_px = (f64::from(width_px) * (y1 - y0) / (x1 - x0)).round() as u32;
    if !(200..=8000).contains(&width_px) || !(100..=8000).contains(&height_px) {
        return Err(PlotError::Size {
            width_px,
            height_px,
        });
    }
    let mut rgb = vec![0u8; width_px as usize * height_px as usize * 3];
    {
        let root = BitMapBackend::with_buffer(&mut rgb, (width_px, height_px)).into_drawing_area();
        root.fill(&WHITE).map_err(draw_error)?;
        let mut chart = ChartBuilder::on(&root)
            .build_cartesian_2d(x0..x1, y0..y1)
            .map_err(draw_error)?;
        let px_per_mm = f64::from(width_px) / (x1 - x0);
        let font_px = (px_per_mm * 55.0).clamp(10.0, 40.0);
        let outline = |points: &[YardPoint]| -> Vec<(f64, f64)> {
            let mut v: Vec<(f64, f64)> = points.iter().map(|p| (p.x_mm, p.y_mm)).collect();
            if let Some(&first) = v.first() {
                v.push(first);
            }
            v
        };
        chart
            .draw_series(std::iter::once(Polygon::new(
                outline(&graph.plate().vertices),
                PLATE_FILL.filled(),
            )))
            .map_err(draw_error)?;
        for (points, colour) in [
            (&graph.room().vertices, ROOM_WALL),
            (&graph.plate().vertices, PLATE_EDGE),
        ] {
            chart
                .draw_series(LineSeries::new(outline(points), colour.stroke_width(2)))
                .map_err(draw_error)?;
        }
        let rail = RAIL.stroke_width((px_per_mm * 12.0).clamp(2.0, 6.0) as u32);
        for edge in graph.edges() {
            let line: Vec<(f64, f64)> = edge
                .geometry
                .sample(DRAW_STEP_MM)
                .into_iter()
                .map(|(_, pose)| (pose.at.x_mm, pose.at.y_mm))
                .collect();
            chart
                .draw_series(LineSeries::new(line, rail))
                .map_err(draw_error)?;
        }
        let label = |colour: &'static RGBColor| {
            TextStyle::from((FONT_FAMILY, font_px).into_font()).color(colour)
        };
        for node in graph.nodes().iter().filter(|n| n.has_buffer_stop) {
            let p = node.pose.at;
            chart
                .draw_series(std::iter::once(Rectangle::new(
                    [
                        (p.x_mm - 25.0, p.y_mm - 25.0),
                        (p.x_mm + 25.0, p.y_mm + 25.0),
                    ],
                    BUFFER_STOP.filled(),
                )))
                .map_err(draw_error)?;
        }
        for switch in graph.switches() {
            let p = graph.node(switch.node).pose.at;
            chart
                .draw_series(std::iter::once(Circle::new(
                    (p.x_mm, p.y_mm),
                    5,
                    SWITCH_MARK.filled(),
                )))
                .map_err(draw_error)?;
            chart
                .draw_series(std::iter::once(Text::new(
                    switch.name.clone(),
                    (p.x_mm + 30.0, p.y_mm - 30.0),
                    label(&SWITCH_LABEL),
                )))
                .map_err(draw_error)?;
        }
        for (id, track) in graph.tracks().iter().enumerate() {
            let middle =
                graph.track_position(crate::plan::TrackId(id as u32), track.length_mm / 2.0);
            let p = graph.pose_at(middle.pos).at;
            chart
                .draw_series(std::iter::once(Text::new(
                    track.name.clone(),
                    (p.x_mm + 20.0, p.y_mm + 90.0),
                    label(&TRACK_LABEL),
                )))
                .map_err(draw_error)?;
        }
        for place in graph.places() {
            let p = graph
                .pose_at(graph.track_position(place.track, place.s_mm).pos)
                .at;
            chart
                .draw_series(std::iter::once(Circle::new(
                    (p.x_mm, p.y_mm),
                    6,
                    PLACE_MARK.filled(),
                )))
                .map_err(draw_error)?;
        }
        root.present().map_err(draw_error)?;
    }
    let mut png = Vec::new();
    image::codecs::png::PngEncoder::new(&mut png).write_image(
        &rgb,
        width_px,
        height_px,
        image::ExtendedColorType::Rgb8,
    )?;
    Ok(png)
}
