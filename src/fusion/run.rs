//! [`FusionRun`], fusion stepped by a run's clock: measurements and the interlocking's switch
//! positions in, a [`FusedState`] per locomotive every [`FUSION_PERIOD`] out — the same code for a
//! simulated run, a live run and a replay, so a replay of a recording gives back the recorded fused
//! states bit for bit.
//!
//! Every input carries the instant it becomes known (a measurement its arrival, a switch position
//! the instant the runtime saw it set); at each output tick the inputs known by then are fused in
//! the order they became known, then every locomotive's state is predicted to the tick. How the
//! inputs were batched by the caller does not change the result.

use std::collections::{BTreeMap, VecDeque};
use std::sync::Arc;

use serde::{Deserialize, Serialize};

use super::{FusedState, Fusion, FusionConfig, FusionCounts};
use crate::measure::{LocoId, Measurement, SensorSystem};
use crate::orders::SwitchState;
use crate::plan::{Direction, LegPosition, SwitchId, TrackGraph, TrackPos};
use crate::time::{Duration, Timestamp};

/// The fused output's period (100 Hz).
pub const FUSION_PERIOD: Duration = Duration::from_ms(10);

/// A switch position, by the name of the switch (recordings outlive the graph's ids).
#[derive(Clone, Debug, PartialEq, Eq, Serialize, Deserialize, schemars::JsonSchema)]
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

    /// The instant of the last tick run (before the first, the start): another fusion started
    /// here ticks when this one does.
    pub fn last_tick(&self) -> Timestamp {
        self.next_tick - FUSION_PERIOD
    }

    /// Where each tracked locomotive stood at the last tick, on its most probable hypothesis, and
    /// which way its front faced: the placements that start another fusion from this one's
    /// estimate (a recording begun mid-run).
    pub fn placements_now(&self) -> Vec<(LocoId, TrackPos, Direction)> {
        self.fusion
            .states(self.last_tick(), &self.switches)
            .iter()
            .map(|state| (state.loco, state.pos(), state.facing))
            .collect()
    }

    pub fn counts(&self) -> FusionCounts {
        self.fusion.counts()
    }

    /// Capture → first fused state that includes it, for `system`'s measurements.
    pub fn latency_pairs(&self, system: SensorSystem) -> &[(i64, i64)] {
        self.latency_pairs.get(&system).map_or(&[], Vec::as_slice)
    }
}
