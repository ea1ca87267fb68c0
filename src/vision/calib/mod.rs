//! Camera calibration (pure): chessboard corners in an image, a camera's intrinsics and lens from
//! board views, the stereo pair's extrinsics, a camera's pose over the plate, and the
//! calibration files that hold the results.

pub mod chessboard;
pub mod file;
pub mod intrinsics;
