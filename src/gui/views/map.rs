//! The yard map: the plan to scale (pan by dragging, zoom by scrolling, fit), track and place names,
//! switches with their set leg, buffer stops; each locomotive's fused pose as its body outline with
//! the 95 % covariance ellipse, each system's fixes with short trails, wagons, the routes locked
//! for each order and each locomotive's end of authority, inspection findings; the hover readout
//! names the track position and the nearest place.

use std::collections::BTreeMap;

use egui::{Align2, Color32, FontId, Pos2, Rect, Sense, Shape, Stroke, Ui, Vec2};

use crate::geom::YardPoint;
use crate::measure::{LocoId, SensorSystem};
use crate::plan::{Direction, EdgeId, TrackGraph, TrackPos};
use crate::runtime::snapshot::SnapshotDetail;

use super::super::state::YardState;
use super::palette;

/// The plan's polylines are sampled this finely, mm.
const DRAW_STEP_MM: f64 = 20.0;
/// How far along the set leg a switch's position is drawn, mm.
const SET_LEG_MM: f64 = 250.0;
/// χ² with two degrees of freedom at 95 %: the covariance ellipse's scale.
const CHI2_95_2D: f64 = 5.991;

/// The plan as the map draws it, sampled once.
pub struct PlanDrawing {
    /// Every edge's centre line.
    pub edges: Vec<(EdgeId, Vec<YardPoint>)>,
    /// The plate.s corners, for the fit.
    pub bounds: (YardPoint, YardPoint),
}

impl PlanDrawing {
    pub fn new(graph: &TrackGraph) -> Self {
        let edges = graph
            .edge_ids()
            .map(|id| {
                let line = graph
                    .edge(id)
                    .geometry
                    .sample(DRAW_STEP_MM)
                    .into_iter()
                    .map(|(_, pose)| pose.at)
                    .collect();
                (id, line)
            })
            .collect();
        let bounds = graph
            .plate()
            .bounds()
            .unwrap_or((YardPoint::new(0.0, 0.0), YardPoint::new(6200.0, 3600.0)));
        Self { edges, bounds }
    }
}

/// The map's view: where it looks, how close, which systems it shows.
#[derive(Clone, Debug, PartialEq)]
pub struct MapView {
    /// The yard point at the view's centre.
    pub center: YardPoint,
    /// Screen points per mm; `None` fits the plate to the view at the next frame.
    pub px_per_mm: Option<f32>,
    /// The view's size at the last fit, while the operator has not panned or zoomed since: the
    /// map fits again when the view changes size (a panel resized, the window).
    pub fitted_to: Option<Vec2>,
    /// Whether each system's fixes are drawn.
    pub shown: BTreeMap<SensorSystem, bool>,
    /// The yard point under the pointer at the last frame, if any.
    pub hovered: Option<YardPoint>,
    /// A click on the map: the nearest place (a destination for the order form).
    pub clicked_place: Option<String>,
}

impl Default for MapView {
    fn default() -> Self {
        Self {
            center: YardPoint::new(3100.0, 1800.0),
            px_per_mm: None,
            fitted_to: None,
            shown: [SensorSystem::Marvelmind, SensorSystem::Camera]
                .into_iter()
                .map(|s| (s, true))
                .collect(),
            hovered: None,
            clicked_place: None,
        }
    }
}

/// Yard millimetres to screen points and back, y up on the plate and down on the screen.
#[derive(Clone, Copy, Debug, PartialEq)]
pub struct MapTransform {
    pub rect: Rect,
    pub center: YardPoint,
    pub px_per_mm: f32,
}

impl MapTransform {
    pub fn to_screen(&self, p: YardPoint) -> Pos2 {
        let c = self.rect.center();
        Pos2::new(
            c.x + ((p.x_mm - self.center.x_mm) as f32) * self.px_per_mm,
            c.y - ((p.y_mm - self.center.y_mm) as f32) * self.px_per_mm,
        )
    }

    pub fn to_yard(&self, q: Pos2) -> YardPoint {
        let c = self.rect.center();
        YardPoint::new(
            self.center.x_mm + f64::from((q.x - c.x) / self.px_per_mm),
            self.center.y_mm - f64::from((q.y - c.y) / self.px_per_mm),
        )
    }

