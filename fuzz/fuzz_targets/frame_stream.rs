//! Fuzz target: `yardmaster::hardware::frame_stream::fuzz_one` (the camera frame stream's decoder)
//! must never panic on any bytes: the same items and error however the bytes are cut, and the
//! items encode back to exactly the bytes they were read from.
#![no_main]

libfuzzer_sys::fuzz_target!(|data: &[u8]| {
    yardmaster::hardware::frame_stream::fuzz_one(data);
});
