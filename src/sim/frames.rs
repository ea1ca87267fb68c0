//! The ceiling cameras' frames of the simulated yard at run time (pure): the plate with the
//! locomotives and wagons on it, through each camera's *true* lens, at any resolution up to 4K.
//!
//! # The scene
//!
//! - **The plate** as [`crate::sim::render`] draws it (boards, the plan's sleepers and rails,
//!   clutter, the floor around it), tinted by material for the colour frame: warm wood, metallic
//!   rails, coloured clutter.
//! - **Bodies**: a locomotive is a box [`LOCO_WIDTH_MM`] wide and `length_mm` long from
//!   [`LOCO_BOTTOM_MM`] (above the rails) up to its roof at `marker_height_mm`, centred on the
//!   truth's point and turned to the heading its front faces; its roof is lighter than its colour
//!   with a darker band along both long edges. A wagon is a lower box ([`WAGON_WIDTH_MM`] wide,
//!   [`WAGON_BOTTOM_MM`] to [`WAGON_TOP_MM`]) at its track position. The detection pipeline models a
//!   body with these same constants.
//! - **Light**: the ceiling lights are diffuse, so faces are shaded by their orientation only (roof
//!   [`ROOF_BRIGHTNESS`], long sides [`LONG_SIDE_BRIGHTNESS`], ends [`END_BRIGHTNESS`]), and every
//!   body casts a soft shadow on the plate: the plate is darkened by `1 − s·exp(−d²/2w²)` of the
//!   distance `d` outside the body's footprint, shifted a little away from the room's centre (the
//!   lights are spread over the ceiling, the body's outer side sees fewer of them). Shadows fall on
//!   the plate only. A global brightness drifts slowly (a sum of three sinusoids of incommensurate
//!   periods with seeded phases, like mains-driven lights warming up and daylight through a window)
//!   with a slow linear gradient across the plate; both are pure functions of the frame's time and
//!   the seed, so any frame renders on its own and a run is reproducible.
//!
//! # The sensor
//!
//! `value = exposure · vignetting · gain(t, plate point) · albedo + noise`, rounded to 8 bits. The
//! noise is Gaussian, drawn once into a table of [`NOISE_PERIOD`] values; every row of a frame reads
//! it from an offset hashed from `(seed, camera, frame index, row)`, so noise costs one load per
//! pixel and differs between frames and cameras. The grey frame is what the pipeline decodes a
//! webcam's colour to (BT.601 luma): its signal is exactly the luma of the colour frame's, its noise
//! is drawn for the luma directly.
//!
//! # Cost
//!
//! Everything static is computed once per camera and resolution: the ray grid (render.rs), the
//! plate's `exposure · vignetting · albedo` and its material per pixel, and the plate points of a
//! coarse grid for the light gradient. A frame is one pass over the image (base · gain + noise) and
//! the pixels of each body's projected bounding box (body and shadow; overlapping boxes merged),
//! where rays are cast against the boxes by the slab method (Kay & Kajiya 1986). The box is
//! resolved as a quadtree of blocks: a block whose corners all see the plate takes the (smooth)
//! shadow interpolated between them, one whose corners all see the same face is that face, and
//! the others are split down to pixels; a pixel whose corners differ is supersampled
//! ([`DEFAULT_SUPERSAMPLING`]² samples), so edges are anti-aliased as a sensor integrates them.
//! Blocks stay narrower than the features they could hide (see `BlockSizes`).

use image::{GrayImage, RgbImage};
use nalgebra::{Matrix3, Point3, Vector3};
use rand::SeedableRng;
use rand_chacha::ChaCha8Rng;

use crate::geom::YardPoint;
use crate::measure::LocoId;
use crate::plan::TrackGraph;
use crate::sim::TruthSample;
use crate::sim::render::{CameraRenderer, LensError, PlateMaterial, PlateTexture};
use crate::sim::scenario::{LocoSpec, ResolvedWagon};
use crate::sim::world::TrueCamera;
use crate::time::Timestamp;

/// Width of a locomotive's body (G scale, 1:22.5).
pub const LOCO_WIDTH_MM: f64 = 110.0;
/// Height of a locomotive's body's underside above the plate (it clears the rails).
pub const LOCO_BOTTOM_MM: f64 = 15.0;
/// Width of the darker band along each long edge of a locomotive's roof.
pub const LOCO_ROOF_BAND_MM: f64 = 14.0;
/// Width of a wagon's body.
pub const WAGON_WIDTH_MM: f64 = 100.0;
/// Height of a wagon's body's underside above the plate.
pub const WAGON_BOTTOM_MM: f64 = 15.0;
/// Height of a wagon's top above the plate.
pub const WAGON_TOP_MM: f64 = 90.0;

/// Brightness of the faces under the diffuse ceiling light, relative to the roof's.
pub const ROOF_BRIGHTNESS: f32 = 1.0;
pub const LONG_SIDE_BRIGHTNESS: f32 = 0.72;
pub const END_BRIGHTNESS: f32 = 0.62;
/// A roof is its colour lightened this far towards white (a weathered, light-catching top).
const ROOF_LIGHTENING: f32 = 0.05;
/// The roof's edge bands are the colour darkened by this factor.
const ROOF_BAND_BRIGHTNESS: f32 = 0.55;

/// Locomotive colours by id (1 red, 2 blue, 3 yellow, 4 green, then again), RGB albedos. Every
/// face of the first two differs from the wood in luma by far more than the sensor noise: a face
/// as bright as the plate behind it is invisible to background subtraction in grey.
pub const LOCO_COLOURS: [BodyColour; 4] = [
    BodyColour::new(0.78, 0.13, 0.10),
    BodyColour::new(0.12, 0.20, 0.55),
    BodyColour::new(0.90, 0.72, 0.12),
    BodyColour::new(0.18, 0.55, 0.25),
];
/// A wagon's colour: freight-car brown.
pub const WAGON_COLOUR: BodyColour = BodyColour::new(0.45, 0.27, 0.17);

/// The default sensor and light (see [`FrameOptions`]).
pub const DEFAULT_EXPOSURE_GRAY: f64 = 235.0;
pub const DEFAULT_VIGNETTING: f64 = 0.25;
pub const DEFAULT_NOISE_GRAY: f64 = 2.0;
pub const DEFAULT_SUPERSAMPLING: u32 = 3;
pub const DEFAULT_DRIFT_AMPLITUDE: f64 = 0.10;
pub const DEFAULT_DRIFT_PERIOD_S: f64 = 240.0;
pub const DEFAULT_GRADIENT_AMPLITUDE: f64 = 0.05;
/// Darkening of the plate at a body's footprint: faint, as under diffuse ceiling lights. Deeper shadows
/// than the detector's minimum contrast join the blob and bias its centroid (no shadow model).
pub const DEFAULT_SHADOW_STRENGTH: f64 = 0.12;
pub const DEFAULT_SHADOW_WIDTH_MM: f64 = 25.0;
pub const DEFAULT_SHADOW_OFFSET_MM: f64 = 8.0;

/// Periods of the drift's three sinusoids as fractions of [`FrameOptions::drift_period_s`]
/// (golden-ratio steps: never in phase again), and their shares of the amplitude (summing to 1,
/// so the drift stays within ± the amplitude).
const DRIFT_PERIOD_FRACTIONS: [f64; 3] = [1.0, 0.618, 0.382];
const DRIFT_SHARES: [f64; 3] = [0.5, 0.3, 0.2];
/// Periods of the gradient's x and y components as multiples of the drift period.
const GRADIENT_PERIOD_FACTORS: [f64; 2] = [1.31, 1.73];

/// Gaussian values in the noise table; a row reads [`NOISE_PERIOD`] + width of them at most.
pub const NOISE_PERIOD: usize = 1 << 20;
/// Largest image side a renderer accepts (4K UHD is 3840 × 2160).
pub const MAX_SIDE_PX: u32 = 4096;
/// Pixels between the nodes of the light-gradient grid (the gradient is linear on the plate).
const LIGHT_GRID_STEP_PX: usize = 16;
/// Margin around a body's projected bounding box, for the curvature of its edges between the
/// sampled points and for anti-aliasing.
const ROI_MARGIN_PX: f64 = 2.0;
/// Largest side of the blocks a body's region is resolved by.
const MAX_BLOCK_PX: usize = 16;
/// How much a wide-angle lens's barrel distortion and the distance shrink a feature at the
/// image's corners against the nadir (the lab's lenses: k1 ≈ −0.3 at r ≈ 1.3).
const EDGE_COMPRESSION: f64 = 0.5;
/// Points sampled along each edge of a box to find its image bounding box.
const EDGE_SAMPLES: u32 = 4;
/// A shadow is cut off where it darkens by less than this (well under one grey level).
const SHADOW_CUTOFF: f64 = 1e-3;
/// Directions closer to parallel to an axis than this have no slab crossing on that axis.
const RAY_PARALLEL_MIN: f64 = 1e-12;
/// BT.601 luma weights of R, G and B.
const LUMA_WEIGHTS: [f32; 3] = [0.299, 0.587, 0.114];
/// Salt of the noise table's seed, so it does not repeat the scene's other seeded sources.
const NOISE_TABLE_SALT: u64 = 0x4E01_5E7A_B1E0_0001;
/// Salts of the drift's phases.
const DRIFT_SALT: u64 = 0xD41F_7000;

/// Colour tints of the plate's materials, before normalising to unit luma (so the colour frame's
/// luma is the grey albedo render.rs paints).
const TINT_FLOOR: [f32; 3] = [1.0, 1.0, 0.96];
const TINT_WOOD: [f32; 3] = [1.28, 0.96, 0.62];
const TINT_SLEEPER: [f32; 3] = [1.2, 0.96, 0.78];
const TINT_RAIL: [f32; 3] = [0.94, 1.0, 1.1];
/// Clutter items take these tints in turn (papers, cardboard, tape, a blue cloth, a green box...).
const TINTS_CLUTTER: [[f32; 3]; 8] = [
    [1.0, 1.0, 1.0],
    [1.5, 0.8, 0.6],
    [0.6, 0.95, 1.6],
    [0.8, 1.15, 0.8],
    [1.3, 1.05, 0.45],
    [1.25, 0.95, 0.75],
    [1.1, 0.85, 1.3],
    [0.95, 1.0, 1.05],
];

