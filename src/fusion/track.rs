//! One locomotive on the track plan: a weighted set of route hypotheses, each an along-track
//! Kalman filter on one edge.
//!
//! Prediction carries each hypothesis along its edge; one that runs off the edge's end splits into one
//! hypothesis per way on (`TrackGraph::continuations`). Facing a switch from its stem, the leg the
//! interlocking has set gets the prior probability [`FusionConfig::switch_prior`], the others share
//! the rest; trailing through a switch, or on plain track, there is one way on. Measurements then
//! weigh the hypotheses by their likelihood (a multiple-model filter in the sense of Bar-Shalom et
//! al., § 11.6, with hard branching at the nodes instead of Markov switching), and hypotheses whose
//! weight falls below [`FusionConfig::prune_below`] are dropped.
//!
//! A 2-D fix is fused through the track curve: the innovation is the fix minus the hypothesis'
//! point on the centreline, its covariance `t P_ss tᵀ + R` with `t` the unit tangent, so the
//! lateral residual enters the gate and the likelihood (the free integrity signal of a
//! track-constrained filter) but cannot pull the estimate off the track.

use serde::{Deserialize, Serialize};

use super::FusionConfig;
use super::kalman::{AlongState, Innovation};
use crate::geom::{Vec2, YardPoint};
use crate::measure::Cov2;
use crate::orders::SwitchState;
use crate::plan::{Continuation, DirectedEdge, Direction, EdgeId, TrackGraph, TrackPos};
use crate::time::Timestamp;

/// How many times one prediction may cross a node before it stops (a guard against zero-length
/// loops in a malformed plan; a real step crosses at most one or two).
const MAX_CROSSINGS_PER_STEP: usize = 16;

/// One hypothesis: the locomotive is on `edge`, its front facing `facing` along it.
#[derive(Clone, Copy, Debug, PartialEq, Serialize)]
pub struct Hypothesis {
    pub edge: EdgeId,
    /// Which way along the edge the locomotive's front faces.
    pub facing: Direction,
    pub x: AlongState,
    /// Probability among the locomotive's hypotheses (they sum to 1).
    pub weight: f64,
}

/// Per-sensor-system tallies kept with the state, so re-filtering after a late measurement counts
/// every measurement once.
#[derive(Clone, Copy, Debug, Default, PartialEq, Serialize, Deserialize)]
pub struct SensorTally {
    pub accepted: u64,
    /// Beyond the 99 % χ² gate of every hypothesis.
    pub gated: u64,
    /// Sum of the normalised innovation squared of the accepted measurements (under the best
    /// hypothesis), for the consistency check.
    pub nis_sum: f64,
}

/// The state of one locomotive at one instant.
#[derive(Clone, Debug, PartialEq)]
pub struct LocoTrack {
    /// The instant the hypotheses are predicted to.
    pub t: Timestamp,
    pub hypotheses: Vec<Hypothesis>,
    /// The direction of the last motion along the best hypothesis' edge (standing keeps it).
    pub last_travel: Direction,
    /// Newest capture time fused.
    pub t_newest: Timestamp,
    /// Fixes gated out since the last accepted one, and the capture time of the first of them.
    pub rejected_run: u32,
    pub rejected_since: Option<Timestamp>,
    pub reinitialised: u64,
    /// Tallies per sensor system: camera, Marvelmind, odometry.
    pub tallies: [SensorTally; 3],
}

/// What became of a measurement.
#[derive(Clone, Copy, Debug, PartialEq)]
pub enum Outcome {
    Accepted(Innovation),
    Gated,
    /// Gated once too often: the filter restarted from this fix.
    Reinitialised,
}

impl LocoTrack {
    /// A locomotive known to stand at `pos` (from the scenario or the operator), facing `facing`.
    pub fn placed(t: Timestamp, pos: TrackPos, facing: Direction, config: &FusionConfig) -> Self {
        Self {
            t,
            hypotheses: vec![Hypothesis {
                edge: pos.edge,
                facing,
                x: AlongState::new(
                    pos.s_mm,
                    0.0,
                    config.initial_sigma_mm,
                    config.initial_sigma_mm_per_s,
                ),
                weight: 1.0,
            }],
            last_travel: facing,
            t_newest: t,
            rejected_run: 0,
            rejected_since: None,
            reinitialised: 0,
            tallies: [SensorTally::default(); 3],
        }
    }

    /// The most probable hypothesis (the first of equals, so the choice is deterministic).
    pub fn best(&self) -> Option<&Hypothesis> {
        best_of(&self.hypotheses).and_then(|i| self.hypotheses.get(i))
    }

