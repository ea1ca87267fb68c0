//! Fuzz target: `yardmaster::fuzzing::marvelmind_decode` must never panic, whatever the bytes.
#![no_main]

libfuzzer_sys::fuzz_target!(|data: &[u8]| {
    yardmaster::fuzzing::marvelmind_decode(data);
});