/// An RGB albedo (fractions of white, each in [0, 1]).
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct BodyColour {
    pub rgb: [f32; 3],
}

impl BodyColour {
    /// The colour of RGB albedos `r`, `g`, `b`.
    #[must_use]
    pub const fn new(r: f32, g: f32, b: f32) -> Self {
        Self { rgb: [r, g, b] }
    }

    /// The colour of a locomotive: [`LOCO_COLOURS`] by its id.
    #[must_use]
    pub fn of_loco(loco: LocoId) -> Self {
        let index = usize::from(loco.0.wrapping_sub(1)) % LOCO_COLOURS.len();
        LOCO_COLOURS[index]
    }

    fn scaled(self, factor: f32) -> Self {
        Self {
            rgb: self.rgb.map(|c| c * factor),
        }
    }

    fn lightened(self, towards_white: f32) -> Self {
        Self {
            rgb: self.rgb.map(|c| c + (1.0 - c) * towards_white),
        }
    }
}

/// BT.601 luma of an RGB triple.
fn luma(rgb: [f32; 3]) -> f32 {
    LUMA_WEIGHTS[0] * rgb[0] + LUMA_WEIGHTS[1] * rgb[1] + LUMA_WEIGHTS[2] * rgb[2]
}

/// A locomotive's body in one frame.
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct LocoBody {
    pub loco: LocoId,
    /// Centre of the body's footprint.
    pub xy: YardPoint,
    /// Heading of the body's long axis (its front), rad.
    pub heading_rad: f64,
    pub length_mm: f64,
    /// Height of the roof above the plate.
    pub top_mm: f64,
    pub colour: BodyColour,
}

impl LocoBody {
    /// The body of `spec`'s locomotive where the truth has it: roof at its marker height, turned
    /// to the heading its front faces, in its id's colour.
    #[must_use]
    pub fn from_truth(sample: &TruthSample, spec: &LocoSpec) -> Self {
        Self {
            loco: sample.loco,
            xy: sample.xy,
            heading_rad: sample.front_heading_rad,
            length_mm: spec.length_mm,
            top_mm: spec.marker_height_mm,
            colour: BodyColour::of_loco(sample.loco),
        }
    }
}

/// A wagon's body in one frame.
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct WagonBody {
    /// Centre of the body's footprint.
    pub xy: YardPoint,
    /// Heading of the body's long axis, rad (either way along the track).
    pub heading_rad: f64,
    pub length_mm: f64,
    pub colour: BodyColour,
}

impl WagonBody {
    /// The body of a scenario's wagon at its track position on `graph`.
    #[must_use]
    pub fn on_track(wagon: &ResolvedWagon, graph: &TrackGraph) -> Self {
        let pose = graph.pose_at(wagon.pos);
        Self {
            xy: pose.at,
            heading_rad: pose.heading_rad,
            length_mm: wagon.spec.length_mm,
            colour: WAGON_COLOUR,
        }
    }
}

/// The light and the sensor of a rendering; [`FrameOptions::default`] holds the `DEFAULT_*`
/// constants.
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct FrameOptions {
    /// Grey value of albedo 1 at the image centre under the mean light.
    pub exposure_gray: f64,
    /// Relative brightness lost at the image corner (`1 − v·(r/r_corner)²`, as render.rs).
    pub vignetting: f64,
    /// Standard deviation of the sensor noise, grey levels.
    pub noise_gray: f64,
    /// Samples per side of a supersampled pixel at a body's edges.
    pub supersampling: u32,
    /// Largest relative change of the global brightness (0.1 = ±10 %).
    pub drift_amplitude: f64,
    /// Period of the drift's slowest sinusoid, s.
    pub drift_period_s: f64,
    /// Largest relative change of the brightness across the plate (at its corners).
    pub gradient_amplitude: f64,
    /// Darkening of the plate at a body's footprint (`s`).
    pub shadow_strength: f64,
    /// Width of the shadow's falloff outside the footprint (`w`), mm.
    pub shadow_width_mm: f64,
    /// Shift of the shadow away from the room's centre, mm.
    pub shadow_offset_mm: f64,
    /// Seed of the noise and the drift's phases.
    pub seed: u64,
}

impl Default for FrameOptions {
    fn default() -> Self {
        Self {
            exposure_gray: DEFAULT_EXPOSURE_GRAY,
            vignetting: DEFAULT_VIGNETTING,
            noise_gray: DEFAULT_NOISE_GRAY,
            supersampling: DEFAULT_SUPERSAMPLING,
            drift_amplitude: DEFAULT_DRIFT_AMPLITUDE,
            drift_period_s: DEFAULT_DRIFT_PERIOD_S,
            gradient_amplitude: DEFAULT_GRADIENT_AMPLITUDE,
            shadow_strength: DEFAULT_SHADOW_STRENGTH,
            shadow_width_mm: DEFAULT_SHADOW_WIDTH_MM,
            shadow_offset_mm: DEFAULT_SHADOW_OFFSET_MM,
            seed: 1,
        }
    }
}

/// Why a frame renderer cannot be built.
#[derive(Debug, thiserror::Error)]
pub enum FrameError {
    #[error("image scale {scale} is not a positive finite number")]
    BadScale { scale: f64 },
    #[error(
        "camera \"{camera}\" at {width_px}x{height_px} px exceeds the {MAX_SIDE_PX} px a frame may have on a side"
    )]
    TooLarge {
        camera: String,
        width_px: u32,
        height_px: u32,
    },
    #[error(transparent)]
    Lens(#[from] LensError),
}

/// A world camera at `scale` times its resolution, keeping OpenCV's pixel-centre convention (the
/// image's outer edge `u = −0.5` stays its edge).
#[must_use]
pub fn scaled_camera(camera: &TrueCamera, scale: f64) -> TrueCamera {
    let size = |px: u32| ((f64::from(px) * scale).round().max(2.0)) as u32;
    let centre = |c: f64| (c + 0.5) * scale - 0.5;
    TrueCamera {
        width_px: size(camera.width_px),
        height_px: size(camera.height_px),
        fx_px: camera.fx_px * scale,
        fy_px: camera.fy_px * scale,
        cx_px: centre(camera.cx_px),
        cy_px: centre(camera.cy_px),
        ..camera.clone()
    }
}

/// The scale that renders `camera` `width_px` wide.
#[must_use]
pub fn scale_for_width(camera: &TrueCamera, width_px: u32) -> f64 {
    f64::from(width_px) / f64::from(camera.width_px.max(1))
}

/// A seeded 64-bit mix (SplitMix64's finaliser).
fn mix(mut h: u64) -> u64 {
    h = (h ^ (h >> 30)).wrapping_mul(0xBF58_476D_1CE4_E5B9);
    h = (h ^ (h >> 27)).wrapping_mul(0x94D0_49BB_1331_11EB);
    h ^ (h >> 31)
}

/// FNV-1a of a camera's id: the camera's share of the noise seed.
fn camera_key(id: &str) -> u64 {
    id.bytes().fold(0xCBF2_9CE4_8422_2325, |h, b| {
        (h ^ u64::from(b)).wrapping_mul(0x0100_0000_01B3)
    })
}

/// A uniform phase in [0, 2π) from a seed.
fn phase(seed: u64, salt: u64) -> f64 {
    (mix(seed ^ salt) >> 11) as f64 / (1u64 << 53) as f64 * std::f64::consts::TAU
}

/// The light of one instant: `gain = global · (1 + slope_x·x_n + slope_y·y_n)`, with `x_n, y_n`
/// the plate point normalised to [−1, 1] over the plate.
#[derive(Debug, Clone, Copy, PartialEq)]
struct Lighting {
    global: f64,
    slope: [f64; 2],
}

impl Lighting {
    fn at(options: &FrameOptions, t: Timestamp) -> Self {
        let t_s = t.t_ns as f64 * 1e-9;
        let period_s = options.drift_period_s.max(f64::MIN_POSITIVE);
        let wave = |period: f64, salt: u64| {
            (std::f64::consts::TAU * t_s / period + phase(options.seed, salt)).sin()
        };
        let drift: f64 = DRIFT_PERIOD_FRACTIONS
            .iter()
            .zip(DRIFT_SHARES)
            .zip(0_u64..)
            .map(|((fraction, share), k)| share * wave(period_s * fraction, DRIFT_SALT + k))
            .sum();
        // Each component up to half the amplitude: the sum stays within it at the plate corners.
        let half = options.gradient_amplitude / 2.0;
        let slope = [0, 1].map(|axis: usize| {
            half * wave(
                period_s * GRADIENT_PERIOD_FACTORS[axis],
                DRIFT_SALT + 16 + axis as u64,
            )
        });
        Self {
            global: 1.0 + options.drift_amplitude * drift,
            slope,
        }
    }
}

/// The face of a box a ray enters by.
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
enum Face {
    Roof,
    RoofBand,
    LongSide,
    End,
}

impl Face {
    const COUNT: usize = 4;

    fn index(self) -> usize {
        match self {
            Self::Roof => 0,
            Self::RoofBand => 1,
            Self::LongSide => 2,
            Self::End => 3,
        }
    }
}

/// A body as the renderer sees it: an oriented box with its shading and its shadow, precomputed
/// for one frame and one camera.
#[derive(Debug, Clone, PartialEq)]
struct BodyBox {
    centre: [f64; 2],
    /// cos and sin of the heading: local x along the body.
    cos: f64,
    sin: f64,
    half_length_mm: f64,
    half_width_mm: f64,
    bottom_mm: f64,
    top_mm: f64,
    roof_band_mm: f64,
    /// Colour of each face, in [`Face::index`] order.
    face_rgb: [[f32; 3]; 4],
    /// The camera's centre in the box's frame.
    camera_local: [f64; 3],
    /// Maps a ray in the camera frame to the box's frame.
    local_from_camera: Matrix3<f64>,
    /// Centre of the shadow's footprint (the body's, shifted away from the room's centre).
    shadow_centre: [f64; 2],
}

