//! SURF on a 4K ceiling-camera frame (3840 × 2160, one core): detection and description, and
//! brute-force matching of the features of two overlapping frames.
//!
//! The frames are synthetic and seeded, so no file is needed: wood-grain floor boards with seams,
//! two rails with sleepers, blobs of several sizes and sensor noise. Frame B sees the same scene
//! shifted by [`SHIFT_PX`], with fresh noise, as two neighbouring ceiling cameras would.

use std::f64::consts::TAU;
use std::hint::black_box;
use std::time::Duration;

use criterion::{Criterion, SamplingMode, criterion_group, criterion_main};
use image::{GrayImage, Luma};
use rand::{RngExt, SeedableRng};
use rand_chacha::ChaCha8Rng;

use yardmaster::vision::features::surf::Surf;
use yardmaster::vision::features::{FeatureExtractor, MatchOptions, match_features};

/// Frame width of the ceiling webcams.
const WIDTH_PX: u32 = 3840;
/// Frame height of the ceiling webcams.
const HEIGHT_PX: u32 = 2160;
/// Horizontal offset of frame B in the scene.
const SHIFT_PX: u32 = 600;
/// Seed of the scene.
const SCENE_SEED: u64 = 7;
/// Width of one floor board.
const BOARD_WIDTH_PX: f64 = 260.0;
/// Blobs (objects, screws, stains) scattered over the floor.
const BLOBS: usize = 1500;
/// Measuring time per benchmark: ten flat samples of the slowest take about 8 s.
const MEASUREMENT_SECS: u64 = 10;
/// Amplitude of the uniform sensor noise, in grey levels.
const NOISE_GREY: f64 = 6.0;

/// Smooth random field: bilinear interpolation of a random grid of `cell_px` spacing, in [0, 1].
struct ValueNoise {
    cell_px: f64,
    cols: usize,
    values: Vec<f64>,
}

impl ValueNoise {
    fn new(rng: &mut ChaCha8Rng, width_px: u32, height_px: u32, cell_px: f64) -> Self {
        let cols = (f64::from(width_px) / cell_px) as usize + 2;
        let rows = (f64::from(height_px) / cell_px) as usize + 2;
        let values = (0..cols * rows).map(|_| rng.random::<f64>()).collect();
        Self {
            cell_px,
            cols,
            values,
        }
    }

    fn at(&self, x: f64, y: f64) -> f64 {
        let (gx, gy) = (x / self.cell_px, y / self.cell_px);
        let (i, j) = (gx.floor() as usize, gy.floor() as usize);
        let (fx, fy) = (gx - gx.floor(), gy - gy.floor());
        let v = |i: usize, j: usize| self.values[j * self.cols + i];
        let top = v(i, j) * (1.0 - fx) + v(i + 1, j) * fx;
        let bottom = v(i, j + 1) * (1.0 - fx) + v(i + 1, j + 1) * fx;
        top * (1.0 - fy) + bottom * fy
    }
}

/// A disc or ring of constant grey.
struct Blob {
    centre_px: [f64; 2],
    radius_px: f64,
    grey: f64,
}

/// The seeded scene, `scene_width_px` wide.
struct Scene {
    grain: ValueNoise,
    tone: ValueNoise,
    blobs: Vec<Blob>,
    rail_y_px: [f64; 2],
}

impl Scene {
    fn new(scene_width_px: u32) -> Self {
        let mut rng = ChaCha8Rng::seed_from_u64(SCENE_SEED);
        let grain = ValueNoise::new(&mut rng, scene_width_px, HEIGHT_PX, 40.0);
        let tone = ValueNoise::new(&mut rng, scene_width_px, HEIGHT_PX, 300.0);
        let blobs = (0..BLOBS)
            .map(|_| Blob {
                centre_px: [
                    rng.random::<f64>() * f64::from(scene_width_px),
                    rng.random::<f64>() * f64::from(HEIGHT_PX),
                ],
                radius_px: 2.0 + 30.0 * rng.random::<f64>().powi(3),
                grey: 255.0 * rng.random::<f64>(),
            })
            .collect();
        Self {
            grain,
            tone,
            blobs,
            rail_y_px: [900.0, 1180.0],
        }
    }

