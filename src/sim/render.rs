//! Rendered frames of the simulated lab's ceiling cameras (pure): the plate as the cameras see it,
//! and chessboards held in front of them, through each camera's *true* model (sim/world.rs).
//!
//! # The scene
//!
//! - **The plate** at yard `z = 0`: a [`PlateTexture`] raster (wooden boards with grain, the
//!   sleepers and rails of every edge of the plan, some clutter) over the plate's outline; outside
//!   it, the room's floor as a darker procedural texture in the same plane.
//! - **Chessboards** ([`ChessboardTarget`]): a printed board of `columns × rows` inner corners with
//!   a white border, anywhere in the yard (lying on the plate or held tilted above it). The board's
//!   frame has inner corner `(c, r)` at `(c·square, r·square, 0)`; its printed side faces −z of its
//!   frame, so a board seen from the front has its +z pointing away from the camera (OpenCV's
//!   convention for a calibration target). The square diagonally outside corner 0 is dark.
//!
//! # The camera
//!
//! Each pixel's ray comes from the true lens, inverted once per camera on a coarse grid
//! ([`RAY_GRID_STEP_PX`]) and interpolated bilinearly (the lens is smooth; the interpolation error
//! is far below the rendering noise, see the tests). The plate is sampled once per pixel; pixels near
//! a board are supersampled so its edges are anti-aliased as a real sensor integrates them. The grey
//! value is `exposure · albedo · vignetting + noise`, rounded to 8 bits; the noise is seeded.

use image::GrayImage;
use nalgebra::{Isometry3, Point3, Vector3};
use rand::SeedableRng;
use rand_chacha::ChaCha8Rng;

use crate::geom::YardPoint;
use crate::noise::normal_pair;
use crate::plan::TrackGraph;
use crate::sim::world::TrueCamera;
use crate::vision::calib::Board;
use crate::vision::camera::{CameraModel, Pose};

/// Pixels between the nodes of the per-camera ray grid.
pub const RAY_GRID_STEP_PX: u32 = 4;

/// Side of a plate texel.
pub const PLATE_MM_PER_TEXEL: f64 = 2.0;

/// Track gauge of G scale (45 mm between the rails' inner edges).
const GAUGE_MM: f64 = 45.0;
/// Width of a rail's head seen from above.
const RAIL_HEAD_MM: f64 = 3.0;
/// Sleeper pitch, length across the track and width along it.
const SLEEPER_PITCH_MM: f64 = 37.0;
const SLEEPER_LENGTH_MM: f64 = 82.0;
const SLEEPER_WIDTH_MM: f64 = 11.0;
/// Width of the wooden boards the plate is made of (they run along yard x).
const PLANK_WIDTH_MM: f64 = 300.0;

/// Albedos of the scene's materials (fractions of white).
const ALBEDO_RAIL: f32 = 0.82;
const ALBEDO_SLEEPER: f32 = 0.2;
const ALBEDO_WOOD: f32 = 0.55;
const ALBEDO_FLOOR: f32 = 0.3;
const ALBEDO_BOARD_DARK: f32 = 0.06;
const ALBEDO_BOARD_LIGHT: f32 = 0.92;

/// Clutter items dropped on the plate, and how close to a track centre they may lie.
const CLUTTER_ITEMS: u32 = 60;
const CLUTTER_TRACK_CLEARANCE_MM: f64 = 90.0;

/// Rays whose direction's z-component is smaller than this do not meet a horizontal plane.
const RAY_PARALLEL_MIN: f64 = 1e-9;

/// Margin, in pixels, around a board's projected outline that is supersampled.
const BOARD_ROI_MARGIN_PX: f64 = 3.0;

/// Points sampled along each side of a board's outline to find its image bounding box.
const BOARD_OUTLINE_SAMPLES: u32 = 16;

/// What a point of the plate plane is made of: the colour renderer (sim/frames.rs) tints the grey
/// albedo by it.
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
pub enum PlateMaterial {
    /// The room's floor, outside the plate.
    Floor,
    Wood,
    Sleeper,
    Rail,
    /// One of the clutter items, numbered in the order they were dropped (modulo the code space).
    Clutter {
        item: u8,
    },
}

/// Codes of [`PlateMaterial`] in the texture's material raster; clutter items follow.
const MATERIAL_FLOOR: u8 = 0;
const MATERIAL_WOOD: u8 = 1;
const MATERIAL_SLEEPER: u8 = 2;
const MATERIAL_RAIL: u8 = 3;
const MATERIAL_CLUTTER_FIRST: u8 = 4;

