#![allow(clippy::unwrap_used, reason = "tests fail loudly on a broken fixture")]

use super::*;
use crate::vision::camera::{CameraModel, Distortion, Intrinsics};
use nalgebra::{Matrix3, Rotation3, Vector3};
use rand::{RngExt, SeedableRng};
use rand_chacha::ChaCha8Rng;

const NINE_BY_SIX: BoardSize = BoardSize {
    columns: 9,
    rows: 6,
};

/// OpenCV's 26 sample views of its 9 × 6 board (tests/data/opencv/README.md).
const OPENCV_VIEWS: [(&str, &[u8]); 26] = [
    (
        "left01",
        include_bytes!("../../../../tests/data/opencv/left01.jpg"),
    ),
    (
        "left02",
        include_bytes!("../../../../tests/data/opencv/left02.jpg"),
    ),
    (
        "left03",
        include_bytes!("../../../../tests/data/opencv/left03.jpg"),
    ),
    (
        "left04",
        include_bytes!("../../../../tests/data/opencv/left04.jpg"),
    ),
    (
        "left05",
        include_bytes!("../../../../tests/data/opencv/left05.jpg"),
    ),
    (
        "left06",
        include_bytes!("../../../../tests/data/opencv/left06.jpg"),
    ),
    (
        "left07",
        include_bytes!("../../../../tests/data/opencv/left07.jpg"),
    ),
    (
        "left08",
        include_bytes!("../../../../tests/data/opencv/left08.jpg"),
    ),
    (
        "left09",
        include_bytes!("../../../../tests/data/opencv/left09.jpg"),
    ),
    (
        "left11",
        include_bytes!("../../../../tests/data/opencv/left11.jpg"),
    ),
    (
        "left12",
        include_bytes!("../../../../tests/data/opencv/left12.jpg"),
    ),
    (
        "left13",
        include_bytes!("../../../../tests/data/opencv/left13.jpg"),
    ),
    (
        "left14",
        include_bytes!("../../../../tests/data/opencv/left14.jpg"),
    ),
    (
        "right01",
        include_bytes!("../../../../tests/data/opencv/right01.jpg"),
    ),
    (
        "right02",
        include_bytes!("../../../../tests/data/opencv/right02.jpg"),
    ),
    (
        "right03",
        include_bytes!("../../../../tests/data/opencv/right03.jpg"),
    ),
    (
        "right04",
        include_bytes!("../../../../tests/data/opencv/right04.jpg"),
    ),
    (
        "right05",
        include_bytes!("../../../../tests/data/opencv/right05.jpg"),
    ),
    (
        "right06",
        include_bytes!("../../../../tests/data/opencv/right06.jpg"),
    ),
    (
        "right07",
        include_bytes!("../../../../tests/data/opencv/right07.jpg"),
    ),
    (
        "right08",
        include_bytes!("../../../../tests/data/opencv/right08.jpg"),
    ),
    (
        "right09",
        include_bytes!("../../../../tests/data/opencv/right09.jpg"),
    ),
    (
        "right11",
        include_bytes!("../../../../tests/data/opencv/right11.jpg"),
    ),
    (
        "right12",
        include_bytes!("../../../../tests/data/opencv/right12.jpg"),
    ),
    (
        "right13",
        include_bytes!("../../../../tests/data/opencv/right13.jpg"),
    ),
    (
        "right14",
        include_bytes!("../../../../tests/data/opencv/right14.jpg"),
    ),
];

/// OpenCV 5.1's corners of left01.jpg: `findChessboardCorners` then `cornerSubPix` with a
/// (5, 5) window, no zero zone, 100 iterations and ε = 1e-5 px (converged), run on the pixels
/// the `image` crate decodes (libjpeg differs by ±1 grey level in 0.7 % of the pixels).
/// OpenCV's labeling of this view is the one of our rules.
const LEFT01_OPENCV: [[f64; 2]; 54] = [
    [244.4269, 94.1644],
    [274.4156, 92.1930],
    [305.4703, 90.3436],
    [338.2988, 88.8940],
    [371.6703, 87.9113],
    [406.4744, 86.7771],
    [441.6205, 86.3192],
    [477.6333, 86.2984],
    [513.7899, 86.5475],
    [244.9056, 126.2445],
    [274.7749, 124.8997],
    [306.0701, 124.0425],
    [338.6103, 123.1627],
    [372.1825, 122.2314],
    [406.6304, 122.1892],
    [442.1039, 122.0842],
    [478.0167, 122.2024],
    [514.2389, 122.7930],
    [245.3699, 158.2778],
    [275.3085, 158.1280],
    [306.5194, 157.6294],
    [338.8930, 157.4408],
    [372.4009, 157.4035],
    [406.7912, 157.5177],
    [442.0804, 157.8143],
    [477.8287, 158.3651],
    [513.8748, 159.3828],
    [246.3794, 190.3617],
    [275.8157, 190.5652],
    [307.1617, 191.0358],
    [339.2752, 191.5572],
    [372.4866, 191.9940],
    [406.7203, 192.4494],
    [441.7342, 193.6496],
    [477.4264, 194.3466],
    [513.1277, 195.5744],
    [247.3751, 222.2631],
    [276.9103, 223.3993],
    [307.5421, 224.2985],
    [339.5146, 225.3755],
    [372.6703, 226.3360],
    [406.6016, 227.6149],
    [441.2706, 228.5936],
    [476.7088, 230.0595],
    [511.8209, 231.5565],
    [248.8259, 253.6115],
    [277.6197, 255.0913],
    [308.5101, 256.5588],
    [340.0391, 258.2705],
    [372.7088, 259.9221],
    [406.1904, 261.6561],
    [440.4958, 263.2231],
    [475.3164, 264.6566],
    [510.3770, 266.2281],
];

