//! What a recording shows in Foxglove's 3-D panel without any set-up: the track plan, the
//! locomotives at their fused poses, the positioning systems' fixes, the cameras' poses and
//! intrinsics, and the events as log lines.
//!
//! Everything is in the `yard` frame (the plan's x, y on the plate, z up), converted from the
//! yard's millimetres to the metres Foxglove works in. Each topic's newest message alone draws its
//! whole picture (Foxglove shows only the newest message per topic after a seek): the plan is
//! written whole each time, the locomotives all at once per fusion tick.

use std::collections::BTreeMap;

use foxglove::schemas::{
    CameraCalibration, Color, CubePrimitive, CylinderPrimitive, LinePrimitive, Point3, Pose,
    Quaternion, SceneEntity, SceneUpdate, SpherePrimitive, TextPrimitive, Vector3, line_primitive,
};
use serde::Serialize;

use crate::fusion::FusedState;
use crate::geom::{Pose2, YardPoint};
use crate::io::recording::{Recorder, RecordingError, foxglove_time};
use crate::measure::{Cov2, LocoId, Measurement, MeasurementKind, SensorSystem};
use crate::plan::{Direction, EdgeEndKind, LegPosition, SwitchId, TrackGraph};
use crate::time::Timestamp;
use crate::vision::camera::{CameraModel, Distortion};

/// The frame every entity is drawn in, and the cameras' transforms' parent.
pub const YARD_FRAME: &str = "yard";
/// Millimetres per metre: the yard works in mm, Foxglove in m.
const MM_PER_M: f64 = 1000.0;
/// Spacing of the points an edge is drawn through: a 20 mm chord on the plan's tightest arcs
/// (about 600 mm radius) strays well under a millimetre from the arc.
pub const EDGE_STEP_MM: f64 = 20.0;
/// Drawn width of the track: G gauge, 45 mm between the rails.
const TRACK_WIDTH_MM: f64 = 45.0;
/// How far along its set leg a switch's highlight runs from the switch.
const SET_LEG_MM: f64 = 300.0;
/// A switch's marker: a disc this wide at the switch's node.
const SWITCH_MARKER_MM: f64 = 90.0;
/// A place's and a buffer stop's marker size.
const MARKER_MM: f64 = 40.0;
/// Labels beside the track, this far to the left of its centreline.
const LABEL_OFFSET_MM: f64 = 80.0;
/// Label size on screen (scale-invariant text), px.
const LABEL_FONT_PX: f64 = 14.0;
/// A locomotive's drawn width and the height its box is drawn to when the set-up gives none.
pub const LOCO_WIDTH_MM: f64 = 120.0;
/// The scale of a covariance's ellipse: √χ²(2 dof, 95 %), so the ellipse holds 95 % of the
/// locomotive's position probability.
const ELLIPSE_95_SIGMAS: f64 = 2.447_746_830_680_816;
/// The smallest drawn semi-axis of an ellipse or a fix (a degenerate covariance is still seen).
const MIN_SEMI_AXIS_MM: f64 = 2.0;
/// How long a fix stays drawn: its system's last second of fixes trails behind the locomotive.
const FIX_LIFETIME_S: i32 = 1;

/// The topic of the track plan's scene.
pub const PLAN_TOPIC: &str = "/scene/plan";
/// The topic of the locomotives' scene.
pub const LOCOS_TOPIC: &str = "/scene/locos";
/// The events as `foxglove.Log` lines.
pub const LOG_TOPIC: &str = "/yard/log";

/// `/scene/fixes/<system>`: a positioning system's fixes, one colour per system.
pub fn fixes_topic(system: SensorSystem) -> String {
    format!("/scene/fixes/{}", system.name())
}

/// `/lateral/<system>`: each fix's lateral deviation from the plan's nearest centreline.
pub fn lateral_topic(system: SensorSystem) -> String {
    format!("/lateral/{}", system.name())
}

/// `/camera/<name>/transform`: where the camera is in the yard (`foxglove.FrameTransform`).
pub fn camera_transform_topic(camera: &str) -> String {
    format!("/camera/{camera}/transform")
}

/// `/camera/<name>/calibration`: the camera's intrinsics (`foxglove.CameraCalibration`).
pub fn camera_calibration_topic(camera: &str) -> String {
    format!("/camera/{camera}/calibration")
}

