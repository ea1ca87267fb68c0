//! The ceiling cameras in a simulated run: frames rendered through the world's *true* cameras,
//! read by the pipeline through the *calibrated* ones (calibration/sim/), so calibration error
//! counts.
//!
//! Before the run each camera sees the empty yard (wagons standing, no locomotive) for the
//! background's training frames, as the lab captures its empty plate before the locomotives are
//! put on. Then a frame of each camera every period of the camera rate, rendered at the truth of
//! that instant. The two cameras render and process on two threads at once; each camera's work is
//! its own, so the run stays reproducible.
//!
//! `--camera-mode per-camera` (the default) runs one pipeline per camera, each giving fixes where
//! it sees a locomotive (both, in the overlap); `stitched` runs the seed's way, one pipeline on the
//! stitched panorama of the plate plane (a virtual camera straight above, so no perspective
//! correction); `both` runs both and reports the panorama's as `camera_stitched`.
//!
//! The pipeline's own time for each frame (decode, when frames go through JPEG, to position) is
//! measured on the wall clock and reported apart, under the report's `wall`: it never enters the
//! virtual timeline, so everything else in the run stays reproducible. A fix's latency is fusion's
//! (capture to the first fused state that includes it, on the run's clock).

use std::collections::VecDeque;
use std::sync::Arc;

use image::GrayImage;

use crate::measure::{Measurement, SensorId, SensorSystem};
use crate::plan::TrackGraph;
use crate::runtime::calibration::{CalibrationLoadError, CameraSetCalibration};
use crate::runtime::snapshot::{BlobMark, CameraDetail, GrayPreview};
use crate::sim::frames::{
    FrameError, FrameOptions, LOCO_BOTTOM_MM, LOCO_WIDTH_MM, LocoBody as RenderedLoco,
    WAGON_WIDTH_MM, WagonBody, YardFrameRenderer,
};
use crate::sim::render::PlateTexture;
use crate::sim::{ResolvedScenario, TruthSample, World};
use crate::stats::PositioningSystem;
use crate::stats::report::SystemReport;
use crate::stats::sensor::{Judged, camera_report};
use crate::stats::series::Fix;
use crate::time::{Clock, Duration, MonotonicClock, Timestamp};
use crate::vision::calib::file::CameraCalibration;
use crate::vision::camera::{CameraModel, Distortion, Intrinsics, Pose};
use crate::vision::detect::background::CoarseMask;
use crate::vision::detect::pipeline::{
    BlobKind, CameraPipeline, CameraPipelineConfig, DEFAULT_CALIBRATION_SIGMA_MM,
    DEFAULT_CENTROID_SIGMA_PX, KnownWagon, LocoBody, LocoHint, PipelineError, SeenBlob, Stage,
    StageClock,
};
use crate::vision::detect::position::{BodyBox, FixNoise};
use crate::vision::jpeg;
use crate::vision::stitch::{PanoramaGrid, StitchCamera, StitchError, StitchTable};

/// Default frame rate of the simulated cameras (a divisor of the truth's 100 Hz).
pub const DEFAULT_CAMERA_RATE_HZ: f64 = 25.0;
/// Default resolution of the simulated cameras, as a fraction of their 4K.
pub const DEFAULT_CAMERA_SCALE: f64 = 0.25;
/// JPEG quality of simulated MJPEG frames (a webcam's usual).
pub const MJPEG_QUALITY: u8 = 85;
/// Height of the virtual camera that sees the panorama: far enough that a body's height moves its
/// image by less than a micrometre on the plate.
const PANORAMA_CAMERA_HEIGHT_MM: f64 = 1.0e9;
/// The coarse grid's step at 4K, px.
const FULL_SIZE_GRID_STEP_PX: f64 = 4.0;
/// Seed offset of the frames' noise, so it does not repeat the other sensors'.
const FRAME_SEED_SALT: u64 = 0xCA3E_4A5F_0000_0001;
/// A preview is at most this wide: the frame averaged over square boxes of whole pixels.
pub const PREVIEW_MAX_WIDTH_PX: u32 = 480;
/// A camera's frame rate in the previews is measured over this much of the run's time.
const PREVIEW_RATE_WINDOW: Duration = Duration::from_ms(2000);
/// What the previews call the stitched panorama.
pub const PANORAMA_NAME: &str = "panorama";

/// Where the pipeline looks for locomotives.
#[derive(Clone, Copy, Debug, PartialEq, Eq, Default)]
pub enum CameraMode {
    /// One pipeline per camera.
    #[default]
    PerCamera,
    /// The seed's way: one pipeline on the stitched panorama.
    Stitched,
    /// Both, reported as `camera` and `camera_stitched`.
    Both,
}

/// The camera system's settings for a simulated run.
#[derive(Clone, Copy, Debug, PartialEq)]
pub struct CameraOptions {
    pub mode: CameraMode,
    /// Resolution as a fraction of the cameras' own (1 = 4K).
    pub scale: f64,
    pub rate_hz: f64,
    /// Send every frame through MJPEG encoding and decoding, as a webcam delivers it.
    pub mjpeg: bool,
    /// The library that decodes the MJPEG frames, one decoder per camera.
    pub decoder: jpeg::DecoderKind,
}

impl Default for CameraOptions {
    fn default() -> Self {
        Self {
            mode: CameraMode::PerCamera,
            scale: DEFAULT_CAMERA_SCALE,
            rate_hz: DEFAULT_CAMERA_RATE_HZ,
            mjpeg: false,
            decoder: jpeg::DecoderKind::default(),
        }
    }
}

