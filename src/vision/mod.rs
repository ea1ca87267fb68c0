//! The ceiling cameras (pure): camera models, and with issue #7 calibration, features, RANSAC and
//! stitching; with issue #4 MJPEG decoding, foreground detection, blobs and positions in the yard,
//! and the per-frame pipeline that chains them.

pub mod background;
pub mod blobs;
pub mod calibrate;
pub mod calibration_file;
pub mod camera;
pub mod chessboard;
pub mod features;
pub mod foreground;
pub mod geometry2view;
pub mod jpeg;
pub mod lm;
pub mod pipeline;
pub mod position;
pub mod ransac;
pub mod stitch;
pub mod surf;
