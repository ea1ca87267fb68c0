//! `systems.fused`: fusion's output judged as a positioning system — its states as fixes, their
//! age as the latency, the share on the true edge and on the leg taken after each facing switch.

use std::collections::BTreeMap;

use serde::{Deserialize, Serialize};

use super::metrics::correct_rate;
use super::report::SystemReport;
use super::series::{Fix, Journey, TruthIndex, fix_series, journey_runs};
use crate::fusion::{FusedState, FusionCounts};
use crate::measure::LocoId;
use crate::plan::{DirectedEdge, Direction, EdgeId, TrackGraph};
use crate::sim::TruthSample;
use crate::time::Timestamp;

/// Near a node the edges on either side name the same place; a fused edge there is not wrong.
const NODE_TOLERANCE_MM: f64 = 15.0;

/// `systems.fused`: the outputs as fixes (their age as the latency), the share of outputs on the
/// true edge and on the leg taken after each facing switch, the measurements refused or gated by
/// reason, and each sensor's mean NIS.
pub fn fused_report(
    outputs: &[FusedState],
    counts: FusionCounts,
    graph: &TrackGraph,
    truth: &[TruthSample],
    locos: &[LocoId],
    journeys: &[Journey],
    end: Timestamp,
) -> (SystemReport, FusedFigures) {
    let fixes = fused_fixes(outputs);
    let index = TruthIndex::new(truth);
    let mut series = fix_series(graph, &index, locos, &fixes);
    series.latency_pairs = output_ages(outputs);
    series.runs = journey_runs(graph, &index, journeys, &fixes);
    let mut report = SystemReport::from_series(&series, 0, end.t_ns);
    let figures = fused_figures(outputs, counts, graph, truth);
    add_fused_figures(&mut report, &figures);
    (report, figures)
}

/// Adds what `systems.fused` holds beside a system's figures: the shares on the true edge and
/// after the facing switches, the refusals by reason and each sensor's mean NIS.
pub fn add_fused_figures(report: &mut SystemReport, figures: &FusedFigures) {
    report.correct_edge = figures.correct_edge;
    report.correct_after_switches = figures.correct_after_switches;
    report.rejected = Some(rejections(&figures.counts));
    report.nis_mean = Some(
        figures
            .counts
            .by_sensor
            .iter()
            .filter(|(_, t)| t.accepted > 0)
            .map(|(name, t)| (name.clone(), t.nis_sum / t.accepted as f64))
            .collect(),
    );
}

/// The measurements fusion refused or gated, by reason.
fn rejections(counts: &FusionCounts) -> BTreeMap<String, u64> {
    let r = counts.rejected;
    let mut out: BTreeMap<String, u64> = [
        ("invalid", r.invalid),
        ("absurd_time", r.absurd_time),
        ("too_late", r.too_late),
        ("unknown_loco", r.unknown_loco),
        ("reinitialised", counts.reinitialised),
    ]
    .into_iter()
    .map(|(k, v)| (k.to_owned(), v))
    .collect();
    for (name, tally) in &counts.by_sensor {
        out.insert(format!("gated_{name}"), tally.gated);
    }
    out
}

/// The fused `outputs` judged against the `truth` (in time order; the shares are `None` without
/// it), with fusion's `counts`.
pub fn fused_figures(
    outputs: &[FusedState],
    counts: FusionCounts,
    graph: &TrackGraph,
    truth: &[TruthSample],
) -> FusedFigures {
    let mut by_time: BTreeMap<(Timestamp, LocoId), &TruthSample> = BTreeMap::new();
    for sample in truth {
        by_time.insert((sample.t, sample.loco), sample);
    }
    let by_output: BTreeMap<(Timestamp, LocoId), &FusedState> =
        outputs.iter().map(|s| ((s.t, s.loco), s)).collect();
    let correct: Vec<bool> = outputs
        .iter()
        .filter_map(|s| {
            let true_pos = by_time.get(&(s.t, s.loco))?.pos;
            let length = graph.edge(true_pos.edge).length_mm();
            let near_node =
                true_pos.s_mm < NODE_TOLERANCE_MM || true_pos.s_mm > length - NODE_TOLERANCE_MM;
            (!near_node).then_some(s.edge == true_pos.edge)
        })
        .collect();
    let passages = switch_passages(graph, truth, &by_output);
    FusedFigures {
        correct_edge: correct_rate(&correct),
        outputs_judged: correct.len(),
        correct_after_switches: correct_rate(&passages),
        switch_passages: passages.len(),
        counts,
    }
}

/// For every facing switch the truth passes, whether the fused state is on the leg taken once
/// the locomotive is [`PARTED_MM`] past the switch (where the legs have parted by more than the
/// sensors' bias).
fn switch_passages(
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
