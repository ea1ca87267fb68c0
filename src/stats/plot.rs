//! Pictures for people: the track plan with its names (`yardmaster plan render`, and under the
//! samples of the report's plan pictures). Drawn with plotters into memory and encoded as PNG;
//! writing the file is the caller's business.
//!
//! The plan's names (switches, tracks, places) are placed beside their marks where they overlap
//! no other name and no mark, preferably off the rails; a name that fits nowhere is left out of the
//! picture and listed beneath it. Beneath the plan stand its legend and a scale bar in mm.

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
const PLACE_LABEL: RGBColor = RGBColor(20, 110, 40);
/// Behind a label, so that it reads over a rail.
const LABEL_BACKGROUND: RGBColor = RGBColor(255, 255, 255);
const LABEL_BACKGROUND_OPACITY: f64 = 0.75;

/// Half the side of a buffer stop's square, mm.
const BUFFER_STOP_HALF_MM: f64 = 25.0;
/// Radii of the switch and place dots, px.
const SWITCH_DOT_PX: i32 = 5;
const PLACE_DOT_PX: i32 = 6;
/// Gap between a mark and its label, px.
const LABEL_GAP_PX: i32 = 5;
/// Label size: this many px per mm of the plan, within the range below.
const LABEL_FONT_PX_PER_PX_PER_MM: f64 = 110.0;
const LABEL_FONT_PX: (f64, f64) = (14.0, 40.0);
/// The strip above the plan for its title, and the legend's text size.
const TITLE_FONT_PX: u32 = 28;
const LEGEND_FONT_PX: u32 = 18;
const STRIP_MARGIN_PX: i32 = 20;
const LEGEND_LINE_PX: i32 = 28;
/// The scale bar takes at most this share of the picture's width, in one of these lengths.
const SCALE_BAR_MAX_SHARE: f64 = 0.3;
const SCALE_BAR_LENGTHS_MM: [f64; 7] = [50.0, 100.0, 200.0, 500.0, 1000.0, 2000.0, 5000.0];
const SCALE_BAR_HEIGHT_PX: i32 = 10;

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

/// What a name on the plan names.
#[derive(Clone, Copy, Debug, PartialEq, Eq)]
pub enum LabelKind {
    Switch,
    Track,
    Place,
}

impl LabelKind {
    fn word(self) -> &'static str {
        match self {
            Self::Switch => "switch",
            Self::Track => "track",
            Self::Place => "place",
        }
    }

    fn colour(self) -> &'static RGBColor {
        match self {
            Self::Switch => &SWITCH_LABEL,
            Self::Track => &TRACK_LABEL,
            Self::Place => &PLACE_LABEL,
        }
    }
}

/// A name the plan could not show without an overlap.
#[derive(Clone, Debug, PartialEq, Eq)]
pub struct LeftOut {
    pub kind: LabelKind,
    pub name: String,
}

/// The plan drawn in its frame (the room and [`MARGIN_MM`] around it, y up), as RGB pixels.
#[derive(Clone, Debug, PartialEq)]
pub struct PlanMap {
    pub rgb: Vec<u8>,
    pub width_px: u32,
    pub height_px: u32,
    pub px_per_mm: f64,
    /// The names left out where they would have overlapped, in the order tried.
    pub left_out: Vec<LeftOut>,
}

/// A pixel box, `[x0, x1) × [y0, y1)`.
#[derive(Clone, Copy, Debug, PartialEq)]
struct PxBox {
    x0: i32,
    y0: i32,
    x1: i32,
    y1: i32,
}

impl PxBox {
    fn around((x, y): (i32, i32), half: i32) -> Self {
        Self {
            x0: x - half,
            y0: y - half,
            x1: x + half + 1,
            y1: y + half + 1,
        }
    }

    fn overlaps(&self, other: &PxBox) -> bool {
        self.x0 < other.x1 && other.x0 < self.x1 && self.y0 < other.y1 && other.y0 < self.y1
    }

    fn contains(&self, (x, y): (i32, i32)) -> bool {
        (self.x0..self.x1).contains(&x) && (self.y0..self.y1).contains(&y)
    }

    fn within(&self, width_px: u32, height_px: u32) -> bool {
        self.x0 >= 0
            && self.y0 >= 0
            && i64::from(self.x1) <= i64::from(width_px)
            && i64::from(self.y1) <= i64::from(height_px)
    }
}

