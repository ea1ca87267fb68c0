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

/// What a sensor's figures are judged against.
#[derive(Clone, Copy, Debug)]
pub struct Judged<'a> {
    pub graph: &'a TrackGraph,
    pub truth: &'a [TruthSample],
    /// The locomotives the sensor follows.
    pub locos: &'a [LocoId],
    pub journeys: &'a [Journey],
    /// The run's end on its clock.
    pub end: Timestamp,
}

impl Judged<'_> {
    fn report(&self, fixes: &[Fix]) -> SystemReport {
        let index = TruthIndex::new(self.truth);
        let mut series = fix_series(self.graph, &index, self.locos, fixes);
        series.runs = journey_runs(self.graph, &index, self.journeys, fixes);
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
    report.rejected = Some(named([
        ("no_fix", rejections.no_fix),
        ("outside_plate", rejections.outside_plate),
        ("jump", rejections.jump),
        ("out_of_order", rejections.out_of_order),
    ]));
    report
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
    report.rejected = corrupt_frames.map(|n| named([("corrupt_frame", n)]));
    report
}

fn named<const N: usize>(counts: [(&str, u64); N]) -> BTreeMap<String, u64> {
    counts.into_iter().map(|(k, v)| (k.to_owned(), v)).collect()
}