    /// The scale that fits `bounds` into `rect` with a margin.
    pub fn fit(rect: Rect, bounds: (YardPoint, YardPoint)) -> (YardPoint, f32) {
        let (lo, hi) = bounds;
        let w = (hi.x_mm - lo.x_mm).max(1.0) as f32;
        let h = (hi.y_mm - lo.y_mm).max(1.0) as f32;
        let scale = (rect.width() / w).min(rect.height() / h) * 0.95;
        (
            YardPoint::new((lo.x_mm + hi.x_mm) / 2.0, (lo.y_mm + hi.y_mm) / 2.0),
            scale,
        )
    }
}

/// The position on the track nearest `q` as the hover readout says it: the track's name and the
/// distance along it, or the edge's, and the nearest place.
pub fn track_readout(graph: &TrackGraph, q: YardPoint) -> Option<String> {
    let projection = graph.project(q)?;
    if projection.distance_mm > 200.0 {
        return None;
    }
    let along = track_of(graph, projection.pos).map_or_else(
        || {
            format!(
                "{} @ {:.0} mm",
                graph.edge(projection.pos.edge).name,
                projection.pos.s_mm
            )
        },
        |(track, s_mm)| format!("{track} @ {s_mm:.0} mm"),
    );
    let place = nearest_place(graph, q).map_or_else(String::new, |(name, distance_mm)| {
        format!(" · nearest place {name} ({distance_mm:.0} mm)")
    });
    Some(format!("{along}{place}"))
}

/// The track through `pos` and the distance along it, if a track runs there.
pub fn track_of(graph: &TrackGraph, pos: TrackPos) -> Option<(&str, f64)> {
    for track in graph.tracks() {
        let mut before = 0.0;
        for d in &track.path {
            let length = graph.edge(d.edge).length_mm();
            if d.edge == pos.edge {
                let along = match d.direction {
                    Direction::Increasing => pos.s_mm,
                    Direction::Decreasing => length - pos.s_mm,
                };
                return Some((track.name.as_str(), before + along));
            }
            before += length;
        }
    }
    None
}

/// The place nearest `q`, and how far it is, mm.
pub fn nearest_place(graph: &TrackGraph, q: YardPoint) -> Option<(&str, f64)> {
    graph
        .places()
        .iter()
        .map(|place| {
            let at = graph
                .pose_at(graph.track_position(place.track, place.s_mm).pos)
                .at;
            (place.name.as_str(), at.distance_to(q))
        })
        .min_by(|a, b| a.1.total_cmp(&b.1))
}

/// Draws the map into the rest of `ui`.
pub fn show(
    ui: &mut Ui,
    graph: &TrackGraph,
    plan: &PlanDrawing,
    state: &YardState,
    view: &mut MapView,
) {
    ui.horizontal(|ui| {
        if ui.button("Fit").clicked() {
            view.px_per_mm = None;
        }
        for (system, shown) in &mut view.shown {
            ui.checkbox(shown, format!("{} fixes", system.name()));
        }
        match view.hovered.and_then(|q| track_readout(graph, q)) {
            Some(text) => ui.label(text),
            None => ui.label(""),
        };
    });
    let size = ui.available_size();
    let (response, painter) = ui.allocate_painter(size, Sense::click_and_drag());
    let rect = response.rect;
    if view.fitted_to.is_some_and(|size| size != rect.size()) {
        view.px_per_mm = None;
    }
    let px_per_mm = match view.px_per_mm {
        Some(scale) => scale,
        None => {
            let (center, scale) = MapTransform::fit(rect, plan.bounds);
            view.center = center;
            view.px_per_mm = Some(scale);
            view.fitted_to = Some(rect.size());
            scale
        }
    };
    let mut transform = MapTransform {
        rect,
        center: view.center,
        px_per_mm,
    };
    if response.dragged() {
        view.fitted_to = None;
        let d = response.drag_delta();
        view.center.x_mm -= f64::from(d.x / px_per_mm);
        view.center.y_mm += f64::from(d.y / px_per_mm);
        transform.center = view.center;
    }
    if response.hovered() {
        let zoom = ui.input(|i| i.zoom_delta() * (1.0 + i.smooth_scroll_delta.y / 400.0));
        if (zoom - 1.0).abs() > 1e-4
            && let Some(pointer) = response.hover_pos()
        {
            // Zoom about the pointer: the yard point under it stays there.
            let under = transform.to_yard(pointer);
            let scale = (px_per_mm * zoom).clamp(0.01, 20.0);
            transform.px_per_mm = scale;
            let moved = transform.to_yard(pointer);
            view.center.x_mm += under.x_mm - moved.x_mm;
            view.center.y_mm += under.y_mm - moved.y_mm;
            view.px_per_mm = Some(scale);
            view.fitted_to = None;
            transform.center = view.center;
        }
    }
    view.hovered = response.hover_pos().map(|p| transform.to_yard(p));
    if response.clicked()
        && let Some(p) = response.interact_pointer_pos()
    {
        view.clicked_place =
            nearest_place(graph, transform.to_yard(p)).map(|(name, _)| name.to_owned());
    }
    let painter = painter.with_clip_rect(rect);
    painter.rect_filled(rect, 0.0, palette::BACKGROUND);
    draw_plan(&painter, graph, plan, &transform, state.detail.as_deref());
    if let Some(detail) = state.detail.as_deref() {
        draw_locks(&painter, graph, &transform, detail);
        draw_wagons(&painter, graph, &transform, detail);
    }
    draw_preview(&painter, graph, &transform, state);
    draw_fixes(&painter, &transform, state, view);
    if let Some(detail) = state.detail.as_deref() {
        draw_locos(&painter, graph, &transform, detail);
    }
    if state.estop.active {
        painter.text(
            rect.center_top() + Vec2::new(0.0, 8.0),
            Align2::CENTER_TOP,
            "EMERGENCY STOP",
            FontId::proportional(22.0),
            palette::ESTOP,
        );
    }
}

