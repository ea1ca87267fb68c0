//! The positioning systems' health as the operator's Health view shows it ([`SystemHealth`]): the
//! fixes so far, their rate over the last [`HEALTH_WINDOW`], the longest gap between two, the
//! latency's median over the window, the rejections by reason, and a warning once a system that
//! gave fixes has given none for [`SILENCE_WARNING`].
//!
//! Pure: [`HealthMonitor`] is fed what a run's steps measured and told the time; it never reads a
//! clock. A run keeps one while an observer wants the detail or it records (a simulated recording
//! takes the health once a second), so a headless run that does not record pays nothing.

use std::collections::VecDeque;

use super::recording::RunStep;
use super::snapshot::SystemHealth;
use crate::fusion::FusionCounts;
use crate::fusion::run::FusionRun;
use crate::measure::SensorSystem;
use crate::stats::PositioningSystem;
use crate::stats::sensor::marvelmind_rejected;
use crate::time::{Duration, Timestamp};
use crate::ultrasonic::prefilter::Rejections;

/// The rate and the latency are over this much of the run's most recent time.
pub const HEALTH_WINDOW: Duration = Duration::from_ms(5000);
/// A system that gave fixes and has given none for longer than this is warned about.
pub const SILENCE_WARNING: Duration = Duration::from_ms(1000);

/// One system's figures as they accumulate.
#[derive(Clone, Debug)]
struct SystemMonitor {
    system: PositioningSystem,
    fixes: u64,
    /// Capture times of the fixes of the last [`HEALTH_WINDOW`] before the newest, oldest first.
    recent: VecDeque<Timestamp>,
    /// The newest capture time seen.
    newest: Option<Timestamp>,
    longest_gap: Duration,
    /// (output time, latency) of the last [`HEALTH_WINDOW`], oldest first.
    latencies: VecDeque<(Timestamp, Duration)>,
    /// How many of fusion's latency pairs of this system were taken already.
    pairs_taken: usize,
    rejections: Vec<(String, u64)>,
}

impl SystemMonitor {
    fn new(system: PositioningSystem) -> Self {
        Self {
            system,
            fixes: 0,
            recent: VecDeque::new(),
            newest: None,
            longest_gap: Duration::default(),
            latencies: VecDeque::new(),
            pairs_taken: 0,
            rejections: Vec::new(),
        }
    }

    fn fix(&mut self, t_capture: Timestamp) {
        self.fixes += 1;
        if let Some(newest) = self.newest {
            self.longest_gap = self.longest_gap.max(t_capture - newest);
        }
        let newest = self.newest.map_or(t_capture, |n| n.max(t_capture));
        self.newest = Some(newest);
        self.recent.push_back(t_capture);
        while self
            .recent
            .front()
            .is_some_and(|&oldest| newest - oldest > HEALTH_WINDOW)
        {
            self.recent.pop_front();
        }
    }

    fn latency(&mut self, t_capture: Timestamp, t_output: Timestamp) {
        self.latencies.push_back((t_output, t_output - t_capture));
        while self
            .latencies
            .front()
            .is_some_and(|&(oldest, _)| t_output - oldest > HEALTH_WINDOW)
        {
            self.latencies.pop_front();
        }
    }

    fn health(&self, start: Timestamp, now: Timestamp) -> SystemHealth {
        let horizon = now - HEALTH_WINDOW;
        let in_window = self.recent.iter().filter(|&&t| t > horizon).count();
        let span_s = HEALTH_WINDOW.min(now - start).as_secs_f64();
        let rate_hz = if span_s > 0.0 {
            in_window as f64 / span_s
        } else {
            0.0
        };
        let silence = self.newest.map(|newest| now - newest);
        let mut latencies: Vec<Duration> = self
            .latencies
            .iter()
            .filter(|(t, _)| *t > horizon)
            .map(|(_, latency)| *latency)
            .collect();
        latencies.sort_unstable();
        SystemHealth {
            system: self.system.name().to_owned(),
            fixes: self.fixes,
            rate_hz,
            longest_gap: silence.map_or(self.longest_gap, |s| self.longest_gap.max(s)),
            latency: latencies.get(latencies.len() / 2).copied(),
            rejections: self.rejections.clone(),
            warning: silence.filter(|&s| s > SILENCE_WARNING).map(|s| {
                format!(
                    "no fix for {:.1} s (the last captured at {:.1} s)",
                    s.as_secs_f64(),
                    self.newest.map_or(0.0, Timestamp::as_secs_f64)
                )
            }),
        }
    }
}