impl BodyBox {
    #[allow(clippy::too_many_arguments, reason = "a box is its dimensions")]
    fn new(
        xy: YardPoint,
        heading_rad: f64,
        length_mm: f64,
        width_mm: f64,
        bottom_mm: f64,
        top_mm: f64,
        roof_band_mm: f64,
        colour: BodyColour,
        scene: &SceneFrame,
    ) -> Self {
        let (sin, cos) = heading_rad.sin_cos();
        let centre = [xy.x_mm, xy.y_mm];
        let roof = colour.lightened(ROOF_LIGHTENING).scaled(ROOF_BRIGHTNESS);
        let face_rgb = [
            roof.rgb,
            colour.scaled(ROOF_BAND_BRIGHTNESS).rgb,
            colour.scaled(LONG_SIDE_BRIGHTNESS).rgb,
            colour.scaled(END_BRIGHTNESS).rgb,
        ];
        let away = [
            centre[0] - scene.room_centre[0],
            centre[1] - scene.room_centre[1],
        ];
        let away_norm = away[0].hypot(away[1]);
        let shift = if away_norm > 0.0 {
            scene.shadow_offset_mm / away_norm
        } else {
            0.0
        };
        let local_from_yard = Matrix3::new(cos, sin, 0.0, -sin, cos, 0.0, 0.0, 0.0, 1.0);
        let mut body = Self {
            centre,
            cos,
            sin,
            half_length_mm: length_mm.max(0.0) / 2.0,
            half_width_mm: width_mm.max(0.0) / 2.0,
            bottom_mm,
            top_mm: top_mm.max(bottom_mm),
            roof_band_mm,
            face_rgb,
            camera_local: [0.0; 3],
            local_from_camera: local_from_yard * scene.yard_from_camera,
            shadow_centre: [centre[0] + away[0] * shift, centre[1] + away[1] * shift],
        };
        let [x, y] = body.local_xy(scene.camera_centre.x, scene.camera_centre.y, centre);
        body.camera_local = [x, y, scene.camera_centre.z];
        body
    }

    /// A yard point's coordinates along and across the body, relative to `origin`.
    fn local_xy(&self, x_mm: f64, y_mm: f64, origin: [f64; 2]) -> [f64; 2] {
        let (dx, dy) = (x_mm - origin[0], y_mm - origin[1]);
        [
            self.cos * dx + self.sin * dy,
            -self.sin * dx + self.cos * dy,
        ]
    }

    /// Where the ray `(x, y, 1)` of the camera frame enters the box (its distance in units of
    /// that ray) and by which face: the slab method.
    fn hit(&self, normalised: [f64; 2]) -> Option<(f64, Face)> {
        let d = self.local_from_camera * Vector3::new(normalised[0], normalised[1], 1.0);
        let o = self.camera_local;
        let low = [-self.half_length_mm, -self.half_width_mm, self.bottom_mm];
        let high = [self.half_length_mm, self.half_width_mm, self.top_mm];
        let mut near = f64::NEG_INFINITY;
        let mut far = f64::INFINITY;
        let mut entry_axis = 2;
        for (axis, &direction) in d.iter().enumerate() {
            if direction.abs() < RAY_PARALLEL_MIN {
                if o[axis] < low[axis] || o[axis] > high[axis] {
                    return None;
                }
                continue;
            }
            let inverse = 1.0 / direction;
            let (a, b) = (
                (low[axis] - o[axis]) * inverse,
                (high[axis] - o[axis]) * inverse,
            );
            let (t0, t1) = if a <= b { (a, b) } else { (b, a) };
            if t0 > near {
                near = t0;
                entry_axis = axis;
            }
            far = far.min(t1);
            if near > far {
                return None;
            }
        }
        if far <= 0.0 {
            return None;
        }
        let face = match entry_axis {
            0 => Face::End,
            1 => Face::LongSide,
            _ => {
                let across = o[1] + near * d[1];
                if across.abs() > self.half_width_mm - self.roof_band_mm {
                    Face::RoofBand
                } else {
                    Face::Roof
                }
            }
        };
        Some((near, face))
    }

    /// The factor this body's shadow darkens the plate by at a yard point (1 beyond its reach).
    fn shadow_at(&self, [x_mm, y_mm]: [f64; 2], profile: &ShadowProfile) -> f32 {
        let [along, across] = self.local_xy(x_mm, y_mm, self.shadow_centre);
        let dx = (along.abs() - self.half_length_mm).max(0.0);
        let dy = (across.abs() - self.half_width_mm).max(0.0);
        profile.factor(dx * dx + dy * dy)
    }

    /// Yard points along the box's edges.
    fn box_outline_yard(&self) -> Vec<[f64; 3]> {
        let (hl, hw) = (self.half_length_mm, self.half_width_mm);
        let mut points = self.ring_yard(self.centre, [hl, hw], self.bottom_mm);
        points.extend(self.ring_yard(self.centre, [hl, hw], self.top_mm));
        // The vertical edges' middles (the bottom and top rings hold their ends).
        let mid_mm = (self.bottom_mm + self.top_mm) / 2.0;
        points.extend(
            self.ring_yard(self.centre, [hl, hw], mid_mm)
                .into_iter()
                .step_by(EDGE_SAMPLES as usize),
        );
        points
    }

    /// Yard points along the outer outline of the shadow on the plate.
    fn shadow_outline_yard(&self, shadow_reach_mm: f64) -> Vec<[f64; 3]> {
        let half = [
            self.half_length_mm + shadow_reach_mm,
            self.half_width_mm + shadow_reach_mm,
        ];
        self.ring_yard(self.shadow_centre, half, 0.0)
    }

    /// [`EDGE_SAMPLES`] points along each side of a rectangle aligned with the body, starting at
    /// its corners, at height `z_mm`.
    fn ring_yard(&self, origin: [f64; 2], half: [f64; 2], z_mm: f64) -> Vec<[f64; 3]> {
        let rectangle = [[-1.0, -1.0], [1.0, -1.0], [1.0, 1.0], [-1.0, 1.0]];
        let mut points = Vec::with_capacity(4 * EDGE_SAMPLES as usize);
        for k in 0..4 {
            let (a, b) = (rectangle[k], rectangle[(k + 1) % 4]);
            for i in 0..EDGE_SAMPLES {
                let f = f64::from(i) / f64::from(EDGE_SAMPLES);
                let along = half[0] * (a[0] + (b[0] - a[0]) * f);
                let across = half[1] * (a[1] + (b[1] - a[1]) * f);
                points.push([
                    origin[0] + self.cos * along - self.sin * across,
                    origin[1] + self.sin * along + self.cos * across,
                    z_mm,
                ]);
            }
        }
        points
    }
}

/// What every body of one frame shares: the camera, the room, the shadow's offset.
struct SceneFrame {
    camera_centre: Point3<f64>,
    yard_from_camera: Matrix3<f64>,
    room_centre: [f64; 2],
    shadow_offset_mm: f64,
}

/// The shadow's falloff `1 − s·exp(−d²/2w²)` tabulated over `d²` up to its cut-off
/// ([`SHADOW_CUTOFF`]), interpolated linearly (an exponential per pixel and body is the largest
/// cost of a body's region otherwise).
#[derive(Debug, Clone, PartialEq)]
struct ShadowProfile {
    /// Factor at `d² = k / per_mm2`.
    table: Vec<f32>,
    per_mm2: f64,
    /// `d²` from which the factor is 1.
    reach2_mm2: f64,
}

/// Entries of the shadow's table (its interpolation error is below 1e-4).
const SHADOW_TABLE_LEN: usize = 1024;

impl ShadowProfile {
    fn new(options: &FrameOptions) -> Self {
        let falloff = shadow_falloff_mm(options);
        let reach2_mm2 = falloff * falloff;
        if reach2_mm2 <= 0.0 {
            return Self {
                table: vec![1.0; 2],
                per_mm2: 0.0,
                reach2_mm2: 0.0,
            };
        }
        let w2 = options.shadow_width_mm.powi(2).max(f64::MIN_POSITIVE);
        let per_mm2 = (SHADOW_TABLE_LEN - 1) as f64 / reach2_mm2;
        let table = (0..=SHADOW_TABLE_LEN)
            .map(|k| {
                let d2 = k as f64 / per_mm2;
                (1.0 - options.shadow_strength * (-d2 / (2.0 * w2)).exp()) as f32
            })
            .collect();
        Self {
            table,
            per_mm2,
            reach2_mm2,
        }
    }

    fn factor(&self, d2_mm2: f64) -> f32 {
        if d2_mm2 >= self.reach2_mm2 {
            return 1.0;
        }
        let x = d2_mm2 * self.per_mm2;
        let k = x as usize;
        let f = (x - k as f64) as f32;
        match (self.table.get(k), self.table.get(k + 1)) {
            (Some(&a), Some(&b)) => a + (b - a) * f,
            _ => 1.0,
        }
    }
}

/// The image regions of one body: what its shadow and its box may change, and its box alone.
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
struct BodyRegions {
    full: Roi,
    body: Option<Roi>,
}

/// A body near a region, with its own regions.
#[derive(Debug, Clone, Copy)]
struct NearBody<'a> {
    body: &'a BodyBox,
    regions: BodyRegions,
}

/// Whether the pixel corner `(i − ½, j − ½)` lies in a region (on its outline included).
fn corner_in(roi: &Roi, i: usize, j: usize) -> bool {
    (roi[0]..=roi[2]).contains(&i) && (roi[1]..=roi[3]).contains(&j)
}

/// Whether pixel `(i, j)` lies in a region.
fn pixel_in(roi: &Roi, i: usize, j: usize) -> bool {
    (roi[0]..roi[2]).contains(&i) && (roi[1]..roi[3]).contains(&j)
}