fn draw_plan(
    painter: &egui::Painter,
    graph: &TrackGraph,
    plan: &PlanDrawing,
    t: &MapTransform,
    detail: Option<&SnapshotDetail>,
) {
    let plate: Vec<Pos2> = graph
        .plate()
        .vertices
        .iter()
        .map(|&p| t.to_screen(p))
        .collect();
    painter.add(Shape::convex_polygon(plate, palette::PLATE, Stroke::NONE));
    let rail_width = (t.px_per_mm * 14.0).clamp(1.5, 8.0);
    for (_, line) in &plan.edges {
        let points: Vec<Pos2> = line.iter().map(|&p| t.to_screen(p)).collect();
        painter.line(points, Stroke::new(rail_width, palette::TRACK));
    }
    let small = FontId::proportional(11.0);
    for node in graph.nodes().iter().filter(|n| n.has_buffer_stop) {
        let c = t.to_screen(node.pose.at);
        painter.rect_filled(
            Rect::from_center_size(c, Vec2::splat(rail_width * 2.0 + 4.0)),
            1.0,
            palette::BUFFER_STOP,
        );
    }
    let set: BTreeMap<_, _> = detail
        .map(|d| d.switches.iter().copied().collect())
        .unwrap_or_default();
    for id in graph.switch_ids() {
        let switch = graph.switch(id);
        let node = graph.node(switch.node);
        let c = t.to_screen(node.pose.at);
        if let Some(&leg) = set.get(&id)
            && let Some(end) = switch.leg(leg)
        {
            let edge = graph.edge(end.edge);
            let length = edge.length_mm();
            let from_start = matches!(end.end, crate::plan::EdgeEndKind::Start);
            let points: Vec<Pos2> = (0..=10)
                .map(|i| {
                    let along = SET_LEG_MM.min(length) * f64::from(i) / 10.0;
                    let s_mm = if from_start { along } else { length - along };
                    t.to_screen(
                        graph
                            .pose_at(TrackPos {
                                edge: end.edge,
                                s_mm,
                            })
                            .at,
                    )
                })
                .collect();
            painter.line(points, Stroke::new(rail_width + 2.0, palette::SET_LEG));
        }
        painter.circle_filled(c, rail_width + 1.5, palette::SWITCH);
        painter.text(
            c + Vec2::new(6.0, -6.0),
            Align2::LEFT_BOTTOM,
            &switch.name,
            small.clone(),
            palette::LABEL,
        );
    }
    for place in graph.places() {
        let pose = graph.pose_at(graph.track_position(place.track, place.s_mm).pos);
        let c = t.to_screen(pose.at);
        painter.circle_stroke(c, 3.0, Stroke::new(1.5, palette::PLACE));
        painter.text(
            c + Vec2::new(5.0, 4.0),
            Align2::LEFT_TOP,
            &place.name,
            small.clone(),
            palette::PLACE,
        );
    }
}

/// The edge stretch `lo..hi` as screen points.
fn stretch(graph: &TrackGraph, t: &MapTransform, edge: EdgeId, lo: f64, hi: f64) -> Vec<Pos2> {
    let length = graph.edge(edge).length_mm();
    let (lo, hi) = (lo.clamp(0.0, length), hi.clamp(0.0, length));
    let count = ((hi - lo) / DRAW_STEP_MM).ceil().max(1.0) as usize;
    (0..=count)
        .map(|i| {
            let s_mm = lo + (hi - lo) * i as f64 / count as f64;
            t.to_screen(graph.pose_at(TrackPos { edge, s_mm }).at)
        })
        .collect()
}