impl PlateMaterial {
    fn code(self) -> u8 {
        match self {
            Self::Floor => MATERIAL_FLOOR,
            Self::Wood => MATERIAL_WOOD,
            Self::Sleeper => MATERIAL_SLEEPER,
            Self::Rail => MATERIAL_RAIL,
            Self::Clutter { item } => {
                MATERIAL_CLUTTER_FIRST + item % (u8::MAX - MATERIAL_CLUTTER_FIRST + 1)
            }
        }
    }

    fn from_code(code: u8) -> Self {
        match code {
            MATERIAL_FLOOR => Self::Floor,
            MATERIAL_WOOD => Self::Wood,
            MATERIAL_SLEEPER => Self::Sleeper,
            MATERIAL_RAIL => Self::Rail,
            item => Self::Clutter {
                item: item - MATERIAL_CLUTTER_FIRST,
            },
        }
    }
}

/// The plate's albedo on a raster in the yard frame (see the module documentation).
#[derive(Debug, Clone, PartialEq)]
pub struct PlateTexture {
    /// Yard point of texel (0, 0)'s centre (the smallest x and y).
    origin_mm: [f64; 2],
    width: usize,
    height: usize,
    /// Row-major, row index along +y; albedo in 1/255.
    albedo: Vec<u8>,
    /// Row-major like `albedo`: the [`PlateMaterial`] code of each texel.
    material: Vec<u8>,
    plate: crate::geom::Outline,
    seed: u64,
}

/// A seeded hash of a lattice point, in [0, 1).
fn lattice_hash(seed: u64, x: i64, y: i64) -> f32 {
    let mut h = seed ^ 0x9E37_79B9_7F4A_7C15;
    for v in [x as u64, y as u64] {
        h = h.wrapping_add(v).wrapping_mul(0xBF58_476D_1CE4_E5B9);
        h ^= h >> 31;
        h = h.wrapping_mul(0x94D0_49BB_1331_11EB);
        h ^= h >> 29;
    }
    (h >> 40) as f32 / (1u64 << 24) as f32
}

/// Smooth value noise in [0, 1) at `(x, y)` in lattice units.
fn value_noise(seed: u64, x: f64, y: f64) -> f32 {
    let (x0, y0) = (x.floor(), y.floor());
    let (fx, fy) = ((x - x0) as f32, (y - y0) as f32);
    let smooth = |t: f32| t * t * (3.0 - 2.0 * t);
    let (sx, sy) = (smooth(fx), smooth(fy));
    let (ix, iy) = (x0 as i64, y0 as i64);
    let top = lattice_hash(seed, ix, iy) * (1.0 - sx) + lattice_hash(seed, ix + 1, iy) * sx;
    let bottom =
        lattice_hash(seed, ix, iy + 1) * (1.0 - sx) + lattice_hash(seed, ix + 1, iy + 1) * sx;
    top * (1.0 - sy) + bottom * sy
}

/// Three octaves of value noise, centred on zero, in about [−0.5, 0.5].
fn fractal_noise(seed: u64, x: f64, y: f64) -> f32 {
    let mut sum = 0.0;
    let mut amplitude = 0.5;
    let mut frequency = 1.0;
    for octave in 0..3_u64 {
        sum += amplitude
            * (value_noise(seed.wrapping_add(octave), x * frequency, y * frequency) - 0.5);
        amplitude *= 0.5;
        frequency *= 2.0;
    }
    sum / 0.875
}

fn floor_albedo(seed: u64, x_mm: f64, y_mm: f64) -> f32 {
    ALBEDO_FLOOR + 0.12 * fractal_noise(seed ^ 0x000F_1004, x_mm / 60.0, y_mm / 60.0)
}

fn to_byte(albedo: f32) -> u8 {
    (albedo.clamp(0.0, 1.0) * 255.0).round() as u8
}

impl PlateTexture {
    /// The plate of `graph`: wooden boards, the plan's sleepers and rails, and seeded clutter.
    #[must_use]
    pub fn of_plan(graph: &TrackGraph, seed: u64) -> Self {
        let plate = graph.plate().clone();
        let (min, max) = plate
            .bounds()
            .unwrap_or((YardPoint::default(), YardPoint::default()));
        let width = ((max.x_mm - min.x_mm) / PLATE_MM_PER_TEXEL).ceil() as usize + 1;
        let height = ((max.y_mm - min.y_mm) / PLATE_MM_PER_TEXEL).ceil() as usize + 1;
        let mut texture = Self {
            origin_mm: [min.x_mm, min.y_mm],
            width,
            height,
            albedo: vec![0; width * height],
            material: vec![MATERIAL_WOOD; width * height],
            plate,
            seed,
        };
        texture.paint_wood();
        texture.paint_clutter(graph);
        texture.paint_tracks(graph);
        texture
    }

