//! The logging of both binaries, `loco-bridge` and `yardmaster`: `tracing` events written to
//! stderr, chosen by `RUST_LOG`.
//!
//! - **Filter.** `RUST_LOG` takes `tracing-subscriber`'s directives (`info`,
//!   `warn,yardmaster::runtime=debug`, …). Unset, it is [`DEFAULT_FILTER`]: warnings and errors, and
//!   the start-up and shut-down lines, which are logged at `info` on the target [`LIFECYCLE`] (what
//!   a process serves or records, where, and how it ended), and off a terminal the progress of long
//!   work every few seconds ([`PROGRESS`]). A `RUST_LOG` that does not parse is
//!   said once on stderr and the default is used, so a typo never silences the log.
//! - **Format.** On a terminal: the level (in colour) and the message, the fields after it. Otherwise
//!   (a file, a pipe, systemd's journal): one line per event with the UTC time, the level, the
//!   target, the message and the fields, no colour; a message never holds a line break.
//!
//! Results a command was asked for (a report, a table, "wrote FILE") are its output, not log
//! events: they go to stdout or stderr as before, whatever `RUST_LOG` says.

use std::io::IsTerminal as _;

use tracing_subscriber::EnvFilter;

/// The target of the start-up and shut-down lines, shown unless `RUST_LOG` says otherwise:
/// `tracing::info!(target: LIFECYCLE, "listening on {addr}")`.
pub const LIFECYCLE: &str = "lifecycle";

/// The target of the progress lines of long work when stderr is not a terminal (where a progress
/// bar shows it instead): a line every few seconds, shown unless `RUST_LOG` says otherwise.
pub const PROGRESS: &str = "progress";

/// The filter when `RUST_LOG` is unset or empty: warnings, errors, the [`LIFECYCLE`] lines and the
/// [`PROGRESS`] lines.
pub const DEFAULT_FILTER: &str = "warn,lifecycle=info,progress=info";

/// Installs the stderr subscriber for the process; a second call does nothing.
pub fn init() {
    let (filter, bad) = filter_from(std::env::var("RUST_LOG").ok().as_deref());
    let terminal = std::io::stderr().is_terminal();
    let builder = tracing_subscriber::fmt()
        .with_env_filter(filter)
        .with_writer(std::io::stderr)
        .with_ansi(terminal);
    let installed = if terminal {
        builder
            .compact()
            .without_time()
            .with_target(false)
            .try_init()
    } else {
        builder.try_init()
    };
    if installed.is_ok()
        && let Some(message) = bad
    {
        tracing::warn!("RUST_LOG: {message}; logging with the default \"{DEFAULT_FILTER}\"");
    }
}

/// The filter `RUST_LOG` gives, or the default and why `RUST_LOG` was not taken.
pub fn filter_from(rust_log: Option<&str>) -> (EnvFilter, Option<String>) {
    match rust_log.map(str::trim) {
        None | Some("") => (EnvFilter::new(DEFAULT_FILTER), None),
        Some(directives) => match EnvFilter::try_new(directives) {
            Ok(filter) => (filter, None),
            Err(e) => (
                EnvFilter::new(DEFAULT_FILTER),
                Some(format!("\"{directives}\" is not a filter ({e})")),
            ),
        },
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    /// A filter's directives, sorted: its `Display` order is not fixed.
    fn directives(filter: &EnvFilter) -> Vec<String> {
        directives_of(&filter.to_string())
    }

    fn directives_of(text: &str) -> Vec<String> {
        let mut all: Vec<String> = text.split(',').map(str::to_owned).collect();
        all.sort();
        all
    }

    #[test]
    fn unset_or_empty_gives_the_default() {
        for unset in [None, Some(""), Some("  ")] {
            let (filter, bad) = filter_from(unset);
            assert_eq!(directives(&filter), directives_of(DEFAULT_FILTER));
            assert_eq!(bad, None);
        }
    }

    #[test]
    fn directives_are_taken_as_given() {
        let (filter, bad) = filter_from(Some("debug,firmware_bridge::serve=trace"));
        assert_eq!(
            directives(&filter),
            ["debug", "firmware_bridge::serve=trace"]
        );
        assert_eq!(bad, None);
    }

    #[test]
    fn a_bad_filter_falls_back_to_the_default_and_says_why() {
        let (filter, bad) = filter_from(Some("serve=loud"));
        assert_eq!(directives(&filter), directives_of(DEFAULT_FILTER));
        let bad = bad.unwrap();
        assert!(bad.starts_with("\"serve=loud\" is not a filter ("), "{bad}");
    }
}