    /// Propagates every hypothesis to `t`, splitting where they run off their edge.
    pub fn predict_to(
        &mut self,
        graph: &TrackGraph,
        t: Timestamp,
        switches: Option<&dyn SwitchState>,
        config: &FusionConfig,
    ) {
        let dt_s = (t - self.t).as_secs_f64();
        if dt_s > 0.0 {
            for h in &mut self.hypotheses {
                h.x.predict(dt_s, config.accel_noise_mm2_per_s3);
            }
            self.t = t;
        }
        self.settle(graph, switches, config);
    }

    /// Moves every hypothesis whose `s` lies beyond its edge onto the edges that continue it.
    fn settle(
        &mut self,
        graph: &TrackGraph,
        switches: Option<&dyn SwitchState>,
        config: &FusionConfig,
    ) {
        let on_their_edges = self.hypotheses.iter().all(|h| {
            let length = graph.edge(h.edge).length_mm();
            (0.0..=length).contains(&h.x.s_mm)
        });
        if on_their_edges {
            // The common case: nothing to split, only the weights to tidy.
            if self.hypotheses.len() > 1 {
                self.normalise_and_prune(graph, config);
            } else if let Some(only) = self.hypotheses.first_mut() {
                only.weight = 1.0;
            }
            self.note_travel(config);
            return;
        }
        let mut settled = Vec::with_capacity(self.hypotheses.len());
        let mut pending: Vec<(Hypothesis, usize)> =
            self.hypotheses.drain(..).map(|h| (h, 0)).collect();
        while let Some((h, crossings)) = pending.pop() {
            let length = graph.edge(h.edge).length_mm();
            let leaving = if h.x.s_mm > length {
                Some(Direction::Increasing)
            } else if h.x.s_mm < 0.0 {
                Some(Direction::Decreasing)
            } else {
                None
            };
            let Some(direction) = leaving.filter(|_| crossings < MAX_CROSSINGS_PER_STEP) else {
                settled.push(h);
                continue;
            };
            let ways = graph.continuations(DirectedEdge {
                edge: h.edge,
                direction,
            });
            if ways.is_empty() {
                // A buffer stop: the locomotive cannot be beyond it.
                let mut stopped = h;
                stopped.x.s_mm = stopped.x.s_mm.clamp(0.0, length);
                stopped.x.v_mm_per_s = 0.0;
                settled.push(stopped);
                continue;
            }
            let overshoot_mm = match direction {
                Direction::Increasing => h.x.s_mm - length,
                Direction::Decreasing => -h.x.s_mm,
            };
            let priors = branch_priors(&ways, switches, config);
            for (way, prior) in ways.iter().zip(priors) {
                pending.push((
                    onto(graph, &h, direction, way.next, overshoot_mm, prior),
                    crossings + 1,
                ));
            }
        }
        // Pop order reverses; restore the order of the edges for determinism.
        settled.sort_by(|a, b| {
            (a.edge, a.facing)
                .cmp(&(b.edge, b.facing))
                .then(a.x.s_mm.total_cmp(&b.x.s_mm))
        });
        self.hypotheses = settled;
        self.normalise_and_prune(graph, config);
        self.note_travel(config);
    }

    /// Keeps the direction of the best hypothesis' motion, unless it stands.
    fn note_travel(&mut self, config: &FusionConfig) {
        if let Some(best) = self.best()
            && best.x.v_mm_per_s.abs() > config.standstill_mm_per_s
        {
            self.last_travel = if best.x.v_mm_per_s > 0.0 {
                Direction::Increasing
            } else {
                Direction::Decreasing
            };
        }
    }

    /// Fuses a 2-D fix with covariance `r` (already scaled for its sensor) captured at `self.t`.
    pub fn update_fix(
        &mut self,
        graph: &TrackGraph,
        xy: YardPoint,
        r: [[f64; 2]; 2],
        switches: Option<&dyn SwitchState>,
        config: &FusionConfig,
    ) -> Outcome {
        let innovations: Vec<(Vec2, Vec2, Innovation)> = self
            .hypotheses
            .iter()
            .map(|h| {
                let pose = graph.pose_at(TrackPos {
                    edge: h.edge,
                    s_mm: h.x.s_mm,
                });
                let tangent = Vec2::from_angle(pose.heading_rad);
                let residual = xy - pose.at;
                (residual, tangent, h.x.fix_innovation(residual, tangent, r))
            })
            .collect();
        let passes = innovations
            .iter()
            .any(|(_, _, i)| i.nis <= config.gate_fix_nis);
        if !passes {
            return self.gated_fix(graph, xy, r, config);
        }
        self.rejected_run = 0;
        self.rejected_since = None;
        for (h, (residual, tangent, _)) in self.hypotheses.iter_mut().zip(&innovations) {
            let innovation = h.x.update_fix(*residual, *tangent, r);
            h.weight *= innovation.log_likelihood.exp().max(f64::MIN_POSITIVE);
        }
        let best = best_of(&self.hypotheses)
            .and_then(|i| innovations.get(i))
            .map_or(NO_INNOVATION, |(_, _, i)| *i);
        self.settle(graph, switches, config);
        Outcome::Accepted(best)
    }

