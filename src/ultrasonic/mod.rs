//! The Marvelmind ultrasonic positioning system (pure): packets, the sans-IO frame codec, the
//! pre-filter, and the registration of the beacon frame to the yard frame.

pub mod codec;
pub mod packet;
pub mod pipeline;
pub mod prefilter;
pub mod registration;