    fn texel_centre(&self, column: usize, row: usize) -> [f64; 2] {
        [
            self.origin_mm[0] + column as f64 * PLATE_MM_PER_TEXEL,
            self.origin_mm[1] + row as f64 * PLATE_MM_PER_TEXEL,
        ]
    }

    fn paint_wood(&mut self) {
        let seed = self.seed;
        for row in 0..self.height {
            for column in 0..self.width {
                let [x, y] = self.texel_centre(column, row);
                let plank = (y / PLANK_WIDTH_MM).floor() as i64;
                let tone = 0.1 * (lattice_hash(seed ^ 0x91A4, plank, 0) - 0.5);
                // Grain: stretched along the plank, with a finer speckle.
                let grain = 0.14 * fractal_noise(seed ^ 0x6A41, x / 240.0, y / 5.0);
                let speckle = 0.06 * fractal_noise(seed ^ 0x5BEC, x / 9.0, y / 9.0);
                // A dark joint between planks.
                let joint_mm = (y - plank as f64 * PLANK_WIDTH_MM)
                    .min((plank + 1) as f64 * PLANK_WIDTH_MM - y);
                let joint = if joint_mm < 1.5 { -0.25 } else { 0.0 };
                self.albedo[row * self.width + column] =
                    to_byte(ALBEDO_WOOD + tone + grain + speckle + joint);
            }
        }
    }

    fn paint_clutter(&mut self, graph: &TrackGraph) {
        let mut rng = ChaCha8Rng::seed_from_u64(self.seed ^ 0xC1u64);
        use rand::RngExt;
        let [x0, y0] = self.origin_mm;
        let (w_mm, h_mm) = (
            self.width as f64 * PLATE_MM_PER_TEXEL,
            self.height as f64 * PLATE_MM_PER_TEXEL,
        );
        let mut placed = 0;
        let mut attempts = 0;
        while placed < CLUTTER_ITEMS && attempts < CLUTTER_ITEMS * 50 {
            attempts += 1;
            let centre = YardPoint {
                x_mm: x0 + rng.random::<f64>() * w_mm,
                y_mm: y0 + rng.random::<f64>() * h_mm,
            };
            let half = [
                20.0 + rng.random::<f64>() * 70.0,
                10.0 + rng.random::<f64>() * 40.0,
            ];
            let clear = graph
                .project(centre)
                .is_none_or(|p| p.distance_mm > CLUTTER_TRACK_CLEARANCE_MM + half[0].max(half[1]));
            if !clear || !self.plate.contains(centre) {
                continue;
            }
            let angle = rng.random::<f64>() * std::f64::consts::PI;
            let albedo = 0.1 + 0.85 * rng.random::<f32>();
            let striped = rng.random::<f64>() < 0.5;
            let (sin, cos) = angle.sin_cos();
            let reach = half[0].hypot(half[1]);
            let material = PlateMaterial::Clutter {
                item: (placed % u32::from(u8::MAX)) as u8,
            };
            self.fill_region(centre, reach, material, |dx, dy| {
                let (u, v) = (cos * dx + sin * dy, -sin * dx + cos * dy);
                if u.abs() > half[0] || v.abs() > half[1] {
                    return None;
                }
                // Printed matter: stripes of text-like contrast on half of the items.
                let stripe = striped
                    && ((v + half[1]) / 6.0).floor() as i64 % 2 == 0
                    && u.abs() < half[0] - 4.0;
                Some(if stripe { albedo * 0.3 } else { albedo })
            });
            placed += 1;
        }
    }

    /// Paints `shade(dx, dy)` (offsets from `centre`, mm) over the texels within `reach` of it.
    fn fill_region(
        &mut self,
        centre: YardPoint,
        reach: f64,
        material: PlateMaterial,
        shade: impl Fn(f64, f64) -> Option<f32>,
    ) {
        let to_index = |value: f64, origin: f64, len: usize| -> usize {
            ((value - origin) / PLATE_MM_PER_TEXEL)
                .round()
                .clamp(0.0, (len - 1) as f64) as usize
        };
        let (c0, c1) = (
            to_index(centre.x_mm - reach, self.origin_mm[0], self.width),
            to_index(centre.x_mm + reach, self.origin_mm[0], self.width),
        );
        let (r0, r1) = (
            to_index(centre.y_mm - reach, self.origin_mm[1], self.height),
            to_index(centre.y_mm + reach, self.origin_mm[1], self.height),
        );
        for row in r0..=r1 {
            for column in c0..=c1 {
                let [x, y] = self.texel_centre(column, row);
                if let Some(albedo) = shade(x - centre.x_mm, y - centre.y_mm) {
                    self.albedo[row * self.width + column] = to_byte(albedo);
                    self.material[row * self.width + column] = material.code();
                }
            }
        }
    }