    /// Grey level of the scene at `(x, y)` before blobs and noise.
    fn floor(&self, x: f64, y: f64) -> f64 {
        let board = (y / BOARD_WIDTH_PX).floor();
        let in_board = y - board * BOARD_WIDTH_PX;
        let seam = if in_board < 3.0 { -60.0 } else { 0.0 };
        // Grain runs along the boards (x), warped by the smooth noise, each board a new phase.
        let phase = TAU * (y / 9.0 + 3.0 * self.grain.at(x, y) + 0.37 * board);
        let grain = 22.0 * phase.sin();
        let tone = 60.0 * self.tone.at(x, y) + 12.0 * (board * 1.7).sin();
        let mut grey = 110.0 + tone + grain + seam;
        for rail in self.rail_y_px {
            if (y - rail).abs() < 6.0 {
                grey = 210.0;
            }
        }
        // Sleepers every 120 px between and beyond the rails.
        let (top, bottom) = (self.rail_y_px[0] - 60.0, self.rail_y_px[1] + 60.0);
        if y > top
            && y < bottom
            && (x % 120.0) < 36.0
            && (y - self.rail_y_px[0]).abs() >= 6.0
            && (y - self.rail_y_px[1]).abs() >= 6.0
        {
            grey = 55.0 + 10.0 * self.grain.at(x * 3.0, y);
        }
        grey
    }

    /// Frame of the scene from column `offset_px` on, with noise from `noise_seed`.
    fn frame(&self, offset_px: u32, noise_seed: u64) -> GrayImage {
        let mut rng = ChaCha8Rng::seed_from_u64(noise_seed);
        let mut grey: Vec<f64> = Vec::with_capacity((WIDTH_PX * HEIGHT_PX) as usize);
        for y in 0..HEIGHT_PX {
            for x in 0..WIDTH_PX {
                grey.push(self.floor(f64::from(x + offset_px), f64::from(y)));
            }
        }
        for blob in &self.blobs {
            let [cx, cy] = [blob.centre_px[0] - f64::from(offset_px), blob.centre_px[1]];
            let r = blob.radius_px;
            let (x0, x1) = (
                (cx - r).max(0.0) as u32,
                (cx + r + 1.0).min(f64::from(WIDTH_PX)),
            );
            let (y0, y1) = (
                (cy - r).max(0.0) as u32,
                (cy + r + 1.0).min(f64::from(HEIGHT_PX)),
            );
            if x1 <= 0.0 || y1 <= 0.0 {
                continue;
            }
            for y in y0..y1 as u32 {
                for x in x0..x1 as u32 {
                    let d2 = (f64::from(x) - cx).powi(2) + (f64::from(y) - cy).powi(2);
                    if d2 <= r * r {
                        grey[(y * WIDTH_PX + x) as usize] = blob.grey;
                    }
                }
            }
        }
        let pixels = grey
            .into_iter()
            .map(|g| (g + NOISE_GREY * (2.0 * rng.random::<f64>() - 1.0)).clamp(0.0, 255.0) as u8)
            .collect();
        GrayImage::from_raw(WIDTH_PX, HEIGHT_PX, pixels)
            .unwrap_or_else(|| GrayImage::from_pixel(WIDTH_PX, HEIGHT_PX, Luma([0])))
    }
}

fn surf(c: &mut Criterion) {
    let scene = Scene::new(WIDTH_PX + SHIFT_PX);
    let frame_a = scene.frame(0, 1);
    let frame_b = scene.frame(SHIFT_PX, 2);
    let extractor = Surf::default();

    let mut group = c.benchmark_group("surf");
    group.sample_size(10);
    group.sampling_mode(SamplingMode::Flat);
    group.measurement_time(Duration::from_secs(MEASUREMENT_SECS));
    group.bench_function("surf_detect_describe_4k", |b| {
        b.iter(|| black_box(extractor.extract(black_box(&frame_a))))
    });
    group.bench_function("surf_detect_4k", |b| {
        b.iter(|| black_box(extractor.detect(black_box(&frame_a))))
    });
    let features_a = extractor.extract(&frame_a);
    let features_b = extractor.extract(&frame_b);
    let matches =
        match_features(&features_a, &features_b, MatchOptions::default()).map_or(0, |m| m.len());
    println!(
        "surf: {} and {} keypoints in the two 4K frames, {} matches",
        features_a.len(),
        features_b.len(),
        matches
    );
    group.bench_function("match_features_4k_pair", |b| {
        b.iter(|| {
            black_box(match_features(
                black_box(&features_a),
                black_box(&features_b),
                MatchOptions::default(),
            ))
        })
    });
    group.finish();
}

criterion_group!(benches, surf);
criterion_main!(benches);
