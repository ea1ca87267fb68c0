//! Where the simulated lab's calibration boards are held (pure, seeded): the poses a person
//! calibrating the real lab would use.
//!
//! - **Intrinsics**: 25 positions per camera "at plate height" (docs/lab.md), spread over a 5 × 5
//!   grid of the image, each held a little above the plate and tilted 15°–40° towards a random
//!   direction (tilt is what makes the focal length observable: boards parallel to each other
//!   leave Zhang's method rank-deficient).
//! - **Plate pose**: boards lying flat on the plate at known places, spread over the camera's view;
//!   their corners are marked yard points.
//! - **Stereo**: boards in the strip both cameras see, tilted less.
//!
//! Every board is entirely inside the image(s) with a margin and faces the camera(s).

use std::f64::consts::{PI, TAU};

use nalgebra::{Isometry3, Point3, Rotation3, Translation3, UnitQuaternion, Vector3};
use rand::{RngExt, SeedableRng};
use rand_chacha::ChaCha8Rng;

use crate::sim::render::{CameraRenderer, ChessboardTarget};
use crate::vision::calib::Board;

/// Board positions per camera for the intrinsic calibration (docs/lab.md).
pub const INTRINSIC_VIEWS: u32 = 25;
/// Boards lying on the plate per camera, for its plate pose.
pub const PLATE_VIEWS: u32 = 6;
/// Board positions seen by both cameras, for the stereo calibration.
pub const STEREO_VIEWS: u32 = 12;

/// Smallest distance of a board's outline from the image border, in pixels.
const IMAGE_MARGIN_PX: f64 = 12.0;
/// Tilt range of the intrinsic views.
const INTRINSIC_TILT_DEG: [f64; 2] = [20.0, 45.0];
/// Tilt range of the stereo views.
const STEREO_TILT_DEG: [f64; 2] = [5.0, 25.0];
/// Height of a held board's lowest point above the plate.
const HOLD_CLEARANCE_MM: f64 = 5.0;
/// Extra height range of a held board's centre above the clearance.
const HOLD_HEIGHT_MM: f64 = 120.0;
/// Attempts per wanted pose before the sampler gives up on a cell.
const ATTEMPTS_PER_POSE: u32 = 400;

/// The board's white margin.
pub const BORDER_MM: f64 = 20.0;

/// A rotation whose board frame looks at a downward camera from the front: board +z down.
fn face_down() -> Rotation3<f64> {
    Rotation3::from_axis_angle(&Vector3::x_axis(), PI)
}

/// The board's centre (of its inner corners) in its own frame.
fn board_centre_mm(board: &Board) -> Vector3<f64> {
    Vector3::new(
        f64::from(board.size.columns.saturating_sub(1)) * board.square_mm / 2.0,
        f64::from(board.size.rows.saturating_sub(1)) * board.square_mm / 2.0,
        0.0,
    )
}

/// The board with its centre at `centre_yard_mm`, turned by `rotation` (from [`face_down`]).
fn target_at(
    board: &Board,
    rotation: Rotation3<f64>,
    centre_yard_mm: Vector3<f64>,
) -> ChessboardTarget {
    let translation = centre_yard_mm - rotation * board_centre_mm(board);
    ChessboardTarget {
        board: *board,
        border_mm: BORDER_MM,
        yard_from_board: Isometry3::from_parts(
            Translation3::from(translation),
            UnitQuaternion::from_rotation_matrix(&rotation),
        ),
    }
}

/// Whether the whole board lies inside `camera`'s image with the margin and faces it.
fn fully_visible(camera: &CameraRenderer, target: &ChessboardTarget) -> bool {
    let origin = camera.pose().yard_from_camera.translation.vector;
    let board_origin = target.yard_from_board.translation.vector;
    let board_z = target.yard_from_board.rotation * Vector3::z();
    // Seen from the front: the board's +z points away from the camera.
    if (origin - board_origin).dot(&board_z) >= 0.0 {
        return false;
    }
    let intrinsics = camera.model().intrinsics;
    let (width, height) = (
        f64::from(intrinsics.width_px),
        f64::from(intrinsics.height_px),
    );
    target.outline_yard().iter().all(|p| {
        camera
            .pose()
            .pixel_from_yard(camera.model(), [p.x, p.y, p.z])
            .is_some_and(|[u, v]| {
                u >= IMAGE_MARGIN_PX
                    && v >= IMAGE_MARGIN_PX
                    && u <= width - 1.0 - IMAGE_MARGIN_PX
                    && v <= height - 1.0 - IMAGE_MARGIN_PX
            })
    })
}