/// What a pixel corner sees: a face id (0: the plate, else `1 + 4·body + face`, `body` indexing
/// the region's near bodies) and, on the
/// plate, the shadows' factor there.
#[derive(Debug, Clone, Copy, PartialEq)]
struct Corner {
    id: usize,
    shadow: f32,
}

const PLATE_IN_FULL_LIGHT: Corner = Corner { id: 0, shadow: 1.0 };

/// The pixel corners of a region (one block side beyond it), each cast once when first needed.
struct Lattice {
    origin: [usize; 2],
    columns: usize,
    corners: Vec<Option<Corner>>,
}

impl Lattice {
    /// Room for the corners of `region` and of the blocks that overhang it.
    fn new(region: &Roi) -> Self {
        let [u0, v0, u1, v1] = *region;
        let columns = u1 - u0 + MAX_BLOCK_PX + 1;
        let rows = v1 - v0 + MAX_BLOCK_PX + 1;
        Self {
            origin: [u0, v0],
            columns,
            corners: vec![None; columns * rows],
        }
    }

    fn get(&mut self, i: usize, j: usize, cast: impl FnOnce(usize, usize) -> Corner) -> Corner {
        let index = (j - self.origin[1]) * self.columns + i - self.origin[0];
        match self.corners.get_mut(index) {
            Some(Some(corner)) => *corner,
            Some(slot) => *slot.insert(cast(i, j)),
            None => cast(i, j),
        }
    }
}

/// Sides of the blocks a body's region is resolved by, px (powers of two).
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
struct BlockSizes {
    /// Within the narrowest body ([`WAGON_WIDTH_MM`]): the plate away from bodies' boxes.
    plate_px: usize,
    /// Within the narrowest feature of a body ([`LOCO_ROOF_BAND_MM`]).
    band_px: usize,
}

impl BlockSizes {
    /// The largest powers of two (up to [`MAX_BLOCK_PX`]) within the features as they appear
    /// at the image's corners, at the height nearest the camera: no face boundary passes
    /// through a block without separating its corners (only a side face seen almost edge-on,
    /// narrower than a block, can be missed: it is then drawn as its neighbours).
    fn of(camera: &TrueCamera) -> Self {
        let nearest_mm = (camera.z_mm - LOCO_BOTTOM_MM).max(1.0);
        let px_per_mm = camera.fx_px.min(camera.fy_px) / nearest_mm * EDGE_COMPRESSION;
        let fit = |feature_mm: f64| {
            let mut block = 1;
            while block * 2 <= MAX_BLOCK_PX && (block * 2) as f64 <= feature_mm * px_per_mm {
                block *= 2;
            }
            block
        };
        let band_px = fit(LOCO_ROOF_BAND_MM);
        Self {
            plate_px: fit(WAGON_WIDTH_MM).max(band_px),
            band_px,
        }
    }
}

/// Which channels a rendering writes.
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
enum Channels {
    Gray,
    Rgb,
}

impl Channels {
    fn count(self) -> usize {
        match self {
            Self::Gray => 1,
            Self::Rgb => 3,
        }
    }
}

/// One pixel of a body's region: the bodies' light and the plate's share of it.
#[derive(Debug, Clone, Copy, PartialEq)]
struct PixelMix {
    /// Mean over the samples of the bodies' RGB albedo times exposure and vignetting.
    body_rgb: [f32; 3],
    /// Mean over the samples of the plate's shadow factor (0 for samples on a body).
    plate_weight: f32,
}

/// The image rectangle `[u0, v0, u1, v1)` (half-open) a body may change.
type Roi = [usize; 4];

/// One ceiling camera's frames of the simulated yard (see the module documentation).
#[derive(Debug, Clone)]
pub struct YardFrameRenderer {
    camera: TrueCamera,
    renderer: CameraRenderer,
    options: FrameOptions,
    width: usize,
    height: usize,
    /// `exposure · vignetting · albedo` of the plate per pixel (row-major).
    base: Vec<f32>,
    /// The plate's material code per pixel (an index of `tints`).
    material: Vec<u8>,
    /// Unit-luma RGB tint per material code.
    tints: Vec<[f32; 3]>,
    /// Plate points of the light grid's nodes, normalised to [−1, 1] over the plate.
    light_grid: Vec<[f64; 2]>,
    light_columns: usize,
    /// Gaussian noise, `NOISE_PERIOD + width` values of standard deviation `noise_gray`.
    noise: Vec<f32>,
    camera_key: u64,
    room_centre: [f64; 2],
    /// The camera's centre and orientation in the yard.
    origin: Point3<f64>,
    yard_from_camera: Matrix3<f64>,
    shadow_profile: ShadowProfile,
    /// Sides of the blocks a body's region is resolved by (see `region_mixes`).
    blocks: BlockSizes,
    /// Squared radius of the image corner from the principal point, px² (vignetting).
    corner_r2_px2: f64,
    /// Largest undistorted normalised radius the image reaches (beyond it the lens may fold).
    field_radius: f64,
}

impl YardFrameRenderer {
    /// The renderer of `camera` at `scale` times its resolution over `plate`. Builds the static
    /// background: about a second per megapixel, once.
    ///
    /// # Errors
    ///
    /// [`FrameError::BadScale`] for a scale that is not positive and finite,
    /// [`FrameError::TooLarge`] beyond [`MAX_SIDE_PX`], [`FrameError::Lens`] when the lens does not
    /// invert over the image.
    pub fn new(
        camera: &TrueCamera,
        scale: f64,
        plate: &PlateTexture,
        options: FrameOptions,
    ) -> Result<Self, FrameError> {
        if !(scale.is_finite() && scale > 0.0) {
            return Err(FrameError::BadScale { scale });
        }
        let camera = scaled_camera(camera, scale);
        if camera.width_px > MAX_SIDE_PX || camera.height_px > MAX_SIDE_PX {
            return Err(FrameError::TooLarge {
                camera: camera.id.clone(),
                width_px: camera.width_px,
                height_px: camera.height_px,
            });
        }
        let renderer = CameraRenderer::new(&camera)?;
        let (width, height) = (camera.width_px as usize, camera.height_px as usize);
        let (cx, cy) = (camera.cx_px, camera.cy_px);
        let corner_r2_px2 = cx.max(width as f64 - cx).powi(2) + cy.max(height as f64 - cy).powi(2);
        let (min, max) = plate.extent_mm();
        let room_centre = [(min.x_mm + max.x_mm) / 2.0, (min.y_mm + max.y_mm) / 2.0];
        let pose = camera.pose();
        let mut frames = Self {
            origin: Point3::from(pose.yard_from_camera.translation.vector),
            yard_from_camera: *pose.yard_from_camera.rotation.to_rotation_matrix().matrix(),
            shadow_profile: ShadowProfile::new(&options),
            blocks: BlockSizes::of(&camera),
            field_radius: field_radius(&camera)?,
            camera_key: camera_key(&camera.id),
            camera,
            renderer,
            options,
            width,
            height,
            base: Vec::new(),
            material: Vec::new(),
            tints: material_tints(),
            light_grid: Vec::new(),
            light_columns: width.div_ceil(LIGHT_GRID_STEP_PX) + 1,
            noise: noise_table(options.seed, options.noise_gray, width),
            room_centre,
            corner_r2_px2,
        };
        frames.paint_background(plate);
        frames.light_grid = frames.light_grid_nodes(min, max);
        Ok(frames)
    }

    /// The camera as rendered (the world's camera at the renderer's scale).
    #[must_use]
    pub fn camera(&self) -> &TrueCamera {
        &self.camera
    }

    /// The options the renderer was built with.
    #[must_use]
    pub fn options(&self) -> &FrameOptions {
        &self.options
    }

    /// The frame at time `t` (the light) with noise number `frame_index`, as 8-bit grey (BT.601
    /// luma of the colour frame).
    #[must_use]
    pub fn render_gray(
        &self,
        t: Timestamp,
        frame_index: u64,
        locos: &[LocoBody],
        wagons: &[WagonBody],
    ) -> GrayImage {
        let (w, h) = (self.camera.width_px, self.camera.height_px);
        let pixels = self.render(t, frame_index, locos, wagons, Channels::Gray);
        GrayImage::from_raw(w, h, pixels).unwrap_or_else(|| GrayImage::new(w, h))
    }

    /// The frame at time `t` with noise number `frame_index`, as 8-bit RGB.
    #[must_use]
    pub fn render_rgb(
        &self,
        t: Timestamp,
        frame_index: u64,
        locos: &[LocoBody],
        wagons: &[WagonBody],
    ) -> RgbImage {
        let (w, h) = (self.camera.width_px, self.camera.height_px);
        let pixels = self.render(t, frame_index, locos, wagons, Channels::Rgb);
        RgbImage::from_raw(w, h, pixels).unwrap_or_else(|| RgbImage::new(w, h))
    }

    fn render(
        &self,
        t: Timestamp,
        frame_index: u64,
        locos: &[LocoBody],
        wagons: &[WagonBody],
        channels: Channels,
    ) -> Vec<u8> {
        let lighting = Lighting::at(&self.options, t);
        let gains = self.light_gains(lighting);
        let frame_key = mix(mix(self.options.seed ^ self.camera_key) ^ frame_index);
        let mut pixels = vec![0_u8; self.width * self.height * channels.count()];
        self.expose_background(&gains, frame_key, channels, &mut pixels);
        let bodies = self.bodies(locos, wagons);
        let regions: Vec<Option<BodyRegions>> = bodies.iter().map(|b| self.regions(b)).collect();
        let rois: Vec<Option<Roi>> = regions.iter().map(|r| r.map(|r| r.full)).collect();
        for (region, members) in clusters(&rois) {
            let near: Vec<NearBody<'_>> = members
                .iter()
                .filter_map(|&k| {
                    Some(NearBody {
                        body: bodies.get(k)?,
                        regions: (*regions.get(k)?)?,
                    })
                })
                .collect();
            self.render_region(&region, &near, &gains, frame_key, channels, &mut pixels);
        }
        pixels
    }

