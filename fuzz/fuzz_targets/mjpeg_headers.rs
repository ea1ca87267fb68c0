//! Fuzz target: `yardmaster::fuzzing::mjpeg_headers` must never panic, whatever the bytes.
#![no_main]

libfuzzer_sys::fuzz_target!(|data: &[u8]| {
    yardmaster::fuzzing::mjpeg_headers(data);
});
