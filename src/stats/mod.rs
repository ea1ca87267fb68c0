//! Comparison statistics (docs/lab.md § Metrics), run reports and plots (pure).

pub mod document;
pub mod metrics;
pub mod plot;
pub mod report;
pub mod series;
