//! Geometry shared by calibration, stitching and reconstruction (pure): the two-view models
//! (homography, essential matrix) with their minimal solvers, rotations and rigid transforms,
//! robust estimation by RANSAC, and the Levenberg–Marquardt solver every refinement uses.

pub mod essential;
pub mod homography;
pub mod lm;
pub mod ransac;
pub mod rotation;
pub mod two_view;
