//! `systems.marvelmind` and `systems.camera…`: a sensor's fixes judged against the truth, the runs
//! of the repeated journeys, and what the sensor refused.

use std::collections::BTreeMap;

use super::report::SystemReport;
use super::series::{Fix, Journey, TruthIndex, fix_series, fixes_of, journey_runs};
use crate::measure::{LocoId, Measurement};
use crate::plan::TrackGraph;
use crate::sim::TruthSample;
use crate::time::Timestamp;
use crate::ultrasonic::prefilter::Rejections;

/// What a sensor's figures are judged against: the plan, the truth (indexed once for every
/// sensor judged), the locomotives followed, the repeated journeys and the run's end.
pub struct Judged<'a> {
    graph: &'a TrackGraph,
    index: TruthIndex,
    locos: &'a [LocoId],
    journeys: &'a [Journey],
    end: Timestamp,
}

impl<'a> Judged<'a> {
    pub fn new(
        graph: &'a TrackGraph,
        truth: &[TruthSample],
        locos: &'a [LocoId],
        journeys: &'a [Journey],
        end: Timestamp,
    ) -> Self {
        Self {
            graph,
            index: TruthIndex::new(truth),
            locos,
            journeys,
            end,
        }
    }

    fn report(&self, fixes: &[Fix]) -> SystemReport {
        let mut series = fix_series(self.graph, &self.index, self.locos, fixes);
        series.runs = journey_runs(self.graph, &self.index, self.journeys, fixes);
        SystemReport::from_series(&series, 0, self.end.t_ns)
    }
}

/// `systems.marvelmind`: the pipeline's `fixes`, in the order it gave them, and the fixes its
/// pre-filter refused, by reason.
pub fn marvelmind_report(
    judged: &Judged<'_>,
    fixes: &[Measurement],
    rejections: Rejections,
) -> SystemReport {
    let mut report = judged.report(&fixes_of(fixes));
    report.rejected = Some(marvelmind_rejected(rejections));
    report
}

/// `systems.marvelmind.rejected`: the fixes the pre-filter refused, by reason.
pub fn marvelmind_rejected(rejections: Rejections) -> BTreeMap<String, u64> {
    named([
        ("no_fix", rejections.no_fix),
        ("outside_plate", rejections.outside_plate),
        ("jump", rejections.jump),
        ("out_of_order", rejections.out_of_order),
    ])
}

/// `systems.camera.rejected`: the frames that did not decode (MJPEG frames only: `None` for a run
/// without JPEG frames).
pub fn camera_rejected(corrupt_frames: Option<u64>) -> Option<BTreeMap<String, u64>> {
    corrupt_frames.map(|n| named([("corrupt_frame", n)]))
}

/// `systems.camera` or `systems.camera_stitched`: the `fixes` in time order, no frame dropped, and
/// the frames that could not be decoded (`corrupt_frames`, for MJPEG frames only).
pub fn camera_report(
    judged: &Judged<'_>,
    fixes: &[Fix],
    corrupt_frames: Option<u64>,
) -> SystemReport {
    let mut sorted = fixes.to_vec();
    sorted.sort_by_key(|f| (f.t, f.loco));
    let mut report = judged.report(&sorted);
    report.dropped_frames = Some(0);
    report.rejected = camera_rejected(corrupt_frames);
    report
}

fn named<const N: usize>(counts: [(&str, u64); N]) -> BTreeMap<String, u64> {
    counts.into_iter().map(|(k, v)| (k.to_owned(), v)).collect()
}