fn decode(bytes: &[u8]) -> GrayImage {
    image::load_from_memory(bytes).unwrap().to_luma8()
}

fn find(image: &GrayImage, size: BoardSize) -> Result<Vec<[f64; 2]>, ChessboardError> {
    find_chessboard_corners(image, size, &DetectOptions::default())
}

fn largest_difference(a: &[[f64; 2]], b: &[[f64; 2]]) -> f64 {
    assert_eq!(a.len(), b.len());
    a.iter()
        .zip(b)
        .map(|(p, q)| norm(sub(*p, *q)))
        .fold(0.0, f64::max)
}

/// Checks the labeling rules and that the corners form a regular grid: rows and columns
/// without kinks, steps changing slowly, every square the same way round.
fn assert_consistent_grid(corners: &[[f64; 2]], size: BoardSize, what: &str) {
    let (columns, rows) = (size.columns as usize, size.rows as usize);
    assert_eq!(corners.len(), columns * rows, "{what}");
    let at = |c: usize, r: usize| corners[r * columns + c];
    let e_x = sub(at(1, 0), at(0, 0));
    let e_y = sub(at(0, 1), at(0, 0));
    assert!(cross(e_x, e_y) > 0.0, "{what}: mirrored labeling");
    for r in 0..rows {
        for c in 0..columns {
            if c + 1 < columns && r + 1 < rows {
                let along = sub(at(c + 1, r), at(c, r));
                let down = sub(at(c, r + 1), at(c, r));
                assert!(cross(along, down) > 0.0, "{what}: square ({c}, {r}) turned");
            }
            for (previous, next) in [
                (
                    c.checked_sub(1).map(|c| at(c, r)),
                    (c + 1 < columns).then(|| at(c + 1, r)),
                ),
                (
                    r.checked_sub(1).map(|r| at(c, r)),
                    (r + 1 < rows).then(|| at(c, r + 1)),
                ),
            ] {
                let (Some(previous), Some(next)) = (previous, next) else {
                    continue;
                };
                let before = sub(at(c, r), previous);
                let after = sub(next, at(c, r));
                let ratio = norm(after) / norm(before);
                let cos = dot(before, after) / (norm(before) * norm(after));
                assert!(
                    (0.7..1.45).contains(&ratio),
                    "{what}: step ratio {ratio} at ({c}, {r})"
                );
                assert!(cos > 0.15_f64.cos(), "{what}: kink at ({c}, {r})");
            }
        }
    }
}

/// The mean grey level around the centre of the square whose corners are the four given.
fn square_grey(image: &GrayImage, corners: [[f64; 2]; 4]) -> f64 {
    let plane = Plane::from_gray(image);
    let centre = scale(corners.iter().fold([0.0, 0.0], |s, p| add(s, *p)), 0.25);
    let mut sum = 0.0;
    for p in corners {
        sum += plane.sample(add(centre, scale(sub(p, centre), 0.3)));
    }
    sum / 4.0
}

/// Rule 2 on a 9 × 6 board: the square next to corner 0 (diagonally inwards, the same colour as
/// the outward one) is darker than its neighbour along the first row.
fn assert_corner_zero_dark(image: &GrayImage, corners: &[[f64; 2]], what: &str) {
    let first = square_grey(image, [corners[0], corners[1], corners[10], corners[9]]);
    let second = square_grey(image, [corners[1], corners[2], corners[11], corners[10]]);
    assert!(
        first < second,
        "{what}: square at corner 0 {first} not darker than {second}"
    );
}

#[test]
fn left01_matches_opencv() {
    let image = decode(OPENCV_VIEWS[0].1);
    let corners = find(&image, NINE_BY_SIX).unwrap();
    // Same labels as OpenCV; within ε = 0.01 px of OpenCV's converged corners.
    let difference = largest_difference(&corners, &LEFT01_OPENCV);
    assert!(difference < 0.02, "largest difference {difference} px");
    // Converged like OpenCV's, the refinement agrees to float precision.
    let mut converged = corners.clone();
    let tight = SubPixOptions {
        max_iterations: 100,
        epsilon_px: 1e-5,
        ..SubPixOptions::default()
    };
    let summary = refine_corners(&image, &mut converged, &tight).unwrap();
    assert_eq!(summary, RefineSummary::default());
    let difference = largest_difference(&converged, &LEFT01_OPENCV);
    assert!(difference < 1e-3, "largest difference {difference} px");
}

