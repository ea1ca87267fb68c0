//! yardmaster: the control application of a G-gauge automatic-train-operation shunting test field.
//!
//! The folders are layers (ARCHITECTURE.md): pure layers compute, only `io`, `runtime` and `cli`
//! touch the world.

pub mod config;
pub mod fit;
pub mod fusion;
pub mod fuzzing;
pub mod geom;
#[cfg(feature = "gui")]
pub mod gui;
pub mod hardware;
pub mod io;
pub mod measure;
pub mod noise;
pub mod orders;
pub mod plan;
pub mod runtime;
pub mod sim;
pub mod source;
pub mod stats;
pub mod time;
pub mod ultrasonic;
pub mod vision;
