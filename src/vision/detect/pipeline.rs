//! The per-frame camera pipeline (pure): a grey frame in, locomotive fixes in the yard out.
//!
//! # Stages
//!
//! 1. **Foreground** ([`FastBackground`]): one running Gaussian per cell of a reduced grid, only
//!    in the track corridor (cells whose ray passes near a centreline at any height a body
//!    reaches), against an illumination gain estimated every frame, so lighting drift makes no
//!    foreground. Cells under a locomotive's last box are not learnt: a locomotive that stands
//!    still stays foreground.
//! 2. **Blobs** ([`crate::vision::detect::blobs`]): opening then closing of the coarse mask, 8-connected
//!    components, area and shape limits from the bodies' sizes on the plate. Every frame the
//!    whole corridor is searched: a lost locomotive or a new object is found on the next frame.
//! 3. **Refine**: full-resolution soft membership in each blob's box (sub-pixel edges from the
//!    contrast of the edge pixels), its weighted centroid.
//! 4. **Locate** ([`crate::vision::detect::position`]): the centroid's ray at mid-body height gives a
//!    rough place; the plan gives the track's heading there; [`associate`] takes wagons (known
//!    obstacles) out and gives each locomotive the candidate nearest its prediction; the body's
//!    silhouette model then turns the centroid into the body's centre (the seed's centroids drifted
//!    with perspective because they took the plate plane), with its covariance.
//!
//! A blob that touches the image border is left out: part of its body is not seen, so its
//! centroid is not its body's.
//!
//! [`CameraPipeline::process`] takes a [`StageClock`] that the caller laps after each stage: the
//! runtime times stages with its clock, pure code never reads one.

use std::sync::Arc;

use image::GrayImage;

use crate::geom::YardPoint;
use crate::measure::{Cov2, LocoId, Measurement, MeasurementKind, SensorId};
use crate::plan::TrackGraph;
use crate::time::{Duration, Timestamp};
use crate::vision::camera::{CameraModel, Pose};
use crate::vision::detect::background::{
    BackgroundError, FastBackground, FastBackgroundOptions, PixelRect, SoftMembership,
};
use crate::vision::detect::blobs::{Blob, BlobError, BlobLimits, Mask, Roi, weighted_shape};
use crate::vision::detect::position::{
    Assignment, BodyBox, Candidate, FixNoise, PositionError, Prediction, associate, corridor_cells,
    locate_body, yard_at_height,
};

/// The stages a frame goes through, in order.
#[derive(Clone, Copy, Debug, PartialEq, Eq, PartialOrd, Ord, Hash)]
pub enum Stage {
    Decode,
    Foreground,
    Blobs,
    Refine,
    Locate,
}

impl Stage {
    pub const ALL: [Stage; 5] = [
        Stage::Decode,
        Stage::Foreground,
        Stage::Blobs,
        Stage::Refine,
        Stage::Locate,
    ];

    pub fn name(self) -> &'static str {
        match self {
            Stage::Decode => "decode",
            Stage::Foreground => "foreground",
            Stage::Blobs => "blobs",
            Stage::Refine => "refine",
            Stage::Locate => "locate",
        }
    }
}

/// Told when each stage ends; the runtime's implementation reads its clock.
pub trait StageClock {
    fn lap(&mut self, stage: Stage);
}

/// A stage clock that keeps no time.
#[derive(Clone, Copy, Debug, Default)]
pub struct NoStageClock;

impl StageClock for NoStageClock {
    fn lap(&mut self, _stage: Stage) {}
}