/// The top-left corners tried for a `w`×`h` label of a mark at `(x, y)`, best first: beside it to
/// the right and left, above and below.
fn label_candidates((x, y): (i32, i32), (w, h): (i32, i32)) -> [(i32, i32); 8] {
    let g = LABEL_GAP_PX;
    [
        (x + g, y - h - g),
        (x + g, y + g),
        (x - w - g, y - h - g),
        (x - w - g, y + g),
        (x + g + 2, y - h / 2),
        (x - w - g - 2, y - h / 2),
        (x - w / 2, y - h - g - 2),
        (x - w / 2, y + g + 2),
    ]
}

/// The plan as a PNG `width_px` wide: its title above; the plate, room, edges, buffer stops,
/// switches, tracks and places with their names; beneath it the legend, a scale bar in mm and the
/// names that did not fit.
pub fn render_plan_png(graph: &TrackGraph, width_px: u32) -> Result<Vec<u8>, PlotError> {
    let map = plan_map(graph, width_px)?;
    let title_px = TITLE_FONT_PX + LEGEND_LINE_PX as u32 + 2 * STRIP_MARGIN_PX as u32;
    let legend_px = legend_height_px(&map.left_out, width_px);
    let height_px = title_px + map.height_px + legend_px;
    let row_bytes = width_px as usize * 3;
    let mut rgb = vec![u8::MAX; row_bytes * height_px as usize];
    let map_start = row_bytes * title_px as usize;
    rgb[map_start..map_start + map.rgb.len()].copy_from_slice(&map.rgb);
    {
        let root = BitMapBackend::with_buffer(&mut rgb, (width_px, height_px)).into_drawing_area();
        root.draw(&Text::new(
            format!("Track plan: {}", graph.name()),
            (STRIP_MARGIN_PX, STRIP_MARGIN_PX),
            text(TITLE_FONT_PX, &BLACK),
        ))
        .map_err(draw_error)?;
        // The description under it, cut to the picture's width (the font is monospaced: a
        // character is 0.6 of its size wide).
        let chars = ((f64::from(width_px) - 2.0 * f64::from(STRIP_MARGIN_PX))
            / (0.6 * f64::from(LEGEND_FONT_PX))) as usize;
        let mut description: String = graph.description().chars().take(chars).collect();
        if description.chars().count() < graph.description().chars().count() {
            description.pop();
            description.push('…');
        }
        root.draw(&Text::new(
            description,
            (STRIP_MARGIN_PX, STRIP_MARGIN_PX + TITLE_FONT_PX as i32 + 6),
            text(LEGEND_FONT_PX, &BLACK),
        ))
        .map_err(draw_error)?;
        let legend = root
            .clone()
            .shrink((0, title_px + map.height_px), (width_px, legend_px));
        draw_plan_legend(&legend, map.px_per_mm, &map.left_out)?;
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

fn text(font_px: u32, colour: &'static RGBColor) -> TextStyle<'static> {
    TextStyle::from((FONT_FAMILY, font_px).into_font()).color(colour)
}

/// The lines of the list of names left out, each at most `width_px` wide.
fn left_out_lines(left_out: &[LeftOut], width_px: u32) -> Vec<String> {
    if left_out.is_empty() {
        return Vec::new();
    }
    // The bundled font is monospaced: a character is 0.6 of the font's size wide.
    let chars_per_line = ((f64::from(width_px) - 2.0 * f64::from(STRIP_MARGIN_PX))
        / (0.6 * f64::from(LEGEND_FONT_PX)))
    .max(20.0) as usize;
    let mut lines = vec!["Names left out where they would overlap:".to_owned()];
    let mut line = String::new();
    for (i, label) in left_out.iter().enumerate() {
        let item = format!(
            "{} ({}){}",
            label.name,
            label.kind.word(),
            if i + 1 < left_out.len() { "," } else { "" }
        );
        if !line.is_empty() && line.chars().count() + 1 + item.chars().count() > chars_per_line {
            lines.push(std::mem::take(&mut line));
        }
        if !line.is_empty() {
            line.push(' ');
        }
        line.push_str(&item);
    }
    lines.push(line);
    lines
}

/// A mark the legend explains.
#[derive(Clone, Copy)]
enum LegendMark {
    Rail,
    Switch,
    Place,
    BufferStop,
    Plate,
}

/// The legend's entries: a mark and its words in their colour.
const LEGEND: [(LegendMark, &str, &RGBColor); 5] = [
    (LegendMark::Rail, "track (its name in blue)", &TRACK_LABEL),
    (LegendMark::Switch, "switch (name in red)", &SWITCH_LABEL),
    (LegendMark::Place, "place (name in green)", &PLACE_LABEL),
    (LegendMark::BufferStop, "buffer stop", &BLACK),
    (LegendMark::Plate, "plate (grey: the room's walls)", &BLACK),
];
/// Room for an entry's mark before its words, and between entries, px.
const LEGEND_MARK_PX: i32 = 40;
const LEGEND_GAP_PX: i32 = 30;

/// Where each legend entry starts (its line, its x), wrapping to fit `width_px`, and the lines.
fn legend_layout(width_px: u32) -> (Vec<(i32, i32)>, i32) {
    let mut at = Vec::new();
    let (mut line, mut x) = (0, STRIP_MARGIN_PX);
    for (_, words, _) in LEGEND {
        let entry_px = LEGEND_MARK_PX
            + (0.6 * f64::from(LEGEND_FONT_PX) * words.chars().count() as f64) as i32;
        if x > STRIP_MARGIN_PX && x + entry_px > width_px as i32 - STRIP_MARGIN_PX {
            line += 1;
            x = STRIP_MARGIN_PX;
        }
        at.push((line, x));
        x += entry_px + LEGEND_GAP_PX;
    }
    (at, line + 1)
}

/// The height of [`draw_plan_legend`]'s strip for a picture `width_px` wide.
pub(super) fn legend_height_px(left_out: &[LeftOut], width_px: u32) -> u32 {
    let lines = legend_layout(width_px).1 + 1 + left_out_lines(left_out, width_px).len() as i32;
    (2 * STRIP_MARGIN_PX + lines * LEGEND_LINE_PX) as u32
}

/// The plan's legend (its marks and their names' colours), a scale bar in mm for `px_per_mm`,
/// and the names `left_out` of the picture, on `area`.
pub(super) fn draw_plan_legend(
    area: &DrawingArea<BitMapBackend<'_>, plotters::coord::Shift>,
    px_per_mm: f64,
    left_out: &[LeftOut],
) -> Result<(), PlotError> {
    let (width_px, _) = area.dim_in_pixel();
    let label = |t: &str, at: (i32, i32), colour: &'static RGBColor| {
        area.draw(&Text::new(t.to_owned(), at, text(LEGEND_FONT_PX, colour)))
            .map_err(draw_error)
    };
    let mid = LEGEND_FONT_PX as i32 / 2 + 1;
    let (entries, lines) = legend_layout(width_px);
    for ((mark, words, colour), (line, x)) in LEGEND.into_iter().zip(entries) {
        let y = STRIP_MARGIN_PX + line * LEGEND_LINE_PX;
        let c = (x + 15, y + mid);
        match mark {
            LegendMark::Rail => area.draw(&PathElement::new(
                vec![(x, c.1), (x + 30, c.1)],
                RAIL.stroke_width(3),
            )),
            LegendMark::Switch => area.draw(&Circle::new(c, SWITCH_DOT_PX, SWITCH_MARK.filled())),
            LegendMark::Place => area.draw(&Circle::new(c, PLACE_DOT_PX, PLACE_MARK.filled())),
            LegendMark::BufferStop => area.draw(&Rectangle::new(
                [(c.0 - 7, c.1 - 7), (c.0 + 7, c.1 + 7)],
                BUFFER_STOP.filled(),
            )),
            LegendMark::Plate => area
                .draw(&Rectangle::new(
                    [(x + 4, c.1 - 8), (x + 26, c.1 + 8)],
                    PLATE_FILL.filled(),
                ))
                .and_then(|()| {
                    area.draw(&Rectangle::new(
                        [(x + 4, c.1 - 8), (x + 26, c.1 + 8)],
                        PLATE_EDGE.stroke_width(2),
                    ))
                }),
        }
        .map_err(draw_error)?;
        label(words, (x + LEGEND_MARK_PX, y), colour)?;
    }
    // The scale bar: the longest round length within its share of the width, in two halves.
    let y = STRIP_MARGIN_PX + lines * LEGEND_LINE_PX;
    let max_mm = f64::from(width_px) * SCALE_BAR_MAX_SHARE / px_per_mm;
    let length_mm = SCALE_BAR_LENGTHS_MM
        .iter()
        .copied()
        .rev()
        .find(|&mm| mm <= max_mm)
        .unwrap_or(SCALE_BAR_LENGTHS_MM[0]);
    let length_px = (length_mm * px_per_mm).round() as i32;
    let x0 = STRIP_MARGIN_PX;
    for (half, colour) in [(0, &BLACK), (1, &WHITE)] {
        area.draw(&Rectangle::new(
            [
                (x0 + half * length_px / 2, y + 4),
                (x0 + (half + 1) * length_px / 2, y + 4 + SCALE_BAR_HEIGHT_PX),
            ],
            colour.filled(),
        ))
        .map_err(draw_error)?;
    }
    area.draw(&Rectangle::new(
        [(x0, y + 4), (x0 + length_px, y + 4 + SCALE_BAR_HEIGHT_PX)],
        BLACK.stroke_width(1),
    ))
    .map_err(draw_error)?;
    label(
        &format!("{length_mm:.0} mm (model scale)"),
        (x0 + length_px + 12, y),
        &BLACK,
    )?;
    for (line, words) in (lines + 1..).zip(left_out_lines(left_out, width_px)) {
        label(
            &words,
            (STRIP_MARGIN_PX, STRIP_MARGIN_PX + line * LEGEND_LINE_PX),
            &BLACK,
        )?;
    }
    Ok(())
}

/// The plan in its frame, `width_px` wide: plate, room, edges, buffer stops, switches, places, and
/// the names of switches, tracks and places where they fit (see the module's documentation).
pub fn plan_map(graph: &TrackGraph, width_px: u32) -> Result<PlanMap, PlotError> {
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
    let px_per_mm = f64::from(width_px) / (x1 - x0);
    let mut rgb = vec![0u8; width_px as usize * height_px as usize * 3];
    let mut left_out = Vec::new();
    {
        let root = BitMapBackend::with_buffer(&mut rgb, (width_px, height_px)).into_drawing_area();
        root.fill(&WHITE).map_err(draw_error)?;
        let mut chart = ChartBuilder::on(&root)
            .build_cartesian_2d(x0..x1, y0..y1)
            .map_err(draw_error)?;
        let font_px = (px_per_mm * LABEL_FONT_PX_PER_PX_PER_MM)
            .clamp(LABEL_FONT_PX.0, LABEL_FONT_PX.1)
            .round() as u32;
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
        let mut rail_px = Vec::new();
        for edge in graph.edges() {
            let line: Vec<(f64, f64)> = edge
                .geometry
                .sample(DRAW_STEP_MM)
                .into_iter()
                .map(|(_, pose)| (pose.at.x_mm, pose.at.y_mm))
                .collect();
            rail_px.extend(line.iter().map(|&p| chart.backend_coord(&p)));
            chart
                .draw_series(LineSeries::new(line, rail))
                .map_err(draw_error)?;
        }
        // Every mark, as a box no label may cover, and each name with its mark.
        let mut marks: Vec<PxBox> = Vec::new();
        let mut names: Vec<(LabelKind, String, (i32, i32))> = Vec::new();
        for node in graph.nodes().iter().filter(|n| n.has_buffer_stop) {
            let p = node.pose.at;
            let h = BUFFER_STOP_HALF_MM;
            chart
                .draw_series(std::iter::once(Rectangle::new(
                    [(p.x_mm - h, p.y_mm - h), (p.x_mm + h, p.y_mm + h)],
                    BUFFER_STOP.filled(),
                )))
                .map_err(draw_error)?;
            let half_px = (h * px_per_mm).ceil() as i32 + 1;
            marks.push(PxBox::around(
                chart.backend_coord(&(p.x_mm, p.y_mm)),
                half_px,
            ));
        }
        for switch in graph.switches() {
            let p = graph.node(switch.node).pose.at;
            chart
                .draw_series(std::iter::once(Circle::new(
                    (p.x_mm, p.y_mm),
                    SWITCH_DOT_PX,
                    SWITCH_MARK.filled(),
                )))
                .map_err(draw_error)?;
            let at = chart.backend_coord(&(p.x_mm, p.y_mm));
            marks.push(PxBox::around(at, SWITCH_DOT_PX + 1));
            names.push((LabelKind::Switch, switch.name.clone(), at));
        }
        for (id, track) in graph.tracks().iter().enumerate() {
            let middle =
                graph.track_position(crate::plan::TrackId(id as u32), track.length_mm / 2.0);
            let p = graph.pose_at(middle.pos).at;
            names.push((
                LabelKind::Track,
                track.name.clone(),
                chart.backend_coord(&(p.x_mm, p.y_mm)),
            ));
        }
        for place in graph.places() {
            let p = graph
                .pose_at(graph.track_position(place.track, place.s_mm).pos)
                .at;
            chart
                .draw_series(std::iter::once(Circle::new(
                    (p.x_mm, p.y_mm),
                    PLACE_DOT_PX,
                    PLACE_MARK.filled(),
                )))
                .map_err(draw_error)?;
            let at = chart.backend_coord(&(p.x_mm, p.y_mm));
            marks.push(PxBox::around(at, PLACE_DOT_PX + 1));
            names.push((LabelKind::Place, place.name.clone(), at));
        }
        // Each name where it covers no placed name and no mark: off the rails if it can be,
        // else over them on its background; else it is left out.
        let mut placed: Vec<PxBox> = Vec::new();
        for (kind, name, at) in names {
            let style = text(font_px, kind.colour());
            let (w, h) = root.estimate_text_size(&name, &style).map_err(draw_error)?;
            let size = (w as i32, h as i32);
            let free = |b: &PxBox| {
                b.within(width_px, height_px)
                    && !placed.iter().chain(&marks).any(|other| other.overlaps(b))
            };
            let boxes: Vec<PxBox> = label_candidates(at, size)
                .into_iter()
                .map(|(x, y)| PxBox {
                    x0: x,
                    y0: y,
                    x1: x + size.0,
                    y1: y + size.1,
                })
                .collect();
            let chosen = boxes
                .iter()
                .find(|b| free(b) && !rail_px.iter().any(|&p| b.contains(p)))
                .or_else(|| boxes.iter().find(|b| free(b)))
                .copied();
            let Some(b) = chosen else {
                left_out.push(LeftOut { kind, name });
                continue;
            };
            root.draw(&Rectangle::new(
                [(b.x0 - 1, b.y0 - 1), (b.x1 + 1, b.y1 + 1)],
                LABEL_BACKGROUND.mix(LABEL_BACKGROUND_OPACITY).filled(),
            ))
            .map_err(draw_error)?;
            root.draw(&Text::new(name, (b.x0, b.y0), style))
                .map_err(draw_error)?;
            placed.push(b);
        }
        root.present().map_err(draw_error)?;
    }
    Ok(PlanMap {
        rgb,
        width_px,
        height_px,
        px_per_mm,
        left_out,
    })
}

#[cfg(test)]
mod tests {
    use super::*;
    use crate::plan::builtin_layout;

    #[test]
    fn label_boxes_overlap_only_when_they_share_pixels() {
        let a = PxBox {
            x0: 0,
            y0: 0,
            x1: 10,
            y1: 10,
        };
        let touching = PxBox {
            x0: 10,
            y0: 0,
            x1: 20,
            y1: 10,
        };
        let sharing = PxBox {
            x0: 9,
            y0: 9,
            x1: 20,
            y1: 20,
        };
        assert!(!a.overlaps(&touching));
        assert!(a.overlaps(&sharing));
        assert!(a.within(10, 10) && !sharing.within(10, 10));
    }

    #[test]
    fn every_name_of_the_test_field_is_drawn_or_listed_once() {
        let graph = builtin_layout("test-field").unwrap().unwrap();
        let narrow = plan_map(&graph, 800).unwrap();
        let wide = plan_map(&graph, 3200).unwrap();
        // A narrower picture has less room for the same names.
        assert!(narrow.left_out.len() >= wide.left_out.len());
        assert!(!narrow.left_out.is_empty(), "800 px cannot hold every name");
        let names = graph.switches().len() + graph.tracks().len() + graph.places().len();
        assert!(narrow.left_out.len() < names);
        let lines = left_out_lines(&narrow.left_out, 800);
        let listed = lines[1..].join(" ");
        for label in &narrow.left_out {
            let item = format!("{} ({})", label.name, label.kind.word());
            assert_eq!(listed.matches(&item).count(), 1, "{item} in {listed}");
        }
        assert!(
            lines
                .iter()
                .all(|l| l.chars().count() as f64 * 0.6 * 18.0 <= 800.0)
        );
        let png = render_plan_png(&graph, 1600).unwrap();
        let image = image::load_from_memory(&png).unwrap();
        assert_eq!(image.width(), 1600);
    }
}
