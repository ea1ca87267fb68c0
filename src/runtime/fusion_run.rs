//! Fusion in a run: measurements and the interlocking's switch positions in, a [`FusedState`] per
//! locomotive every [`FUSION_PERIOD`] out — the same code for a simulated run, a live run and a
//! replay, so a replay of a recording gives back the recorded fused states bit for bit.
//!
//! Every input carries the instant it becomes known (a measurement its arrival, a switch position
//! the instant the runtime saw it set); at each output tick the inputs known by then are fused in
//! the order they became known, then every locomotive's state is predicted to the tick. How the
//! inputs were batched by the caller does not change the result.

use std::collections::{BTreeMap, VecDeque};
use std::sync::Arc;

use serde::{Deserialize, Serialize};

use crate::fusion::{FusedState, Fusion, FusionConfig, FusionCounts};
use crate::measure::{LocoId, Measurement, SensorSystem};
use crate::orders::SwitchState;
use crate::plan::{DirectedEdge, Direction, EdgeId, LegPosition, SwitchId, TrackGraph, TrackPos};
use crate::sim::TruthSample;
use crate::stats::metrics::correct_rate;
use crate::stats::report::SystemReport;
use crate::stats::series::{Fix, Journey, TruthIndex, fix_series, journey_runs};
use crate::time::{Duration, Timestamp};

/// The fused output's period (100 Hz).
pub const FUSION_PERIOD: Duration = Duration::from_ms(10);

/// Near a node the edges on either side name the same place; a fused edge there is not wrong.
const NODE_TOLERANCE_MM: f64 = 15.0;

/// A switch position, by the name of the switch (recordings outlive the graph's ids).
#[derive(Clone, Debug, PartialEq, Eq, Serialize, Deserialize)]
pub struct SwitchSet {
    pub t: Timestamp,
    pub switch: String,
    pub position: LegPosition,
}

/// The switch positions fusion has been told.
#[derive(Clone, Debug, Default)]
pub struct SwitchMap {
    positions: BTreeMap<SwitchId, LegPosition>,
}

impl SwitchState for SwitchMap {
    fn position(&self, switch: SwitchId) -> Option<LegPosition> {
        self.positions.get(&switch).copied()
    }
    fn is_locked(&self, _: SwitchId) -> bool {
        false
    }
}

enum Input {
    Measurement(Measurement),
    Switch(SwitchId, LegPosition),
}

/// Fusion stepped by the run's clock.
pub struct FusionRun {
    fusion: Fusion,
    switches: SwitchMap,
    /// Inputs not yet fused, by the instant they became known.
    pending: VecDeque<(Timestamp, Input)>,
    next_tick: Timestamp,
    /// Every output, in tick order.
    outputs: Vec<FusedState>,
    /// Per sensor system, (capture, tick of the first fused state that includes it).
    latency_pairs: BTreeMap<SensorSystem, Vec<(i64, i64)>>,
}

impl FusionRun {
    /// Fusion of locomotives standing at `placements` (position, facing) at `t`.
    pub fn new(
        graph: Arc<TrackGraph>,
        config: FusionConfig,
        t: Timestamp,
        placements: &[(LocoId, TrackPos, Direction)],
    ) -> Self {
        let mut fusion = Fusion::new(graph, config);
        for &(loco, pos, facing) in placements {
            fusion.place(loco, t, pos, facing);
        }
        Self {
            fusion,
            switches: SwitchMap::default(),
            pending: VecDeque::new(),
            next_tick: t + FUSION_PERIOD,
            outputs: Vec::new(),
            latency_pairs: BTreeMap::new(),
        }
    }

    /// Places `loco` at `pos`, its front towards `facing`, at `t`: a locomotive the run learns of
    /// after fusion started (the live lab, once the operator's first order says where it stands).
    /// Until then fusion counts its measurements as `unknown_loco`.
    pub fn place(&mut self, loco: LocoId, t: Timestamp, pos: TrackPos, facing: Direction) {
        self.fusion.place(loco, t, pos, facing);
    }

    /// A measurement, fused at the first tick at or after its arrival.
    pub fn measurement(&mut self, m: Measurement) {
        self.queue(m.t_arrival, Input::Measurement(m));
    }

