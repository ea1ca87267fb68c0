//! Fuzz target: `yardmaster::fuzzing::world_parse` must never panic, whatever the bytes.
#![no_main]

libfuzzer_sys::fuzz_target!(|data: &[u8]| {
    yardmaster::fuzzing::world_parse(data);
});
