//! Comparison statistics (docs/metrics.md), run reports and plots (pure).

pub mod document;
pub mod fused;
pub mod metrics;
pub mod plot;
pub mod replay;
pub mod report;
pub mod sensor;
pub mod series;
mod system;

pub use system::PositioningSystem;