    fn paint_tracks(&mut self, graph: &TrackGraph) {
        let rail_offset_mm = GAUGE_MM / 2.0 + RAIL_HEAD_MM / 2.0;
        for edge in graph.edges() {
            let geometry = &edge.geometry;
            // Sleepers first, rails over them.
            let sleepers = (geometry.length_mm() / SLEEPER_PITCH_MM).floor() as u32;
            for k in 0..=sleepers {
                let s = (f64::from(k) + 0.5) * SLEEPER_PITCH_MM;
                if s > geometry.length_mm() {
                    break;
                }
                let pose = geometry.pose_at(s);
                let (sin, cos) = pose.heading_rad.sin_cos();
                self.fill_region(
                    pose.at,
                    SLEEPER_LENGTH_MM,
                    PlateMaterial::Sleeper,
                    |dx, dy| {
                        let along = cos * dx + sin * dy;
                        let across = -sin * dx + cos * dy;
                        (along.abs() <= SLEEPER_WIDTH_MM / 2.0
                            && across.abs() <= SLEEPER_LENGTH_MM / 2.0)
                            .then_some(ALBEDO_SLEEPER)
                    },
                );
            }
            for (_, pose) in geometry.sample(PLATE_MM_PER_TEXEL / 2.0) {
                let normal = pose.tangent().left_normal();
                for side in [-1.0, 1.0] {
                    let mut offset = -RAIL_HEAD_MM / 2.0;
                    while offset <= RAIL_HEAD_MM / 2.0 {
                        let across = side * rail_offset_mm + offset;
                        let x = pose.at.x_mm + normal.x * across;
                        let y = pose.at.y_mm + normal.y * across;
                        self.set_albedo(x, y, ALBEDO_RAIL, PlateMaterial::Rail);
                        offset += PLATE_MM_PER_TEXEL / 2.0;
                    }
                }
            }
        }
    }

    fn set_albedo(&mut self, x_mm: f64, y_mm: f64, albedo: f32, material: PlateMaterial) {
        let column = ((x_mm - self.origin_mm[0]) / PLATE_MM_PER_TEXEL).round();
        let row = ((y_mm - self.origin_mm[1]) / PLATE_MM_PER_TEXEL).round();
        if column >= 0.0
            && row >= 0.0
            && (column as usize) < self.width
            && (row as usize) < self.height
        {
            self.albedo[row as usize * self.width + column as usize] = to_byte(albedo);
            self.material[row as usize * self.width + column as usize] = material.code();
        }
    }

    /// The material at a yard point of the plate plane: the nearest texel's on the plate,
    /// [`PlateMaterial::Floor`] elsewhere (the same outline test as [`PlateTexture::albedo_at`]).
    #[must_use]
    pub(crate) fn material_at(&self, x_mm: f64, y_mm: f64) -> PlateMaterial {
        let u = ((x_mm - self.origin_mm[0]) / PLATE_MM_PER_TEXEL).round();
        let v = ((y_mm - self.origin_mm[1]) / PLATE_MM_PER_TEXEL).round();
        let inside_raster = u >= 0.0 && v >= 0.0 && u < self.width as f64 && v < self.height as f64;
        if !inside_raster || !self.plate.contains(YardPoint { x_mm, y_mm }) {
            return PlateMaterial::Floor;
        }
        self.material
            .get(v as usize * self.width + u as usize)
            .map_or(PlateMaterial::Floor, |&code| PlateMaterial::from_code(code))
    }

    /// The yard rectangle the raster covers: `(min, max)` corners of its texel centres.
    #[must_use]
    pub(crate) fn extent_mm(&self) -> (YardPoint, YardPoint) {
        let [x0, y0] = self.origin_mm;
        (
            YardPoint::new(x0, y0),
            YardPoint::new(
                x0 + self.width.saturating_sub(1) as f64 * PLATE_MM_PER_TEXEL,
                y0 + self.height.saturating_sub(1) as f64 * PLATE_MM_PER_TEXEL,
            ),
        )
    }

    /// Albedo at a yard point of the plate plane: bilinear in the raster on the plate, the floor
    /// texture elsewhere.
    #[must_use]
    pub fn albedo_at(&self, x_mm: f64, y_mm: f64) -> f32 {
        let u = (x_mm - self.origin_mm[0]) / PLATE_MM_PER_TEXEL;
        let v = (y_mm - self.origin_mm[1]) / PLATE_MM_PER_TEXEL;
        let inside_raster =
            u >= 0.0 && v >= 0.0 && u < (self.width - 1) as f64 && v < (self.height - 1) as f64;
        if !inside_raster || !self.plate.contains(YardPoint { x_mm, y_mm }) {
            return floor_albedo(self.seed, x_mm, y_mm);
        }
        let (c, r) = (u.floor() as usize, v.floor() as usize);
        let (fu, fv) = ((u - c as f64) as f32, (v - r as f64) as f32);
        let at =
            |column: usize, row: usize| f32::from(self.albedo[row * self.width + column]) / 255.0;
        let top = at(c, r) * (1.0 - fu) + at(c + 1, r) * fu;
        let bottom = at(c, r + 1) * (1.0 - fu) + at(c + 1, r + 1) * fu;
        top * (1.0 - fv) + bottom * fv
    }
}