fn check_opencv_views(views: &[(&str, &[u8])]) {
    for &(name, bytes) in views {
        let image = decode(bytes);
        let corners = find(&image, NINE_BY_SIX).unwrap_or_else(|e| panic!("{name}: {e}"));
        assert_consistent_grid(&corners, NINE_BY_SIX, name);
        assert_corner_zero_dark(&image, &corners, name);
    }
}

#[test]
fn every_left_opencv_view_is_found() {
    check_opencv_views(&OPENCV_VIEWS[..13]);
}

#[test]
fn every_right_opencv_view_is_found() {
    check_opencv_views(&OPENCV_VIEWS[13..]);
}

#[test]
fn a_wrong_size_is_not_found_in_a_real_view() {
    let image = decode(OPENCV_VIEWS[0].1);
    for (columns, rows, found) in [
        (8, 6, (9, 6)),
        (9, 7, (9, 6)),
        (9, 5, (9, 6)),
        (5, 8, (6, 9)),
    ] {
        let error = find(&image, BoardSize { columns, rows }).unwrap_err();
        let ChessboardError::NotFound { reason, .. } = error else {
            panic!("{columns}×{rows}: {error}");
        };
        let (columns, rows) = found;
        assert_eq!(
            reason,
            NotFoundReason::WrongSize { columns, rows },
            "{error}"
        );
    }
    // 6 × 9 is the same board seen turned by a quarter: found, labelled the 6 × 9 way.
    let six_by_nine = BoardSize {
        columns: 6,
        rows: 9,
    };
    let corners = find(&image, six_by_nine).unwrap();
    assert_consistent_grid(&corners, six_by_nine, "6×9");
}

// ---- Synthetic views -----------------------------------------------------------------

/// Grey level of the dark squares and of the paper.
const DARK: f64 = 35.0;
const LIGHT: f64 = 215.0;

/// A printed board in front of a camera, and how its picture is spoiled.
#[derive(Debug, Clone)]
struct Scene {
    camera: CameraModel,
    size: BoardSize,
    square_mm: f64,
    /// Board frame → camera frame: `camera = rotation · board + translation` (board z = 0).
    rotation: Rotation3<f64>,
    translation_mm: Vector3<f64>,
    /// A wooden plate with rails behind the board instead of a flat grey.
    clutter: bool,
    /// Illumination gain at the left and at the right edge.
    light: (f64, f64),
    blur_sigma_px: f64,
    noise_sigma: f64,
    seed: u64,
}

impl Scene {
    /// A board whose centre is at `centre_mm` (camera frame), turned by `roll_deg` in its
    /// plane and then tilted by `tilt_x_deg` and `tilt_y_deg`.
    fn new(
        camera: CameraModel,
        size: BoardSize,
        square_mm: f64,
        centre_mm: [f64; 3],
        [roll_deg, tilt_x_deg, tilt_y_deg]: [f64; 3],
    ) -> Self {
        let rotation = Rotation3::from_axis_angle(&Vector3::y_axis(), tilt_y_deg.to_radians())
            * Rotation3::from_axis_angle(&Vector3::x_axis(), tilt_x_deg.to_radians())
            * Rotation3::from_axis_angle(&Vector3::z_axis(), roll_deg.to_radians());
        let middle = Vector3::new(
            f64::from(size.columns - 1) * square_mm / 2.0,
            f64::from(size.rows - 1) * square_mm / 2.0,
            0.0,
        );
        let translation_mm = Vector3::from(centre_mm) - rotation * middle;
        Self {
            camera,
            size,
            square_mm,
            rotation,
            translation_mm,
            clutter: false,
            light: (1.0, 1.0),
            blur_sigma_px: 0.7,
            noise_sigma: 2.0,
            seed: 1,
        }
    }

    fn pixel_of(&self, board_mm: [f64; 2]) -> Option<[f64; 2]> {
        let p = self.rotation * Vector3::new(board_mm[0], board_mm[1], 0.0) + self.translation_mm;
        self.camera.project([p.x, p.y, p.z])
    }

    /// The true inner corners, row-major.
    fn truth(&self) -> Vec<[f64; 2]> {
        let mut out = Vec::new();
        for r in 0..self.size.rows {
            for c in 0..self.size.columns {
                let board = [f64::from(c) * self.square_mm, f64::from(r) * self.square_mm];
                out.push(self.pixel_of(board).unwrap());
            }
        }
        out
    }

