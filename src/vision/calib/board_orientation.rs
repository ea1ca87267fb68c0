//! Boards lying on the plate, for a ceiling camera's plate pose: where a board lies given its first
//! corner's place and its heading, its corners in the yard, and how far the fitted pose puts the
//! points on the plate from where they are.

use std::f64::consts::PI;

use nalgebra::{Isometry3, Point3, Translation3, UnitQuaternion, Vector3};

use crate::vision::calib::Board;
use crate::vision::camera::{CameraModel, Pose};

/// The pose of a board lying printed side up on the plate with its first inner corner at
/// `(x_mm, y_mm, 0)`: its rows along `heading_deg` (from yard +x towards +y), board +z into the
/// plate.
#[must_use]
pub fn yard_from_lying_board(x_mm: f64, y_mm: f64, heading_deg: f64) -> Isometry3<f64> {
    let rotation = UnitQuaternion::from_axis_angle(&Vector3::z_axis(), heading_deg.to_radians())
        * UnitQuaternion::from_axis_angle(&Vector3::x_axis(), PI);
    Isometry3::from_parts(Translation3::new(x_mm, y_mm, 0.0), rotation)
}

/// The board's inner corners in the yard, in the board's order (row-major).
#[must_use]
pub fn board_corners_in_yard(board: &Board, yard_from_board: &Isometry3<f64>) -> Vec<[f64; 3]> {
    board
        .object_points_mm()
        .iter()
        .map(|&[x, y, z]| {
            let p = yard_from_board * Point3::new(x, y, z);
            [p.x, p.y, p.z]
        })
        .collect()
}

/// RMS distance, mm, between the yard points and where the pose's rays through their pixels meet
/// the horizontal planes at the points' heights (0 with no point whose ray meets its plane).
#[must_use]
pub fn plate_rms_mm(
    pose: &Pose,
    camera: &CameraModel,
    yard_points_mm: &[[f64; 3]],
    pixels_px: &[[f64; 2]],
) -> f64 {
    let errors_mm: Vec<f64> = yard_points_mm
        .iter()
        .zip(pixels_px)
        .filter_map(|(yard, &pixel)| {
            let [x, y, _] = pose.ray_to_plane(camera, pixel, yard[2])?;
            Some((x - yard[0]).hypot(y - yard[1]))
        })
        .collect();
    if errors_mm.is_empty() {
        0.0
    } else {
        (errors_mm.iter().map(|e| e * e).sum::<f64>() / errors_mm.len() as f64).sqrt()
    }
}