    /// Fuses the speed along the locomotive's forward direction.
    pub fn update_speed(
        &mut self,
        graph: &TrackGraph,
        speed_mm_per_s: f64,
        r: f64,
        switches: Option<&dyn SwitchState>,
        config: &FusionConfig,
    ) -> Outcome {
        let innovations: Vec<Innovation> = self
            .hypotheses
            .iter()
            .map(|h| h.x.speed_innovation(speed_mm_per_s, h.facing.sign(), r).1)
            .collect();
        if !innovations.iter().any(|i| i.nis <= config.gate_speed_nis) {
            return Outcome::Gated;
        }
        for h in &mut self.hypotheses {
            h.x.update_speed(speed_mm_per_s, h.facing.sign(), r);
        }
        let best = best_of(&self.hypotheses)
            .and_then(|i| innovations.get(i).copied())
            .unwrap_or(NO_INNOVATION);
        self.settle(graph, switches, config);
        Outcome::Accepted(best)
    }

    /// A fix every hypothesis gates out; after [`FusionConfig::reinit_after`] of them over at least
    /// [`FusionConfig::reinit_span`], the filter restarts from the fix's projection onto the plan.
    fn gated_fix(
        &mut self,
        graph: &TrackGraph,
        xy: YardPoint,
        r: [[f64; 2]; 2],
        config: &FusionConfig,
    ) -> Outcome {
        self.rejected_run += 1;
        let since = *self.rejected_since.get_or_insert(self.t);
        if self.rejected_run < config.reinit_after || self.t - since < config.reinit_span {
            return Outcome::Gated;
        }
        let Some(projection) = graph.project(xy) else {
            return Outcome::Gated;
        };
        let tangent = Vec2::from_angle(graph.pose_at(projection.pos).heading_rad);
        // Keep the front facing the way it faced in the yard.
        let front = self.best().map(|h| {
            let pose = graph.pose_at(TrackPos {
                edge: h.edge,
                s_mm: h.x.s_mm,
            });
            Vec2::from_angle(pose.heading_rad) * h.facing.sign()
        });
        let facing = match front {
            Some(front) if front.dot(tangent) < 0.0 => Direction::Decreasing,
            _ => Direction::Increasing,
        };
        let sigma_mm = (r[0][0] + r[1][1]).max(0.0).sqrt();
        self.hypotheses = vec![Hypothesis {
            edge: projection.pos.edge,
            facing,
            x: AlongState::new(
                projection.pos.s_mm,
                0.0,
                sigma_mm.max(config.initial_sigma_mm),
                config.reinit_sigma_mm_per_s,
            ),
            weight: 1.0,
        }];
        self.rejected_run = 0;
        self.rejected_since = None;
        self.reinitialised += 1;
        Outcome::Reinitialised
    }

    /// Normalises the weights, merges hypotheses that have become one, drops the improbable and
    /// keeps at most [`FusionConfig::max_hypotheses`].
    ///
    /// A hypothesis still within [`FusionConfig::undecided_within_mm`] of the best one's point is
    /// kept at no less than [`FusionConfig::prune_below`], however improbable: where two legs of a
    /// switch have not yet parted by more than a sensor's bias, the fixes cannot tell them apart,
    /// and a leg dropped there could never come back.
    fn normalise_and_prune(&mut self, graph: &TrackGraph, config: &FusionConfig) {
        let mut merged: Vec<Hypothesis> = Vec::with_capacity(self.hypotheses.len());
        for h in self.hypotheses.drain(..) {
            match merged.iter_mut().find(|m| {
                m.edge == h.edge
                    && m.facing == h.facing
                    && (m.x.s_mm - h.x.s_mm).abs() < config.merge_within_mm
            }) {
                Some(m) => {
                    if h.weight > m.weight {
                        m.x = h.x;
                    }
                    m.weight += h.weight;
                }
                None => merged.push(h),
            }
        }
        normalise(&mut merged);
        let point = |h: &Hypothesis| {
            graph
                .pose_at(TrackPos {
                    edge: h.edge,
                    s_mm: h.x.s_mm,
                })
                .at
        };
        let best_point = best_of(&merged).and_then(|i| merged.get(i)).map(point);
        for h in &mut merged {
            if best_point.is_some_and(|b| point(h).distance_to(b) < config.undecided_within_mm) {
                h.weight = h.weight.max(config.prune_below);
            }
        }
        merged.retain(|h| h.weight >= config.prune_below);
        if merged.len() > config.max_hypotheses {
            merged.sort_by(|a, b| b.weight.total_cmp(&a.weight));
            merged.truncate(config.max_hypotheses);
        }
        normalise(&mut merged);
        self.hypotheses = merged;
    }
}