    /// The paper's grey level at a board point, `None` off the paper (one square of white
    /// margin around the squares).
    fn paper(&self, [x, y]: [f64; 2]) -> Option<f64> {
        let s = self.square_mm;
        let (columns, rows) = (f64::from(self.size.columns), f64::from(self.size.rows));
        if x < -2.0 * s || y < -2.0 * s || x >= (columns + 1.0) * s || y >= (rows + 1.0) * s {
            return None;
        }
        if x < -s || y < -s || x >= columns * s || y >= rows * s {
            return Some(LIGHT);
        }
        let a = (x / s).floor() as i64 + 1;
        let b = (y / s).floor() as i64 + 1;
        Some(if (a + b) % 2 == 0 { DARK } else { LIGHT })
    }

    /// The background's grey level: flat grey, or a wooden plate (a 256-pixel tile of grain)
    /// with two rails across it, each a bright head and a dark shadow.
    fn background(&self, width: usize, height: usize) -> Plane {
        let mut plane = Plane {
            width,
            height,
            data: vec![128.0; width * height],
        };
        if !self.clutter {
            return plane;
        }
        const TILE: usize = 256;
        let mut tile = vec![0.0f32; TILE * TILE];
        for (k, t) in tile.iter_mut().enumerate() {
            let (x, y) = ((k % TILE) as f64, (k / TILE) as f64);
            let grain = 0.8 * x + 0.6 * y + 9.0 * (0.011 * y + 0.004 * x).sin();
            *t = (125.0
                + 22.0 * (std::f64::consts::TAU * grain / 19.0).sin()
                + 8.0 * (0.37 * x + 0.23 * y).sin()) as f32;
        }
        for y in 0..height {
            let row = y * width;
            let tile_row = (y % TILE) * TILE;
            let mut x = 0;
            while x < width {
                plane.data[row + x] = tile[tile_row + x % TILE];
                x += 1;
            }
            // The rails: y = rail · height + 0.05 x, a head 8 px wide and a shadow below it.
            for rail in [0.3, 0.36] {
                for (from, to, grey) in [(-4.0, 4.0, 205.0), (4.0, 9.0, 45.0)] {
                    let x_of = |d: f64| (y as f64 - d - rail * height as f64) / 0.05;
                    let lo = x_of(to).ceil().clamp(0.0, width as f64) as usize;
                    let hi = x_of(from).ceil().clamp(0.0, width as f64) as usize;
                    for v in &mut plane.data[row + lo..row + hi] {
                        *v = grey;
                    }
                }
            }
        }
        plane
    }

    fn render(&self) -> GrayImage {
        let intrinsics = self.camera.intrinsics;
        let (width, height) = (intrinsics.width_px as usize, intrinsics.height_px as usize);
        let gain = |x: f64| self.light.0 + (self.light.1 - self.light.0) * x / width as f64;
        let mut plane = self.background(width, height);
        let gains: Vec<f32> = (0..width).map(|x| gain(x as f64) as f32).collect();
        let mut i = 0;
        while i < plane.data.len() {
            plane.data[i] *= gains[i % width];
            i += 1;
        }
        // The paper's bounding box in the image, from its outline.
        let s = self.square_mm;
        let (columns, rows) = (f64::from(self.size.columns), f64::from(self.size.rows));
        let (x0, y0, x1, y1) = (-2.0 * s, -2.0 * s, (columns + 1.0) * s, (rows + 1.0) * s);
        let mut lo = [f64::INFINITY; 2];
        let mut hi = [f64::NEG_INFINITY; 2];
        for k in 0..=64 {
            let t = f64::from(k) / 64.0;
            for board in [
                [x0 + t * (x1 - x0), y0],
                [x0 + t * (x1 - x0), y1],
                [x0, y0 + t * (y1 - y0)],
                [x1, y0 + t * (y1 - y0)],
            ] {
                if let Some(p) = self.pixel_of(board) {
                    lo = [lo[0].min(p[0]), lo[1].min(p[1])];
                    hi = [hi[0].max(p[0]), hi[1].max(p[1])];
                }
            }
        }
        let margin = 4.0 + 3.0 * self.blur_sigma_px;
        let bx0 = (lo[0] - margin).floor().clamp(0.0, width as f64) as usize;
        let by0 = (lo[1] - margin).floor().clamp(0.0, height as f64) as usize;
        let bx1 = (hi[0] + margin).ceil().clamp(0.0, width as f64) as usize;
        let by1 = (hi[1] + margin).ceil().clamp(0.0, height as f64) as usize;
        if bx1 > bx0 && by1 > by0 {
            self.render_paper(&mut plane, [bx0, by0, bx1, by1], &gain);
        }
        // Additive Gaussian noise (a table of normals indexed by xorshift), then 8 bits.
        let mut rng = ChaCha8Rng::seed_from_u64(self.seed);
        let normals: Vec<f64> = (0..4096)
            .map(|_| {
                let u1: f64 = 1.0 - rng.random::<f64>();
                let u2: f64 = rng.random::<f64>();
                (-2.0 * u1.ln()).sqrt() * (std::f64::consts::TAU * u2).cos()
            })
            .collect();
        let mut state = rng.random::<u64>() | 1;
        let mut bytes = vec![0u8; width * height];
        let mut i = 0;
        while i < bytes.len() {
            state ^= state << 13;
            state ^= state >> 7;
            state ^= state << 17;
            let noise = self.noise_sigma * normals[(state >> 52) as usize];
            bytes[i] = (f64::from(plane.data[i]) + noise + 0.5).clamp(0.0, 255.0) as u8;
            i += 1;
        }
        GrayImage::from_raw(width as u32, height as u32, bytes).unwrap()
    }