/// Why the camera system could not be set up.
#[derive(Debug, thiserror::Error)]
pub enum CameraSetupError {
    #[error("calibration: {0}")]
    Calibration(#[from] CalibrationLoadError),
    #[error("the world has no camera \"{0}\" that the calibration names")]
    UnknownCamera(String),
    #[error("camera \"{camera}\": its calibration has no plate pose")]
    NoPlatePose { camera: String },
    #[error("rendering: {0}")]
    Frames(#[from] FrameError),
    #[error("pipeline of {camera}: {source}")]
    Pipeline {
        camera: String,
        source: PipelineError,
    },
    #[error("panorama: {0}")]
    Stitch(#[from] StitchError),
    #[error("camera rate {0} Hz: must be positive and at most 100 Hz")]
    BadRate(f64),
    #[error("camera scale {0}: must be in (0, 1]")]
    BadScale(f64),
    #[error("MJPEG decoder: {0}")]
    Decoder(#[from] jpeg::JpegError),
}

/// One simulated camera: its true renderer, its calibrated pipeline and its MJPEG decoder.
pub struct SimCamera {
    pub renderer: YardFrameRenderer,
    pub pipeline: CameraPipeline,
    pub decoder: jpeg::GrayDecoder,
}

/// The panorama pipeline of the stitched mode.
struct Panorama {
    table: StitchTable,
    pipeline: CameraPipeline,
    /// Which channel is the panorama's reference (`to`) camera.
    reference: usize,
}

/// What one frame time gave, per pipeline.
#[derive(Default)]
pub(super) struct FrameOutcome {
    pub(super) fixes: Vec<Fix>,
    pub(super) measurements: Vec<Measurement>,
    pub(super) corrupt: bool,
    /// The frame as the camera delivered it (MJPEG runs).
    pub(super) jpeg: Option<Vec<u8>>,
    /// The wall time the pipeline took for the frame, when the frame went through it.
    pub(super) processing_ns: Option<i64>,
    /// The blobs the pipeline saw in the frame.
    pub(super) blobs: Vec<SeenBlob>,
}

/// One pipeline's newest frame and what it saw, kept for the previews while an observer wants
/// them ([`CameraRun::keep_previews`]).
pub(super) struct PreviewState {
    name: String,
    /// The newest frame that reached the pipeline (kept only while previews are wanted).
    frame: Option<GrayImage>,
    blobs: Vec<SeenBlob>,
    processing_ns: i64,
    /// Frames delivered, and the ones among them lost before the pipeline (did not decode).
    frames: u64,
    dropped: u64,
    /// The capture times of the frames of the last [`PREVIEW_RATE_WINDOW`], oldest first.
    recent: VecDeque<Timestamp>,
}

impl PreviewState {
    pub(super) fn new(name: String) -> Self {
        Self {
            name,
            frame: None,
            blobs: Vec::new(),
            processing_ns: 0,
            frames: 0,
            dropped: 0,
            recent: VecDeque::new(),
        }
    }

    /// Counts a frame captured at `t`; with `keep`, keeps what the pipeline saw of it (the frame
    /// itself is [`Self::keep_frame`]'s).
    pub(super) fn count(
        &mut self,
        t: Timestamp,
        corrupt: bool,
        keep: bool,
        outcome: &mut FrameOutcome,
    ) {
        self.frames += 1;
        self.dropped += u64::from(corrupt);
        if !keep {
            return;
        }
        self.recent.push_back(t);
        while self
            .recent
            .front()
            .is_some_and(|&oldest| t - oldest > PREVIEW_RATE_WINDOW)
        {
            self.recent.pop_front();
        }
        if let Some(ns) = outcome.processing_ns {
            self.processing_ns = ns;
            self.blobs = std::mem::take(&mut outcome.blobs);
        }
    }

    /// Keeps `frame` as the newest for the preview.
    pub(super) fn keep_frame(&mut self, frame: GrayImage) {
        self.frame = Some(frame);
    }

    /// The frame rate over the frames of the window, Hz.
    fn rate_hz(&self) -> f64 {
        match (self.recent.front(), self.recent.back()) {
            (Some(&first), Some(&last)) if last > first => {
                (self.recent.len() - 1) as f64 / (last - first).as_secs_f64()
            }
            _ => 0.0,
        }
    }

    /// What an observer is shown: the frame downscaled, `mask` (the pipeline's coarse
    /// foreground, when it ran on the frame) at the preview's size, the blobs.
    pub(super) fn detail(&self, mask: Option<&CoarseMask>) -> CameraDetail {
        let (width_px, height_px) = self.frame.as_ref().map_or((0, 0), GrayImage::dimensions);
        let factor = preview_factor(width_px);
        CameraDetail {
            name: self.name.clone(),
            preview: self
                .frame
                .as_ref()
                .map_or_else(GrayPreview::default, |f| gray_preview(f, factor)),
            mask: self
                .frame
                .as_ref()
                .zip(mask.filter(|m| m.is_trained()))
                .map(|(f, m)| mask_preview(m, f.dimensions(), factor)),
            blobs: self.blobs.iter().map(blob_mark).collect(),
            width_px,
            height_px,
            frames: self.frames,
            dropped: self.dropped,
            rate_hz: self.rate_hz(),
            processing: Duration::from_ns(self.processing_ns),
        }
    }
}

/// The whole-pixel factor that brings `width_px` to at most [`PREVIEW_MAX_WIDTH_PX`].
pub(super) fn preview_factor(width_px: u32) -> u32 {
    width_px.div_ceil(PREVIEW_MAX_WIDTH_PX).max(1)
}

/// `frame` averaged over boxes of `factor` × `factor` pixels (a partial box at the right or
/// bottom edge is left out).
pub fn gray_preview(frame: &GrayImage, factor: u32) -> GrayPreview {
    let factor = factor.max(1);
    let (width_px, height_px) = (frame.width() / factor, frame.height() / factor);
    let (k, w) = (factor as usize, width_px as usize);
    let full_width = frame.width() as usize;
    let raw = frame.as_raw();
    let mut sums = vec![0_u32; w];
    let mut pixels = Vec::with_capacity(w * height_px as usize);
    for row in 0..height_px as usize {
        sums.fill(0);
        for y in row * k..(row + 1) * k {
            let line = &raw[y * full_width..y * full_width + w * k];
            for (sum, chunk) in sums.iter_mut().zip(line.chunks_exact(k)) {
                *sum += chunk.iter().map(|&p| u32::from(p)).sum::<u32>();
            }
        }
        let area = (k * k) as u32;
        pixels.extend(sums.iter().map(|&s| ((s + area / 2) / area) as u8));
    }
    GrayPreview {
        width_px,
        height_px,
        scale: 1.0 / f64::from(factor),
        pixels,
    }
}

/// The coarse foreground of a `frame_size` frame at the preview's size: each preview pixel the
/// cell under its box's centre, 255 where it is foreground.
fn mask_preview(mask: &CoarseMask, frame_size: (u32, u32), factor: u32) -> GrayPreview {
    let factor = factor.max(1);
    let (width_px, height_px) = (frame_size.0 / factor, frame_size.1 / factor);
    let step = mask.step_px().max(1);
    let cells = mask.cells();
    let cell_of = |p: u32| ((p * factor + factor / 2) / step) as usize;
    let columns: Vec<usize> = (0..width_px).map(cell_of).collect();
    let mut pixels = Vec::with_capacity(width_px as usize * height_px as usize);
    for y in 0..height_px {
        let cy = cell_of(y);
        pixels.extend(columns.iter().map(|&cx| {
            if cx < cells.width() && cy < cells.height() && cells.get(cx, cy) {
                255
            } else {
                0
            }
        }));
    }
    GrayPreview {
        width_px,
        height_px,
        scale: 1.0 / f64::from(factor),
        pixels,
    }
}

/// A blob as the previews mark it.
fn blob_mark(blob: &SeenBlob) -> BlobMark {
    let loco = match blob.kind {
        BlobKind::Loco(loco) => Some(loco),
        BlobKind::Wagon | BlobKind::Unknown | BlobKind::AtBorder => None,
    };
    BlobMark {
        rect_px: [
            blob.rect.x_px,
            blob.rect.y_px,
            blob.rect.width_px,
            blob.rect.height_px,
        ],
        centroid_px: blob.centroid_px,
        loco,
        // A blob is taken for a locomotive only once its fix is made.
        fixed: loco.is_some(),
    }
}

/// A frame kept for the recording: the JPEG as the camera delivered it.
#[derive(Clone, Debug, PartialEq)]
pub struct CapturedFrame {
    /// The camera's index among the run's cameras.
    pub camera: usize,
    pub t_capture: Timestamp,
    /// One of the empty yard's frames the background trained on, before the run's time 0.
    pub training: bool,
    /// The frame at the preview's size (a live run keeps every frame so, and every n-th whole).
    pub preview: bool,
    pub jpeg: Vec<u8>,
}

/// The camera system of a simulated run.
pub(super) struct CameraRun {
    channels: Vec<SimCamera>,
    panorama: Option<Panorama>,
    mode: CameraMode,
    mjpeg: bool,
    period: Duration,
    next_frame: Timestamp,
    frame_index: u64,
    specs: Vec<crate::sim::scenario::LocoSpec>,
    wagons: Vec<WagonBody>,
    fixes: Vec<Fix>,
    stitched_fixes: Vec<Fix>,
    measurements: Vec<Measurement>,
    /// The wall time each frame of the run took through its camera's pipeline, and each panorama
    /// through the panorama's, ns.
    processing_ns: Vec<i64>,
    stitched_processing_ns: Vec<i64>,
    /// Where any camera last saw each locomotive.
    hints: Vec<LocoHint>,
    corrupt_frames: u64,
    /// Keep every n-th frame time's JPEGs for the recording (MJPEG runs); 0 keeps none.
    keep_every: u64,
    kept: Vec<CapturedFrame>,
    /// Whether the backgrounds have had their training frames.
    trained: bool,
    /// Keep each pipeline's newest frame and blobs for [`Self::previews`].
    keep_previews: bool,
    /// Per camera, then the panorama's (stitched and both modes).
    previews: Vec<PreviewState>,
}

impl CameraRun {
    /// Keeps every `n`-th frame time's JPEG frames (an MJPEG run's) for [`Self::take_frames`]; with
    /// every frame (`n` = 1) the backgrounds' training frames too, so that a replay can run the
    /// detection again exactly. Takes effect for the training frames only before the first step.
    pub(super) fn keep_frames(&mut self, every_n: u32) {
        self.keep_every = u64::from(every_n);
    }

    /// The frames kept since the last call.
    pub(super) fn take_frames(&mut self) -> Vec<CapturedFrame> {
        std::mem::take(&mut self.kept)
    }

    /// Keeps each pipeline's newest frame and what it saw of it, for [`Self::previews`]: set by a
    /// run whose observer wants the detail, so that a headless run keeps none.
    pub(super) fn keep_previews(&mut self, keep: bool) {
        self.keep_previews = keep;
        if !keep {
            for preview in &mut self.previews {
                preview.frame = None;
                preview.blobs.clear();
                preview.recent.clear();
            }
        }
    }

    /// Each camera's newest frame as a preview (downscaled to at most
    /// [`PREVIEW_MAX_WIDTH_PX`] wide) with its foreground mask and blobs, then the panorama's in
    /// the stitched and both modes. Without [`Self::keep_previews`] the previews are empty and
    /// only the counts are filled.
    pub(super) fn previews(&self) -> Vec<CameraDetail> {
        let per_camera = self.mode != CameraMode::Stitched;
        let masks = self
            .channels
            .iter()
            .map(|c| per_camera.then(|| c.pipeline.coarse_mask()))
            .chain(self.panorama.iter().map(|p| Some(p.pipeline.coarse_mask())));
        self.previews
            .iter()
            .zip(masks)
            .map(|(preview, mask)| preview.detail(mask))
            .collect()
    }

    pub(super) fn new(
        graph: &Arc<TrackGraph>,
        scenario: &ResolvedScenario,
        world: &World,
        options: &CameraOptions,
        seed: u64,
    ) -> Result<Self, CameraSetupError> {
        if !(options.rate_hz > 0.0 && options.rate_hz <= 100.0) {
            return Err(CameraSetupError::BadRate(options.rate_hz));
        }
        let (mut channels, wagons) = sim_cameras(graph, scenario, world, options.scale, seed)?;
        for channel in &mut channels {
            channel.decoder = jpeg::GrayDecoder::new(options.decoder)?;
        }
        let calibration = CameraSetCalibration::builtin_sim()?;
        let locos = pipeline_locos(graph, scenario);
        let obstacles = known_obstacles(&wagons);
        let mut previews: Vec<PreviewState> = calibration
            .cameras
            .iter()
            .map(|c| PreviewState::new(c.camera_id.clone()))
            .collect();
        if options.mode != CameraMode::PerCamera {
            previews.push(PreviewState::new(PANORAMA_NAME.to_owned()));
        }
        let panorama = match options.mode {
            CameraMode::PerCamera => None,
            CameraMode::Stitched | CameraMode::Both => Some(panorama(
                graph,
                &calibration,
                &channels,
                &locos,
                &obstacles,
                options.scale,
            )?),
        };
        let run = Self {
            channels,
            panorama,
            mode: options.mode,
            mjpeg: options.mjpeg,
            period: Duration::from_secs_f64(1.0 / options.rate_hz),
            next_frame: Timestamp::ZERO,
            frame_index: 0,
            specs: scenario.locos.iter().map(|l| l.spec.clone()).collect(),
            wagons,
            fixes: Vec::new(),
            stitched_fixes: Vec::new(),
            measurements: Vec::new(),
            processing_ns: Vec::new(),
            stitched_processing_ns: Vec::new(),
            hints: Vec::new(),
            corrupt_frames: 0,
            keep_every: 0,
            kept: Vec::new(),
            trained: false,
            keep_previews: false,
            previews,
        };
        Ok(run)
    }

    /// The period between two frame times.
    pub(super) fn period(&self) -> Duration {
        self.period
    }

    /// The empty yard, for the backgrounds' training frames (before the run's time 0); `progress`
    /// is told each frame time done of all of them. The first [`Self::step`] trains if this was
    /// not called.
    pub(super) fn train(&mut self, progress: &mut dyn FnMut(usize, usize)) {
        let training = self
            .channels
            .iter()
            .map(|c| c.pipeline.config().background.training_frames)
            .max()
            .unwrap_or(0);
        let total = usize::try_from(training).unwrap_or(usize::MAX);
        for k in 0..training {
            let wall = MonotonicClock::start();
            self.frame(training_time(self.period, training, k), &[], &wall, false);
            progress(usize::try_from(k).unwrap_or(usize::MAX) + 1, total);
        }
        self.trained = true;
    }

    /// Renders and reads every frame due by `now`; `truth` holds the samples since the last step.
    /// Returns the new measurements.
    pub(super) fn step(
        &mut self,
        truth: &[TruthSample],
        now: Timestamp,
        wall: &MonotonicClock,
    ) -> Vec<Measurement> {
        if !self.trained {
            self.train(&mut |_, _| {});
        }
        let first = self.measurements.len();
        while self.next_frame <= now {
            let t = self.next_frame;
            let at_t: Vec<TruthSample> = latest_before(truth, t);
            if at_t.len() == self.specs.len() {
                self.frame(t, &at_t, wall, true);
            }
            self.next_frame = self.next_frame + self.period;
        }
        self.measurements[first..].to_vec()
    }

    /// One frame time: both cameras render and read their frame, each on its own thread.
    fn frame(&mut self, t: Timestamp, truth: &[TruthSample], wall: &MonotonicClock, record: bool) {
        let bodies: Vec<RenderedLoco> = truth
            .iter()
            .filter_map(|s| {
                self.specs
                    .iter()
                    .find(|spec| spec.id == s.loco)
                    .map(|spec| RenderedLoco::from_truth(s, spec))
            })
            .collect();
        let index = self.frame_index;
        self.frame_index += 1;
        let mjpeg = self.mjpeg;
        let per_camera = self.mode != CameraMode::Stitched;
        let wagons = &self.wagons;
        let hints = self.hints.clone();
        let mut images: Vec<Option<GrayImage>> = Vec::new();
        let outcomes: Vec<(FrameOutcome, Option<GrayImage>)> = std::thread::scope(|scope| {
            let handles: Vec<_> = self
                .channels
                .iter_mut()
                .map(|channel| {
                    let bodies = &bodies;
                    let hints = &hints;
                    scope.spawn(move || {
                        let frame = channel.renderer.render_gray(t, index, bodies, wagons);
                        read_frame(
                            &mut channel.pipeline,
                            frame,
                            t,
                            hints,
                            mjpeg.then_some(&mut channel.decoder),
                            per_camera,
                            wall,
                        )
                    })
                })
                .collect();
            handles
                .into_iter()
                .map(|h| h.join().unwrap_or_default())
                .collect()
        });
        let keep = if record {
            self.keep_every > 0 && index.is_multiple_of(self.keep_every)
        } else {
            self.keep_every == 1
        };
        let keep_previews = record && self.keep_previews;
        for (camera, (mut outcome, image)) in outcomes.into_iter().enumerate() {
            self.corrupt_frames += u64::from(outcome.corrupt);
            if record && let Some(preview) = self.previews.get_mut(camera) {
                preview.count(t, outcome.corrupt, keep_previews, &mut outcome);
            }
            if keep && let Some(jpeg) = outcome.jpeg {
                self.kept.push(CapturedFrame {
                    camera,
                    t_capture: t,
                    training: !record,
                    preview: false,
                    jpeg,
                });
            }
            note_sightings(&mut self.hints, &outcome.measurements);
            if record {
                self.fixes.extend(outcome.fixes);
                self.measurements.extend(outcome.measurements);
                self.processing_ns.extend(outcome.processing_ns);
            }
            images.push(image);
        }
        if let Some(panorama) = self.panorama.as_mut() {
            let (mut outcome, image) = read_panorama(panorama, &images, t, wall);
            if record {
                self.stitched_fixes
                    .extend(std::mem::take(&mut outcome.fixes));
                self.stitched_processing_ns.extend(outcome.processing_ns);
                if let Some(preview) = self.previews.get_mut(self.channels.len()) {
                    preview.count(t, image.is_none(), keep_previews, &mut outcome);
                    if keep_previews && image.is_some() {
                        preview.frame = image;
                    }
                }
            }
        }
        if keep_previews {
            for (preview, image) in self.previews.iter_mut().zip(images) {
                if image.is_some() {
                    preview.frame = image;
                }
            }
        }
    }

    /// `systems.camera` (and `camera_stitched` in the `both` mode) over the run.
    pub(super) fn reports(&self, judged: &Judged<'_>) -> Vec<(PositioningSystem, SystemReport)> {
        let corrupt_frames = self.mjpeg.then_some(self.corrupt_frames);
        let report = |fixes: &[Fix]| camera_report(judged, fixes, corrupt_frames);
        match self.mode {
            CameraMode::PerCamera => vec![(PositioningSystem::Camera, report(&self.fixes))],
            CameraMode::Stitched => {
                vec![(PositioningSystem::Camera, report(&self.stitched_fixes))]
            }
            CameraMode::Both => vec![
                (PositioningSystem::Camera, report(&self.fixes)),
                (
                    PositioningSystem::CameraStitched,
                    report(&self.stitched_fixes),
                ),
            ],
        }
    }

    /// Every camera's measurements, in frame order (per-camera mode).
    pub(super) fn measurements(&self) -> &[Measurement] {
        &self.measurements
    }

    /// Whether the cameras' fixes feed fusion: the per-camera pipelines' do, the panorama's not.
    pub(super) fn feeds_fusion(&self) -> bool {
        self.mode != CameraMode::Stitched
    }

    /// Each system's wall time per frame through its pipeline, ns, named as in
    /// [`Self::reports`].
    pub(super) fn processing_ns(&self) -> Vec<(PositioningSystem, &[i64])> {
        match self.mode {
            CameraMode::PerCamera => vec![(PositioningSystem::Camera, &self.processing_ns)],
            CameraMode::Stitched => {
                vec![(PositioningSystem::Camera, &self.stitched_processing_ns)]
            }
            CameraMode::Both => vec![
                (PositioningSystem::Camera, &self.processing_ns),
                (
                    PositioningSystem::CameraStitched,
                    &self.stitched_processing_ns,
                ),
            ],
        }
    }
}

/// The `k`-th of `training` training frames' time: a frame period apart, the last one a period
/// before the run's time 0.
pub(super) fn training_time(period: Duration, training: u32, k: u32) -> Timestamp {
    Timestamp::ZERO - period * i64::from(training.saturating_sub(k))
}

/// Where the cameras saw each locomotive last, after a frame's `measurements`: the hints every
/// camera's next frame starts its search from.
pub(super) fn note_sightings(hints: &mut Vec<LocoHint>, measurements: &[Measurement]) {
    for m in measurements {
        if let crate::measure::MeasurementKind::Fix2d { xy, .. } = m.kind {
            hints.retain(|h| h.loco != m.loco);
            hints.push(LocoHint {
                loco: m.loco,
                xy,
                t: m.t_capture,
            });
        }
    }
}

/// The cameras' detection run again on a recording's frames, as a replay does: the same
/// pipelines, built from the recorded calibration, fed the same JPEGs in the same order with the
/// same hints, give the run's measurements bit for bit.
pub(super) struct FrameReplay {
    /// Per camera its pipeline and its decoder (the default one).
    readers: Vec<(CameraPipeline, jpeg::GrayDecoder)>,
    hints: Vec<LocoHint>,
    wall: MonotonicClock,
    /// Frames read, and frames whose JPEG did not decode.
    pub(super) frames: u64,
    pub(super) corrupt_frames: u64,
    /// The wall time each frame took through its pipeline, ns.
    pub(super) processing_ns: Vec<i64>,
}

impl FrameReplay {
    /// The per-camera pipelines of a run of `scenario` whose cameras were calibrated as
    /// `calibration` and ran at `scale` of their resolution.
    pub(super) fn new(
        graph: &Arc<TrackGraph>,
        scenario: &ResolvedScenario,
        calibration: &CameraSetCalibration,
        scale: f64,
    ) -> Result<Self, CameraSetupError> {
        if !(scale > 0.0 && scale <= 1.0) {
            return Err(CameraSetupError::BadScale(scale));
        }
        let locos = pipeline_locos(graph, scenario);
        let obstacles = known_obstacles(&scenario_wagons(graph, scenario));
        let readers = calibration
            .cameras
            .iter()
            .enumerate()
            .map(|(index, calibrated)| {
                let pipeline =
                    calibrated_pipeline(graph, index, calibrated, scale, &locos, &obstacles)?;
                Ok((
                    pipeline,
                    jpeg::GrayDecoder::new(jpeg::DecoderKind::default())?,
                ))
            })
            .collect::<Result<_, CameraSetupError>>()?;
        Ok(Self {
            readers,
            hints: Vec::new(),
            wall: MonotonicClock::start(),
            frames: 0,
            corrupt_frames: 0,
            processing_ns: Vec::new(),
        })
    }

    /// One frame time's JPEGs (at most one per camera, by camera index), each camera's on its own
    /// thread as in the run: the measurements they give, in camera order. A frame of a camera the
    /// calibration lacks is ignored.
    pub(super) fn frame_time(
        &mut self,
        t: Timestamp,
        jpegs: &[(usize, &[u8])],
    ) -> Vec<Measurement> {
        let hints = self.hints.clone();
        let wall = &self.wall;
        let outcomes: Vec<FrameOutcome> = std::thread::scope(|scope| {
            let handles: Vec<_> =
                self.readers
                    .iter_mut()
                    .enumerate()
                    .filter_map(|(camera, (pipeline, decoder))| {
                        let (_, jpeg) = jpegs.iter().find(|(c, _)| *c == camera)?;
                        let hints = &hints;
                        Some(scope.spawn(move || {
                            read_jpeg(pipeline, decoder, jpeg, t, hints, true, wall).0
                        }))
                    })
                    .collect();
            handles
                .into_iter()
                .map(|h| h.join().unwrap_or_default())
                .collect()
        });
        let mut measurements = Vec::new();
        for outcome in outcomes {
            self.frames += 1;
            self.corrupt_frames += u64::from(outcome.corrupt);
            self.processing_ns.extend(outcome.processing_ns);
            note_sightings(&mut self.hints, &outcome.measurements);
            measurements.extend(outcome.measurements);
        }
        measurements
    }
}

/// The locomotives as the pipeline models them: boxes of the renderer's dimensions (the lab
/// configures its own), starting where the scenario puts them.
pub(super) fn pipeline_locos(graph: &TrackGraph, scenario: &ResolvedScenario) -> Vec<LocoBody> {
    scenario
        .locos
        .iter()
        .map(|l| LocoBody {
            loco: l.spec.id,
            body: BodyBox {
                length_mm: l.spec.length_mm,
                width_mm: LOCO_WIDTH_MM,
                bottom_mm: LOCO_BOTTOM_MM,
                top_mm: l.spec.marker_height_mm,
            },
            start: graph.pose_at(l.start).at,
            max_speed_mm_per_s: l.spec.max_speed_mm_per_s,
        })
        .collect()
}

/// The scenario's wagons as bodies on the plan.
fn scenario_wagons(graph: &TrackGraph, scenario: &ResolvedScenario) -> Vec<WagonBody> {
    scenario
        .wagons
        .iter()
        .map(|w| WagonBody::on_track(w, graph))
        .collect()
}

/// The wagons where the yard knows they stand.
fn known_obstacles(wagons: &[WagonBody]) -> Vec<KnownWagon> {
    wagons
        .iter()
        .map(|w| KnownWagon {
            xy: w.xy,
            heading_rad: w.heading_rad,
            half_length_mm: w.length_mm / 2.0,
            half_width_mm: WAGON_WIDTH_MM / 2.0,
        })
        .collect()
}

/// Every camera of the simulated lab at `scale` of 4K: the world's true camera to render, the
/// compiled-in calibration (calibration/sim/) to read, the default MJPEG decoder (replace
/// [`SimCamera::decoder`] for another); and the wagons they see.
///
/// # Errors
///
/// [`CameraSetupError`] when the calibration names a camera the world lacks, or a renderer or a
/// pipeline cannot be built.
pub fn sim_cameras(
    graph: &Arc<TrackGraph>,
    scenario: &ResolvedScenario,
    world: &World,
    scale: f64,
    seed: u64,
) -> Result<(Vec<SimCamera>, Vec<WagonBody>), CameraSetupError> {
    if !(scale > 0.0 && scale <= 1.0) {
        return Err(CameraSetupError::BadScale(scale));
    }
    let calibration = CameraSetCalibration::builtin_sim()?;
    let plate = PlateTexture::of_plan(graph, seed);
    let frame_options = FrameOptions {
        seed: seed ^ FRAME_SEED_SALT,
        ..FrameOptions::default()
    };
    let locos = pipeline_locos(graph, scenario);
    let wagons = scenario_wagons(graph, scenario);
    let obstacles = known_obstacles(&wagons);
    let mut channels = Vec::new();
    for (index, calibrated) in calibration.cameras.iter().enumerate() {
        let truth = world
            .cameras
            .iter()
            .find(|c| c.id == calibrated.camera_id)
            .ok_or_else(|| CameraSetupError::UnknownCamera(calibrated.camera_id.clone()))?;
        let renderer = YardFrameRenderer::new(truth, scale, &plate, frame_options)?;
        let pipeline = calibrated_pipeline(graph, index, calibrated, scale, &locos, &obstacles)?;
        channels.push(SimCamera {
            renderer,
            pipeline,
            decoder: jpeg::GrayDecoder::new(jpeg::DecoderKind::default())?,
        });
    }
    Ok((channels, wagons))
}

/// Camera `index`'s pipeline, reading through its calibration at `scale` of its resolution.
pub(super) fn calibrated_pipeline(
    graph: &Arc<TrackGraph>,
    index: usize,
    calibrated: &CameraCalibration,
    scale: f64,
    locos: &[LocoBody],
    obstacles: &[KnownWagon],
) -> Result<CameraPipeline, CameraSetupError> {
    let (model, pose) = calibrated_at_scale(calibrated, scale)?;
    let mut config = CameraPipelineConfig::new(
        camera_sensor(index),
        model,
        pose,
        FixNoise::from_plate_pose(
            DEFAULT_CENTROID_SIGMA_PX,
            calibrated.plate_pose.as_ref(),
            DEFAULT_CALIBRATION_SIGMA_MM,
        ),
    );
    config.background.step_px = grid_step_px(scale);
    CameraPipeline::new(config, Arc::clone(graph), locos, obstacles).map_err(|source| {
        CameraSetupError::Pipeline {
            camera: calibrated.camera_id.clone(),
            source,
        }
    })
}

/// The truth of every locomotive at the last sample at or before `t`.
fn latest_before(truth: &[TruthSample], t: Timestamp) -> Vec<TruthSample> {
    let mut latest: Vec<TruthSample> = Vec::new();
    for sample in truth.iter().filter(|s| s.t <= t) {
        match latest.iter_mut().find(|l| l.loco == sample.loco) {
            Some(l) if l.t <= sample.t => *l = *sample,
            Some(_) => {}
            None => latest.push(*sample),
        }
    }
    latest.sort_by_key(|s| s.loco);
    latest
}

/// The runtime's clock lapped after each stage.
struct WallStages<'a> {
    wall: &'a MonotonicClock,
    last: Timestamp,
    ns: [i64; Stage::ALL.len()],
}

impl StageClock for WallStages<'_> {
    fn lap(&mut self, stage: Stage) {
        let now = self.wall.now();
        if let Some(slot) = Stage::ALL.iter().position(|s| *s == stage) {
            self.ns[slot] += (now - self.last).ns;
        }
        self.last = now;
    }
}

/// One camera's frame through (with `mjpeg`'s decoder: MJPEG encoding and decoding, and) its
/// pipeline. Returns the grey frame for the panorama.
fn read_frame(
    pipeline: &mut CameraPipeline,
    frame: GrayImage,
    t: Timestamp,
    hints: &[LocoHint],
    mjpeg: Option<&mut jpeg::GrayDecoder>,
    per_camera: bool,
    wall: &MonotonicClock,
) -> (FrameOutcome, Option<GrayImage>) {
    let mut outcome = FrameOutcome::default();
    let frame = if let Some(decoder) = mjpeg {
        let Ok(bytes) = crate::vision::jpeg::encode::encode_mjpeg(&frame, MJPEG_QUALITY) else {
            outcome.corrupt = true;
            return (outcome, None);
        };
        let (mut outcome, image) = read_jpeg(pipeline, decoder, &bytes, t, hints, per_camera, wall);
        outcome.jpeg = Some(bytes);
        return (outcome, image);
    } else {
        let mut stages = WallStages {
            wall,
            last: wall.now(),
            ns: [0; Stage::ALL.len()],
        };
        let start = stages.last;
        if per_camera {
            (outcome.fixes, outcome.measurements, outcome.blobs) =
                run_pipeline(pipeline, &frame, t, hints, &mut stages);
            outcome.processing_ns = Some((stages.last - start).ns);
        }
        frame
    };
    (outcome, Some(frame))
}

/// One camera's JPEG frame decoded and (`per_camera`) through its pipeline. Returns the grey frame
/// for the panorama; a frame that does not decode (damaged, or arithmetic-coded for zune-jpeg) is
/// counted corrupt.
pub(super) fn read_jpeg(
    pipeline: &mut CameraPipeline,
    decoder: &mut jpeg::GrayDecoder,
    bytes: &[u8],
    t: Timestamp,
    hints: &[LocoHint],
    per_camera: bool,
    wall: &MonotonicClock,
) -> (FrameOutcome, Option<GrayImage>) {
    let mut outcome = FrameOutcome::default();
    let mut stages = WallStages {
        wall,
        last: wall.now(),
        ns: [0; Stage::ALL.len()],
    };
    let start = stages.last;
    let decoded = decoder.decode(bytes, jpeg::DecodeScale::Full);
    stages.lap(Stage::Decode);
    let Ok(image) = decoded else {
        outcome.corrupt = true;
        return (outcome, None);
    };
    if per_camera {
        (outcome.fixes, outcome.measurements, outcome.blobs) =
            run_pipeline(pipeline, &image, t, hints, &mut stages);
        outcome.processing_ns = Some((stages.last - start).ns);
    }
    (outcome, Some(image))
}

/// The pipeline on one grey frame captured at `t`, its stages lapped on `stages`: the fixes,
/// their measurements and the blobs seen.
fn run_pipeline(
    pipeline: &mut CameraPipeline,
    frame: &GrayImage,
    t: Timestamp,
    hints: &[LocoHint],
    stages: &mut WallStages<'_>,
) -> (Vec<Fix>, Vec<Measurement>, Vec<SeenBlob>) {
    let Ok(detections) = pipeline.process(frame, t, hints, stages) else {
        return (Vec::new(), Vec::new(), Vec::new());
    };
    let fixes = detections
        .fixes
        .iter()
        .map(|fix| Fix {
            loco: fix.loco,
            t,
            xy: fix.xy,
        })
        .collect();
    let measurements = pipeline.measurements(&detections);
    (fixes, measurements, detections.blobs)
}

/// The panorama of both frames through the panorama's pipeline: its fixes, the blobs seen and
/// the wall time it took from the frames (stitching included), if it went through; and the
/// panorama.
fn read_panorama(
    panorama: &mut Panorama,
    images: &[Option<GrayImage>],
    t: Timestamp,
    wall: &MonotonicClock,
) -> (FrameOutcome, Option<GrayImage>) {
    let mut outcome = FrameOutcome::default();
    let other = 1 - panorama.reference.min(1);
    let (Some(Some(reference)), Some(Some(other))) =
        (images.get(panorama.reference), images.get(other))
    else {
        return (outcome, None);
    };
    let mut stages = WallStages {
        wall,
        last: wall.now(),
        ns: [0; Stage::ALL.len()],
    };
    let start = stages.last;
    let Ok(pixels) = panorama
        .table
        .stitch_gray8(reference.as_raw(), other.as_raw())
    else {
        return (outcome, None);
    };
    let grid = panorama.table.grid();
    let Some(image) = GrayImage::from_raw(grid.width_px, grid.height_px, pixels) else {
        return (outcome, None);
    };
    stages.lap(Stage::Decode);
    (outcome.fixes, _, outcome.blobs) =
        run_pipeline(&mut panorama.pipeline, &image, t, &[], &mut stages);
    outcome.processing_ns = Some((stages.last - start).ns);
    (outcome, Some(image))
}

/// The panorama of the plate in yard-aligned pixels at the cameras' resolution on the plate, and
/// its pipeline with the virtual camera straight above it.
fn panorama(
    graph: &Arc<TrackGraph>,
    calibration: &CameraSetCalibration,
    channels: &[SimCamera],
    locos: &[LocoBody],
    obstacles: &[KnownWagon],
    scale: f64,
) -> Result<Panorama, CameraSetupError> {
    // stitch.toml's order: the `from` camera first, then the `to` camera (the reference).
    let reference = 1;
    let (Some(to), Some(from)) = (
        calibration.cameras.get(reference),
        calibration.cameras.first(),
    ) else {
        return Err(CameraSetupError::UnknownCamera(
            "the stitch pair".to_owned(),
        ));
    };
    let (to_model, to_pose) = calibrated_at_scale(to, scale)?;
    let (from_model, _) = calibrated_at_scale(from, scale)?;
    let (min, max) = graph
        .plate()
        .bounds()
        .ok_or_else(|| CameraSetupError::UnknownCamera("a plate outline".to_owned()))?;
    let mm_per_px = to_pose.yard_from_camera.translation.vector.z / to_model.intrinsics.fx_px;
    let grid = PanoramaGrid::covering([min.x_mm, min.y_mm], [max.x_mm, max.y_mm], mm_per_px, 0.0);
    // The homography maps `from`'s undistorted 4K pixels to `to`'s; at a reduced scale both sides
    // scale with the intrinsics: H_s = S·H·S⁻¹ for S = diag(s, s, 1) about the pixel centres.
    let h = calibration.stitch.to_from_from;
    let s = nalgebra::Matrix3::new(
        scale,
        0.0,
        0.5 * scale - 0.5,
        0.0,
        scale,
        0.5 * scale - 0.5,
        0.0,
        0.0,
        1.0,
    );
    let s_inverse = s.try_inverse().unwrap_or_else(nalgebra::Matrix3::identity);
    let table = StitchTable::build(
        &grid,
        StitchCamera {
            model: &to_model,
            pose: &to_pose,
        },
        &from_model,
        &(s * h * s_inverse),
    )?;
    let virtual_camera = panorama_camera(&grid);
    let mut config = CameraPipelineConfig::new(
        SensorId {
            system: SensorSystem::Camera,
            instance: u8::try_from(channels.len()).unwrap_or(u8::MAX),
        },
        virtual_camera.0,
        virtual_camera.1,
        FixNoise::from_plate_pose(
            DEFAULT_CENTROID_SIGMA_PX,
            to.plate_pose.as_ref(),
            DEFAULT_CALIBRATION_SIGMA_MM,
        ),
    );
    // A panorama pixel is a camera pixel on the plate: one cell each.
    config.background.step_px = 1;
    let pipeline =
        CameraPipeline::new(config, Arc::clone(graph), locos, obstacles).map_err(|source| {
            CameraSetupError::Pipeline {
                camera: "panorama".to_owned(),
                source,
            }
        })?;
    Ok(Panorama {
        table,
        pipeline,
        reference,
    })
}

/// A pinhole camera straight above the plate whose image of the plane `z = 0` is the panorama:
/// pixel `(u, v)` sees yard `(origin_x + u·m, origin_y − v·m)`.
fn panorama_camera(grid: &PanoramaGrid) -> (CameraModel, Pose) {
    let focal_px = PANORAMA_CAMERA_HEIGHT_MM / grid.mm_per_px;
    let model = CameraModel {
        intrinsics: Intrinsics {
            fx_px: focal_px,
            fy_px: focal_px,
            cx_px: 0.0,
            cy_px: 0.0,
            width_px: grid.width_px,
            height_px: grid.height_px,
        },
        distortion: Distortion::BrownConrady {
            k1: 0.0,
            k2: 0.0,
            p1: 0.0,
            p2: 0.0,
            k3: 0.0,
        },
    };
    let pose = Pose::from_yaw_pitch_roll_deg(
        [
            grid.origin_yard_mm[0],
            grid.origin_yard_mm[1],
            PANORAMA_CAMERA_HEIGHT_MM,
        ],
        0.0,
        0.0,
        0.0,
    );
    (model, pose)
}

/// A calibrated camera at `scale` of its calibrated resolution, with its plate pose.
fn calibrated_at_scale(
    camera: &CameraCalibration,
    scale: f64,
) -> Result<(CameraModel, Pose), CameraSetupError> {
    let plate_pose = camera
        .plate_pose
        .as_ref()
        .ok_or_else(|| CameraSetupError::NoPlatePose {
            camera: camera.camera_id.clone(),
        })?;
    Ok((camera.camera.scaled(scale), plate_pose.pose()))
}

/// The coarse grid's step at `scale` of 4K: the same cell on the plate (about 6 mm) at every
/// resolution, one pixel at 960×540 and below.
pub fn grid_step_px(scale: f64) -> u32 {
    ((FULL_SIZE_GRID_STEP_PX * scale).round() as u32).max(1)
}

/// The sensor id of camera `index`.
fn camera_sensor(index: usize) -> SensorId {
    SensorId {
        system: SensorSystem::Camera,
        instance: u8::try_from(index).unwrap_or(u8::MAX),
    }
}

#[cfg(test)]
#[allow(
    clippy::unwrap_used,
    reason = "a test fails loudly on the first surprise"
)]
mod tests {
    use super::*;

