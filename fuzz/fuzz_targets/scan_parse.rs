//! Fuzz target: `yardmaster::plan::scan::fuzz_scan` (the room scan's CSV and PLY readers) must
//! never panic, whatever the bytes.
#![no_main]

libfuzzer_sys::fuzz_target!(|data: &[u8]| {
    yardmaster::plan::scan::fuzz_scan(data);
});