fn draw_locks(
    painter: &egui::Painter,
    graph: &TrackGraph,
    t: &MapTransform,
    detail: &SnapshotDetail,
) {
    let width = (t.px_per_mm * 30.0).clamp(4.0, 16.0);
    for lock in &detail.locks {
        let colour = palette::loco(lock.loco).gamma_multiply(0.35);
        painter.line(
            stretch(graph, t, lock.edge, lock.lo_s_mm, lock.hi_s_mm),
            Stroke::new(width, colour),
        );
    }
    for loco in &detail.locos {
        if let Some(eoa) = loco.end_of_authority {
            let pose = graph.pose_at(eoa);
            let c = t.to_screen(pose.at);
            let across = Vec2::new(
                -(pose.heading_rad.sin() as f32),
                -(pose.heading_rad.cos() as f32),
            );
            let half = width * 0.9;
            painter.line_segment(
                [c + across * half, c - across * half],
                Stroke::new(3.0, palette::loco(loco.loco)),
            );
            painter.text(
                c + across * (half + 2.0),
                Align2::CENTER_BOTTOM,
                format!("EoA {}", loco.loco.0),
                FontId::proportional(10.0),
                palette::loco(loco.loco),
            );
        }
    }
}

/// The previewed order's route, dashed in the locomotive's colour, so the operator sees where it
/// would go before dispatching it.
fn draw_preview(painter: &egui::Painter, graph: &TrackGraph, t: &MapTransform, state: &YardState) {
    let Some(Ok(preview)) = &state.preview else {
        return;
    };
    let colour = palette::loco(preview.loco);
    let width = (t.px_per_mm * 20.0).clamp(3.0, 10.0);
    for mv in &preview.moves {
        let points: Vec<Pos2> = mv
            .path
            .iter()
            .map(|&pos| t.to_screen(graph.pose_at(pos).at))
            .collect();
        painter.add(Shape::dashed_line(
            &points,
            Stroke::new(width, colour),
            width * 2.0,
            width,
        ));
        if let Some(&end) = points.last() {
            painter.circle_stroke(end, width * 1.5, Stroke::new(2.0, colour));
        }
    }
}

fn draw_wagons(
    painter: &egui::Painter,
    graph: &TrackGraph,
    t: &MapTransform,
    detail: &SnapshotDetail,
) {
    for wagon in &detail.wagons {
        let pose = graph.pose_at(wagon.pos);
        body(
            painter,
            t,
            pose.at,
            pose.heading_rad,
            wagon.length_mm,
            100.0,
            palette::WAGON,
            Color32::BLACK,
        );
    }
    for finding in &detail.findings {
        let c = t.to_screen(graph.pose_at(finding.pos).at);
        painter.circle_filled(c, 4.0, palette::FINDING);
    }
}

fn draw_fixes(painter: &egui::Painter, t: &MapTransform, state: &YardState, view: &MapView) {
    for ((system, _), trail) in &state.trails {
        if !view.shown.get(system).copied().unwrap_or(true) {
            continue;
        }
        let colour = palette::system(*system);
        let n = trail.len();
        for (i, fix) in trail.iter().enumerate() {
            let fade = 0.25 + 0.75 * (i + 1) as f32 / n as f32;
            painter.circle_filled(t.to_screen(fix.xy), 2.5, colour.gamma_multiply(fade));
        }
    }
}

fn draw_locos(
    painter: &egui::Painter,
    graph: &TrackGraph,
    t: &MapTransform,
    detail: &SnapshotDetail,
) {
    for state in &detail.fused {
        let pose = graph.pose_at(state.pos());
        let heading = match state.facing {
            Direction::Increasing => pose.heading_rad,
            Direction::Decreasing => pose.heading_rad + std::f64::consts::PI,
        };
        let (length, width) = detail
            .locos
            .iter()
            .find(|l| l.loco == state.loco)
            .map_or((300.0, 110.0), |l| (l.length_mm, l.width_mm));
        let colour = palette::loco(state.loco);
        let link_down = detail
            .locos
            .iter()
            .any(|l| l.loco == state.loco && l.link == crate::runtime::snapshot::LinkState::Down);
        body(
            painter,
            t,
            state.xy,
            heading,
            length,
            width,
            colour,
            if link_down {
                palette::WARNING
            } else {
                Color32::BLACK
            },
        );
        // The front: a notch at the facing end.
        let front = YardPoint::new(
            state.xy.x_mm + heading.cos() * length / 2.0,
            state.xy.y_mm + heading.sin() * length / 2.0,
        );
        painter.circle_filled(t.to_screen(front), 3.0, Color32::WHITE);
        ellipse(painter, t, state.xy, state.cov_xy, palette::ELLIPSE);
        painter.text(
            t.to_screen(state.xy) + Vec2::new(0.0, -14.0),
            Align2::CENTER_BOTTOM,
            loco_label(detail, state.loco),
            FontId::proportional(12.0),
            Color32::BLACK,
        );
        if link_down {
            painter.text(
                t.to_screen(state.xy) + Vec2::new(0.0, 14.0),
                Align2::CENTER_TOP,
                "link down",
                FontId::proportional(12.0),
                palette::WARNING,
            );
        }
    }
}

