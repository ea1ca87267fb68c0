//! Fuzz target: `firmware_bridge::link::fuzz_one` (the frame decoder, a locomotive's Noise
//! responder endpoint and the envelope decoder) must never panic, whatever the bytes.
#![no_main]

libfuzzer_sys::fuzz_target!(|data: &[u8]| {
    firmware_bridge::link::fuzz_one(data);
});