/// The positioning systems' health over a run.
#[derive(Clone, Debug)]
pub struct HealthMonitor {
    start: Timestamp,
    systems: Vec<SystemMonitor>,
}

impl HealthMonitor {
    /// A monitor from `start` of `systems`, reported in the seed's table order whatever the
    /// order given.
    pub fn new(start: Timestamp, systems: &[PositioningSystem]) -> Self {
        let mut systems: Vec<PositioningSystem> = systems.to_vec();
        systems.sort_by_key(|s| s.report_rank());
        systems.dedup();
        Self {
            start,
            systems: systems.into_iter().map(SystemMonitor::new).collect(),
        }
    }

    fn system(&mut self, system: PositioningSystem) -> Option<&mut SystemMonitor> {
        self.systems.iter_mut().find(|s| s.system == system)
    }

    /// `system`'s fixes captured at `captures` (a system not monitored is ignored).
    pub fn fixes(
        &mut self,
        system: PositioningSystem,
        captures: impl IntoIterator<Item = Timestamp>,
    ) {
        if let Some(s) = self.system(system) {
            for t in captures {
                s.fix(t);
            }
        }
    }

    /// `system`'s latencies, as (capture, output) pairs in output order.
    pub fn latencies(
        &mut self,
        system: PositioningSystem,
        pairs: impl IntoIterator<Item = (Timestamp, Timestamp)>,
    ) {
        if let Some(s) = self.system(system) {
            for (t_capture, t_output) in pairs {
                s.latency(t_capture, t_output);
            }
        }
    }

    /// Fusion's latency pairs of `system` so far (capture ns, output ns), a list that only grows:
    /// the ones taken at an earlier call are skipped. A shorter list than before (its history
    /// forgotten) is taken whole.
    pub fn latency_pairs_so_far(&mut self, system: PositioningSystem, pairs: &[(i64, i64)]) {
        let Some(s) = self.system(system) else {
            return;
        };
        let from = if pairs.len() < s.pairs_taken {
            0
        } else {
            s.pairs_taken
        };
        s.pairs_taken = pairs.len();
        for &(t_capture_ns, t_output_ns) in &pairs[from..] {
            s.latency(
                Timestamp::from_ns(t_capture_ns),
                Timestamp::from_ns(t_output_ns),
            );
        }
    }

    /// `system`'s refusals so far by reason (their counts replace the ones told before).
    pub fn rejections(&mut self, system: PositioningSystem, by_reason: Vec<(String, u64)>) {
        if let Some(s) = self.system(system) {
            s.rejections = by_reason;
        }
    }

    /// Takes one step of a run: the Marvelmind and camera fixes, fusion's states (their age as
    /// the fused system's latency) and fusion's latency pairs of each sensor.
    pub fn step(&mut self, step: &RunStep, fusion: &FusionRun) {
        let captures = |fixes: &[crate::measure::Measurement]| {
            fixes.iter().map(|m| m.t_capture).collect::<Vec<_>>()
        };
        self.fixes(
            PositioningSystem::Marvelmind,
            captures(&step.marvelmind_fixes),
        );
        self.fixes(PositioningSystem::Camera, captures(&step.camera_fixes));
        self.fixes(PositioningSystem::Fused, step.fused.iter().map(|s| s.t));
        self.latencies(
            PositioningSystem::Fused,
            step.fused.iter().map(|s| (s.t_newest, s.t)),
        );
        for (system, sensor) in [
            (PositioningSystem::Marvelmind, SensorSystem::Marvelmind),
            (PositioningSystem::Camera, SensorSystem::Camera),
        ] {
            self.latency_pairs_so_far(system, fusion.latency_pairs(sensor));
        }
    }