/// A printed chessboard somewhere in the yard (see the module documentation).
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct ChessboardTarget {
    pub board: Board,
    /// White margin around the outer squares.
    pub border_mm: f64,
    /// Maps board-frame mm to yard mm.
    pub yard_from_board: Isometry3<f64>,
}

impl ChessboardTarget {
    /// The board's outer rectangle (border included) in its own frame: `[min, max]` of x and y.
    fn extent_mm(&self) -> ([f64; 2], [f64; 2]) {
        let square = self.board.square_mm;
        let min = -square - self.border_mm;
        (
            [min, min],
            [
                f64::from(self.board.size.columns) * square + self.border_mm,
                f64::from(self.board.size.rows) * square + self.border_mm,
            ],
        )
    }

    /// Albedo where a yard ray meets the board, with the ray's length; `None` when it misses.
    fn hit(&self, origin: &Point3<f64>, direction: &Vector3<f64>) -> Option<(f64, f32)> {
        let board_from_yard = self.yard_from_board.inverse();
        let local_origin = board_from_yard * origin;
        let local_direction = board_from_yard.rotation * direction;
        if local_direction.z.abs() < RAY_PARALLEL_MIN {
            return None;
        }
        let distance = -local_origin.z / local_direction.z;
        if distance.is_nan() || distance <= 0.0 {
            return None;
        }
        let x = local_origin.x + distance * local_direction.x;
        let y = local_origin.y + distance * local_direction.y;
        let (min, max) = self.extent_mm();
        if x < min[0] || y < min[1] || x > max[0] || y > max[1] {
            return None;
        }
        let square = self.board.square_mm;
        let columns = f64::from(self.board.size.columns);
        let rows = f64::from(self.board.size.rows);
        let in_squares = x >= -square && y >= -square && x < columns * square && y < rows * square;
        let (a, b) = ((x / square).floor() as i64, (y / square).floor() as i64);
        let dark = in_squares && (a + b).rem_euclid(2) == 0;
        Some((
            distance,
            if dark {
                ALBEDO_BOARD_DARK
            } else {
                ALBEDO_BOARD_LIGHT
            },
        ))
    }

    /// Yard points along the board's outer rectangle.
    #[must_use]
    pub fn outline_yard(&self) -> Vec<Point3<f64>> {
        let (min, max) = self.extent_mm();
        let mut points = Vec::new();
        for i in 0..=BOARD_OUTLINE_SAMPLES {
            let t = f64::from(i) / f64::from(BOARD_OUTLINE_SAMPLES);
            let x = min[0] + t * (max[0] - min[0]);
            let y = min[1] + t * (max[1] - min[1]);
            for local in [[x, min[1]], [x, max[1]], [min[0], y], [max[0], y]] {
                points.push(self.yard_from_board * Point3::new(local[0], local[1], 0.0));
            }
        }
        points
    }
}

/// Albedo per pixel of one camera's image (row-major), before exposure and noise.
#[derive(Debug, Clone, PartialEq)]
pub struct AlbedoImage {
    pub width: u32,
    pub height: u32,
    pub albedo: Vec<f32>,
}

/// What a camera sees.
#[derive(Debug, Clone, Copy)]
pub struct Scene<'a> {
    pub plate: &'a PlateTexture,
    pub boards: &'a [ChessboardTarget],
}

/// Exposure, lens fall-off, noise and anti-aliasing of a rendering.
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct RenderOptions {
    /// Grey value of albedo 1 at the image centre.
    pub exposure_gray: f64,
    /// Relative brightness lost at the image corner (`1 − v·(r/r_corner)²`).
    pub vignetting: f64,
    /// Standard deviation of the sensor noise, in grey levels.
    pub noise_gray: f64,
    /// Samples per side of a supersampled pixel near a board.
    pub supersampling: u32,
    pub seed: u64,
}

impl Default for RenderOptions {
    fn default() -> Self {
        Self {
            exposure_gray: 235.0,
            vignetting: 0.25,
            noise_gray: 2.0,
            supersampling: 4,
            seed: 1,
        }
    }
}