    /// Renders the paper into the box `[x0, y0, x1, y1)`: 64 samples a pixel with an edge, the lens
    /// inverted on a 4-pixel lattice and interpolated, then the blur inside the box.
    fn render_paper(
        &self,
        plane: &mut Plane,
        [x0, y0, x1, y1]: [usize; 4],
        gain: &dyn Fn(f64) -> f64,
    ) {
        const LATTICE_PX: usize = 4;
        const SAMPLES: usize = 64;
        let m = Matrix3::from_columns(&[
            self.rotation.matrix().column(0).into_owned(),
            self.rotation.matrix().column(1).into_owned(),
            self.translation_mm,
        ]);
        let g = m.try_inverse().unwrap();
        let g = [
            g[(0, 0)],
            g[(0, 1)],
            g[(0, 2)],
            g[(1, 0)],
            g[(1, 1)],
            g[(1, 2)],
            g[(2, 0)],
            g[(2, 1)],
            g[(2, 2)],
        ];
        let nx = (x1 - x0) / LATTICE_PX + 2;
        let ny = (y1 - y0) / LATTICE_PX + 2;
        let mut lattice = Vec::with_capacity(nx * ny);
        for j in 0..ny {
            for i in 0..nx {
                let pixel = [(x0 + i * LATTICE_PX) as f64, (y0 + j * LATTICE_PX) as f64];
                let normalised = self.camera.normalised_from_pixel(pixel);
                lattice.push(self.camera.undistort(normalised).unwrap_or([f64::NAN; 2]));
            }
        }
        let (bw, bh) = (x1 - x0, y1 - y0);
        let mut patch = Plane {
            width: bw,
            height: bh,
            data: vec![0.0; bw * bh],
        };
        let step = 1.0 / SAMPLES as f64;
        let lattice_step = 1.0 / LATTICE_PX as f64;
        // The paper's grey at a point of the box, `None` off the paper.
        let paper_at = |qx: f64, qy: f64| {
            let lx = (qx * lattice_step).max(0.0);
            let ly = (qy * lattice_step).max(0.0);
            let (i, j) = ((lx as usize).min(nx - 2), (ly as usize).min(ny - 2));
            let (fx, fy) = (lx - i as f64, ly - j as f64);
            let (a, b) = (lattice[j * nx + i], lattice[j * nx + i + 1]);
            let (c, d) = (lattice[(j + 1) * nx + i], lattice[(j + 1) * nx + i + 1]);
            let w = [
                (1.0 - fx) * (1.0 - fy),
                fx * (1.0 - fy),
                (1.0 - fx) * fy,
                fx * fy,
            ];
            let n0 = w[0] * a[0] + w[1] * b[0] + w[2] * c[0] + w[3] * d[0];
            let n1 = w[0] * a[1] + w[1] * b[1] + w[2] * c[1] + w[3] * d[1];
            let vz = g[6] * n0 + g[7] * n1 + g[8];
            if vz > 0.0 {
                let vx = g[0] * n0 + g[1] * n1 + g[2];
                let vy = g[3] * n0 + g[4] * n1 + g[5];
                self.paper([vx / vz, vy / vz])
            } else {
                None
            }
        };
        for y in 0..bh {
            for x in 0..bw {
                let gain_here = gain((x + x0) as f64);
                let behind = f64::from(plane.data[(y + y0) * plane.width + x + x0]);
                let grey = |paper: Option<f64>| paper.map_or(behind, |g| g * gain_here);
                let (cx, cy) = (x as f64, y as f64);
                // A pixel whose four corners agree holds no edge (the squares are much
                // larger than a pixel): one value; otherwise 64 samples.
                let corner = paper_at(cx - 0.5, cy - 0.5);
                let uniform = [(0.5, -0.5), (-0.5, 0.5), (0.5, 0.5)]
                    .iter()
                    .all(|&(dx, dy)| paper_at(cx + dx, cy + dy) == corner);
                let value = if uniform {
                    grey(corner)
                } else {
                    let mut sum = 0.0;
                    let mut k = 0;
                    while k < SAMPLES {
                        // N-rooks: every sample on its own row and column of the pixel, so
                        // an edge along a pixel axis moves the value in steps of 1/SAMPLES.
                        let qx = cx + (k as f64 + 0.5) * step - 0.5;
                        let qy = cy + (((k * 39) % SAMPLES) as f64 + 0.5) * step - 0.5;
                        sum += grey(paper_at(qx, qy));
                        k += 1;
                    }
                    sum / SAMPLES as f64
                };
                patch.data[y * bw + x] = value as f32;
            }
        }
        if self.blur_sigma_px > 0.0 {
            patch = patch.gaussian(self.blur_sigma_px);
        }
        for y in 0..bh {
            let row = &patch.data[y * bw..][..bw];
            plane.data[(y + y0) * plane.width + x0..][..bw].copy_from_slice(row);
        }
    }
}

