//! Adapters to the world: real devices behind the traits of [`crate::hardware`]. They stamp times
//! with the clock the runtime hands them, never with their own.

pub mod camera;
pub mod control_port;
pub mod estop;
pub mod files;
pub mod frames_dir;
pub mod image_files;
pub mod lab_check;
pub mod lab_files;
pub mod link;
pub mod recording;
pub mod scenario_files;
pub mod serial;
pub mod tcp_transport;
