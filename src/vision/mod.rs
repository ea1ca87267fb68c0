//! The ceiling cameras (pure), one room per concern:
//!
//! - [`camera`]: the camera model (intrinsics, lens distortion, pose in the yard), undistortion
//!   maps and remapping, the lens's derivatives;
//! - [`calib`]: calibration from chessboards (detection, Zhang, the radial start, intrinsics,
//!   stereo, PnP and plate poses) and the calibration files;
//! - [`geometry`]: two-view and rigid geometry (homography, essential matrix, rotations), RANSAC and
//!   Levenberg–Marquardt;
//! - [`features`]: local features (the extractor trait, matching, SURF);
//! - [`stitch`]: the panorama of the two ceiling views;
//! - [`detect`]: locomotives in a frame (masks, background models, blobs, positions in the yard,
//!   the per-frame pipeline);
//! - [`jpeg`]: Motion-JPEG frames in and out;
//! - [`image_file`]: still images from their bytes (PNG, JPEG, PNM, BMP, TIFF by content), bounded.

pub mod calib;
pub mod camera;
pub mod detect;
pub mod features;
pub mod geometry;
pub mod image_file;
pub mod jpeg;
pub mod stitch;
