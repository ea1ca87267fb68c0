//! What an observer sees of a run: [`RuntimeSnapshot`], every [`super::SNAPSHOT_PERIOD`].
//!
//! The progress bar needs the time and the moves; a GUI needs the yard as it stands
//! ([`SnapshotDetail`]): the fused states, the newest fixes of each system, the switches, locks and
//! authorities, the wagons, the links, the cameras' previews and the health figures. The detail is
//! built only for an observer that asks for it ([`super::Observer::wants_detail`]), at the snapshot
//! rate, and building it never changes the run.

use std::sync::Arc;

use firmware_bridge::protocol::{AtoState, LocoStatus};

use crate::fusion::FusedState;
use crate::geom::YardPoint;
use crate::measure::{Cov2, LocoId, Measurement, MeasurementKind, SensorId};
use crate::orders::footprint::LockItem;
use crate::orders::interlocking::SwitchState;
use crate::orders::{Dispatcher, ParkedWagon, StopRecord};
use crate::plan::{EdgeId, LegPosition, SwitchId, TrackGraph, TrackPos};
use crate::sim::TruthSample;
use crate::time::{Duration, Timestamp};

/// The runtime's state at one instant, as observers see it.
#[derive(Clone, Debug, PartialEq)]
pub struct RuntimeSnapshot {
    pub t: Timestamp,
    /// The run stops here at the latest.
    pub end: Timestamp,
    pub moves_total: usize,
    pub moves_completed: usize,
    /// Ground truth of every locomotive (simulation only), sorted by id.
    pub truth: Vec<TruthSample>,
    /// The latest status each locomotive's bridge reported, sorted by id.
    pub bridges: Vec<LocoStatus>,
    /// The yard in full, for an observer that asked for it.
    pub detail: Option<Arc<SnapshotDetail>>,
}

/// The yard at one instant, as the operator's views show it.
#[derive(Clone, Debug, Default, PartialEq)]
pub struct SnapshotDetail {
    /// The newest fused state of each locomotive, sorted by id.
    pub fused: Vec<FusedState>,
    /// The position fixes that arrived since the previous snapshot, every system's, in arrival
    /// order.
    pub fixes: Vec<FixMark>,
    /// Each switch's position as the interlocking last set it (switches never set are left out).
    pub switches: Vec<(SwitchId, LegPosition)>,
    /// What each locomotive holds locked: its route ahead and the track under it.
    pub locks: Vec<LockedStretch>,
    /// Per locomotive: its order under way, its authority, its link.
    pub locos: Vec<LocoDetail>,
    /// The wagons where they stand.
    pub wagons: Vec<WagonMark>,
    /// Each ceiling camera's newest frame as a preview, with what its pipeline saw.
    pub cameras: Vec<CameraDetail>,
    /// Each positioning system's figures so far.
    pub health: Vec<SystemHealth>,
    /// Events since the previous snapshot, as the log shows them.
    pub events: Vec<(Timestamp, String)>,
    /// The file the run records to, if it records.
    pub recording: Option<String>,
    /// The calibration files the run uses, and how old each is.
    pub calibration: Vec<CalibrationFile>,
    /// Marks of the on-board inspection modules on the track (none until they run).
    pub findings: Vec<FindingMark>,
    /// A replay's recording as a whole: its span and its events, for the timeline (replay only;
    /// shared by every snapshot of the replay).
    pub timeline: Option<Arc<Timeline>>,
    /// How a replay plays (replay only).
    pub playback: Option<Playback>,
}

/// A recording's span on the run clock and its events, the marks of a replay's timeline.
#[derive(Clone, Debug, Default, PartialEq)]
pub struct Timeline {
    pub start: Timestamp,
    pub end: Timestamp,
    /// Every event in words, sorted by time.
    pub marks: Vec<(Timestamp, String)>,
}

/// How a replay plays.
#[derive(Clone, Copy, Debug, PartialEq)]
pub struct Playback {
    /// Recording seconds per wall second (¼ to 20).
    pub speed: f64,
    pub playing: bool,
}

/// One position fix of a positioning system, where it was measured.
#[derive(Clone, Copy, Debug, PartialEq)]
pub struct FixMark {
    pub loco: LocoId,
    pub sensor: SensorId,
    pub t_capture: Timestamp,
    pub xy: YardPoint,
    pub cov: Cov2,
}

impl FixMark {
    /// The fix a measurement carries, if it is a position fix.
    pub fn of(m: &Measurement) -> Option<FixMark> {
        match m.kind {
            MeasurementKind::Fix2d { xy, cov } => Some(FixMark {
                loco: m.loco,
                sensor: m.sensor,
                t_capture: m.t_capture,
                xy,
                cov,
            }),
            MeasurementKind::Odometry { .. } => None,
        }
    }
}