    /// The frame's bodies as boxes, locomotives first.
    fn bodies(&self, locos: &[LocoBody], wagons: &[WagonBody]) -> Vec<BodyBox> {
        let options = &self.options;
        let scene = SceneFrame {
            camera_centre: self.origin,
            yard_from_camera: self.yard_from_camera,
            room_centre: self.room_centre,
            shadow_offset_mm: options.shadow_offset_mm,
        };
        let locos = locos.iter().map(|l| {
            BodyBox::new(
                l.xy,
                l.heading_rad,
                l.length_mm,
                LOCO_WIDTH_MM,
                LOCO_BOTTOM_MM,
                l.top_mm,
                LOCO_ROOF_BAND_MM,
                l.colour,
                &scene,
            )
        });
        let wagons = wagons.iter().map(|w| {
            BodyBox::new(
                w.xy,
                w.heading_rad,
                w.length_mm,
                WAGON_WIDTH_MM,
                WAGON_BOTTOM_MM,
                WAGON_TOP_MM,
                0.0,
                w.colour,
                &scene,
            )
        });
        locos.chain(wagons).collect()
    }

    /// Paints `base` and `material`: the plate through the lens, one sample per pixel.
    fn paint_background(&mut self, plate: &PlateTexture) {
        let exposure = self.options.exposure_gray as f32;
        let origin = self.origin;
        let mut base = Vec::with_capacity(self.width * self.height);
        let mut material = Vec::with_capacity(self.width * self.height);
        for row in 0..self.height {
            for column in 0..self.width {
                let (u, v) = (column as f64, row as f64);
                let (albedo, code) = plate_point(&origin, &self.pixel_direction(u, v)).map_or(
                    (0.0, material_code(PlateMaterial::Floor)),
                    |[x, y]| {
                        (
                            plate.albedo_at(x, y),
                            material_code(plate.material_at(x, y)),
                        )
                    },
                );
                base.push(albedo * exposure * self.vignetting(u, v));
                material.push(code);
            }
        }
        self.base = base;
        self.material = material;
    }

    /// Light-grid nodes' plate points, normalised to [−1, 1] over the plate's extent.
    fn light_grid_nodes(&self, min: YardPoint, max: YardPoint) -> Vec<[f64; 2]> {
        let rows = self.height.div_ceil(LIGHT_GRID_STEP_PX) + 1;
        let origin = self.origin;
        let centre = self.room_centre;
        let half = [
            ((max.x_mm - min.x_mm) / 2.0).max(1.0),
            ((max.y_mm - min.y_mm) / 2.0).max(1.0),
        ];
        // Beyond the plate (the floor, or a ray that misses the plane) the gradient is held at
        // the value it has a half plate beyond the edge.
        let reach = 1.5;
        let mut nodes = Vec::with_capacity(rows * self.light_columns);
        for j in 0..rows {
            for i in 0..self.light_columns {
                let (u, v) = (
                    (i * LIGHT_GRID_STEP_PX) as f64,
                    (j * LIGHT_GRID_STEP_PX) as f64,
                );
                let [x, y] = plate_point(&origin, &self.pixel_direction(u, v)).unwrap_or(centre);
                nodes.push([
                    ((x - centre[0]) / half[0]).clamp(-reach, reach),
                    ((y - centre[1]) / half[1]).clamp(-reach, reach),
                ]);
            }
        }
        nodes
    }

    /// The light's gain at every node of the light grid.
    fn light_gains(&self, lighting: Lighting) -> Vec<f32> {
        self.light_grid
            .iter()
            .map(|[x, y]| {
                (lighting.global * (1.0 + lighting.slope[0] * x + lighting.slope[1] * y)) as f32
            })
            .collect()
    }

    /// The gain of the pixels `columns` of `row`, into `out` (cleared first). Each pixel's value
    /// depends on its position only, not on the range, so a region re-rendered later matches
    /// the full pass exactly.
    fn row_gain(&self, gains: &[f32], row: usize, columns: [usize; 2], out: &mut Vec<f32>) {
        out.clear();
        let step = LIGHT_GRID_STEP_PX;
        let j = row / step;
        let fv = (row % step) as f32 / step as f32;
        let node = |i: usize, j: usize| gains.get(j * self.light_columns + i).copied();
        let mut column = columns[0];
        while column < columns[1] {
            let i = column / step;
            let segment_end = ((i + 1) * step).min(columns[1]);
            let at = |i: usize| {
                let top = node(i, j).unwrap_or(1.0);
                let bottom = node(i, j + 1).unwrap_or(top);
                top + (bottom - top) * fv
            };
            let (left, right) = (at(i), at(i + 1));
            let slope = (right - left) / step as f32;
            out.extend((column..segment_end).map(|u| left + slope * (u - i * step) as f32));
            column = segment_end;
        }
    }

    /// The noise of one row and channel: a window of the table at a hashed offset.
    fn noise_row(&self, frame_key: u64, row: usize, channel: usize) -> &[f32] {
        let offset =
            (mix(frame_key ^ ((row as u64) << 2 | channel as u64)) as usize) % NOISE_PERIOD;
        self.noise.get(offset..offset + self.width).unwrap_or(&[])
    }

    /// The whole image without bodies: `base · gain + noise`.
    fn expose_background(
        &self,
        gains: &[f32],
        frame_key: u64,
        channels: Channels,
        pixels: &mut [u8],
    ) {
        let mut gain = Vec::with_capacity(self.width);
        let stride = self.width * channels.count();
        for (row, out) in pixels.chunks_exact_mut(stride).enumerate() {
            self.row_gain(gains, row, [0, self.width], &mut gain);
            let base = &self.base[row * self.width..(row + 1) * self.width];
            match channels {
                Channels::Gray => {
                    let noise = self.noise_row(frame_key, row, 0);
                    for (((o, &b), &g), &n) in out.iter_mut().zip(base).zip(&gain).zip(noise) {
                        *o = quantise(b * g + n);
                    }
                }
                Channels::Rgb => {
                    let noise = [0, 1, 2].map(|c| self.noise_row(frame_key, row, c));
                    let material = &self.material[row * self.width..(row + 1) * self.width];
                    for (column, (rgb, (&b, (&g, &code)))) in out
                        .chunks_exact_mut(3)
                        .zip(base.iter().zip(gain.iter().zip(material)))
                        .enumerate()
                    {
                        let tint = self.tints[usize::from(code)];
                        let light = b * g;
                        for c in 0..3 {
                            let n = noise[c].get(column).copied().unwrap_or(0.0);
                            rgb[c] = quantise(light * tint[c] + n);
                        }
                    }
                }
            }
        }
    }