/// A 640 × 480 camera with a mildly barrel-distorting lens.
fn vga_camera() -> CameraModel {
    CameraModel {
        intrinsics: Intrinsics {
            fx_px: 620.0,
            fy_px: 620.0,
            cx_px: 319.5,
            cy_px: 239.5,
            width_px: 640,
            height_px: 480,
        },
        distortion: Distortion::BrownConrady {
            k1: -0.12,
            k2: 0.02,
            p1: 0.0,
            p2: 0.0,
            k3: 0.0,
        },
    }
}

/// The lab's ceiling webcams (vision::camera's tests): 3840 × 2160, fx 1500 px, k1 = −0.3.
fn lab_camera() -> CameraModel {
    CameraModel {
        intrinsics: Intrinsics {
            fx_px: 1500.0,
            fy_px: 1500.0,
            cx_px: 1919.5,
            cy_px: 1079.5,
            width_px: 3840,
            height_px: 2160,
        },
        distortion: Distortion::BrownConrady {
            k1: -0.3,
            k2: 0.09,
            p1: 0.0005,
            p2: -0.0003,
            k3: 0.0,
        },
    }
}

/// A 9 × 6 board of 25 mm squares about 700 mm in front of the VGA camera (squares of about
/// 22 px).
fn vga_scene(angles_deg: [f64; 3]) -> Scene {
    Scene::new(
        vga_camera(),
        NINE_BY_SIX,
        25.0,
        [10.0, -5.0, 700.0],
        angles_deg,
    )
}

/// RMS and largest distance between found and true corners.
fn errors(found: &[[f64; 2]], truth: &[[f64; 2]]) -> (f64, f64) {
    assert_eq!(found.len(), truth.len());
    let squares: Vec<f64> = found
        .iter()
        .zip(truth)
        .map(|(f, t)| dot(sub(*f, *t), sub(*f, *t)))
        .collect();
    let rms = (squares.iter().sum::<f64>() / squares.len() as f64).sqrt();
    (rms, squares.iter().fold(0.0f64, |m, &s| m.max(s.sqrt())))
}

fn assert_accurate(scene: &Scene, what: &str) -> Vec<[f64; 2]> {
    let image = scene.render();
    let found = find(&image, scene.size).unwrap_or_else(|e| panic!("{what}: {e}"));
    let (rms, max) = errors(&found, &scene.truth());
    assert!(
        rms < 0.05 && max < 0.15,
        "{what}: RMS {rms:.4} px, max {max:.4} px"
    );
    found
}

#[test]
fn a_tilted_distorted_noisy_board_is_found_accurately() {
    let mut scene = vga_scene([12.0, 25.0, -20.0]);
    scene.clutter = true;
    scene.light = (0.6, 1.15);
    assert_accurate(&scene, "tilted");
}

#[test]
fn a_board_turned_half_a_turn_keeps_its_labels() {
    // 9 × 6: the colours decide, so corner 0 follows the board to the bottom right.
    let scene = vga_scene([192.0, -20.0, 15.0]);
    let found = assert_accurate(&scene, "turned");
    assert!(found[0][0] > found[53][0] && found[0][1] > found[53][1]);
}

#[test]
fn a_board_turned_a_quarter_keeps_its_labels() {
    // The board's rows run down the image: the labeling turns with the board.
    for roll in [83.0, -97.0] {
        assert_accurate(&vga_scene([roll, 15.0, 10.0]), &format!("roll {roll}°"));
    }
}

#[test]
fn an_odd_by_odd_board_starts_at_the_top_left() {
    // 7 × 5: a half turn keeps the colours, so corner 0 is the one nearer the image origin.
    let size = BoardSize {
        columns: 7,
        rows: 5,
    };
    for roll in [8.0, 188.0] {
        let scene = Scene::new(
            vga_camera(),
            size,
            30.0,
            [0.0, 0.0, 800.0],
            [roll, 10.0, 0.0],
        );
        let image = scene.render();
        let found = find(&image, size).unwrap();
        let mut truth = scene.truth();
        if roll > 90.0 {
            truth.reverse();
        }
        let (rms, max) = errors(&found, &truth);
        assert!(
            rms < 0.05 && max < 0.15,
            "roll {roll}: RMS {rms:.4}, max {max:.4}"
        );
        assert!(found[0][0] < found[34][0] && found[0][1] < found[34][1]);
    }
}

#[test]
fn other_sizes_than_the_board_are_not_found() {
    let image = vga_scene([5.0, 10.0, 0.0]).render();
    for (columns, rows) in [(8, 6), (9, 7), (9, 5), (10, 6)] {
        let error = find(&image, BoardSize { columns, rows }).unwrap_err();
        let ChessboardError::NotFound { reason, .. } = error else {
            panic!("{columns}×{rows}: {error}");
        };
        assert_eq!(
            reason,
            NotFoundReason::WrongSize {
                columns: 9,
                rows: 6
            },
            "{columns}×{rows}"
        );
    }
}

