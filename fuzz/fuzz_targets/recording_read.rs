//! Fuzz target: `yardmaster::io::recording::fuzz_recording` (the MCAP reader) must never panic on
//! any bytes, and reads a damaged file up to its damage.
#![no_main]

libfuzzer_sys::fuzz_target!(|data: &[u8]| {
    yardmaster::io::recording::fuzz_recording(data);
});