    /// The pixels of a region (one body's, or overlapping bodies' merged), rendered again with
    /// the bodies `near` it.
    fn render_region(
        &self,
        region: &Roi,
        near: &[NearBody<'_>],
        gains: &[f32],
        frame_key: u64,
        channels: Channels,
        pixels: &mut [u8],
    ) {
        let [u0, v0, u1, v1] = *region;
        let mixes = self.region_mixes(region, near);
        let region_width = u1 - u0;
        let mut gain = Vec::with_capacity(region_width);
        let last_channel = channels.count() - 1;
        for (row, row_mixes) in (v0..v1).zip(mixes.chunks_exact(region_width)) {
            self.row_gain(gains, row, [u0, u1], &mut gain);
            let noise = [0, 1, 2].map(|c| self.noise_row(frame_key, row, c.min(last_channel)));
            for ((column, mix), &g) in (u0..u1).zip(row_mixes).zip(&gain) {
                let Some(mix) = mix else { continue };
                let index = row * self.width + column;
                let b = self.base[index];
                match channels {
                    Channels::Gray => {
                        let light = luma(mix.body_rgb) + b * mix.plate_weight;
                        let n = noise[0].get(column).copied().unwrap_or(0.0);
                        pixels[index] = quantise(light * g + n);
                    }
                    Channels::Rgb => {
                        let tint = self.tints[usize::from(self.material[index])];
                        for (c, channel) in pixels[3 * index..3 * index + 3].iter_mut().enumerate()
                        {
                            let light = mix.body_rgb[c] + b * tint[c] * mix.plate_weight;
                            let n = noise[c].get(column).copied().unwrap_or(0.0);
                            *channel = quantise(light * g + n);
                        }
                    }
                }
            }
        }
    }

    /// The light of every pixel of a region (row-major; `None` where nothing changes it), by
    /// blocks split as a quadtree: a block whose corners all see the plate takes the shadow
    /// interpolated between them (while it is narrower than a body, and narrower than a roof
    /// band where a body's box may be), one whose corners all see one face is that face (while
    /// narrower than a roof band), and the others are split down to pixels.
    fn region_mixes(&self, region: &Roi, near: &[NearBody<'_>]) -> Vec<Option<PixelMix>> {
        let [u0, v0, u1, v1] = *region;
        let mut lattice = Lattice::new(region);
        let mut mixes = vec![None; (u1 - u0) * (v1 - v0)];
        let top = self.blocks.plate_px;
        for bv in (v0..v1).step_by(top) {
            for bu in (u0..u1).step_by(top) {
                self.resolve_block(region, [bu, bv], top, near, &mut lattice, &mut mixes);
            }
        }
        mixes
    }

    /// One block of [`YardFrameRenderer::region_mixes`], its top-left pixel `at`.
    fn resolve_block(
        &self,
        region: &Roi,
        at: [usize; 2],
        size: usize,
        near: &[NearBody<'_>],
        lattice: &mut Lattice,
        mixes: &mut [Option<PixelMix>],
    ) {
        let [u0, v0, u1, v1] = *region;
        let [bu, bv] = at;
        if bu >= u1 || bv >= v1 {
            return;
        }
        let mut corner = |i: usize, j: usize| lattice.get(i, j, |i, j| self.corner(i, j, near));
        let four = [
            corner(bu, bv),
            corner(bu + size, bv),
            corner(bu, bv + size),
            corner(bu + size, bv + size),
        ];
        let id = four[0].id;
        let uniform = four.iter().all(|c| c.id == id);
        let block_roi = [bu, bv, bu + size, bv + size];
        let settled = uniform
            && if id == 0 {
                size <= self.blocks.band_px
                    || !near
                        .iter()
                        .any(|n| n.regions.body.is_some_and(|b| overlaps(&b, &block_roi)))
            } else {
                size <= self.blocks.band_px
            };
        if settled || size == 1 {
            if uniform && id == 0 && four.iter().all(|c| c.shadow >= 1.0) {
                return;
            }
            let delta = 1.0 / size as f32;
            let shadow = |x: f32, y: f32| {
                let top = four[0].shadow + (four[1].shadow - four[0].shadow) * x;
                let bottom = four[2].shadow + (four[3].shadow - four[2].shadow) * x;
                top + (bottom - top) * y
            };
            for row in bv..(bv + size).min(v1) {
                for column in bu..(bu + size).min(u1) {
                    let corners = if size == 1 {
                        four
                    } else {
                        // The pixel's corners, interpolated between the block's.
                        let fx = (column - bu) as f32 * delta;
                        let fy = (row - bv) as f32 * delta;
                        [
                            (fx, fy),
                            (fx + delta, fy),
                            (fx, fy + delta),
                            (fx + delta, fy + delta),
                        ]
                        .map(|(x, y)| Corner {
                            id,
                            shadow: shadow(x, y),
                        })
                    };
                    mixes[(row - v0) * (u1 - u0) + column - u0] =
                        self.pixel_mix(column, row, corners, near);
                }
            }
            return;
        }
        let half = size / 2;
        for [du, dv] in [[0, 0], [half, 0], [0, half], [half, half]] {
            self.resolve_block(region, [bu + du, bv + dv], half, near, lattice, mixes);
        }
    }

    /// What the pixel corner `(i − ½, j − ½)` sees; a corner outside every body's own region is
    /// the plate in full light, uncast.
    fn corner(&self, i: usize, j: usize, near: &[NearBody<'_>]) -> Corner {
        if !near.iter().any(|n| corner_in(&n.regions.full, i, j)) {
            return PLATE_IN_FULL_LIGHT;
        }
        let ray = self.renderer.normalised_ray(i as f64 - 0.5, j as f64 - 0.5);
        let hit = near
            .iter()
            .enumerate()
            .filter(|(_, n)| n.regions.body.is_some_and(|b| corner_in(&b, i, j)))
            .filter_map(|(k, n)| n.body.hit(ray).map(|(t, face)| (t, k, face)))
            .min_by(|a, b| a.0.total_cmp(&b.0));
        match hit {
            Some((_, k, face)) => Corner {
                id: 1 + Face::COUNT * k + face.index(),
                shadow: 0.0,
            },
            None => Corner {
                id: 0,
                shadow: self.plate_shadow(
                    near.iter()
                        .filter(|n| corner_in(&n.regions.full, i, j))
                        .map(|n| n.body),
                    ray,
                ),
            },
        }
    }

    /// The light of one pixel given what its corners see: a face where they all see it, the
    /// plate's mean shadow at them where they all see the plate, supersampled where they
    /// differ; `None` where nothing changes the pixel (plate beyond every shadow's reach).
    fn pixel_mix(
        &self,
        column: usize,
        row: usize,
        corners: [Corner; 4],
        near: &[NearBody<'_>],
    ) -> Option<PixelMix> {
        let (u, v) = (column as f64, row as f64);
        let first = corners[0].id;
        let uniform = corners.iter().all(|c| c.id == first);
        if uniform && first == 0 {
            let shadow = corners.iter().map(|c| c.shadow).sum::<f32>() / 4.0;
            return (shadow < 1.0).then_some(PixelMix {
                body_rgb: [0.0; 3],
                plate_weight: shadow,
            });
        }
        let light = self.options.exposure_gray as f32 * self.vignetting(u, v);
        if uniform {
            let id = first - 1;
            let body = near.get(id / Face::COUNT)?.body;
            let rgb = body.face_rgb[id % Face::COUNT];
            return Some(PixelMix {
                body_rgb: rgb.map(|c| c * light),
                plate_weight: 0.0,
            });
        }
        let candidates = || {
            near.iter()
                .filter(move |n| pixel_in(&n.regions.full, column, row))
                .map(|n| n.body)
        };
        let samples = self.options.supersampling.max(1);
        let mut body_rgb = [0.0_f32; 3];
        let mut plate_weight = 0.0_f32;
        for sj in 0..samples {
            for si in 0..samples {
                let du = (f64::from(si) + 0.5) / f64::from(samples) - 0.5;
                let dv = (f64::from(sj) + 0.5) / f64::from(samples) - 0.5;
                let ray = self.renderer.normalised_ray(u + du, v + dv);
                match nearest_hit(candidates(), ray) {
                    Some((body, face)) => {
                        for (sum, c) in body_rgb.iter_mut().zip(body.face_rgb[face.index()]) {
                            *sum += c;
                        }
                    }
                    None => plate_weight += self.plate_shadow(candidates(), ray),
                }
            }
        }
        let share = 1.0 / (samples * samples) as f32;
        Some(PixelMix {
            body_rgb: body_rgb.map(|c| c * share * light),
            plate_weight: plate_weight * share,
        })
    }

    /// The product of the bodies' shadow factors where a camera ray meets the plate.
    fn plate_shadow<'a>(
        &self,
        bodies: impl Iterator<Item = &'a BodyBox>,
        normalised: [f64; 2],
    ) -> f32 {
        let Some(point) = plate_point(&self.origin, &self.direction(normalised)) else {
            return 1.0;
        };
        bodies
            .map(|body| body.shadow_at(point, &self.shadow_profile))
            .product()
    }

    /// The yard direction of the camera ray `(x, y, 1)`.
    fn direction(&self, [x, y]: [f64; 2]) -> Vector3<f64> {
        self.yard_from_camera * Vector3::new(x, y, 1.0)
    }

    /// The yard direction of the ray through pixel `(u, v)`.
    fn pixel_direction(&self, u: f64, v: f64) -> Vector3<f64> {
        self.direction(self.renderer.normalised_ray(u, v))
    }

    /// The relative brightness the lens loses at a pixel.
    fn vignetting(&self, u: f64, v: f64) -> f32 {
        let r2 = ((u - self.camera.cx_px).powi(2) + (v - self.camera.cy_px).powi(2))
            / self.corner_r2_px2;
        (1.0 - self.options.vignetting * r2) as f32
    }

    /// The image rectangles a body may change: its box and its shadow, and its box alone;
    /// `None` when it lies outside the image.
    fn regions(&self, body: &BodyBox) -> Option<BodyRegions> {
        let box_roi = self.image_bbox(&body.box_outline_yard());
        let shadow_roi = self.image_bbox(&body.shadow_outline_yard(shadow_reach_mm(&self.options)));
        let full = match (box_roi, shadow_roi) {
            (Some(a), Some(b)) => [
                a[0].min(b[0]),
                a[1].min(b[1]),
                a[2].max(b[2]),
                a[3].max(b[3]),
            ],
            (Some(a), None) | (None, Some(a)) => a,
            (None, None) => return None,
        };
        Some(BodyRegions {
            full,
            body: box_roi,
        })
    }

    /// The image rectangle (with [`ROI_MARGIN_PX`]) around yard points, clipped to the image;
    /// `None` when it lies outside.
    fn image_bbox(&self, points: &[[f64; 3]]) -> Option<Roi> {
        let camera_from_yard = self.renderer.pose().camera_from_yard();
        let model = self.renderer.model();
        let mut min = [f64::INFINITY; 2];
        let mut max = [f64::NEG_INFINITY; 2];
        for &[x, y, z] in points {
            let p = camera_from_yard * Point3::new(x, y, z);
            if p.z <= 0.0 {
                // Behind the camera: a ceiling camera never sees such a point.
                continue;
            }
            // A direction beyond the image's field is pulled back onto its edge, where the lens
            // polynomial still holds (it folds back far outside).
            let (nx, ny) = (p.x / p.z, p.y / p.z);
            let radius = nx.hypot(ny);
            let pull = if radius > self.field_radius {
                self.field_radius / radius
            } else {
                1.0
            };
            let Some(pixel) = model.project([nx * pull, ny * pull, 1.0]) else {
                continue;
            };
            for axis in 0..2 {
                min[axis] = min[axis].min(pixel[axis]);
                max[axis] = max[axis].max(pixel[axis]);
            }
        }
        let u0 = (min[0] - ROI_MARGIN_PX).floor().max(0.0);
        let v0 = (min[1] - ROI_MARGIN_PX).floor().max(0.0);
        let u1 = (max[0] + ROI_MARGIN_PX).ceil().min(self.width as f64 - 1.0) + 1.0;
        let v1 = (max[1] + ROI_MARGIN_PX)
            .ceil()
            .min(self.height as f64 - 1.0)
            + 1.0;
        (u0 < u1 && v0 < v1).then_some([u0 as usize, v0 as usize, u1 as usize, v1 as usize])
    }
}

/// Whether two regions share a pixel.
fn overlaps(a: &Roi, b: &Roi) -> bool {
    a[0] < b[2] && b[0] < a[2] && a[1] < b[3] && b[1] < a[3]
}

/// The nearest body the camera ray `(x, y, 1)` enters, with the face.
fn nearest_hit<'a>(
    bodies: impl Iterator<Item = &'a BodyBox>,
    normalised: [f64; 2],
) -> Option<(&'a BodyBox, Face)> {
    bodies
        .filter_map(|body| body.hit(normalised).map(|(t, face)| (t, body, face)))
        .min_by(|a, b| a.0.total_cmp(&b.0))
        .map(|(_, body, face)| (body, face))
}

/// Regions merged until none overlaps another, each with the bodies (indices, ascending) whose
/// regions it holds: every pixel is rendered once, with every body that can change it.
fn clusters(rois: &[Option<Roi>]) -> Vec<(Roi, Vec<usize>)> {
    let mut clusters: Vec<(Roi, Vec<usize>)> = rois
        .iter()
        .enumerate()
        .filter_map(|(k, roi)| roi.map(|roi| (roi, vec![k])))
        .collect();
    'merge: loop {
        for a in 0..clusters.len() {
            for b in a + 1..clusters.len() {
                if overlaps(&clusters[a].0, &clusters[b].0) {
                    let (roi_b, members_b) = clusters.swap_remove(b);
                    let (roi_a, members_a) = &mut clusters[a];
                    *roi_a = [
                        roi_a[0].min(roi_b[0]),
                        roi_a[1].min(roi_b[1]),
                        roi_a[2].max(roi_b[2]),
                        roi_a[3].max(roi_b[3]),
                    ];
                    members_a.extend(members_b);
                    members_a.sort_unstable();
                    continue 'merge;
                }
            }
        }
        return clusters;
    }
}

/// Where a ray from `origin` meets the plate plane `z = 0`.
fn plate_point(origin: &Point3<f64>, direction: &Vector3<f64>) -> Option<[f64; 2]> {
    if direction.z.abs() < RAY_PARALLEL_MIN {
        return None;
    }
    let distance = -origin.z / direction.z;
    (distance > 0.0).then(|| {
        [
            origin.x + direction.x * distance,
            origin.y + direction.y * distance,
        ]
    })
}

/// How far outside a footprint the shadow reaches before it darkens by less than
/// [`SHADOW_CUTOFF`].
fn shadow_falloff_mm(options: &FrameOptions) -> f64 {
    let strength = options.shadow_strength.abs();
    if strength > SHADOW_CUTOFF {
        options.shadow_width_mm.abs() * (2.0 * (strength / SHADOW_CUTOFF).ln()).sqrt()
    } else {
        0.0
    }
}

/// How far outside a body's footprint its shadow may change the plate: the falloff and the
/// offset.
fn shadow_reach_mm(options: &FrameOptions) -> f64 {
    shadow_falloff_mm(options) + options.shadow_offset_mm.abs()
}

/// 8 bits of a light value: rounded, saturating at 0 and 255 (float casts saturate; NaN is 0).
fn quantise(value: f32) -> u8 {
    (value + 0.5) as u8
}

/// The largest undistorted normalised radius of the image's corners (half a pixel outside).
fn field_radius(camera: &TrueCamera) -> Result<f64, LensError> {
    let model = camera.model();
    let (w, h) = (f64::from(camera.width_px), f64::from(camera.height_px));
    let mut radius: f64 = 0.0;
    for pixel in [
        [-0.5, -0.5],
        [w - 0.5, -0.5],
        [-0.5, h - 0.5],
        [w - 0.5, h - 0.5],
    ] {
        let [x, y] = model
            .undistort(model.normalised_from_pixel(pixel))
            .map_err(|_| LensError {
                u_px: pixel[0],
                v_px: pixel[1],
            })?;
        radius = radius.max(x.hypot(y));
    }
    Ok(radius)
}

/// The code of a material in the renderer's tint table: 0 floor, 1 wood, 2 sleeper, 3 rail, then
/// the clutter tints in turn.
fn material_code(material: PlateMaterial) -> u8 {
    match material {
        PlateMaterial::Floor => 0,
        PlateMaterial::Wood => 1,
        PlateMaterial::Sleeper => 2,
        PlateMaterial::Rail => 3,
        PlateMaterial::Clutter { item } => 4 + item % TINTS_CLUTTER.len() as u8,
    }
}

/// Unit-luma tints by material code.
fn material_tints() -> Vec<[f32; 3]> {
    [TINT_FLOOR, TINT_WOOD, TINT_SLEEPER, TINT_RAIL]
        .into_iter()
        .chain(TINTS_CLUTTER)
        .map(|tint| {
            let l = luma(tint);
            tint.map(|c| c / l)
        })
        .collect()
}

/// `NOISE_PERIOD + width` Gaussian values of standard deviation `sigma_gray` (Box–Muller, once).
fn noise_table(seed: u64, sigma_gray: f64, width: usize) -> Vec<f32> {
    let mut rng = ChaCha8Rng::seed_from_u64(seed ^ NOISE_TABLE_SALT);
    let len = NOISE_PERIOD + width;
    let mut table = Vec::with_capacity(len + 1);
    while table.len() < len {
        let [cos_branch, sin_branch] = crate::noise::normal_pair(&mut rng, sigma_gray);
        table.push(cos_branch as f32);
        table.push(sin_branch as f32);
    }
    table.truncate(len);
    table
}

#[cfg(test)]
#[allow(clippy::unwrap_used, reason = "tests")]
mod tests {
    use std::sync::OnceLock;

    use super::*;
    use crate::vision::jpeg::encode::encode_mjpeg;

    /// The west ceiling camera of the builtin world and the test field's plate.
    fn fixture() -> &'static (TrueCamera, PlateTexture) {
        static FIXTURE: OnceLock<(TrueCamera, PlateTexture)> = OnceLock::new();
        FIXTURE.get_or_init(|| {
            let world =
                crate::sim::World::parse("test-field.toml", crate::sim::BUILTIN_WORLDS[0].1)
                    .unwrap();
            let graph = crate::plan::builtin_layout(&world.layout).unwrap().unwrap();
            (world.cameras[0].clone(), PlateTexture::of_plan(&graph, 3))
        })
    }

    /// An eighth of 4K: 480 × 270 px, about 12 mm per pixel on the plate.
    const TEST_SCALE: f64 = 0.125;

    fn renderer(options: FrameOptions) -> YardFrameRenderer {
        let (camera, plate) = fixture();
        YardFrameRenderer::new(camera, TEST_SCALE, plate, options).unwrap()
    }

    fn quiet() -> FrameOptions {
        FrameOptions {
            noise_gray: 0.0,
            ..FrameOptions::default()
        }
    }

    /// The point of the plate under the camera.
    fn nadir() -> YardPoint {
        let (camera, _) = fixture();
        YardPoint::new(camera.x_mm, camera.y_mm)
    }

    fn loco_at(xy: YardPoint, heading_rad: f64) -> LocoBody {
        LocoBody {
            loco: LocoId(1),
            xy,
            heading_rad,
            length_mm: 420.0,
            top_mm: 150.0,
            colour: BodyColour::of_loco(LocoId(1)),
        }
    }

    /// The pixel (rounded) a yard point projects to.
    fn pixel_of(frames: &YardFrameRenderer, point: [f64; 3]) -> (u32, u32) {
        let camera = frames.camera();
        let [u, v] = camera
            .pose()
            .pixel_from_yard(&camera.model(), point)
            .unwrap();
        (u.round() as u32, v.round() as u32)
    }

    /// A point of a body's top in the yard, `along` and `across` its axes from its centre.
    fn on_body(xy: YardPoint, heading_rad: f64, along: f64, across: f64, z: f64) -> [f64; 3] {
        let (sin, cos) = heading_rad.sin_cos();
        [
            xy.x_mm + cos * along - sin * across,
            xy.y_mm + sin * along + cos * across,
            z,
        ]
    }

    fn is_red(image: &RgbImage, (u, v): (u32, u32)) -> bool {
        let [r, g, _] = image.get_pixel(u, v).0;
        f32::from(r) > 2.0 * f32::from(g)
    }

    #[test]
    fn a_locomotive_renders_where_its_roof_projects() {
        let frames = renderer(quiet());
        let t = Timestamp::from_ms(5_000);
        let xy = YardPoint::new(nadir().x_mm + 700.0, nadir().y_mm - 900.0);
        let heading = 0.4;
        let loco = loco_at(xy, heading);
        let image = frames.render_rgb(t, 0, &[loco], &[]);
        let empty = frames.render_gray(t, 0, &[], &[]);
        let gray = frames.render_gray(t, 0, &[loco], &[]);
        // The roof's corners, 20 mm inside, are the locomotive's (about 1.7 px).
        let (hl, hw) = (210.0 - 20.0, 55.0 - 20.0);
        for (a, c) in [(hl, hw), (hl, -hw), (-hl, hw), (-hl, -hw)] {
            let pixel = pixel_of(&frames, on_body(xy, heading, a, c, 150.0));
            assert!(is_red(&image, pixel), "roof corner at {pixel:?} is not red");
            assert_ne!(
                empty.get_pixel(pixel.0, pixel.1),
                gray.get_pixel(pixel.0, pixel.1)
            );
        }
        // The roof's centre has the roof's shade under the frame's light.
        let (u, v) = pixel_of(&frames, on_body(xy, heading, 0.0, 0.0, 150.0));
        let roof = BodyColour::of_loco(LocoId(1)).lightened(ROOF_LIGHTENING);
        let light = Lighting::at(frames.options(), t);
        let plate_point = plate_point(
            &frames.origin,
            &frames.pixel_direction(f64::from(u), f64::from(v)),
        )
        .unwrap();
        let [xn, yn] = {
            let (min, max) = fixture().1.extent_mm();
            [
                (plate_point[0] - frames.room_centre[0]) / ((max.x_mm - min.x_mm) / 2.0),
                (plate_point[1] - frames.room_centre[1]) / ((max.y_mm - min.y_mm) / 2.0),
            ]
        };
        let gain = light.global * (1.0 + light.slope[0] * xn + light.slope[1] * yn);
        let expected = f64::from(luma(roof.rgb))
            * DEFAULT_EXPOSURE_GRAY
            * f64::from(frames.vignetting(f64::from(u), f64::from(v)))
            * gain;
        let got = f64::from(gray.get_pixel(u, v).0[0]);
        assert!(
            (got - expected).abs() < 1.0,
            "roof {got}, expected {expected}"
        );
        // Beyond the far end (seen from the camera), 40 mm out at the plate, is the plate again.
        let far_end = if on_body(xy, heading, 1.0, 0.0, 0.0)[0] > xy.x_mm {
            1.0
        } else {
            -1.0
        };
        let beyond = pixel_of(&frames, on_body(xy, heading, far_end * 250.0, 0.0, 0.0));
        assert!(!is_red(&image, beyond));
    }

    #[test]
    fn the_shadow_darkens_the_plate_next_to_a_body_and_not_far_away() {
        let frames = renderer(quiet());
        let t = Timestamp::ZERO;
        let xy = nadir();
        let loco = loco_at(xy, 0.0);
        let empty = frames.render_gray(t, 0, &[], &[]);
        let shaded = frames.render_gray(t, 0, &[loco], &[]);
        let ratio = |point: [f64; 3]| {
            let (u, v) = pixel_of(&frames, point);
            f64::from(shaded.get_pixel(u, v).0[0]) / f64::from(empty.get_pixel(u, v).0[0])
        };
        // 15 mm beside either long side (a pixel is about 12 mm): 1 − s·exp(−15²/2w²).
        let expected = 1.0
            - DEFAULT_SHADOW_STRENGTH
                * (-(15.0_f64 * 15.0) / (2.0 * DEFAULT_SHADOW_WIDTH_MM.powi(2))).exp();
        for side in [-1.0, 1.0] {
            let next = ratio(on_body(xy, 0.0, 0.0, side * 70.0, 0.0));
            assert!(
                (next - expected).abs() < 0.06,
                "beside the body: {next}, {expected}"
            );
        }
        // 300 mm away nothing changes, to the grey level.
        for side in [-1.0, 1.0] {
            let (u, v) = pixel_of(&frames, on_body(xy, 0.0, 0.0, side * 300.0, 0.0));
            assert_eq!(shaded.get_pixel(u, v), empty.get_pixel(u, v));
            let (u, v) = pixel_of(&frames, on_body(xy, 0.0, side * 500.0, 0.0, 0.0));
            assert_eq!(shaded.get_pixel(u, v), empty.get_pixel(u, v));
        }
    }

    #[test]
    fn frames_are_reproducible_and_their_noise_changes_with_the_index() {
        let frames = renderer(FrameOptions::default());
        let t = Timestamp::from_ms(1_000);
        let loco = loco_at(nadir(), 1.0);
        let first = frames.render_gray(t, 7, &[loco], &[]);
        assert_eq!(first, frames.render_gray(t, 7, &[loco], &[]));
        let again = renderer(FrameOptions::default()).render_gray(t, 7, &[loco], &[]);
        assert_eq!(first, again);
        let next = frames.render_gray(t, 8, &[loco], &[]);
        let mean_abs_diff = first
            .as_raw()
            .iter()
            .zip(next.as_raw())
            .map(|(&a, &b)| f64::from(a.abs_diff(b)))
            .sum::<f64>()
            / first.as_raw().len() as f64;
        // Two independent N(0, 2) draws differ by 2·√2·√(2/π) ≈ 2.26 on average (before rounding).
        assert!(
            (1.8..2.8).contains(&mean_abs_diff),
            "mean |difference| {mean_abs_diff}"
        );
        // Colour frames are reproducible too, with their own noise per channel.
        let rgb = frames.render_rgb(t, 7, &[loco], &[]);
        assert_eq!(rgb, frames.render_rgb(t, 7, &[loco], &[]));
    }

    #[test]
    fn drift_changes_the_mean_brightness_by_its_factor() {
        let options = FrameOptions {
            gradient_amplitude: 0.0,
            ..quiet()
        };
        let frames = renderer(options);
        let mean = |t: Timestamp| {
            let image = frames.render_gray(t, 0, &[], &[]);
            image.as_raw().iter().map(|&p| f64::from(p)).sum::<f64>() / image.as_raw().len() as f64
        };
        // Over an hour the drift stays within ±10 % and uses most of it.
        let globals: Vec<f64> = (0..3600)
            .map(|s| Lighting::at(&options, Timestamp::from_ms(s * 1000)).global)
            .collect();
        let (low, high) = globals
            .iter()
            .fold((f64::INFINITY, f64::NEG_INFINITY), |(l, h), &g| {
                (l.min(g), h.max(g))
            });
        assert!(low >= 0.9 && high <= 1.1, "drift range {low}..{high}");
        assert!(high - low > 0.1, "drift range {low}..{high}");
        let (t_low, t_high) = (
            Timestamp::from_ms(1000 * globals.iter().position(|&g| g == low).unwrap() as i64),
            Timestamp::from_ms(1000 * globals.iter().position(|&g| g == high).unwrap() as i64),
        );
        let expected = high / low;
        let got = mean(t_high) / mean(t_low);
        assert!(
            (got / expected - 1.0).abs() < 0.005,
            "ratio {got}, expected {expected}"
        );
        // The gradient alone stays within ±5 % over the plate.
        let with_gradient = FrameOptions::default();
        for s in (0..3600).step_by(60) {
            let light = Lighting::at(&with_gradient, Timestamp::from_ms(s * 1000));
            let corner = light.slope[0].abs() + light.slope[1].abs();
            assert!(corner <= DEFAULT_GRADIENT_AMPLITUDE + 1e-12);
        }
    }

    #[test]
    fn a_body_outside_the_image_costs_nothing_and_changes_nothing() {
        let frames = renderer(FrameOptions::default());
        let t = Timestamp::from_ms(300);
        let empty = frames.render_gray(t, 3, &[], &[]);
        let far = [
            YardPoint::new(nadir().x_mm + 4_000.0, nadir().y_mm),
            YardPoint::new(nadir().x_mm - 4_000.0, nadir().y_mm),
            YardPoint::new(nadir().x_mm, nadir().y_mm + 9_000.0),
            YardPoint::new(nadir().x_mm, nadir().y_mm - 30_000.0),
        ];
        for xy in far {
            let loco = loco_at(xy, 0.3);
            let body = &frames.bodies(&[loco], &[])[0];
            assert_eq!(frames.regions(body), None, "a region for a body at {xy:?}");
            assert_eq!(frames.render_gray(t, 3, &[loco], &[]), empty);
        }
    }

    #[test]
    fn a_wagon_renders_lower_than_a_locomotive() {
        let frames = renderer(quiet());
        let t = Timestamp::ZERO;
        // Off the nadir along yard x, so that height shows as parallax.
        let xy = YardPoint::new(nadir().x_mm + 800.0, nadir().y_mm);
        let blue = BodyColour::new(0.1, 0.2, 0.8);
        let wagon = WagonBody {
            xy,
            heading_rad: 0.0,
            length_mm: 300.0,
            colour: blue,
        };
        let wagon_image = frames.render_rgb(t, 0, &[], &[wagon]);
        let is_blue = |(u, v): (u32, u32)| {
            let [r, _, b] = wagon_image.get_pixel(u, v).0;
            b > r
        };
        // Its top's far corners, 20 mm inside, at z = 90 are the wagon.
        for across in [-30.0, 30.0] {
            assert!(is_blue(pixel_of(
                &frames,
                on_body(xy, 0.0, 130.0, across, WAGON_TOP_MM)
            )));
        }
        // Where a locomotive's roof would be seen at the same place (z = 150), the wagon is not:
        // the ray passes beyond its far end; a locomotive of the same length covers it.
        let loco_roof = pixel_of(&frames, on_body(xy, 0.0, 140.0, 0.0, 150.0));
        assert!(!is_blue(loco_roof));
        let loco = LocoBody {
            length_mm: 300.0,
            ..loco_at(xy, 0.0)
        };
        assert!(is_red(&frames.render_rgb(t, 0, &[loco], &[]), loco_roof));
    }

    #[test]
    fn the_grey_frame_is_the_luma_of_the_colour_frame() {
        let frames = renderer(quiet());
        let t = Timestamp::from_ms(42_000);
        let bodies = [loco_at(nadir(), 0.2)];
        let gray = frames.render_gray(t, 0, &bodies, &[]);
        let rgb = frames.render_rgb(t, 0, &bodies, &[]);
        let mut worst = 0_u8;
        for (g, c) in gray.pixels().zip(rgb.pixels()) {
            if c.0.contains(&255) {
                continue;
            }
            let l = luma(c.0.map(f32::from));
            worst = worst.max(quantise(l).abs_diff(g.0[0]));
        }
        // Each channel is rounded once: the luma of the rounded colour is within a level.
        assert!(worst <= 1, "grey differs from the colour's luma by {worst}");
    }

    #[test]
    fn frames_encode_as_jpeg_and_decode_back() {
        let frames = renderer(FrameOptions::default());
        let loco = loco_at(nadir(), 0.0);
        let rgb = frames.render_rgb(Timestamp::ZERO, 0, &[loco], &[]);
        let gray = frames.render_gray(Timestamp::ZERO, 0, &[loco], &[]);
        for (bytes, is_colour) in [
            (encode_mjpeg(&rgb, 90).unwrap(), true),
            (encode_mjpeg(&gray, 90).unwrap(), false),
        ] {
            let decoded = image::load_from_memory(&bytes).unwrap();
            assert_eq!((decoded.width(), decoded.height()), gray.dimensions());
            assert_eq!(decoded.color().has_color(), is_colour);
            let back = decoded.to_luma8();
            let error = back
                .as_raw()
                .iter()
                .zip(gray.as_raw())
                .map(|(&a, &b)| f64::from(a.abs_diff(b)))
                .sum::<f64>()
                / f64::from(gray.width() * gray.height());
            assert!(error < 4.0, "mean JPEG error {error}");
        }
    }

    #[test]
    fn scaling_a_camera_keeps_pixel_centres() {
        let (camera, _) = fixture();
        let eighth = scaled_camera(camera, TEST_SCALE);
        assert_eq!((eighth.width_px, eighth.height_px), (480, 270));
        let point = [1500.0, 1200.0, 0.0];
        let full = camera
            .pose()
            .pixel_from_yard(&camera.model(), point)
            .unwrap();
        let small = eighth
            .pose()
            .pixel_from_yard(&eighth.model(), point)
            .unwrap();
        for axis in 0..2 {
            assert!(((full[axis] + 0.5) * TEST_SCALE - 0.5 - small[axis]).abs() < 1e-9);
        }
        assert_eq!(scale_for_width(camera, 960), 0.25);
    }
}