/// A colour, opaque unless `a` says.
const fn rgba(r: f64, g: f64, b: f64, a: f64) -> Color {
    Color { r, g, b, a }
}

const TRACK_COLOUR: Color = rgba(0.55, 0.55, 0.58, 1.0);
const SET_LEG_COLOUR: Color = rgba(0.2, 0.85, 0.3, 1.0);
const SWITCH_COLOUR: Color = rgba(1.0, 0.6, 0.1, 1.0);
const BUFFER_STOP_COLOUR: Color = rgba(0.85, 0.15, 0.15, 1.0);
const PLACE_COLOUR: Color = rgba(0.3, 0.6, 1.0, 1.0);
const LABEL_COLOUR: Color = rgba(1.0, 1.0, 1.0, 1.0);
const LOCO_COLOUR: Color = rgba(0.15, 0.35, 0.9, 0.9);
const ELLIPSE_COLOUR: Color = rgba(0.4, 0.7, 1.0, 0.35);

/// The colour of a positioning system's fixes.
pub fn system_colour(system: SensorSystem) -> Color {
    match system {
        SensorSystem::Camera => rgba(0.1, 0.9, 0.4, 0.8),
        SensorSystem::Marvelmind => rgba(1.0, 0.3, 0.6, 0.8),
        SensorSystem::Odometry => rgba(0.9, 0.9, 0.2, 0.8),
    }
}

/// A point in metres from one in mm, at height `z_mm`.
fn point_m(at: YardPoint, z_mm: f64) -> Point3 {
    Point3 {
        x: at.x_mm / MM_PER_M,
        y: at.y_mm / MM_PER_M,
        z: z_mm / MM_PER_M,
    }
}

/// A pose in metres at `at` (height `z_mm`), turned `heading_rad` about +z.
fn pose_m(at: YardPoint, z_mm: f64, heading_rad: f64) -> Pose {
    let half = heading_rad / 2.0;
    let p = point_m(at, z_mm);
    Pose {
        position: Some(Vector3 {
            x: p.x,
            y: p.y,
            z: p.z,
        }),
        orientation: Some(Quaternion {
            x: 0.0,
            y: 0.0,
            z: half.sin(),
            w: half.cos(),
        }),
    }
}

fn size_m(x_mm: f64, y_mm: f64, z_mm: f64) -> Vector3 {
    Vector3 {
        x: x_mm / MM_PER_M,
        y: y_mm / MM_PER_M,
        z: z_mm / MM_PER_M,
    }
}

fn entity(id: String, t: foxglove::schemas::Timestamp) -> SceneEntity {
    SceneEntity {
        timestamp: Some(t),
        frame_id: YARD_FRAME.to_owned(),
        id,
        ..Default::default()
    }
}

fn line_strip(points: Vec<Point3>, colour: Color, width_mm: f64) -> LinePrimitive {
    LinePrimitive {
        r#type: line_primitive::Type::LineStrip as i32,
        pose: Some(pose_m(YardPoint::default(), 0.0, 0.0)),
        thickness: width_mm / MM_PER_M,
        scale_invariant: false,
        points,
        color: Some(colour),
        ..Default::default()
    }
}

fn label(at: YardPoint, text: String) -> TextPrimitive {
    TextPrimitive {
        pose: Some(pose_m(at, 20.0, 0.0)),
        billboard: true,
        font_size: LABEL_FONT_PX,
        scale_invariant: true,
        color: Some(LABEL_COLOUR),
        text,
    }
}

/// A point `offset_mm` to the left of the track at `pose`.
fn beside(pose: Pose2, offset_mm: f64) -> YardPoint {
    let normal = pose.tangent().left_normal();
    YardPoint {
        x_mm: pose.at.x_mm + normal.x * offset_mm,
        y_mm: pose.at.y_mm + normal.y * offset_mm,
    }
}