    /// The interlocking's positions as seen at `t`: the changes since the last call, which the
    /// caller may record.
    pub fn observe_switches(&mut self, t: Timestamp, state: &dyn SwitchState) -> Vec<SwitchSet> {
        let graph = Arc::clone(self.fusion.graph());
        let mut known: BTreeMap<SwitchId, LegPosition> = self.switches.positions.clone();
        for (_, input) in &self.pending {
            if let Input::Switch(id, position) = input {
                known.insert(*id, *position);
            }
        }
        let mut changes = Vec::new();
        for id in graph.switch_ids() {
            if let Some(position) = state.position(id)
                && known.get(&id) != Some(&position)
            {
                changes.push(SwitchSet {
                    t,
                    switch: graph.switch(id).name.clone(),
                    position,
                });
                self.queue(t, Input::Switch(id, position));
            }
        }
        changes
    }

    /// A recorded switch position; `None` if the plan has no such switch.
    pub fn switch_set(&mut self, set: &SwitchSet) -> Option<()> {
        let id = self.fusion.graph().switch_named(&set.switch)?;
        self.queue(set.t, Input::Switch(id, set.position));
        Some(())
    }

    fn queue(&mut self, t: Timestamp, input: Input) {
        // Stable: inputs known at the same instant keep the order they were given in.
        let at = self.pending.partition_point(|(u, _)| *u <= t);
        self.pending.insert(at, (t, input));
    }

    /// Runs every tick up to `to`; returns the states output.
    pub fn advance_to(&mut self, to: Timestamp) -> &[FusedState] {
        let first = self.outputs.len();
        while self.next_tick <= to {
            let tick = self.next_tick;
            while let Some((t, _)) = self.pending.front()
                && *t <= tick
            {
                let Some((_, input)) = self.pending.pop_front() else {
                    break;
                };
                match input {
                    Input::Switch(id, position) => {
                        self.switches.positions.insert(id, position);
                    }
                    Input::Measurement(m) => {
                        if self.fusion.push(&m, tick, &self.switches).is_ok() {
                            self.latency_pairs
                                .entry(m.sensor.system)
                                .or_default()
                                .push((m.t_capture.t_ns, tick.t_ns));
                        }
                    }
                }
            }
            let states = self.fusion.states(tick, &self.switches);
            self.outputs.extend(states);
            self.next_tick = tick + FUSION_PERIOD;
        }
        &self.outputs[first..]
    }

    /// Forgets the outputs and latency pairs kept so far: a live run, which reports no figures,
    /// keeps its memory bounded this way (fusion's own state is untouched).
    pub fn forget_history(&mut self) {
        self.outputs.clear();
        self.latency_pairs.clear();
    }

    pub fn outputs(&self) -> &[FusedState] {
        &self.outputs
    }

    pub fn counts(&self) -> FusionCounts {
        self.fusion.counts()
    }

    /// Capture → first fused state that includes it, for `system`'s measurements.
    pub fn latency_pairs(&self, system: SensorSystem) -> &[(i64, i64)] {
        self.latency_pairs.get(&system).map_or(&[], Vec::as_slice)
    }

    /// `systems.fused`: the outputs as fixes (their age as the latency), plus the share of outputs
    /// on the true edge.
    pub fn report(
        &self,
        graph: &TrackGraph,
        truth: &[TruthSample],
        locos: &[LocoId],
        journeys: &[Journey],
        end: Timestamp,
    ) -> (SystemReport, FusedFigures) {
        let fixes = fused_fixes(&self.outputs);
        let index = TruthIndex::new(truth);
        let mut series = fix_series(graph, &index, locos, &fixes);
        series.latency_pairs = output_ages(&self.outputs);
        series.runs = journey_runs(graph, &index, journeys, &fixes);
        let report = SystemReport::from_series(&series, 0, end.t_ns);
        (report, self.figures(graph, truth))
    }

