//! Fuzz target: `yardmaster::fuzzing::registration_parse` must never panic, whatever the bytes.
#![no_main]

libfuzzer_sys::fuzz_target!(|data: &[u8]| {
    yardmaster::fuzzing::registration_parse(data);
});