    /// A replay's cameras at an eighth of 4K (480×270), as `run --camera-res 270p` records them.
    fn frame_replay() -> FrameReplay {
        let (name, text) = crate::sim::BUILTIN_SCENARIOS
            .iter()
            .find(|(n, _)| *n == "default")
            .unwrap();
        let scenario = crate::sim::Scenario::parse(name, text).unwrap();
        let graph = Arc::new(
            crate::plan::builtin_layout(&scenario.layout)
                .unwrap()
                .unwrap(),
        );
        let resolved = scenario.resolve(&graph).unwrap();
        let calibration = CameraSetCalibration::builtin_sim().unwrap();
        FrameReplay::new(&graph, &resolved, &calibration, 0.125).unwrap()
    }

    #[test]
    fn a_preview_averages_whole_boxes_and_is_at_most_480_wide() {
        assert_eq!(
            [270, 480, 481, 960, 3840].map(preview_factor),
            [1, 1, 2, 2, 8]
        );
        // 5 × 3 at a factor of 2: the right column and the bottom row are left out.
        let frame = GrayImage::from_raw(5, 3, (0..15).map(|v| v * 10).collect()).unwrap();
        let preview = gray_preview(&frame, 2);
        assert_eq!(
            (preview.width_px, preview.height_px, preview.scale),
            (2, 1, 0.5)
        );
        // (0 + 10 + 50 + 60) / 4 and (20 + 30 + 70 + 80) / 4.
        assert_eq!(preview.pixels, [30, 50]);
        let same = gray_preview(&frame, 1);
        assert_eq!(same.pixels, frame.as_raw().clone());
    }

