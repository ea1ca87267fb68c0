//! Locomotives in a ceiling camera's frame (pure): foreground by background models, masks and
//! blobs, positions in the yard, and the per-frame pipeline that chains them.

pub mod background;
pub mod blobs;
pub mod foreground;
pub mod pipeline;
pub mod position;