    fn figures(&self, graph: &TrackGraph, truth: &[TruthSample]) -> FusedFigures {
        let mut by_time: BTreeMap<(Timestamp, LocoId), &TruthSample> = BTreeMap::new();
        for sample in truth {
            by_time.insert((sample.t, sample.loco), sample);
        }
        let by_output: BTreeMap<(Timestamp, LocoId), &FusedState> =
            self.outputs.iter().map(|s| ((s.t, s.loco), s)).collect();
        let correct: Vec<bool> = self
            .outputs
            .iter()
            .filter_map(|s| {
                let true_pos = by_time.get(&(s.t, s.loco))?.pos;
                let length = graph.edge(true_pos.edge).length_mm();
                let near_node =
                    true_pos.s_mm < NODE_TOLERANCE_MM || true_pos.s_mm > length - NODE_TOLERANCE_MM;
                (!near_node).then_some(s.edge == true_pos.edge)
            })
            .collect();
        let passages = self.switch_passages(graph, truth, &by_output);
        FusedFigures {
            correct_edge: correct_rate(&correct),
            outputs_judged: correct.len(),
            correct_after_switches: correct_rate(&passages),
            switch_passages: passages.len(),
            counts: self.counts(),
        }
    }

    /// For every facing switch the truth passes, whether the fused state is on the leg taken once
    /// the locomotive is [`PARTED_MM`] past the switch (where the legs have parted by more than the
    /// sensors' bias).
    fn switch_passages(
        &self,
        graph: &TrackGraph,
        truth: &[TruthSample],
        by_output: &BTreeMap<(Timestamp, LocoId), &FusedState>,
    ) -> Vec<bool> {
        let mut previous: BTreeMap<LocoId, &TruthSample> = BTreeMap::new();
        // Per locomotive, the leg entered at a facing switch and the direction it is run in.
        let mut entered: BTreeMap<LocoId, (EdgeId, Direction)> = BTreeMap::new();
        let mut judged = Vec::new();
        for sample in truth {
            if let Some(before) = previous.insert(sample.loco, sample)
                && before.pos.edge != sample.pos.edge
            {
                let ways = graph.continuations(DirectedEdge {
                    edge: before.pos.edge,
                    direction: before.travel,
                });
                if ways.len() > 1 {
                    entered.insert(sample.loco, (sample.pos.edge, sample.travel));
                } else {
                    entered.remove(&sample.loco);
                }
            }
            let Some(&(leg, travel)) = entered.get(&sample.loco) else {
                continue;
            };
            if sample.pos.edge != leg {
                entered.remove(&sample.loco);
                continue;
            }
            let length = graph.edge(leg).length_mm();
            let into_mm = match travel {
                Direction::Increasing => sample.pos.s_mm,
                Direction::Decreasing => length - sample.pos.s_mm,
            };
            if into_mm >= PARTED_MM.min(length / 2.0)
                && let Some(state) = by_output.get(&(sample.t, sample.loco))
            {
                judged.push(state.edge == leg);
                entered.remove(&sample.loco);
            }
        }
        judged
    }
}

/// How far past a facing switch the leg taken is judged: 150 mm, where the legs of the test field's
/// R600 switches are 19 mm apart.
const PARTED_MM: f64 = 150.0;

/// Fused states as a system's fixes, for the metrics.
pub fn fused_fixes(outputs: &[FusedState]) -> Vec<Fix> {
    outputs
        .iter()
        .map(|s| Fix {
            loco: s.loco,
            t: s.t,
            xy: s.xy,
            t_output: None,
        })
        .collect()
}

/// Each output's (newest capture, output time): its age, `systems.fused`'s latency.
pub fn output_ages(outputs: &[FusedState]) -> Vec<(i64, i64)> {
    outputs
        .iter()
        .map(|s| (s.t_newest.t_ns, s.t.t_ns))
        .collect()
}

/// What `systems.fused` adds to a system's figures.
#[derive(Clone, Debug, PartialEq, Serialize, Deserialize)]
pub struct FusedFigures {
    /// Share of the outputs (away from nodes) on the edge the locomotive truly is on.
    pub correct_edge: Option<f64>,
    pub outputs_judged: usize,
    /// Share of the facing switches passed after which the fused state was on the leg taken.
    pub correct_after_switches: Option<f64>,
    pub switch_passages: usize,
    pub counts: FusionCounts,
}
