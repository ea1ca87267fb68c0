//! Adapters to the world: real devices behind the traits of [`crate::hardware`]. They stamp times
//! with the clock the runtime hands them, never with their own.

pub mod camera;
pub mod camera_stream;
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

/// This machine's CLOCK_MONOTONIC now, ns: the clock every process on it shares (the runtime's
/// clocks count from a reading of it; a frame stream's source stamps its frames with it).
pub fn clock_monotonic_ns() -> i64 {
    let t = rustix::time::clock_gettime(rustix::time::ClockId::Monotonic);
    t.tv_sec
        .saturating_mul(1_000_000_000)
        .saturating_add(t.tv_nsec)
}