/// One true camera, ready to render: its model, pose and ray grid.
#[derive(Debug, Clone)]
pub struct CameraRenderer {
    model: CameraModel,
    pose: Pose,
    grid_columns: usize,
    grid_rows: usize,
    /// Undistorted normalised `[x, y]` at node `(i, j)` = pixel `((i − 1)·step, (j − 1)·step)`.
    grid: Vec<[f64; 2]>,
}

/// A camera's lens does not invert everywhere on its ray grid.
#[derive(Debug, Clone, Copy, PartialEq, thiserror::Error)]
#[error("the lens does not invert at pixel ({u_px}, {v_px}): cannot render through it")]
pub struct LensError {
    pub u_px: f64,
    pub v_px: f64,
}

impl CameraRenderer {
    /// The renderer of `camera` as it truly is.
    ///
    /// # Errors
    ///
    /// [`LensError`] when the lens cannot be inverted somewhere on the image (a world file with an
    /// implausible lens).
    pub fn new(camera: &TrueCamera) -> Result<Self, LensError> {
        Self::with_model(camera.model(), camera.pose())
    }

    /// The renderer of any camera model and pose.
    ///
    /// # Errors
    ///
    /// As [`CameraRenderer::new`].
    pub fn with_model(model: CameraModel, pose: Pose) -> Result<Self, LensError> {
        let step = f64::from(RAY_GRID_STEP_PX);
        let grid_columns = (model.intrinsics.width_px / RAY_GRID_STEP_PX) as usize + 3;
        let grid_rows = (model.intrinsics.height_px / RAY_GRID_STEP_PX) as usize + 3;
        let mut grid = Vec::with_capacity(grid_columns * grid_rows);
        for j in 0..grid_rows {
            for i in 0..grid_columns {
                let pixel = [(i as f64 - 1.0) * step, (j as f64 - 1.0) * step];
                let normalised = model
                    .undistort(model.normalised_from_pixel(pixel))
                    .map_err(|_| LensError {
                        u_px: pixel[0],
                        v_px: pixel[1],
                    })?;
                grid.push(normalised);
            }
        }
        Ok(Self {
            model,
            pose,
            grid_columns,
            grid_rows,
            grid,
        })
    }

    /// The camera's true model.
    #[must_use]
    pub fn model(&self) -> &CameraModel {
        &self.model
    }

    /// The camera's true pose.
    #[must_use]
    pub fn pose(&self) -> &Pose {
        &self.pose
    }

    /// The ray (yard frame, not unit length) through a pixel, from the interpolated grid.
    fn ray(&self, u: f64, v: f64) -> Vector3<f64> {
        let [x, y] = self.normalised_ray(u, v);
        self.pose.yard_from_camera.rotation * Vector3::new(x, y, 1.0)
    }

    /// The undistorted normalised camera coordinates `[x, y]` (the ray `(x, y, 1)` in the camera
    /// frame) through a pixel, interpolated bilinearly on the ray grid.
    pub(crate) fn normalised_ray(&self, u: f64, v: f64) -> [f64; 2] {
        let step = f64::from(RAY_GRID_STEP_PX);
        let gi = (u / step + 1.0).clamp(0.0, (self.grid_columns - 1) as f64);
        let gj = (v / step + 1.0).clamp(0.0, (self.grid_rows - 1) as f64);
        let i = (gi.floor() as usize).min(self.grid_columns - 2);
        let j = (gj.floor() as usize).min(self.grid_rows - 2);
        let (fi, fj) = (gi - i as f64, gj - j as f64);
        let at = |i: usize, j: usize| self.grid[j * self.grid_columns + i];
        let lerp =
            |a: [f64; 2], b: [f64; 2], t: f64| [a[0] + (b[0] - a[0]) * t, a[1] + (b[1] - a[1]) * t];
        let top = lerp(at(i, j), at(i + 1, j), fi);
        let bottom = lerp(at(i, j + 1), at(i + 1, j + 1), fi);
        lerp(top, bottom, fj)
    }

    /// Albedo seen along the ray through pixel `(u, v)`.
    fn albedo(&self, scene: &Scene<'_>, u: f64, v: f64) -> f32 {
        let origin = Point3::from(self.pose.yard_from_camera.translation.vector);
        let direction = self.ray(u, v);
        let nearest_board = scene
            .boards
            .iter()
            .filter_map(|board| board.hit(&origin, &direction))
            .min_by(|a, b| a.0.total_cmp(&b.0));
        let plate_distance = if direction.z.abs() > RAY_PARALLEL_MIN {
            Some(-origin.z / direction.z).filter(|d| *d > 0.0)
        } else {
            None
        };
        match (nearest_board, plate_distance) {
            (Some((board_distance, albedo)), Some(plate))
                if board_distance <= plate * (1.0 + 1e-9) =>
            {
                albedo
            }
            (Some((_, albedo)), None) => albedo,
            (_, Some(distance)) => {
                let point = origin + direction * distance;
                scene.plate.albedo_at(point.x, point.y)
            }
            (None, None) => 0.0,
        }
    }