/// The track plan: one entity per edge (a line strip through its centreline, every
/// [`EDGE_STEP_MM`]), one per switch (a disc at its node, its name and set position, the first
/// [`SET_LEG_MM`] of its set leg highlighted), the buffer stops, and the tracks' and places'
/// names.
pub fn plan_scene(
    graph: &TrackGraph,
    switches_set: &BTreeMap<SwitchId, LegPosition>,
    t: foxglove::schemas::Timestamp,
) -> SceneUpdate {
    let mut entities = Vec::new();
    for id in graph.edge_ids() {
        let edge = graph.edge(id);
        let points = edge
            .geometry
            .sample(EDGE_STEP_MM)
            .into_iter()
            .map(|(_, pose)| point_m(pose.at, 0.0))
            .collect();
        let mut e = entity(format!("edge/{}", edge.name), t);
        e.lines
            .push(line_strip(points, TRACK_COLOUR, TRACK_WIDTH_MM));
        entities.push(e);
    }
    for id in graph.switch_ids() {
        let switch = graph.switch(id);
        let node = graph.node(switch.node);
        let set = switches_set.get(&id).copied();
        let mut e = entity(format!("switch/{}", switch.name), t);
        e.cylinders.push(CylinderPrimitive {
            pose: Some(pose_m(node.pose.at, 5.0, 0.0)),
            size: Some(size_m(SWITCH_MARKER_MM, SWITCH_MARKER_MM, 10.0)),
            bottom_scale: 1.0,
            top_scale: 1.0,
            color: Some(SWITCH_COLOUR),
        });
        let state = set.map_or("not set", LegPosition::name);
        e.texts.push(label(
            beside(node.pose, -LABEL_OFFSET_MM),
            format!("{} ({state})", switch.name),
        ));
        if let Some(end) = set.and_then(|position| switch.leg(position)) {
            let geometry = &graph.edge(end.edge).geometry;
            let length = geometry.length_mm().min(SET_LEG_MM);
            let (from, to) = match end.end {
                EdgeEndKind::Start => (0.0, length),
                EdgeEndKind::End => (geometry.length_mm() - length, geometry.length_mm()),
            };
            let count = (length / EDGE_STEP_MM).ceil().max(1.0) as usize;
            let points = (0..=count)
                .map(|i| {
                    let s = from + (to - from) * i as f64 / count as f64;
                    point_m(geometry.pose_at(s).at, 2.0)
                })
                .collect();
            e.lines
                .push(line_strip(points, SET_LEG_COLOUR, TRACK_WIDTH_MM * 1.2));
        }
        entities.push(e);
    }
    let mut stops = entity("buffer-stops".to_owned(), t);
    for node in graph.nodes().iter().filter(|n| n.has_buffer_stop) {
        stops.cubes.push(CubePrimitive {
            pose: Some(pose_m(node.pose.at, MARKER_MM / 2.0, node.pose.heading_rad)),
            size: Some(size_m(MARKER_MM / 2.0, TRACK_WIDTH_MM * 2.0, MARKER_MM)),
            color: Some(BUFFER_STOP_COLOUR),
        });
    }
    entities.push(stops);
    let mut labels = entity("labels".to_owned(), t);
    for track in graph.tracks() {
        let Some(id) = graph.track_named(&track.name) else {
            continue;
        };
        let middle = graph.track_position(id, track.length_mm / 2.0);
        labels.texts.push(label(
            beside(graph.pose_at(middle.pos), LABEL_OFFSET_MM),
            track.name.clone(),
        ));
    }
    for place in graph.places() {
        let at = graph.pose_at(graph.track_position(place.track, place.s_mm).pos);
        labels.spheres.push(SpherePrimitive {
            pose: Some(pose_m(at.at, 5.0, 0.0)),
            size: Some(size_m(MARKER_MM, MARKER_MM, MARKER_MM / 4.0)),
            color: Some(PLACE_COLOUR),
        });
        labels
            .texts
            .push(label(beside(at, -LABEL_OFFSET_MM), place.name.clone()));
    }
    entities.push(labels);
    SceneUpdate {
        deletions: Vec::new(),
        entities,
    }
}

/// An ellipse of a covariance: semi-axes (major, minor) at one sigma and the major axis's angle
/// from +x.
fn ellipse(cov: &Cov2) -> (f64, f64, f64) {
    let mean = (cov.xx_mm2 + cov.yy_mm2) / 2.0;
    let spread = (((cov.xx_mm2 - cov.yy_mm2) / 2.0).powi(2) + cov.xy_mm2.powi(2)).sqrt();
    let major = (mean + spread).max(0.0).sqrt();
    let minor = (mean - spread).max(0.0).sqrt();
    let angle = 0.5 * (2.0 * cov.xy_mm2).atan2(cov.xx_mm2 - cov.yy_mm2);
    (major, minor, angle)
}

/// A locomotive's size as drawn.
#[derive(Clone, Copy, Debug, PartialEq)]
pub struct LocoSize {
    pub length_mm: f64,
    pub height_mm: f64,
}

