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

/// An error and its causes in one line, each said once: a cause that its error's message already
/// quotes (`cannot read FILE: {source}`) is not repeated after it.
pub fn error_line(error: &(dyn std::error::Error + 'static)) -> String {
    let mut line = error.to_string();
    let mut cause = error.source();
    while let Some(e) = cause {
        let text = e.to_string();
        if !line.contains(&text) {
            line.push_str(": ");
            line.push_str(&text);
        }
        cause = e.source();
    }
    line
}