/// A stretch of one edge a locomotive holds.
#[derive(Clone, Copy, Debug, PartialEq)]
pub struct LockedStretch {
    pub loco: LocoId,
    pub edge: EdgeId,
    pub lo_s_mm: f64,
    pub hi_s_mm: f64,
}

/// How a locomotive's link stands.
#[derive(Clone, Copy, Debug, PartialEq, Eq)]
pub enum LinkState {
    /// The session is up and the bridge was heard within the link's timeout.
    Up,
    /// Connecting, or the handshake under way.
    Connecting,
    /// Not heard for longer than the timeout, or the connection lost.
    Down,
}

impl LinkState {
    pub fn name(self) -> &'static str {
        match self {
            LinkState::Up => "up",
            LinkState::Connecting => "connecting",
            LinkState::Down => "down",
        }
    }
}

/// One locomotive as the controller sees it.
#[derive(Clone, Debug, PartialEq)]
pub struct LocoDetail {
    pub loco: LocoId,
    pub name: String,
    pub length_mm: f64,
    pub width_mm: f64,
    /// The order under way and its move, if any.
    pub order: Option<u32>,
    pub move_index: Option<u32>,
    /// The order is cancelled and the train not yet reported standing.
    pub cancelling: bool,
    /// Where the order takes it (a place's name, or a track position).
    pub destination: Option<String>,
    pub ato: Option<AtoState>,
    pub speed_mm_per_s: Option<f64>,
    /// The end of authority granted, on the track.
    pub end_of_authority: Option<TrackPos>,
    /// Along the move still to run to its stop, mm.
    pub to_go_mm: Option<f64>,
    /// The last stop's error against its stopping point (the truth's in simulation, the fused
    /// state's live), mm.
    pub last_stop_error_mm: Option<f64>,
    pub link: LinkState,
    /// The link's round trip (a message written to the bridge's answer naming it), when measured.
    pub round_trip: Option<Duration>,
    /// The longest the bridge was not heard, so far.
    pub longest_silence: Duration,
}

/// Older than this, a calibration file is highlighted: the cameras or the beacons may have been
/// moved since it was made.
pub const CALIBRATION_WARN_AGE: Duration = Duration::from_ms(30 * 24 * 3600 * 1000);

/// A calibration file the run uses, by name, and how old it is.
#[derive(Clone, Debug, PartialEq)]
pub struct CalibrationFile {
    pub name: String,
    pub age: CalibrationAge,
}

/// How old a calibration file is.
#[derive(Clone, Debug, PartialEq)]
pub enum CalibrationAge {
    /// The simulated yard's own, built into the program.
    BuiltIn,
    /// Since it last changed on disk.
    Since(Duration),
    /// Its time cannot be had, and why.
    Unknown(String),
}

impl CalibrationFile {
    /// Whether the operator should look at it: older than [`CALIBRATION_WARN_AGE`], or of an
    /// unknown age.
    pub fn needs_a_look(&self) -> bool {
        match &self.age {
            CalibrationAge::BuiltIn => false,
            CalibrationAge::Since(age) => *age > CALIBRATION_WARN_AGE,
            CalibrationAge::Unknown(_) => true,
        }
    }
}

/// A wagon on the track.
#[derive(Clone, Debug, PartialEq)]
pub struct WagonMark {
    pub name: String,
    /// Its centre.
    pub pos: TrackPos,
    pub length_mm: f64,
}

/// A ceiling camera's newest frame and what its pipeline made of it.
#[derive(Clone, Debug, PartialEq)]
pub struct CameraDetail {
    pub name: String,
    /// The frame, downscaled, grey, row-major.
    pub preview: GrayPreview,
    /// The foreground mask at the preview's size (0 or 255), if the pipeline made one.
    pub mask: Option<GrayPreview>,
    /// The blobs, in full-resolution pixels (scale them by `preview.scale`).
    pub blobs: Vec<BlobMark>,
    /// The frame's full size, px.
    pub width_px: u32,
    pub height_px: u32,
    pub frames: u64,
    pub dropped: u64,
    pub rate_hz: f64,
    /// The pipeline's time for the newest frame, on the wall clock.
    pub processing: Duration,
}

/// A small grey image.
#[derive(Clone, Debug, Default, PartialEq)]
pub struct GrayPreview {
    pub width_px: u32,
    pub height_px: u32,
    /// Preview pixels per full-resolution pixel.
    pub scale: f64,
    pub pixels: Vec<u8>,
}