/// One locomotive at its fused state: a box of its size on the track's heading at the fused
/// position, its name above it, and the position covariance's 95 % ellipse on the floor.
pub fn loco_entity(
    state: &FusedState,
    heading_rad: f64,
    size: LocoSize,
    t: foxglove::schemas::Timestamp,
) -> SceneEntity {
    let mut e = entity(format!("loco-{}", state.loco.0), t);
    e.cubes.push(CubePrimitive {
        pose: Some(pose_m(state.xy, size.height_mm / 2.0, heading_rad)),
        size: Some(size_m(size.length_mm, LOCO_WIDTH_MM, size.height_mm)),
        color: Some(LOCO_COLOUR),
    });
    let (major, minor, angle) = ellipse(&state.cov_xy);
    let semi = |sigma: f64| (sigma * ELLIPSE_95_SIGMAS).max(MIN_SEMI_AXIS_MM);
    e.cylinders.push(CylinderPrimitive {
        pose: Some(pose_m(state.xy, 1.0, angle)),
        size: Some(size_m(2.0 * semi(major), 2.0 * semi(minor), 2.0)),
        bottom_scale: 1.0,
        top_scale: 1.0,
        color: Some(ELLIPSE_COLOUR),
    });
    let facing = match state.facing {
        Direction::Increasing => "",
        Direction::Decreasing => ", reversed",
    };
    let mut name = label(state.xy, format!("loco {}{facing}", state.loco.0));
    name.pose = Some(pose_m(state.xy, size.height_mm + 40.0, 0.0));
    e.texts.push(name);
    e
}

/// A fix of a positioning system as a sphere of its one-sigma ellipse, in its system's colour,
/// drawn for [`FIX_LIFETIME_NS`]; `None` for a measurement that is no position.
pub fn fix_entity(m: &Measurement, t: foxglove::schemas::Timestamp) -> Option<SceneEntity> {
    let MeasurementKind::Fix2d { xy, cov } = m.kind else {
        return None;
    };
    let id = format!(
        "loco-{}/{}-{}/{}",
        m.loco.0,
        m.sensor.system.name(),
        m.sensor.instance,
        m.t_capture.t_ns
    );
    let mut e = entity(id, t);
    e.lifetime = Some(foxglove::schemas::Duration::new(FIX_LIFETIME_S, 0));
    let (major, minor, angle) = ellipse(&cov);
    let semi = |sigma: f64| sigma.max(MIN_SEMI_AXIS_MM);
    e.spheres.push(SpherePrimitive {
        pose: Some(pose_m(xy, 0.0, angle)),
        size: Some(size_m(
            2.0 * semi(major),
            2.0 * semi(minor),
            2.0 * semi(minor),
        )),
        color: Some(system_colour(m.sensor.system)),
    });
    Some(e)
}

/// A fix's lateral deviation from the plan's nearest centreline, for plotting
/// (`/lateral/<system>`).
#[derive(Clone, Debug, PartialEq, Serialize, schemars::JsonSchema)]
pub struct LateralDeviation {
    pub t_capture: Timestamp,
    pub loco: LocoId,
    /// The sensor's instance within its system (a hedge's address, a camera's number).
    pub instance: u8,
    /// The nearest edge's name and the foot's position along it.
    pub edge: String,
    pub s_mm: f64,
    /// Positive to the left of the edge's direction of increasing s, mm.
    pub lateral_mm: f64,
}

/// The lateral deviation of a fix; `None` for a measurement that is no position.
pub fn lateral_deviation(graph: &TrackGraph, m: &Measurement) -> Option<LateralDeviation> {
    let MeasurementKind::Fix2d { xy, .. } = m.kind else {
        return None;
    };
    let projection = graph.project(xy)?;
    Some(LateralDeviation {
        t_capture: m.t_capture,
        loco: m.loco,
        instance: m.sensor.instance,
        edge: graph.edge(projection.pos.edge).name.clone(),
        s_mm: projection.pos.s_mm,
        lateral_mm: projection.lateral_mm,
    })
}