#[test]
fn blank_and_noise_images_have_no_board() {
    let blank = GrayImage::from_pixel(640, 480, image::Luma([128]));
    let mut rng = ChaCha8Rng::seed_from_u64(7);
    let noise = GrayImage::from_fn(640, 480, |_, _| image::Luma([rng.random::<u8>()]));
    let mut wood = vga_scene([0.0, 0.0, 0.0]);
    wood.clutter = true;
    wood.translation_mm = Vector3::new(5000.0, 0.0, 900.0);
    for (what, image) in [("blank", blank), ("noise", noise), ("wood", wood.render())] {
        let error = find(&image, NINE_BY_SIX).unwrap_err();
        assert!(
            matches!(error, ChessboardError::NotFound { .. }),
            "{what}: {error}"
        );
    }
}

#[test]
fn a_board_cut_by_the_border_is_not_found() {
    // Half outside on the left, half at the bottom, the last column beyond the right edge.
    for shift_mm in [[-380.0, 0.0], [0.0, 260.0], [270.0, 0.0]] {
        let mut scene = vga_scene([4.0, 10.0, 5.0]);
        scene.translation_mm += Vector3::new(shift_mm[0], shift_mm[1], 0.0);
        let outside = scene
            .truth()
            .iter()
            .filter(|p| p[0] < 0.0 || p[1] < 0.0 || p[0] > 639.0 || p[1] > 479.0)
            .count();
        assert!(
            (3..=30).contains(&outside),
            "{shift_mm:?}: {outside} corners outside"
        );
        let error = find(&scene.render(), NINE_BY_SIX).unwrap_err();
        assert!(
            matches!(error, ChessboardError::NotFound { .. }),
            "{shift_mm:?}: {error}"
        );
    }
}

#[test]
fn a_small_board_in_a_4k_lab_frame_is_found_accurately() {
    // The case: a 400 × 280 mm board of 40 mm squares on the plate 2250 mm below the
    // camera (1.5 mm/px, squares of about 27 px), far off-centre where the lens bends lines,
    // on a wooden plate with rails, lit unevenly.
    let mut scene = Scene::new(
        lab_camera(),
        NINE_BY_SIX,
        40.0,
        [1500.0, 850.0, 2250.0],
        [20.0, 8.0, -5.0],
    );
    scene.clutter = true;
    scene.light = (1.1, 0.7);
    scene.blur_sigma_px = 1.0;
    scene.noise_sigma = 2.0;
    assert_accurate(&scene, "4K");
}

#[test]
fn random_views_are_labelled_right_or_not_at_all() {
    // Seeded random poses, sizes, blur, noise, light and backgrounds: every whole board is
    // found with the true labels, every board with corners beyond the border is rejected.
    let mut rng = ChaCha8Rng::seed_from_u64(2024);
    let (mut whole, mut partial) = (0, 0);
    while whole < 5 || partial < 3 {
        let mut camera = vga_camera();
        camera.distortion = Distortion::BrownConrady {
            k1: -0.3 * rng.random::<f64>(),
            k2: 0.0,
            p1: 0.0,
            p2: 0.0,
            k3: 0.0,
        };
        let square_px = 16.0 + 24.0 * rng.random::<f64>();
        let z = camera.intrinsics.fx_px * 25.0 / square_px;
        let (u, v) = (640.0 * rng.random::<f64>(), 480.0 * rng.random::<f64>());
        let centre = [(u - 319.5) / 620.0 * z, (v - 239.5) / 620.0 * z, z];
        let angles = [
            360.0 * rng.random::<f64>(),
            70.0 * (rng.random::<f64>() - 0.5),
            70.0 * (rng.random::<f64>() - 0.5),
        ];
        let mut scene = Scene::new(camera, NINE_BY_SIX, 25.0, centre, angles);
        scene.clutter = rng.random::<f64>() < 0.5;
        scene.light = (
            0.5 + 0.7 * rng.random::<f64>(),
            0.5 + 0.7 * rng.random::<f64>(),
        );
        scene.blur_sigma_px = 0.6 + 0.9 * rng.random::<f64>();
        scene.noise_sigma = 3.0 * rng.random::<f64>();
        let truth = scene.truth();
        let inside =
            |p: &[f64; 2], m: f64| p[0] >= m && p[1] >= m && p[0] <= 639.0 - m && p[1] <= 479.0 - m;
        let is_whole = truth.iter().all(|p| inside(p, square_px));
        let is_partial = truth.iter().any(|p| !inside(p, 0.0));
        let what = format!("{scene:?}");
        if is_whole && whole < 5 {
            whole += 1;
            let found =
                find(&scene.render(), NINE_BY_SIX).unwrap_or_else(|e| panic!("{e}: {what}"));
            let (_, max) = errors(&found, &truth);
            assert!(max < 0.5, "{max} px off: {what}");
        } else if is_partial && partial < 3 {
            partial += 1;
            let error = find(&scene.render(), NINE_BY_SIX).unwrap_err();
            assert!(
                matches!(error, ChessboardError::NotFound { .. }),
                "{error}: {what}"
            );
        }
    }
}