/// A blob one camera saw.
#[derive(Clone, Copy, Debug, PartialEq)]
pub struct BlobMark {
    /// Left, top, width, height, px.
    pub rect_px: [u32; 4],
    pub centroid_px: [f64; 2],
    /// The locomotive it was taken for, if any.
    pub loco: Option<LocoId>,
    /// Whether it became a fix.
    pub fixed: bool,
}

/// A positioning system's figures so far.
#[derive(Clone, Debug, PartialEq, serde::Serialize, serde::Deserialize, schemars::JsonSchema)]
pub struct SystemHealth {
    /// The system's name as the reports give it (`marvelmind`, `camera`, `fused`).
    pub system: String,
    pub fixes: u64,
    pub rate_hz: f64,
    pub longest_gap: Duration,
    /// Capture to fusion, median, when known.
    pub latency: Option<Duration>,
    /// Refusals by reason (the pre-filter's, fusion's gating), with their counts.
    pub rejections: Vec<(String, u64)>,
    /// Something the operator should look at (no fixes for a while, a device lost).
    pub warning: Option<String>,
}

/// An on-board inspection module's finding on the track.
#[derive(Clone, Debug, PartialEq)]
pub struct FindingMark {
    pub pos: TrackPos,
    pub what: String,
}

/// A locomotive as the controller knows it, for [`ControllerView::detail`].
pub struct ControlledLoco<'a> {
    pub loco: LocoId,
    pub name: &'a str,
    pub length_mm: f64,
    pub status: Option<&'a LocoStatus>,
    pub link: LinkState,
    pub round_trip: Option<Duration>,
    pub longest_silence: Duration,
}

/// The controller's side of a snapshot: its interlocking, dispatcher and wagons, the same for a
/// simulated and a live run.
pub struct ControllerView<'a> {
    pub graph: &'a TrackGraph,
    pub dispatcher: &'a Dispatcher,
    pub wagons: &'a [ParkedWagon],
}

/// The width the map draws a locomotive with (the lab's G-gauge locomotives), mm.
pub const LOCO_WIDTH_MM: f64 = 110.0;

impl ControllerView<'_> {
    /// Fills the switches, locks, locomotives and wagons of `detail`.
    pub fn detail<'l>(
        &self,
        locos: impl IntoIterator<Item = ControlledLoco<'l>>,
        detail: &mut SnapshotDetail,
    ) {
        let interlocking = self.dispatcher.interlocking();
        detail.switches = self
            .graph
            .switch_ids()
            .filter_map(|id| interlocking.position(id).map(|leg| (id, leg)))
            .collect();
        detail.wagons = self
            .wagons
            .iter()
            .map(|w| WagonMark {
                name: w.name.clone(),
                pos: w.pos,
                length_mm: w.length_mm,
            })
            .collect();
        detail.locks.clear();
        detail.locos.clear();
        for l in locos {
            for unit in interlocking.held_by(l.loco) {
                if let LockItem::Track(span) = &unit.item {
                    detail.locks.push(LockedStretch {
                        loco: l.loco,
                        edge: span.edge,
                        lo_s_mm: span.lo_s_mm,
                        hi_s_mm: span.hi_s_mm,
                    });
                }
            }
            let current = self.dispatcher.current_move(l.loco);
            let eoa_mm = self.dispatcher.granted_eoa_mm(l.loco);
            let status_on_move = l.status.filter(|s| {
                current.is_some_and(|(order, index, _)| {
                    s.order == Some(order) && s.move_index == Some(index)
                })
            });
            let last_stop = self
                .dispatcher
                .stops()
                .iter()
                .rev()
                .find(|s| s.loco == l.loco);
            detail.locos.push(LocoDetail {
                loco: l.loco,
                name: l.name.to_owned(),
                length_mm: l.length_mm,
                width_mm: LOCO_WIDTH_MM,
                order: current.map(|(order, _, _)| order),
                move_index: current.map(|(_, index, _)| index),
                cancelling: self.dispatcher.is_cancelling(l.loco),
                destination: current.map(|(_, _, mv)| mv.target.clone()),
                ato: l.status.map(|s| s.state),
                speed_mm_per_s: l.status.map(|s| s.speed_mm_per_s),
                end_of_authority: current
                    .zip(eoa_mm)
                    .map(|((_, _, mv), eoa)| mv.route.pos_at(self.graph, eoa).pos),
                to_go_mm: current
                    .zip(status_on_move)
                    .map(|((_, _, mv), s)| (mv.stop_mm - s.along_mm).max(0.0)),
                last_stop_error_mm: last_stop.map(StopRecord::error_mm),
                link: l.link,
                round_trip: l.round_trip,
                longest_silence: l.longest_silence,
            });
        }
    }
}
