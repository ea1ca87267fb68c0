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
    "src/noise.rs",
    "src/fit.rs",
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

/// The declared order of the pure layers, lowest first. A module may import (`crate::<module>`)
/// only modules of a lower rank, never one of its own rank or above; each entry is a top-level
/// module of `src/` (a file or a folder, so new files inside a folder are covered). Test code
/// (`#[cfg(test)]` modules, inline or in their own file) is exempt, as Cargo exempts
/// dev-dependencies from a crate's order: `ultrasonic::pipeline`'s tests drive the Marvelmind
/// emulator of `sim`, which itself encodes with `ultrasonic::codec`.
const ORDER: &[&[&str]] = &[
    // Shared types and the maths every layer may use.
    &["time", "geom", "source", "noise", "fit"],
    &["measure", "hardware"],
    &["config"],
    // The track plan and the sensors' pure pipelines.
    &["plan"],
    &["ultrasonic", "vision"],
    // The simulated lab (its Marvelmind emulator encodes frames, its renderer uses camera models).
    &["sim"],
    // Orders, locking and dispatch (their tests read scenarios).
    &["orders"],
    // Fusion (the interlocking's switch states for its priors).
    &["fusion"],
    // Metrics and reports: every system's fixes, the fused states, against the truth.
    &["stats"],
    // Bodies of the fuzz targets, one per decoder of any layer.
    &["fuzzing", "inspect"],
];

/// The rank of the pure module `name`, if it is one.
fn rank_of(name: &str) -> Option<usize> {
    ORDER.iter().position(|rank| rank.contains(&name))
}

/// The top-level module of a file under `src/`: `src/plan/scan/fit.rs` → `plan`.
fn module_of(src: &Path, file: &Path) -> Option<String> {
    let relative = file.strip_prefix(src).ok()?;
    let first = relative.components().next()?.as_os_str().to_str()?;
    Some(first.trim_end_matches(".rs").to_owned())
}

/// The `mod` line a `#[cfg(test)]` at `lines[at]` applies to, past further attributes (which may
/// span lines), if it applies to a module.
fn test_module_line<'a>(lines: &[&'a str], at: usize) -> Option<&'a str> {
    if lines[at].trim() != "#[cfg(test)]" {
        return None;
    }
    let mut in_attribute = false;
    for line in lines.iter().skip(at + 1).take(8).map(|l| l.trim()) {
        if in_attribute {
            in_attribute = !line.ends_with(")]");
        } else if line.starts_with("#[") {
            in_attribute = !line.ends_with(']');
        } else {
            return ["mod ", "pub mod ", "pub(crate) mod ", "pub(super) mod "]
                .iter()
                .any(|p| line.starts_with(p))
                .then_some(line);
        }
    }
    None
}

/// Files that are whole test modules: declared `#[cfg(test)] mod name;` in one of `files`.
fn test_module_files(files: &[PathBuf]) -> Vec<PathBuf> {
    let mut tests = Vec::new();
    for file in files {
        let text = std::fs::read_to_string(file).unwrap();
        let lines: Vec<&str> = text.lines().collect();
        for at in 0..lines.len() {
            let Some(line) = test_module_line(&lines, at) else {
                continue;
            };
            let Some(name) = line.strip_suffix(';').and_then(|l| l.rsplit(' ').next()) else {
                continue;
            };
            let dir = if file.ends_with("mod.rs") {
                file.parent().unwrap().to_path_buf()
            } else {
                file.with_extension("")
            };
            tests.push(dir.join(format!("{name}.rs")));
            tests.push(dir.join(name).join("mod.rs"));
        }
    }
    tests
}

#[test]
fn pure_layers_import_only_lower_layers() {
    let root = Path::new(env!("CARGO_MANIFEST_DIR"));
    let src = root.join("src");
    let mut files = Vec::new();
    for rank in ORDER {
        for module in *rank {
            let folder = src.join(module);
            if folder.is_dir() {
                rust_files(&folder, &mut files);
            } else if src.join(format!("{module}.rs")).is_file() {
                files.push(src.join(format!("{module}.rs")));
            }
        }
    }
    assert!(files.len() > 10, "found only {files:?}");
    let test_files = test_module_files(&files);
    let mut offences = Vec::new();
    for file in &files {
        if test_files.contains(file) {
            continue;
        }
        let from = module_of(&src, file).unwrap();
        let from_rank = rank_of(&from).unwrap();
        let text = std::fs::read_to_string(file).unwrap();
        let lines: Vec<&str> = text.lines().collect();
        for (i, line) in lines.iter().enumerate() {
            // The test module at the bottom of a file: the rest of the file is test code.
            if test_module_line(&lines, i).is_some_and(|l| l.ends_with('{')) {
                break;
            }
            let code = line.split("//").next().unwrap_or("");
            for (at, _) in code.match_indices("crate::") {
                let to: String = code[at + "crate::".len()..]
                    .chars()
                    .take_while(|c| c.is_ascii_alphanumeric() || *c == '_')
                    .collect();
                let Some(to_rank) = rank_of(&to) else {
                    continue; // not a pure layer: the rule above forbids io, runtime and gui
                };
                if to != from && to_rank >= from_rank {
                    offences.push(format!(
                        "{}:{}: `{from}` (rank {from_rank}) imports `crate::{to}` (rank {to_rank}): {}",
                        file.display(),
                        i + 1,
                        line.trim()
                    ));
                }
            }
        }
    }
    assert!(
        offences.is_empty(),
        "a pure layer imports one of its own rank or above (the order is ORDER in tests/integration/layers.rs):\n{}",
        offences.join("\n")
    );
}
