//! Fuzz target: `yardmaster::fuzzing::image_decode` (the still-image reader: PNG, JPEG, PNM, BMP,
//! TIFF by content, bounded) must never panic, whatever the bytes.
#![no_main]

libfuzzer_sys::fuzz_target!(|data: &[u8]| {
    yardmaster::fuzzing::image_decode(data);
});