    #[test]
    fn a_blob_is_marked_fixed_when_it_was_taken_for_a_locomotive() {
        let blob = |kind| SeenBlob {
            rect: crate::vision::detect::background::PixelRect {
                x_px: 10,
                y_px: 20,
                width_px: 30,
                height_px: 40,
            },
            centroid_px: [25.0, 40.0],
            rough_xy: crate::geom::YardPoint::new(0.0, 0.0),
            kind,
        };
        let fixed = blob_mark(&blob(BlobKind::Loco(crate::measure::LocoId(2))));
        assert_eq!(fixed.rect_px, [10, 20, 30, 40]);
        assert_eq!(
            (fixed.loco, fixed.fixed),
            (Some(crate::measure::LocoId(2)), true)
        );
        for kind in [BlobKind::Wagon, BlobKind::Unknown, BlobKind::AtBorder] {
            assert_eq!(
                (blob_mark(&blob(kind)).loco, blob_mark(&blob(kind)).fixed),
                (None, false)
            );
        }
    }

    #[test]
    fn a_damaged_or_arithmetic_coded_frame_is_counted_corrupt() {
        let frame = GrayImage::from_fn(480, 270, |x, y| image::Luma([((x + y) % 200) as u8]));
        let good = jpeg::encode::encode_mjpeg(&frame, MJPEG_QUALITY).unwrap();
        let sof0 = good.windows(2).position(|w| w == [0xFF, 0xC0]).unwrap();
        let mut arithmetic = good.clone();
        arithmetic[sof0 + 1] = 0xC9;
        assert!(jpeg::segments::read_header(&arithmetic).unwrap().arithmetic);
        let cut = &good[..good.len() / 2];
        let mut replay = frame_replay();
        replay.frame_time(Timestamp::ZERO, &[(0, &good), (1, &good)]);
        assert_eq!((replay.frames, replay.corrupt_frames), (2, 0));
        replay.frame_time(Timestamp::from_ms(40), &[(0, &arithmetic), (1, cut)]);
        assert_eq!((replay.frames, replay.corrupt_frames), (4, 2));
    }
}