/// What an accepted measurement reports when no hypothesis is left to say (never in practice: a
/// locomotive always keeps one).
const NO_INNOVATION: Innovation = Innovation {
    nis: 0.0,
    log_likelihood: 0.0,
};

/// The index of the most probable of `hypotheses`, the first of equals.
fn best_of(hypotheses: &[Hypothesis]) -> Option<usize> {
    hypotheses
        .iter()
        .enumerate()
        .reduce(|best, h| if h.1.weight > best.1.weight { h } else { best })
        .map(|(i, _)| i)
}

fn normalise(hypotheses: &mut [Hypothesis]) {
    let total: f64 = hypotheses.iter().map(|h| h.weight).sum();
    if total > 0.0 && total.is_finite() {
        for h in hypotheses.iter_mut() {
            h.weight /= total;
        }
    } else {
        let equal = 1.0 / hypotheses.len().max(1) as f64;
        for h in hypotheses.iter_mut() {
            h.weight = equal;
        }
    }
}

/// The prior probability of each way on: where the ways part at a switch (facing it from the stem),
/// the leg the interlocking has set is likely, the others share the rest; without a known position,
/// every way is equally likely.
fn branch_priors(
    ways: &[Continuation],
    switches: Option<&dyn SwitchState>,
    config: &FusionConfig,
) -> Vec<f64> {
    let n = ways.len() as f64;
    let equal = vec![1.0 / n; ways.len()];
    if ways.len() < 2 {
        return equal;
    }
    let set = switches.and_then(|state| {
        let (switch, _) = ways.first()?.switch?;
        state.position(switch)
    });
    match set {
        Some(position)
            if ways
                .iter()
                .any(|w| w.switch.is_some_and(|(_, p)| p == position)) =>
        {
            let others = (1.0 - config.switch_prior) / (n - 1.0);
            ways.iter()
                .map(|w| {
                    if w.switch.is_some_and(|(_, p)| p == position) {
                        config.switch_prior
                    } else {
                        others
                    }
                })
                .collect()
        }
        _ => equal,
    }
}

/// `h` carried over the end of its edge (left in `direction`) onto `next`, `overshoot_mm` beyond
/// the node, with its weight times `prior`.
fn onto(
    graph: &TrackGraph,
    h: &Hypothesis,
    direction: Direction,
    next: DirectedEdge,
    overshoot_mm: f64,
    prior: f64,
) -> Hypothesis {
    let next_length = graph.edge(next.edge).length_mm();
    // Same sense along both edges keeps `v` and the facing; the opposite sense mirrors them.
    let same_sense = direction == next.direction;
    let x = match (same_sense, next.direction) {
        (true, Direction::Increasing) => AlongState {
            s_mm: overshoot_mm,
            ..h.x
        },
        (true, Direction::Decreasing) => AlongState {
            s_mm: next_length - overshoot_mm,
            ..h.x
        },
        (false, Direction::Increasing) => h.x.mirrored(0.0).with_s(overshoot_mm),
        (false, Direction::Decreasing) => h.x.mirrored(0.0).with_s(next_length - overshoot_mm),
    };
    Hypothesis {
        edge: next.edge,
        facing: if same_sense {
            h.facing
        } else {
            h.facing.reversed()
        },
        x,
        weight: h.weight * prior,
    }
}

impl AlongState {
    fn with_s(self, s_mm: f64) -> Self {
        Self { s_mm, ..self }
    }
}

/// The yard covariance of a point on the track with along-track variance `p_ss`: `t p_ss tᵀ`.
pub fn yard_covariance(tangent: Vec2, p_ss: f64) -> Cov2 {
    Cov2 {
        xx_mm2: p_ss * tangent.x * tangent.x,
        xy_mm2: p_ss * tangent.x * tangent.y,
        yy_mm2: p_ss * tangent.y * tangent.y,
    }
}