/// Lowest z of the board's outline, in the yard.
fn lowest_z_mm(target: &ChessboardTarget) -> f64 {
    target
        .outline_yard()
        .iter()
        .map(|p| p.z)
        .fold(f64::INFINITY, f64::min)
}

/// A random tilt of `tilt_deg` range about a random horizontal axis, after a random turn.
fn held_rotation(rng: &mut ChaCha8Rng, tilt_deg: [f64; 2]) -> Rotation3<f64> {
    let yaw = rng.random::<f64>() * TAU;
    let axis_angle = rng.random::<f64>() * TAU;
    let tilt = (tilt_deg[0] + rng.random::<f64>() * (tilt_deg[1] - tilt_deg[0])).to_radians();
    let axis = nalgebra::Unit::new_normalize(Vector3::new(axis_angle.cos(), axis_angle.sin(), 0.0));
    Rotation3::from_axis_angle(&axis, tilt)
        * Rotation3::from_axis_angle(&Vector3::z_axis(), yaw)
        * face_down()
}

/// Lifts a held board so its lowest point is `HOLD_CLEARANCE_MM` plus `extra_mm` above the plate.
fn lifted(target: ChessboardTarget, extra_mm: f64) -> ChessboardTarget {
    let lift = HOLD_CLEARANCE_MM + extra_mm - lowest_z_mm(&target);
    ChessboardTarget {
        yard_from_board: Translation3::new(0.0, 0.0, lift) * target.yard_from_board,
        ..target
    }
}

/// The yard point of the plate (z = 0) seen at a pixel, by the true camera.
fn plate_point_at(camera: &CameraRenderer, pixel: [f64; 2]) -> Option<Vector3<f64>> {
    camera
        .pose()
        .ray_to_plane(camera.model(), pixel, 0.0)
        .map(|[x, y, z]| Vector3::new(x, y, z))
}

/// Pixel of the centre of cell `(i, j)` of an `n × m` grid over the image, jittered.
fn cell_pixel(
    camera: &CameraRenderer,
    rng: &mut ChaCha8Rng,
    i: u32,
    j: u32,
    n: u32,
    m: u32,
    jitter: f64,
) -> [f64; 2] {
    let intrinsics = camera.model().intrinsics;
    let cell_w = f64::from(intrinsics.width_px) / f64::from(n);
    let cell_h = f64::from(intrinsics.height_px) / f64::from(m);
    let du = (rng.random::<f64>() - 0.5) * jitter;
    let dv = (rng.random::<f64>() - 0.5) * jitter;
    [
        (f64::from(i) + 0.5 + du) * cell_w,
        (f64::from(j) + 0.5 + dv) * cell_h,
    ]
}

/// [`INTRINSIC_VIEWS`] held boards spread over `camera`'s image (see the module documentation).
/// Cells where no pose fits are skipped, so fewer may come back for a board too big for the image.
#[must_use]
pub fn intrinsic_views(camera: &CameraRenderer, board: &Board, seed: u64) -> Vec<ChessboardTarget> {
    let mut rng = ChaCha8Rng::seed_from_u64(seed);
    let side = 5;
    let mut views = Vec::new();
    for j in 0..side {
        for i in 0..side {
            for attempt in 0..ATTEMPTS_PER_POSE {
                // Later attempts move towards the image centre and tilt less.
                let shrink = f64::from(attempt) / f64::from(ATTEMPTS_PER_POSE);
                let mut pixel = cell_pixel(camera, &mut rng, i, j, side, side, 0.6);
                let intrinsics = camera.model().intrinsics;
                pixel[0] += (intrinsics.cx_px - pixel[0]) * shrink * 0.5;
                pixel[1] += (intrinsics.cy_px - pixel[1]) * shrink * 0.5;
                let Some(centre) = plate_point_at(camera, pixel) else {
                    continue;
                };
                let tilt = [
                    INTRINSIC_TILT_DEG[0],
                    INTRINSIC_TILT_DEG[1]
                        - (INTRINSIC_TILT_DEG[1] - INTRINSIC_TILT_DEG[0]) * shrink,
                ];
                let rotation = held_rotation(&mut rng, tilt);
                let target = lifted(
                    target_at(board, rotation, centre),
                    rng.random::<f64>() * HOLD_HEIGHT_MM,
                );
                if fully_visible(camera, &target) {
                    views.push(target);
                    break;
                }
            }
        }
    }
    views
}