fn loco_label(detail: &SnapshotDetail, loco: LocoId) -> String {
    detail.locos.iter().find(|l| l.loco == loco).map_or_else(
        || format!("loco {}", loco.0),
        |l| format!("{} {}", loco.0, l.name),
    )
}

/// A box of `length` × `width` mm centred on `at`, its long side along `heading`.
#[allow(clippy::too_many_arguments)]
fn body(
    painter: &egui::Painter,
    t: &MapTransform,
    at: YardPoint,
    heading: f64,
    length: f64,
    width: f64,
    fill: Color32,
    edge: Color32,
) {
    let (c, s) = (heading.cos(), heading.sin());
    let corners = [(1.0, 1.0), (-1.0, 1.0), (-1.0, -1.0), (1.0, -1.0)].map(|(a, b)| {
        let (dx, dy) = (a * length / 2.0, b * width / 2.0);
        t.to_screen(YardPoint::new(
            at.x_mm + c * dx - s * dy,
            at.y_mm + s * dx + c * dy,
        ))
    });
    painter.add(Shape::convex_polygon(
        corners.to_vec(),
        fill,
        Stroke::new(1.0, edge),
    ));
}

/// The 95 % ellipse of `cov` about `at` (a degenerate covariance draws as a line).
fn ellipse(
    painter: &egui::Painter,
    t: &MapTransform,
    at: YardPoint,
    cov: crate::measure::Cov2,
    colour: Color32,
) {
    let (a, b, c) = (cov.xx_mm2, cov.xy_mm2, cov.yy_mm2);
    let mean = (a + c) / 2.0;
    let diff = (((a - c) / 2.0).powi(2) + b * b).sqrt();
    let (l1, l2) = ((mean + diff).max(0.0), (mean - diff).max(0.0));
    let angle = 0.5 * (2.0 * b).atan2(a - c);
    let (r1, r2) = ((l1 * CHI2_95_2D).sqrt(), (l2 * CHI2_95_2D).sqrt());
    if !(r1.is_finite() && r2.is_finite()) {
        return;
    }
    let points: Vec<Pos2> = (0..=48)
        .map(|i| {
            let phi = std::f64::consts::TAU * f64::from(i) / 48.0;
            let (x, y) = (r1 * phi.cos(), r2 * phi.sin());
            t.to_screen(YardPoint::new(
                at.x_mm + angle.cos() * x - angle.sin() * y,
                at.y_mm + angle.sin() * x + angle.cos() * y,
            ))
        })
        .collect();
    painter.line(points, Stroke::new(1.5, colour));
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn the_transform_goes_to_the_screen_and_back() {
        let rect = Rect::from_min_size(Pos2::new(10.0, 20.0), Vec2::new(800.0, 500.0));
        let (center, px_per_mm) = MapTransform::fit(
            rect,
            (YardPoint::new(0.0, 0.0), YardPoint::new(6200.0, 3600.0)),
        );
        let t = MapTransform {
            rect,
            center,
            px_per_mm,
        };
        let p = YardPoint::new(1234.0, 567.0);
        let back = t.to_yard(t.to_screen(p));
        assert!((back.x_mm - p.x_mm).abs() < 0.5 && (back.y_mm - p.y_mm).abs() < 0.5);
        // y up in the yard, down on the screen; the whole room inside the view.
        assert!(
            t.to_screen(YardPoint::new(0.0, 3600.0)).y < t.to_screen(YardPoint::new(0.0, 0.0)).y
        );
        assert!(rect.contains(t.to_screen(YardPoint::new(0.0, 0.0))));
        assert!(rect.contains(t.to_screen(YardPoint::new(6200.0, 3600.0))));
    }
}