    /// The refusals so far: the Marvelmind pre-filter's (`prefilter`, when the run has the system)
    /// and fusion's (`counts`): its χ² gate's per sensor under that sensor, the measurements it
    /// refused and its restarts under `fused`.
    pub fn refusals(&mut self, prefilter: Option<Rejections>, counts: &FusionCounts) {
        let gated = |name: &str| {
            (
                "gated".to_owned(),
                counts.by_sensor.get(name).map_or(0, |t| t.gated),
            )
        };
        let mut marvelmind: Vec<(String, u64)> = prefilter
            .map(marvelmind_rejected)
            .unwrap_or_default()
            .into_iter()
            .collect();
        marvelmind.push(gated(SensorSystem::Marvelmind.name()));
        self.rejections(PositioningSystem::Marvelmind, marvelmind);
        self.rejections(
            PositioningSystem::Camera,
            vec![gated(SensorSystem::Camera.name())],
        );
        let r = counts.rejected;
        self.rejections(
            PositioningSystem::Fused,
            [
                ("invalid", r.invalid),
                ("absurd_time", r.absurd_time),
                ("too_late", r.too_late),
                ("unknown_loco", r.unknown_loco),
                ("reinitialised", counts.reinitialised),
            ]
            .into_iter()
            .map(|(k, v)| (k.to_owned(), v))
            .collect(),
        );
    }

    /// Every monitored system's figures at `now`, in the seed's table order.
    pub fn health(&self, now: Timestamp) -> Vec<SystemHealth> {
        self.systems
            .iter()
            .map(|s| s.health(self.start, now))
            .collect()
    }
}

#[cfg(test)]
#[allow(
    clippy::unwrap_used,
    reason = "a test fails loudly on the first surprise"
)]
mod tests {
    use super::*;

    fn ms(ms: i64) -> Timestamp {
        Timestamp::from_ms(ms)
    }

    #[test]
    fn rate_gap_and_latency_over_the_window() {
        let mut monitor = HealthMonitor::new(
            ms(0),
            &[PositioningSystem::Fused, PositioningSystem::Marvelmind],
        );
        // 10 Hz for 6 s, then a 300 ms gap, then 10 Hz again to 8 s.
        let times: Vec<Timestamp> = (0..60)
            .map(|k| ms(100 * k))
            .chain((0..17).map(|k| ms(6200 + 100 * k)))
            .collect();
        monitor.fixes(PositioningSystem::Marvelmind, times.iter().copied());
        monitor.latencies(
            PositioningSystem::Marvelmind,
            times.iter().map(|&t| (t, t + Duration::from_ms(30))),
        );
        let health = monitor.health(ms(7850));
        let names: Vec<&str> = health.iter().map(|h| h.system.as_str()).collect();
        assert_eq!(names, ["marvelmind", "fused"], "the seed's table order");
        let m = &health[0];
        assert_eq!(m.fixes, 77);
        assert_eq!(m.longest_gap, Duration::from_ms(300));
        assert_eq!(m.latency, Some(Duration::from_ms(30)));
        // In (2.85 s, 7.85 s]: 2.9 … 5.9 s (31) and 6.2 … 7.8 s (17), over 5 s.
        assert!((m.rate_hz - 48.0 / 5.0).abs() < 1e-9, "{}", m.rate_hz);
        assert_eq!(m.warning, None);
        let f = &health[1];
        assert_eq!(
            (f.fixes, f.rate_hz, f.latency, &f.warning),
            (0, 0.0, None, &None)
        );
    }