/// A camera's intrinsics as Foxglove's `CameraCalibration` for its images in frame `frame_id`:
/// K, the distortion by Foxglove's model names (OpenCV's order of coefficients), R the
/// identity, P = [K | 0].
pub fn camera_calibration(
    model: &CameraModel,
    frame_id: &str,
    t: foxglove::schemas::Timestamp,
) -> CameraCalibration {
    let i = &model.intrinsics;
    let (distortion_model, d) = match model.distortion {
        Distortion::None => ("plumb_bob", vec![0.0; 5]),
        Distortion::BrownConrady { .. } => ("plumb_bob", model.distortion.coefficients()),
        Distortion::Rational { .. } => ("rational_polynomial", model.distortion.coefficients()),
        Distortion::KannalaBrandt { .. } => ("kannala_brandt", model.distortion.coefficients()),
    };
    CameraCalibration {
        timestamp: Some(t),
        frame_id: frame_id.to_owned(),
        width: i.width_px,
        height: i.height_px,
        distortion_model: distortion_model.to_owned(),
        d,
        k: vec![i.fx_px, 0.0, i.cx_px, 0.0, i.fy_px, i.cy_px, 0.0, 0.0, 1.0],
        r: vec![1.0, 0.0, 0.0, 0.0, 1.0, 0.0, 0.0, 0.0, 1.0],
        p: vec![
            i.fx_px, 0.0, i.cx_px, 0.0, 0.0, i.fy_px, i.cy_px, 0.0, 0.0, 0.0, 1.0, 0.0,
        ],
    }
}

/// The recorder's 3-D view of a run: the plan with its switches as last set, the locomotives'
/// sizes.
pub(super) struct Scene {
    switches_set: BTreeMap<SwitchId, LegPosition>,
    sizes: BTreeMap<LocoId, LocoSize>,
}

/// The size drawn for a locomotive the set-up does not describe.
const DEFAULT_SIZE: LocoSize = LocoSize {
    length_mm: 400.0,
    height_mm: 150.0,
};

impl Scene {
    pub fn new(sizes: BTreeMap<LocoId, LocoSize>) -> Self {
        Self {
            switches_set: BTreeMap::new(),
            sizes,
        }
    }

    /// Writes the plan's scene at `t`.
    pub fn write_plan<W: std::io::Write + std::io::Seek>(
        &self,
        recorder: &mut Recorder<W>,
        graph: &TrackGraph,
        t: Timestamp,
    ) -> Result<(), RecordingError> {
        let stamp = foxglove_time(PLAN_TOPIC, t)?;
        recorder.scene_update(PLAN_TOPIC, t, &plan_scene(graph, &self.switches_set, stamp))
    }

    /// Notes a switch set to `position`; whether that changed it (then the plan is written again).
    pub fn set_switch(&mut self, switch: SwitchId, position: LegPosition) -> bool {
        self.switches_set.insert(switch, position) != Some(position)
    }

    /// Writes the locomotives of `states` (one fusion tick's) at `t`.
    pub fn write_locos<W: std::io::Write + std::io::Seek>(
        &self,
        recorder: &mut Recorder<W>,
        graph: &TrackGraph,
        t: Timestamp,
        states: &[&FusedState],
    ) -> Result<(), RecordingError> {
        let stamp = foxglove_time(LOCOS_TOPIC, t)?;
        let entities = states
            .iter()
            .map(|state| {
                let size = self.sizes.get(&state.loco).copied().unwrap_or(DEFAULT_SIZE);
                let heading = graph.pose_at(state.pos()).heading_rad;
                loco_entity(state, heading, size, stamp)
            })
            .collect();
        recorder.scene_update(
            LOCOS_TOPIC,
            t,
            &SceneUpdate {
                deletions: Vec::new(),
                entities,
            },
        )
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn an_ellipse_has_the_covariances_axes() {
        let (major, minor, angle) = ellipse(&Cov2 {
            xx_mm2: 400.0,
            xy_mm2: 0.0,
            yy_mm2: 25.0,
        });
        assert!((major - 20.0).abs() < 1e-12 && (minor - 5.0).abs() < 1e-12);
        assert!(angle.abs() < 1e-12);
        // Turned by 45°: equal variances and a positive covariance.
        let (major, minor, angle) = ellipse(&Cov2 {
            xx_mm2: 212.5,
            xy_mm2: 187.5,
            yy_mm2: 212.5,
        });
        assert!(
            (major - 20.0).abs() < 1e-9 && (minor - 5.0).abs() < 1e-9,
            "{major} {minor}"
        );
        assert!((angle - std::f64::consts::FRAC_PI_4).abs() < 1e-12);
    }
}
