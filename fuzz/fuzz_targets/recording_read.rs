//! Fuzz target: `yardmaster::io::recording::fuzz_recording` (the MCAP reader) must never panic on
//! any bytes: its head (header, attachments, metadata) read and the attachments looked up as a
//! replay does, then all of it through the summary and footer with every CRC checked; a damaged
//! file reads up to its damage, and the head agrees with the whole read.
#![no_main]

libfuzzer_sys::fuzz_target!(|data: &[u8]| {
    yardmaster::io::recording::fuzz_recording(data);
});