#[test]
fn the_pyramid_is_searched_coarse_to_fine() {
    assert_eq!(search_levels(640, 480, 4096), vec![1, 0]);
    assert_eq!(search_levels(3840, 2160, 4096), vec![3, 2, 1, 0]);
    assert_eq!(search_levels(3840, 2160, 2048), vec![3, 2, 1]);
    assert_eq!(search_levels(300, 150, 4096), vec![0]);
    assert_eq!(search_levels(3840, 2160, 100), vec![3]);
}

// ---- Refinement ----------------------------------------------------------------------

#[test]
fn refinement_rejects_corners_off_the_image_and_bad_options() {
    let image = GrayImage::from_pixel(40, 30, image::Luma([90]));
    for bad in [[-0.1, 3.0], [40.0, 3.0], [3.0, f64::NAN]] {
        let mut corners = [[10.0, 10.0], bad];
        let error = refine_corners(&image, &mut corners, &SubPixOptions::default()).unwrap_err();
        assert!(matches!(
            error,
            ChessboardError::CornerOutsideImage { index: 1, .. }
        ));
        assert_eq!(corners[0], [10.0, 10.0]);
    }
    let options = SubPixOptions {
        zero_zone_half_px: Some(5),
        ..SubPixOptions::default()
    };
    let error = refine_corners(&image, &mut [[3.0, 3.0]], &options).unwrap_err();
    assert!(matches!(error, ChessboardError::InvalidOptions { .. }));
}

/// An anti-aliased, blurred X-junction at `centre`, its lines at 20° and 100°.
fn x_junction(width: u32, height: u32, centre: [f64; 2]) -> GrayImage {
    let (sin, cos) = 20.0_f64.to_radians().sin_cos();
    let mut plane = Plane {
        width: width as usize,
        height: height as usize,
        data: Vec::new(),
    };
    for y in 0..height {
        for x in 0..width {
            let mut sum = 0.0f64;
            for k in 0..64 {
                let dx = f64::from(x) + (f64::from(k % 8) + 0.5) / 8.0 - 0.5 - centre[0];
                let dy = f64::from(y) + (f64::from(k / 8) + 0.5) / 8.0 - 0.5 - centre[1];
                let (along, across) = (cos * dx + sin * dy, -sin * dx + cos * dy);
                sum += if (along > 0.0) == (across > 0.0) {
                    200.0
                } else {
                    40.0
                };
            }
            plane.data.push((sum / 64.0) as f32);
        }
    }
    let plane = plane.gaussian(1.0);
    let bytes = plane.data.iter().map(|v| v.round() as u8).collect();
    GrayImage::from_raw(width, height, bytes).unwrap()
}

#[test]
fn refinement_finds_a_corner_and_survives_the_border() {
    let truth = [20.3, 15.6];
    let image = x_junction(40, 30, truth);
    let mut corners = [[21.5, 14.5], [0.0, 0.0], [39.5, 29.5], [2.0, 28.0]];
    let summary = refine_corners(&image, &mut corners, &SubPixOptions::default()).unwrap();
    let error = norm(sub(corners[0], truth));
    assert!(error < 0.03, "{:?}: {error} px off", corners[0]);
    // The flat corners of the image have no gradient: left where they were.
    assert_eq!(summary.left_unchanged, 3);
    assert_eq!(corners[1], [0.0, 0.0]);
    // A junction 2 px from the border: the window leaves the image, the border is replicated.
    let near = [2.4, 15.6];
    let image = x_junction(40, 30, near);
    let mut corners = [[3.0, 15.0]];
    refine_corners(&image, &mut corners, &SubPixOptions::default()).unwrap();
    assert!(norm(sub(corners[0], near)) < 1.0, "{:?}", corners[0]);
}

// ---- Arguments -----------------------------------------------------------------------

#[test]
fn bad_sizes_and_small_images_are_errors() {
    let image = GrayImage::from_pixel(640, 480, image::Luma([128]));
    let error = find(
        &image,
        BoardSize {
            columns: 1,
            rows: 6,
        },
    )
    .unwrap_err();
    assert_eq!(
        error,
        ChessboardError::InvalidBoardSize {
            columns: 1,
            rows: 6
        }
    );
    let small = GrayImage::from_pixel(50, 40, image::Luma([128]));
    let error = find(&small, NINE_BY_SIX).unwrap_err();
    assert!(
        matches!(error, ChessboardError::ImageTooSmall { .. }),
        "{error}"
    );
    let error = find(&GrayImage::new(0, 0), NINE_BY_SIX).unwrap_err();
    assert!(
        matches!(error, ChessboardError::ImageTooSmall { .. }),
        "{error}"
    );
}