    /// The plate alone as this camera sees it, one sample per pixel: the background that
    /// [`CameraRenderer::render_over`] draws boards on.
    #[must_use]
    pub fn plate_albedo(&self, plate: &PlateTexture) -> AlbedoImage {
        let width = self.model.intrinsics.width_px;
        let height = self.model.intrinsics.height_px;
        let scene = Scene { plate, boards: &[] };
        let mut albedo = Vec::with_capacity(width as usize * height as usize);
        for row in 0..height {
            for column in 0..width {
                albedo.push(self.albedo(&scene, f64::from(column), f64::from(row)));
            }
        }
        AlbedoImage {
            width,
            height,
            albedo,
        }
    }

    /// Renders `scene` as an 8-bit grey frame.
    #[must_use]
    pub fn render(&self, scene: &Scene<'_>, options: &RenderOptions) -> GrayImage {
        self.render_over(&self.plate_albedo(scene.plate), scene, options)
    }

    /// Renders `scene` over a background from [`CameraRenderer::plate_albedo`] of the same plate:
    /// only the pixels around the scene's boards are rendered again, supersampled.
    #[must_use]
    pub fn render_over(
        &self,
        background: &AlbedoImage,
        scene: &Scene<'_>,
        options: &RenderOptions,
    ) -> GrayImage {
        let width = self.model.intrinsics.width_px;
        let mut albedo = background.albedo.clone();
        albedo.resize(
            width as usize * self.model.intrinsics.height_px as usize,
            0.0,
        );
        let samples = options.supersampling.max(1);
        for board in scene.boards {
            let Some([u0, v0, u1, v1]) = self.board_roi(board) else {
                continue;
            };
            for row in v0..=v1 {
                for column in u0..=u1 {
                    let mut sum = 0.0;
                    for sj in 0..samples {
                        for si in 0..samples {
                            let du = (f64::from(si) + 0.5) / f64::from(samples) - 0.5;
                            let dv = (f64::from(sj) + 0.5) / f64::from(samples) - 0.5;
                            sum += self.albedo(scene, f64::from(column) + du, f64::from(row) + dv);
                        }
                    }
                    albedo[(row * width + column) as usize] = sum / (samples * samples) as f32;
                }
            }
        }
        self.expose(&albedo, options)
    }

    /// The image rectangle `[u0, v0, u1, v1]` (inclusive) around a board's projection.
    fn board_roi(&self, board: &ChessboardTarget) -> Option<[u32; 4]> {
        let mut min = [f64::INFINITY; 2];
        let mut max = [f64::NEG_INFINITY; 2];
        for point in board.outline_yard() {
            let pixel = self
                .pose
                .pixel_from_yard(&self.model, [point.x, point.y, point.z])?;
            for axis in 0..2 {
                min[axis] = min[axis].min(pixel[axis]);
                max[axis] = max[axis].max(pixel[axis]);
            }
        }
        let width = f64::from(self.model.intrinsics.width_px) - 1.0;
        let height = f64::from(self.model.intrinsics.height_px) - 1.0;
        let u0 = (min[0] - BOARD_ROI_MARGIN_PX).floor().clamp(0.0, width);
        let v0 = (min[1] - BOARD_ROI_MARGIN_PX).floor().clamp(0.0, height);
        let u1 = (max[0] + BOARD_ROI_MARGIN_PX).ceil().clamp(0.0, width);
        let v1 = (max[1] + BOARD_ROI_MARGIN_PX).ceil().clamp(0.0, height);
        (u0 <= u1 && v0 <= v1).then_some([u0 as u32, v0 as u32, u1 as u32, v1 as u32])
    }

    fn expose(&self, albedo: &[f32], options: &RenderOptions) -> GrayImage {
        let width = self.model.intrinsics.width_px;
        let height = self.model.intrinsics.height_px;
        let mut rng = ChaCha8Rng::seed_from_u64(options.seed);
        let (cx, cy) = (self.model.intrinsics.cx_px, self.model.intrinsics.cy_px);
        let corner_r2 =
            cx.max(f64::from(width) - cx).powi(2) + cy.max(f64::from(height) - cy).powi(2);
        let mut pixels = Vec::with_capacity(albedo.len());
        for (index, &a) in albedo.iter().enumerate() {
            let column = (index % width as usize) as f64;
            let row = (index / width as usize) as f64;
            let r2 = ((column - cx).powi(2) + (row - cy).powi(2)) / corner_r2;
            let light = options.exposure_gray * (1.0 - options.vignetting * r2);
            let noise = options.noise_gray * normal_pair(&mut rng, 1.0)[0];
            pixels.push((f64::from(a) * light + noise).round().clamp(0.0, 255.0) as u8);
        }
        GrayImage::from_raw(width, height, pixels).unwrap_or_else(|| GrayImage::new(width, height))
    }
}