/// Corridor half width around a centreline: the body's half width, plus what its side shows of
/// it towards the image edge, plus its soft shadow.
pub const DEFAULT_CORRIDOR_HALF_WIDTH_MM: f64 = 160.0;
/// Radius, in cells, of the opening and closing of the coarse mask.
pub const DEFAULT_MORPHOLOGY_RADIUS_CELLS: usize = 1;
/// Pixels added around a blob's cells for the full-resolution refinement.
pub const DEFAULT_ROI_MARGIN_PX: u32 = 6;
/// Distance from the prediction within which a locomotive takes a candidate.
pub const DEFAULT_GATE_MM: f64 = 150.0;
/// Gate of a locomotive not seen for [`LOST_AFTER`], or not yet: anywhere in the yard.
pub const LOST_GATE_MM: f64 = 10_000.0;
/// A locomotive unseen this long is searched for everywhere.
pub const LOST_AFTER: Duration = Duration::from_ms(500);
/// Standard deviation of a refined centroid, px (the edges' noise over a blob's perimeter).
pub const DEFAULT_CENTROID_SIGMA_PX: f64 = 0.15;
/// Calibration uncertainty on the plate when the calibration does not state one, mm.
pub const DEFAULT_CALIBRATION_SIGMA_MM: f64 = 2.0;
/// Largest accepted distance, px, between the silhouette model's centroid and the measured one.
pub const MAX_LOCATE_RESIDUAL_PX: f64 = 0.5;
/// A blob whose cells come this close to the image border is cut off by it.
const BORDER_CELLS: usize = 1;
/// Area limits relative to the smallest and the largest body seen straight from above.
const MIN_AREA_FRACTION: f64 = 0.3;
const MAX_AREA_FACTOR: f64 = 6.0;
/// Elongation of a blob (length over width) beyond which it is not a body.
const MAX_ELONGATION: f64 = 12.0;

/// A locomotive as the pipeline knows it.
#[derive(Clone, Copy, Debug, PartialEq)]
pub struct LocoBody {
    pub loco: LocoId,
    pub body: BodyBox,
    /// Where the locomotive stands when the run starts (the dispatcher knows it).
    pub start: YardPoint,
    /// Its top speed: how far it can have gone since it was last known.
    pub max_speed_mm_per_s: f64,
}

/// Where the rest of the system last knew a locomotive (another camera's fix, later the fused
/// state): a lost locomotive is looked for around it.
#[derive(Clone, Copy, Debug, PartialEq)]
pub struct LocoHint {
    pub loco: LocoId,
    pub xy: YardPoint,
    pub t: Timestamp,
}

/// A wagon standing where the yard knows it: a blob on its footprint is the wagon.
#[derive(Clone, Copy, Debug, PartialEq)]
pub struct KnownWagon {
    pub xy: YardPoint,
    /// Its long axis, rad (either way).
    pub heading_rad: f64,
    pub half_length_mm: f64,
    pub half_width_mm: f64,
}

impl KnownWagon {
    /// Whether `p` lies on the footprint, widened by [`WAGON_MARGIN_MM`].
    pub fn covers(&self, p: YardPoint) -> bool {
        let (sin, cos) = self.heading_rad.sin_cos();
        let (dx, dy) = (p.x_mm - self.xy.x_mm, p.y_mm - self.xy.y_mm);
        let along = dx * cos + dy * sin;
        let across = -dx * sin + dy * cos;
        along.abs() <= self.half_length_mm + WAGON_MARGIN_MM
            && across.abs() <= self.half_width_mm + WAGON_MARGIN_MM
    }
}

/// Margin around a wagon's footprint within which a blob's rough place is taken for the wagon
/// (the rough place is at the locomotives' mid height, a wagon's roof is lower).
pub const WAGON_MARGIN_MM: f64 = 40.0;

/// How one camera's pipeline is set up.
#[derive(Clone, Debug, PartialEq)]
pub struct CameraPipelineConfig {
    /// Which camera: the measurements' sensor.
    pub sensor: SensorId,
    /// The calibrated camera at the resolution of the frames the pipeline gets.
    pub model: CameraModel,
    pub pose: Pose,
    pub background: FastBackgroundOptions,
    pub corridor_half_width_mm: f64,
    pub morphology_radius_cells: usize,
    pub roi_margin_px: u32,
    pub noise: FixNoise,
    pub gate_mm: f64,
    /// Time from capture until the fix reaches the controller, added to `t_arrival`.
    pub latency: Duration,
}

