//! Time on the run's monotonic clock.
//!
//! A [`Timestamp`] is signed nanoseconds since the start of the run's clock. Pure code takes time as
//! an argument; only the runtime owns a [`Clock`] and hands it to the io adapters that stamp
//! arrivals. The [`VirtualClock`] drives simulation and replay, the [`MonotonicClock`] live runs.

use std::fmt;
use std::ops::{Add, Mul, Sub};
use std::sync::Arc;
use std::sync::atomic::{AtomicI64, Ordering};

use serde::{Deserialize, Serialize};

/// Nanoseconds per second.
pub const NS_PER_S: i64 = 1_000_000_000;
/// Nanoseconds per millisecond.
pub const NS_PER_MS: i64 = 1_000_000;

/// A point in time on the run's monotonic clock, in nanoseconds.
#[derive(
    Clone,
    Copy,
    Debug,
    Default,
    PartialEq,
    Eq,
    PartialOrd,
    Ord,
    Hash,
    Serialize,
    Deserialize,
    schemars::JsonSchema,
)]
#[serde(transparent)]
pub struct Timestamp {
    pub t_ns: i64,
}

/// A signed span of time, in nanoseconds.
#[derive(
    Clone,
    Copy,
    Debug,
    Default,
    PartialEq,
    Eq,
    PartialOrd,
    Ord,
    Hash,
    Serialize,
    Deserialize,
    schemars::JsonSchema,
)]
#[serde(transparent)]
pub struct Duration {
    pub ns: i64,
}

impl Timestamp {
    pub const ZERO: Timestamp = Timestamp { t_ns: 0 };

    pub const fn from_ns(t_ns: i64) -> Self {
        Self { t_ns }
    }

    pub const fn from_ms(t_ms: i64) -> Self {
        Self {
            t_ns: t_ms * NS_PER_MS,
        }
    }

    /// The nearest timestamp to `t_s` seconds (saturating outside the i64 range).
    pub fn from_secs_f64(t_s: f64) -> Self {
        Self {
            t_ns: secs_to_ns(t_s),
        }
    }

    pub fn as_secs_f64(self) -> f64 {
        self.t_ns as f64 / NS_PER_S as f64
    }

    pub fn as_ms_f64(self) -> f64 {
        self.t_ns as f64 / NS_PER_MS as f64
    }
}

impl Duration {
    pub const ZERO: Duration = Duration { ns: 0 };

    pub const fn from_ns(ns: i64) -> Self {
        Self { ns }
    }

    pub const fn from_ms(ms: i64) -> Self {
        Self { ns: ms * NS_PER_MS }
    }

    /// The nearest duration to `s` seconds (saturating outside the i64 range).
    pub fn from_secs_f64(s: f64) -> Self {
        Self { ns: secs_to_ns(s) }
    }

    pub fn as_secs_f64(self) -> f64 {
        self.ns as f64 / NS_PER_S as f64
    }

    pub fn as_ms_f64(self) -> f64 {
        self.ns as f64 / NS_PER_MS as f64
    }
}

fn secs_to_ns(s: f64) -> i64 {
    // `as` saturates and maps NaN to 0, which is the behaviour wanted at this edge.
    (s * NS_PER_S as f64).round() as i64
}

impl Add<Duration> for Timestamp {
    type Output = Timestamp;
    fn add(self, d: Duration) -> Timestamp {
        Timestamp {
            t_ns: self.t_ns.saturating_add(d.ns),
        }
    }
}

impl Sub<Duration> for Timestamp {
    type Output = Timestamp;
    fn sub(self, d: Duration) -> Timestamp {
        Timestamp {
            t_ns: self.t_ns.saturating_sub(d.ns),
        }
    }
}

impl Sub for Timestamp {
    type Output = Duration;
    fn sub(self, other: Timestamp) -> Duration {
        Duration {
            ns: self.t_ns.saturating_sub(other.t_ns),
        }
    }
}

impl Add for Duration {
    type Output = Duration;
    fn add(self, other: Duration) -> Duration {
        Duration {
            ns: self.ns.saturating_add(other.ns),
        }
    }
}

/// `k` periods (saturating).
impl Mul<i64> for Duration {
    type Output = Duration;
    fn mul(self, k: i64) -> Duration {
        Duration {
            ns: self.ns.saturating_mul(k),
        }
    }
}

impl fmt::Display for Timestamp {
    fn fmt(&self, f: &mut fmt::Formatter<'_>) -> fmt::Result {
        write!(f, "{:.3} s", self.as_secs_f64())
    }
}

/// The run's clock. Cloned handles share one time base.
pub trait Clock: Send + Sync {
    fn now(&self) -> Timestamp;
}

/// The host's monotonic clock, counted from the moment the clock was made: the bridge's clock
/// (one reading of the live time for both crates), read as a [`Clock`].
pub use firmware_bridge::clock::MonotonicClock;

impl Clock for MonotonicClock {
    fn now(&self) -> Timestamp {
        Timestamp::from_ns(self.now_ns())
    }
}

/// A clock that stands still until the owner advances it: simulation and replay.
#[derive(Clone, Debug, Default)]
pub struct VirtualClock {
    t_ns: Arc<AtomicI64>,
}

impl VirtualClock {
    pub fn new(start: Timestamp) -> Self {
        Self {
            t_ns: Arc::new(AtomicI64::new(start.t_ns)),
        }
    }

    /// Moves the clock to `t`. Time never runs backwards: an earlier `t` is ignored.
    pub fn advance_to(&self, t: Timestamp) {
        self.t_ns.fetch_max(t.t_ns, Ordering::SeqCst);
    }
}

impl Clock for VirtualClock {
    fn now(&self) -> Timestamp {
        Timestamp::from_ns(self.t_ns.load(Ordering::SeqCst))
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn arithmetic_and_conversions() {
        let t = Timestamp::from_ms(1500);
        assert_eq!(t.t_ns, 1_500_000_000);
        assert_eq!((t + Duration::from_ms(250)).as_ms_f64(), 1750.0);
        assert_eq!((t - Timestamp::from_ms(500)).as_secs_f64(), 1.0);
        assert_eq!(Timestamp::from_secs_f64(0.0105).t_ns, 10_500_000);
        assert_eq!(Timestamp::from_secs_f64(f64::NAN), Timestamp::ZERO);
        assert_eq!(
            Timestamp::from_ns(i64::MAX) + Duration::from_ns(1),
            Timestamp::from_ns(i64::MAX)
        );
    }

    #[test]
    fn virtual_clock_is_shared_and_never_runs_backwards() {
        let clock = VirtualClock::new(Timestamp::ZERO);
        let handle = clock.clone();
        clock.advance_to(Timestamp::from_ms(20));
        clock.advance_to(Timestamp::from_ms(10));
        assert_eq!(handle.now(), Timestamp::from_ms(20));
    }

    #[test]
    fn monotonic_clock_does_not_decrease() {
        let clock = MonotonicClock::start();
        let a = clock.now();
        let b = clock.now();
        assert!(b >= a);
    }
}