#[cfg(test)]
mod tests {
    use super::*;
    use crate::vision::calib::chessboard::BoardSize;

    fn small_camera() -> TrueCamera {
        TrueCamera {
            id: "test".into(),
            width_px: 480,
            height_px: 270,
            x_mm: 600.0,
            y_mm: 400.0,
            z_mm: 1500.0,
            yaw_deg: 90.0,
            pitch_deg: 0.0,
            roll_deg: 0.0,
            fx_px: 300.0,
            fy_px: 300.0,
            cx_px: 240.3,
            cy_px: 134.6,
            k1: -0.3,
            k2: 0.09,
            p1: 0.0004,
            p2: -0.0003,
            k3: -0.001,
        }
    }

    #[test]
    fn interpolated_rays_reproject_onto_their_pixels() {
        let renderer = CameraRenderer::new(&small_camera()).unwrap();
        let mut worst: f64 = 0.0;
        for (u, v) in [
            (0.0, 0.0),
            (13.3, 7.9),
            (240.0, 135.0),
            (479.0, 269.0),
            (401.7, 22.2),
        ] {
            let ray = renderer.ray(u, v);
            let in_camera = renderer.pose.yard_from_camera.rotation.inverse() * ray;
            let pixel = renderer
                .model
                .project([in_camera.x, in_camera.y, in_camera.z])
                .unwrap();
            worst = worst.max((pixel[0] - u).hypot(pixel[1] - v));
        }
        // Far below the rendering noise's effect on corner positions, on a lens wider than the
        // lab's (300 px focal length over 480 px; the error shrinks with the square of the step in
        // normalised coordinates, so the lab's 1500 px lenses do 25 times better).
        assert!(
            worst < 0.02,
            "interpolated rays miss their pixels by {worst} px"
        );
    }

    #[test]
    fn a_board_renders_with_dark_and_light_squares_where_it_projects() {
        let camera = small_camera();
        let renderer = CameraRenderer::new(&camera).unwrap();
        let graph = crate::plan::builtin_layout("tiny-straight")
            .unwrap()
            .unwrap();
        let plate = PlateTexture::of_plan(&graph, 3);
        let board = ChessboardTarget {
            board: Board {
                size: BoardSize {
                    columns: 9,
                    rows: 6,
                },
                square_mm: 40.0,
            },
            border_mm: 20.0,
            // Lying on the plate, printed side up.
            yard_from_board: Isometry3::from_parts(
                nalgebra::Translation3::new(450.0, 500.0, 0.0),
                nalgebra::UnitQuaternion::from_axis_angle(&Vector3::x_axis(), std::f64::consts::PI),
            ),
        };
        let scene = Scene {
            plate: &plate,
            boards: &[board],
        };
        let options = RenderOptions {
            noise_gray: 0.0,
            vignetting: 0.0,
            ..RenderOptions::default()
        };
        let image = renderer.render(&scene, &options);
        // The centre of the square diagonally outside corner 0 is dark, its neighbour light.
        let gray_at = |local: [f64; 2]| {
            let point = board.yard_from_board * Point3::new(local[0], local[1], 0.0);
            let [u, v] = renderer
                .pose
                .pixel_from_yard(&renderer.model, [point.x, point.y, point.z])
                .unwrap();
            image.get_pixel(u.round() as u32, v.round() as u32).0[0]
        };
        assert!(gray_at([-20.0, -20.0]) < 40);
        assert!(gray_at([20.0, -20.0]) > 180);
        assert!(gray_at([20.0, 20.0]) < 40);
        // Rendering is deterministic.
        assert_eq!(image, renderer.render(&scene, &options));
    }

    #[test]
    fn the_plate_shows_its_rails() {
        let graph = crate::plan::builtin_layout("tiny-straight")
            .unwrap()
            .unwrap();
        let plate = PlateTexture::of_plan(&graph, 3);
        let edge = &graph.edges()[0];
        let pose = edge.geometry.pose_at(edge.length_mm() / 2.0);
        let normal = pose.tangent().left_normal();
        let rail = GAUGE_MM / 2.0 + RAIL_HEAD_MM / 2.0;
        // Between sleepers (a half pitch from a sleeper's centre), the rail is bright, the gap dark-ish.
        let at = |across: f64| {
            plate.albedo_at(
                pose.at.x_mm + normal.x * across,
                pose.at.y_mm + normal.y * across,
            )
        };
        assert!(at(rail) > 0.7, "rail albedo {}", at(rail));
        assert!(at(0.0) < at(rail));
    }
}