impl CameraPipelineConfig {
    /// The defaults for a calibrated camera.
    pub fn new(sensor: SensorId, model: CameraModel, pose: Pose, noise: FixNoise) -> Self {
        Self {
            sensor,
            model,
            pose,
            background: FastBackgroundOptions::default(),
            corridor_half_width_mm: DEFAULT_CORRIDOR_HALF_WIDTH_MM,
            morphology_radius_cells: DEFAULT_MORPHOLOGY_RADIUS_CELLS,
            roi_margin_px: DEFAULT_ROI_MARGIN_PX,
            noise,
            gate_mm: DEFAULT_GATE_MM,
            latency: Duration::ZERO,
        }
    }
}

/// Why a pipeline could not be set up or could not take a frame.
#[derive(Debug, thiserror::Error)]
pub enum PipelineError {
    #[error("background model: {0}")]
    Background(#[from] BackgroundError),
    #[error("blobs: {0}")]
    Blobs(#[from] BlobError),
    #[error("track corridor: {0}")]
    Corridor(#[from] PositionError),
    #[error("no locomotive to look for")]
    NoLocos,
}

/// One locomotive fix from one frame.
#[derive(Clone, Copy, Debug, PartialEq)]
pub struct CameraFix {
    pub loco: LocoId,
    pub xy: YardPoint,
    pub cov: Cov2,
    /// The refined blob centroid, px.
    pub centroid_px: [f64; 2],
    /// The blob's full-resolution area, px.
    pub area_px: f64,
    /// Distance left between the silhouette model's centroid and the measured one, px.
    pub residual_px: f64,
}

/// A blob the pipeline saw, whatever it turned out to be (for observers and the GUI).
#[derive(Clone, Copy, Debug, PartialEq)]
pub struct SeenBlob {
    pub rect: PixelRect,
    pub centroid_px: [f64; 2],
    pub rough_xy: YardPoint,
    pub kind: BlobKind,
}

#[derive(Clone, Copy, Debug, PartialEq, Eq)]
pub enum BlobKind {
    Loco(LocoId),
    Wagon,
    /// Neither a locomotive nor a known wagon.
    Unknown,
    /// Cut off by the image border.
    AtBorder,
}

/// What one frame gave.
#[derive(Clone, Debug, Default, PartialEq)]
pub struct FrameDetections {
    pub t_capture: Timestamp,
    /// The background model still trains: nothing is detected.
    pub training: bool,
    /// Foreground cells of the coarse pass.
    pub foreground_cells: usize,
    pub blobs: Vec<SeenBlob>,
    pub fixes: Vec<CameraFix>,
}

#[derive(Clone, Copy, Debug)]
struct Track {
    loco: LocoId,
    body: BodyBox,
    max_speed_mm_per_s: f64,
    /// Where it was last known to anyone, and when.
    known: LocoHint,
    xy: YardPoint,
    velocity_mm_per_s: [f64; 2],
    seen: Option<Timestamp>,
    rect: Option<PixelRect>,
}

impl Track {
    /// Where the locomotive should be at `t` if it was seen lately; `None` when it is lost or was
    /// never seen by this camera.
    fn prediction(&self, t: Timestamp, gate_mm: f64) -> Option<Prediction> {
        let seen = self.seen.filter(|&seen| t - seen <= LOST_AFTER)?;
        let dt = (t - seen).as_secs_f64();
        let [vx, vy] = self.velocity_mm_per_s;
        Some(Prediction {
            loco: self.loco,
            xy: YardPoint::new(self.xy.x_mm + vx * dt, self.xy.y_mm + vy * dt),
            gate_mm,
        })
    }

    fn update(&mut self, t: Timestamp, xy: YardPoint, rect: PixelRect) {
        if let Some(seen) = self.seen {
            let dt = (t - seen).as_secs_f64();
            if dt > 0.0 && t - seen <= LOST_AFTER {
                self.velocity_mm_per_s =
                    [(xy.x_mm - self.xy.x_mm) / dt, (xy.y_mm - self.xy.y_mm) / dt];
            } else {
                self.velocity_mm_per_s = [0.0, 0.0];
            }
        }
        self.xy = xy;
        self.seen = Some(t);
        self.rect = Some(rect);
        self.known = LocoHint {
            loco: self.loco,
            xy,
            t,
        };
    }
}

/// One camera's pipeline and its tracking state.
pub struct CameraPipeline {
    config: CameraPipelineConfig,
    graph: Arc<TrackGraph>,
    background: FastBackground,
    limits: BlobLimits,
    tracks: Vec<Track>,
    wagons: Vec<KnownWagon>,
    /// The mid height of the bodies, for the rough place of a blob.
    rough_height_mm: f64,
    /// A candidate this close to a tracked locomotive is not another, lost one.
    exclusion_mm: f64,
    membership: SoftMembership,
}

impl CameraPipeline {
    /// A pipeline for `locos` on `graph`, with `wagons` standing where the yard knows them.
    ///
    /// # Errors
    ///
    /// [`PipelineError`] for options the background model refuses, a corridor that cannot be
    /// computed, or no locomotive.
    pub fn new(
        config: CameraPipelineConfig,
        graph: Arc<TrackGraph>,
        locos: &[LocoBody],
        wagons: &[KnownWagon],
    ) -> Result<Self, PipelineError> {
        let Some(tallest) = locos.iter().map(|l| l.body.top_mm).reduce(f64::max) else {
            return Err(PipelineError::NoLocos);
        };
        let step_px = config.background.step_px;
        let corridor = corridor_cells(
            &config.model,
            &config.pose,
            &graph,
            step_px,
            config.corridor_half_width_mm,
            [0.0, tallest],
        )?;
        let intrinsics = &config.model.intrinsics;
        let background = FastBackground::new(
            intrinsics.width_px,
            intrinsics.height_px,
            config.background,
            Some(corridor.inside),
        )?;
        let limits = blob_limits(&config, locos, wagons);
        let rough_height_mm =
            locos.iter().map(|l| l.body.mid_height_mm()).sum::<f64>() / locos.len() as f64;
        Ok(Self {
            tracks: locos
                .iter()
                .map(|l| Track {
                    loco: l.loco,
                    body: l.body,
                    xy: l.start,
                    velocity_mm_per_s: [0.0, 0.0],
                    seen: None,
                    max_speed_mm_per_s: l.max_speed_mm_per_s,
                    known: LocoHint {
                        loco: l.loco,
                        xy: l.start,
                        t: Timestamp::ZERO,
                    },
                    rect: None,
                })
                .collect(),
            wagons: wagons.to_vec(),
            config,
            graph,
            background,
            limits,
            rough_height_mm,
            exclusion_mm: locos.iter().map(|l| l.body.length_mm).fold(0.0, f64::max),
            membership: SoftMembership::default(),
        })
    }

    pub fn config(&self) -> &CameraPipelineConfig {
        &self.config
    }

    /// The coarse foreground of the last frame (for observers and the GUI).
    pub fn coarse_mask(&self) -> &crate::vision::detect::background::CoarseMask {
        self.background.mask()
    }

    /// Whether the background model has finished training.
    pub fn is_trained(&self) -> bool {
        self.background.is_trained()
    }

    /// Runs one frame captured at `t_capture` through the stages, lapping `clock` after each
    /// (the decode stage is the caller's). `hints` say where the rest of the system last knew each
    /// locomotive.
    ///
    /// # Errors
    ///
    /// [`PipelineError::Background`] for a frame of the wrong size.
    pub fn process(
        &mut self,
        frame: &GrayImage,
        t_capture: Timestamp,
        hints: &[LocoHint],
        clock: &mut dyn StageClock,
    ) -> Result<FrameDetections, PipelineError> {
        for hint in hints {
            if let Some(track) = self.tracks.iter_mut().find(|t| t.loco == hint.loco)
                && hint.t > track.known.t
                && hint.t <= t_capture
            {
                track.known = *hint;
            }
        }
        let keep: Vec<PixelRect> = self.tracks.iter().filter_map(|t| t.rect).collect();
        let coarse = self.background.apply(frame, &keep)?;
        let mut detections = FrameDetections {
            t_capture,
            training: !coarse.is_trained(),
            foreground_cells: coarse.cells().count_set(),
            ..FrameDetections::default()
        };
        if detections.training {
            clock.lap(Stage::Foreground);
            return Ok(detections);
        }
        let step = coarse.step_px();
        let (cols, rows) = (coarse.cells().width(), coarse.cells().height());
        clock.lap(Stage::Foreground);
        let blobs: Vec<Blob> = regional_blobs(coarse.cells(), self.config.morphology_radius_cells)?
            .into_iter()
            .filter(|b| self.limits.accepts(b))
            .collect();
        clock.lap(Stage::Blobs);

        let mut refined = Vec::with_capacity(blobs.len());
        for blob in &blobs {
            let rect = self.blob_rect(blob, step);
            let at_border = blob.bbox.x_min < BORDER_CELLS
                || blob.bbox.y_min < BORDER_CELLS
                || blob.bbox.x_max + BORDER_CELLS >= cols
                || blob.bbox.y_max + BORDER_CELLS >= rows;
            self.background
                .foreground_in(frame, rect, &mut self.membership)?;
            let m = &self.membership;
            let roi = Roi {
                x0_px: m.rect.x_px as usize,
                y0_px: m.rect.y_px as usize,
                width_px: m.rect.width_px as usize,
                height_px: m.rect.height_px as usize,
            };
            if let Some(shape) = weighted_shape(roi, &m.values)? {
                refined.push((rect, shape.centroid, shape.mass, at_border));
            }
        }
        clock.lap(Stage::Refine);

        self.locate(&mut detections, &refined, t_capture);
        clock.lap(Stage::Locate);
        Ok(detections)
    }

    /// Stage 4: rough places, association, silhouette correction, track update.
    fn locate(
        &mut self,
        detections: &mut FrameDetections,
        refined: &[(PixelRect, [f64; 2], f64, bool)],
        t: Timestamp,
    ) {
        let (model, pose) = (&self.config.model, &self.config.pose);
        let mut candidates = Vec::new();
        let mut candidate_blob = Vec::new();
        for (index, &(rect, centroid_px, _, at_border)) in refined.iter().enumerate() {
            let Some(rough_xy) = yard_at_height(model, pose, centroid_px, self.rough_height_mm)
            else {
                continue;
            };
            detections.blobs.push(SeenBlob {
                rect,
                centroid_px,
                rough_xy,
                kind: if at_border {
                    BlobKind::AtBorder
                } else {
                    BlobKind::Unknown
                },
            });
            if at_border {
                continue;
            }
            if self.wagons.iter().any(|w| w.covers(rough_xy)) {
                if let Some(seen) = detections.blobs.last_mut() {
                    seen.kind = BlobKind::Wagon;
                }
                continue;
            }
            candidates.push(Candidate { xy: rough_xy });
            candidate_blob.push((index, detections.blobs.len() - 1));
        }
        // Tracked locomotives take the candidates near their predictions first; a lost one (or
        // one this camera has not seen yet) may take any candidate left that is not on a tracked
        // locomotive, nearest to where it was last.
        let tracked: Vec<Prediction> = self
            .tracks
            .iter()
            .filter_map(|track| track.prediction(t, self.config.gate_mm))
            .collect();
        let mut assignments: Vec<(usize, LocoId)> = associate(&candidates, &tracked, &[])
            .into_iter()
            .filter_map(|a| match a {
                Assignment::Loco {
                    candidate, loco, ..
                } => Some((candidate, loco)),
                _ => None,
            })
            .collect();
        let lost: Vec<Prediction> = self
            .tracks
            .iter()
            .filter(|track| !tracked.iter().any(|p| p.loco == track.loco))
            .map(|track| {
                let since_s = (t - track.known.t).as_secs_f64().max(0.0);
                Prediction {
                    loco: track.loco,
                    xy: track.known.xy,
                    gate_mm: (self.config.gate_mm + track.max_speed_mm_per_s * since_s)
                        .min(LOST_GATE_MM),
                }
            })
            .collect();
        if !lost.is_empty() {
            let free: Vec<usize> = (0..candidates.len())
                .filter(|i| !assignments.iter().any(|(c, _)| c == i))
                .filter(|&i| {
                    tracked
                        .iter()
                        .all(|p| candidates[i].xy.distance_to(p.xy) > self.exclusion_mm)
                })
                .collect();
            let free_candidates: Vec<Candidate> = free.iter().map(|&i| candidates[i]).collect();
            for a in associate(&free_candidates, &lost, &[]) {
                if let Assignment::Loco {
                    candidate, loco, ..
                } = a
                    && let Some(&original) = free.get(candidate)
                {
                    assignments.push((original, loco));
                }
            }
        }
        for (candidate, loco) in assignments {
            let Some(&(refined_index, seen_index)) = candidate_blob.get(candidate) else {
                continue;
            };
            let Some(&(rect, centroid_px, area_px, _)) = refined.get(refined_index) else {
                continue;
            };
            let Some(track) = self.tracks.iter_mut().find(|t| t.loco == loco) else {
                continue;
            };
            let rough_xy = candidates.get(candidate).map_or(track.xy, |c| c.xy);
            let heading_rad = self
                .graph
                .project(rough_xy)
                .map_or(0.0, |p| self.graph.pose_at(p.pos).heading_rad);
            let Some(fix) = locate_body(model, pose, &track.body, centroid_px, heading_rad, None)
            else {
                continue;
            };
            if fix.residual_px > MAX_LOCATE_RESIDUAL_PX || !fix.xy.is_finite() {
                continue;
            }
            if let Some(seen) = detections.blobs.get_mut(seen_index) {
                seen.kind = BlobKind::Loco(loco);
            }
            track.update(t, fix.xy, rect);
            detections.fixes.push(CameraFix {
                loco,
                xy: fix.xy,
                cov: fix.covariance(&self.config.noise),
                centroid_px,
                area_px,
                residual_px: fix.residual_px,
            });
        }
        // A locomotive not seen in this frame is no longer kept out of the background's learning
        // once it is lost: wherever it was, it is not there any more.
        for track in &mut self.tracks {
            if track.seen.is_some_and(|seen| t - seen > LOST_AFTER) {
                track.rect = None;
            }
        }
    }

    /// The full-resolution box of a blob's cells, with the margin.
    fn blob_rect(&self, blob: &Blob, step_px: u32) -> PixelRect {
        let margin = self.config.roi_margin_px;
        let cell = |c: usize| u32::try_from(c).unwrap_or(u32::MAX).saturating_mul(step_px);
        let x0 = cell(blob.bbox.x_min).saturating_sub(margin);
        let y0 = cell(blob.bbox.y_min).saturating_sub(margin);
        let x1 = cell(blob.bbox.x_max + 1).saturating_add(margin);
        let y1 = cell(blob.bbox.y_max + 1).saturating_add(margin);
        PixelRect {
            x_px: x0,
            y_px: y0,
            width_px: x1 - x0,
            height_px: y1 - y0,
        }
        .clamped(
            self.config.model.intrinsics.width_px,
            self.config.model.intrinsics.height_px,
        )
    }

    /// The fixes of a frame as measurements for fusion.
    pub fn measurements(&self, detections: &FrameDetections) -> Vec<Measurement> {
        detections
            .fixes
            .iter()
            .map(|fix| Measurement {
                loco: fix.loco,
                sensor: self.config.sensor,
                t_capture: detections.t_capture,
                t_arrival: detections.t_capture + self.config.latency,
                kind: MeasurementKind::Fix2d {
                    xy: fix.xy,
                    cov: fix.cov,
                },
            })
            .collect()
    }
}

/// Side, in cells, of the tiles [`regional_blobs`] finds the foreground's regions on.
const REGION_TILE_CELLS: usize = 8;

/// The blobs of a coarse mask, opened and closed by `radius`: the same as opening, closing and
/// labelling the whole mask, at the cost of the foreground's regions only. The mask is scanned once
/// for occupied tiles of [`REGION_TILE_CELLS`]; each 8-connected group of tiles (groups are a whole
/// empty tile apart, more than the closing can bridge) is cropped with a margin, opened, closed and
/// labelled on its own. A blob seen from two overlapping crops is kept once.
fn regional_blobs(mask: &Mask, radius: usize) -> Result<Vec<Blob>, PipelineError> {
    let (cells, cols, rows) = (mask.as_slice(), mask.width(), mask.height());
    let tile = REGION_TILE_CELLS;
    let (tile_cols, tile_rows) = (cols.div_ceil(tile), rows.div_ceil(tile));
    let mut tiles = vec![false; tile_cols * tile_rows];
    for (y, row) in cells.chunks_exact(cols.max(1)).enumerate().take(rows) {
        if !row.contains(&true) {
            continue;
        }
        let tile_row = &mut tiles[(y / tile) * tile_cols..(y / tile + 1) * tile_cols];
        for (x, _) in row.iter().enumerate().filter(|(_, set)| **set) {
            tile_row[x / tile] = true;
        }
    }
    let groups =
        crate::vision::detect::blobs::components(&Mask::from_data(tile_cols, tile_rows, tiles)?);
    let pad = 2 * radius + 1;
    let mut blobs: Vec<Blob> = Vec::new();
    for group in groups {
        let x0 = (group.bbox.x_min * tile).saturating_sub(pad);
        let y0 = (group.bbox.y_min * tile).saturating_sub(pad);
        let x1 = ((group.bbox.x_max + 1) * tile + pad).min(cols);
        let y1 = ((group.bbox.y_max + 1) * tile + pad).min(rows);
        let crop = Mask::from_fn(x1 - x0, y1 - y0, |x, y| {
            cells
                .get((y0 + y) * cols + x0 + x)
                .copied()
                .unwrap_or(false)
        })?
        .open(radius)
        .close(radius);
        for mut blob in crate::vision::detect::blobs::components(&crop) {
            blob.bbox.x_min += x0;
            blob.bbox.x_max += x0;
            blob.bbox.y_min += y0;
            blob.bbox.y_max += y0;
            blob.shape.centroid[0] += x0 as f64;
            blob.shape.centroid[1] += y0 as f64;
            if !blobs
                .iter()
                .any(|b| b.bbox == blob.bbox && b.area_cells == blob.area_cells)
            {
                blobs.push(blob);
            }
        }
    }
    Ok(blobs)
}

/// Area limits, in cells, from the bodies' footprints seen straight down at the image centre.
fn blob_limits(
    config: &CameraPipelineConfig,
    locos: &[LocoBody],
    wagons: &[KnownWagon],
) -> BlobLimits {
    let height_mm = config.pose.yard_from_camera.translation.vector.z;
    let focal_px = config.model.intrinsics.fx_px.max(f64::MIN_POSITIVE);
    let cell_mm = f64::from(config.background.step_px) * height_mm / focal_px;
    let cell_area_mm2 = (cell_mm * cell_mm).max(f64::MIN_POSITIVE);
    let footprints = locos
        .iter()
        .map(|l| l.body.length_mm * l.body.width_mm)
        .chain(
            wagons
                .iter()
                .map(|w| 4.0 * w.half_length_mm * w.half_width_mm),
        );
    let (smallest, largest) =
        footprints.fold((f64::INFINITY, 0.0_f64), |(s, l), a| (s.min(a), l.max(a)));
    BlobLimits {
        min_area_cells: (MIN_AREA_FRACTION * smallest / cell_area_mm2)
            .floor()
            .max(1.0) as usize,
        max_area_cells: (MAX_AREA_FACTOR * largest / cell_area_mm2).ceil() as usize,
        max_elongation: MAX_ELONGATION,
        min_width_cells: 1.0,
    }
}
