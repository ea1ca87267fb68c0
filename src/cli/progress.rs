//! The progress of long work (a run, a replay, a calibration, a bench's rendering): a bar on a
//! terminal; when stderr is not a terminal (a CI log, a pipe, a file), where the bar is hidden, a
//! plain line every [`PLAIN_PERIOD_S`] seconds on the log's `progress` target instead, so that a
//! long start is never silent.

use firmware_bridge::logging::PROGRESS;
use indicatif::{ProgressBar, ProgressStyle};
use tracing::{info, warn};
use yardmaster::time::{Clock as _, MonotonicClock};

/// Seconds of wall time between two plain progress lines.
pub const PLAIN_PERIOD_S: f64 = 5.0;

/// What the position counts.
#[derive(Clone, Copy, Debug)]
pub enum Unit {
    /// Items of a kind, named in the plural ("moves", "views", "frames").
    Items(&'static str),
    /// Bytes of a file, said in MiB.
    Bytes,
}

/// A progress bar, or plain lines every few seconds where no bar shows.
pub struct Progress {
    bar: ProgressBar,
    task: &'static str,
    unit: Unit,
    plain: Option<PlainLines>,
}

/// When the next plain line is due.
struct PlainLines {
    clock: MonotonicClock,
    next_s: f64,
}

impl Progress {
    /// A bar drawn by indicatif's `template`; `task` names the work in plain lines.
    pub fn new(task: &'static str, unit: Unit, template: &str) -> Self {
        let bar = ProgressBar::new(0);
        bar.set_style(
            ProgressStyle::with_template(template)
                .unwrap_or_else(|_| ProgressStyle::default_bar())
                .progress_chars("=> "),
        );
        let plain = bar.is_hidden().then(|| PlainLines {
            clock: MonotonicClock::start(),
            next_s: PLAIN_PERIOD_S,
        });
        Self {
            bar,
            task,
            unit,
            plain,
        }
    }

    /// `position` of `length` done, and what is being done now.
    pub fn update(&mut self, position: u64, length: u64, message: String) {
        self.bar.set_length(length);
        self.bar.set_position(position);
        self.bar.set_message(message);
        self.plain_line_if_due();
    }

    /// A warning said beside the bar (which is redrawn below it).
    pub fn warn(&self, line: &str) {
        self.bar.suspend(|| warn!("{line}"));
    }

    /// Clears the bar.
    pub fn finish(&self) {
        self.bar.finish_and_clear();
    }

    fn plain_line_if_due(&mut self) {
        let Some(plain) = self.plain.as_mut() else {
            return;
        };
        let now_s = plain.clock.now().as_secs_f64();
        if now_s < plain.next_s {
            return;
        }
        plain.next_s = now_s + PLAIN_PERIOD_S;
        info!(target: PROGRESS, "{}", self.plain_line(now_s));
    }

    /// The plain line at `now_s` seconds since the start: `run: 3/6 moves · t = 42.1 s (10 s)`.
    fn plain_line(&self, now_s: f64) -> String {
        let (position, length) = (self.bar.position(), self.bar.length().unwrap_or(0));
        let done = match self.unit {
            Unit::Items(name) => format!("{position}/{length} {name}"),
            Unit::Bytes => format!("{:.1}/{:.1} MiB", mib(position), mib(length)),
        };
        let message = self.bar.message();
        let message = if message.is_empty() {
            String::new()
        } else {
            format!(" · {message}")
        };
        format!("{}: {done}{message} ({now_s:.0} s)", self.task)
    }
}

/// Bytes in MiB, for a progress line.
fn mib(bytes: u64) -> f64 {
    bytes as f64 / f64::from(1u32 << 20)
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn a_plain_line_says_the_task_how_far_and_what_now() {
        let mut progress = Progress::new("run", Unit::Items("moves"), "{pos}");
        progress.update(3, 6, "t = 42.1 s".to_owned());
        assert_eq!(
            progress.plain_line(10.2),
            "run: 3/6 moves · t = 42.1 s (10 s)"
        );
        let mut replay = Progress::new("replay", Unit::Bytes, "{pos}");
        replay.update(3 << 19, 45 << 20, String::new());
        assert_eq!(replay.plain_line(5.0), "replay: 1.5/45.0 MiB (5 s)");
    }
}
