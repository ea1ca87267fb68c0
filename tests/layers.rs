//! The layer rule of DESIGN.md: pure modules never reach into `io`, `runtime` or `gui`, never touch
//! files, sockets or threads, and never read the clock (clippy.toml's disallowed-methods covers the
//! clock calls themselves).

#![allow(
    clippy::unwrap_used,
    reason = "a test fails loudly on the first surprise"
)]

use std::path::{Path, PathBuf};

const PURE: &[&str] = &[
    "src/time.rs",
    "src/geom.rs",
    "src/measure.rs",
    "src/config.rs",
    "src/source.rs",
    "src/hardware.rs",
    "src/plan",
    "src/vision",
    "src/ultrasonic",
    "src/fusion",
    "src/orders",
    "src/sim",
    "src/stats",
    "src/inspect",
    // The bridge's sans-IO core: the binary and the simulation run the same code.
    "firmware-bridge/src/protocol.rs",
    "firmware-bridge/src/framing.rs",
    "firmware-bridge/src/secure.rs",
    "firmware-bridge/src/link.rs",
    "firmware-bridge/src/ato.rs",
    "firmware-bridge/src/arduino.rs",
    "firmware-bridge/src/node.rs",
];

const FORBIDDEN: &[&str] = &[
    "crate::io",
    "crate::runtime",
    "crate::gui",
    "std::fs",
    "image::open",
    "std::net",
    "std::thread",
    "std::process",
    "tokio",
    "Instant::now",
    "SystemTime::now",
];

fn rust_files(path: &Path, out: &mut Vec<PathBuf>) {
    if path.is_dir() {
        let mut entries: Vec<_> = std::fs::read_dir(path)
            .unwrap()
            .map(|e| e.unwrap().path())
            .collect();
        entries.sort();
        for entry in entries {
            rust_files(&entry, out);
        }
    } else if path.extension().is_some_and(|e| e == "rs") {
        out.push(path.to_path_buf());
    }
}

#[test]
fn pure_layers_do_not_reach_the_world() {
    let root = Path::new(env!("CARGO_MANIFEST_DIR"));
    let mut files = Vec::new();
    for pure in PURE {
        rust_files(&root.join(pure), &mut files);
    }
    assert!(files.len() > 10, "found only {files:?}");
    let mut offences = Vec::new();
    for file in &files {
        let text = std::fs::read_to_string(file).unwrap();
        for (i, line) in text.lines().enumerate() {
            let code = line.split("//").next().unwrap_or("");
            for word in FORBIDDEN {
                // The one live clock lives in time.rs, marked as such.
                let allowed = file.ends_with("src/time.rs") && *word == "Instant::now";
                if code.contains(word) && !allowed {
                    offences.push(format!("{}:{}: {}", file.display(), i + 1, line.trim()));
                }
            }
        }
    }
    assert!(
        offences.is_empty(),
        "pure layers reach the world:\n{}",
        offences.join("\n")
    );
}