/// [`PLATE_VIEWS`] boards lying flat on the plate, spread over `camera`'s image, each at a known
/// place (its `yard_from_board`).
#[must_use]
pub fn plate_views(camera: &CameraRenderer, board: &Board, seed: u64) -> Vec<ChessboardTarget> {
    let mut rng = ChaCha8Rng::seed_from_u64(seed);
    let (n, m) = (3, 2);
    let mut views = Vec::new();
    for j in 0..m {
        for i in 0..n {
            for attempt in 0..ATTEMPTS_PER_POSE {
                let shrink = f64::from(attempt) / f64::from(ATTEMPTS_PER_POSE);
                let mut pixel = cell_pixel(camera, &mut rng, i, j, n, m, 0.5);
                let intrinsics = camera.model().intrinsics;
                pixel[0] += (intrinsics.cx_px - pixel[0]) * shrink * 0.5;
                pixel[1] += (intrinsics.cy_px - pixel[1]) * shrink * 0.5;
                let Some(mut centre) = plate_point_at(camera, pixel) else {
                    continue;
                };
                centre.z = 0.0;
                let yaw = rng.random::<f64>() * TAU;
                let rotation = Rotation3::from_axis_angle(&Vector3::z_axis(), yaw) * face_down();
                let target = target_at(board, rotation, centre);
                if fully_visible(camera, &target) {
                    views.push(target);
                    break;
                }
            }
        }
    }
    views
}

/// [`STEREO_VIEWS`] held boards that both cameras see whole, spread along their common strip.
#[must_use]
pub fn stereo_views(
    left: &CameraRenderer,
    right: &CameraRenderer,
    board: &Board,
    seed: u64,
) -> Vec<ChessboardTarget> {
    let mut rng = ChaCha8Rng::seed_from_u64(seed);
    // The strip: plate points seen by both, sampled along the line between the cameras' centres.
    let a = left.pose().yard_from_camera.translation.vector;
    let b = right.pose().yard_from_camera.translation.vector;
    let mut views = Vec::new();
    let attempts = ATTEMPTS_PER_POSE * STEREO_VIEWS * 4;
    for _ in 0..attempts {
        if views.len() >= STEREO_VIEWS as usize {
            break;
        }
        // Midway between the cameras along their baseline, anywhere across it.
        let t = 0.4 + 0.2 * rng.random::<f64>();
        let along = a + (b - a) * t;
        let across = Vector3::new(-(b - a).y, (b - a).x, 0.0).normalize();
        let reach = 1800.0 * (rng.random::<f64>() * 2.0 - 1.0);
        let centre = Vector3::new(along.x, along.y, 0.0) + across * reach;
        let rotation = held_rotation(&mut rng, STEREO_TILT_DEG);
        let target = lifted(
            target_at(board, rotation, centre),
            rng.random::<f64>() * HOLD_HEIGHT_MM,
        );
        if fully_visible(left, &target) && fully_visible(right, &target) {
            views.push(target);
        }
    }
    views
}

/// The yard points (mm) of a target's inner corners, row-major as the detector returns them.
#[must_use]
pub fn corner_points_yard(target: &ChessboardTarget) -> Vec<[f64; 3]> {
    target
        .board
        .object_points_mm()
        .iter()
        .map(|&[x, y, z]| {
            let p = target.yard_from_board * Point3::new(x, y, z);
            [p.x, p.y, p.z]
        })
        .collect()
}