    #[test]
    fn the_rate_of_a_young_run_is_over_its_time_so_far() {
        let mut monitor = HealthMonitor::new(ms(0), &[PositioningSystem::Camera]);
        monitor.fixes(PositioningSystem::Camera, (1..=25).map(|k| ms(40 * k)));
        let h = &monitor.health(ms(1000))[0];
        assert!((h.rate_hz - 25.0).abs() < 1e-9, "{}", h.rate_hz);
    }

    #[test]
    fn a_system_that_goes_quiet_is_warned_about_and_its_silence_counts_as_a_gap() {
        let mut monitor = HealthMonitor::new(ms(0), &[PositioningSystem::Camera]);
        assert_eq!(monitor.health(ms(5000))[0].warning, None, "never had a fix");
        monitor.fixes(PositioningSystem::Camera, [ms(1000), ms(1040)]);
        assert_eq!(monitor.health(ms(2040))[0].warning, None, "exactly 1 s");
        let h = &monitor.health(ms(3540))[0];
        assert_eq!(
            h.warning.as_deref(),
            Some("no fix for 2.5 s (the last captured at 1.0 s)")
        );
        assert_eq!(h.longest_gap, Duration::from_ms(2500));
        monitor.fixes(PositioningSystem::Camera, [ms(3600)]);
        let h = &monitor.health(ms(3600))[0];
        assert_eq!(h.warning, None);
        assert_eq!(h.longest_gap, Duration::from_ms(2560));
    }

    #[test]
    fn fusion_latency_pairs_are_taken_once_and_a_forgotten_history_whole() {
        let mut monitor = HealthMonitor::new(ms(0), &[PositioningSystem::Camera]);
        let pairs: Vec<(i64, i64)> = (0..10)
            .map(|k| (k * 40_000_000, k * 40_000_000 + 20_000_000))
            .collect();
        monitor.latency_pairs_so_far(PositioningSystem::Camera, &pairs[..4]);
        monitor.latency_pairs_so_far(PositioningSystem::Camera, &pairs);
        assert_eq!(monitor.systems[0].latencies.len(), 10);
        monitor.latency_pairs_so_far(PositioningSystem::Camera, &pairs[..2]);
        assert_eq!(monitor.systems[0].latencies.len(), 12);
        assert_eq!(
            monitor.health(ms(400))[0].latency,
            Some(Duration::from_ms(20))
        );
    }

    #[test]
    fn refusals_go_to_their_systems() {
        let mut monitor = HealthMonitor::new(
            ms(0),
            &[
                PositioningSystem::Marvelmind,
                PositioningSystem::Camera,
                PositioningSystem::Fused,
            ],
        );
        let mut counts = FusionCounts::default();
        counts.rejected.too_late = 3;
        counts.reinitialised = 1;
        counts.by_sensor.insert(
            "camera".to_owned(),
            crate::fusion::track::SensorTally {
                accepted: 10,
                gated: 2,
                nis_sum: 0.0,
            },
        );
        let prefilter = Rejections {
            no_fix: 4,
            outside_plate: 0,
            jump: 5,
            out_of_order: 0,
        };
        monitor.refusals(Some(prefilter), &counts);
        let health = monitor.health(ms(100));
        let find = |system: &str, reason: &str| {
            health
                .iter()
                .find(|h| h.system == system)
                .and_then(|h| h.rejections.iter().find(|(r, _)| r == reason))
                .map(|(_, n)| *n)
        };
        assert_eq!(find("marvelmind", "no_fix"), Some(4));
        assert_eq!(find("marvelmind", "jump"), Some(5));
        assert_eq!(find("marvelmind", "gated"), Some(0));
        assert_eq!(find("camera", "gated"), Some(2));
        assert_eq!(find("fused", "too_late"), Some(3));
        assert_eq!(find("fused", "reinitialised"), Some(1));
    }
}
