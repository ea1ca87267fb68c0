//! Fuzz target: `firmware_bridge::arduino::fuzz_one` must never panic, whatever the bytes: both
//! line decoders (the Pi's and the Arduino's), whole and byte by byte, and every decoded message
//! must round-trip through its encoder.
#![no_main]

libfuzzer_sys::fuzz_target!(|data: &[u8]| {
    firmware_bridge::arduino::fuzz_one(data);
});
