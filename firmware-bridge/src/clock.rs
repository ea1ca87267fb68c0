//! The host's monotonic clock: the one place the bridge and the controller read the live time.

/// The host's monotonic clock in nanoseconds since it was started: the bridge node's `now_ns`, and
/// (as yardmaster's `time::MonotonicClock`) the controller's live clock.
#[derive(Clone, Copy, Debug)]
pub struct MonotonicClock {
    origin: std::time::Instant,
}

impl MonotonicClock {
    /// A clock whose zero is now.
    #[allow(
        clippy::disallowed_methods,
        reason = "the one reading of the live clock; everything else takes the time as an argument"
    )]
    pub fn start() -> Self {
        Self {
            origin: std::time::Instant::now(),
        }
    }

    /// Nanoseconds since [`MonotonicClock::start`].
    #[allow(
        clippy::disallowed_methods,
        reason = "the one reading of the live clock; everything else takes the time as an argument"
    )]
    pub fn now_ns(&self) -> i64 {
        i64::try_from(self.origin.elapsed().as_nanos()).unwrap_or(i64::MAX)
    }
}
