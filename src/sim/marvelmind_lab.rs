//! The Marvelmind system of the simulated lab: the emulator's bytes through the same pipeline as
//! the live serial stream, with the registration the lab's calibration holds, and the fixes it gave
//! (`stats::sensor` judges them).

use super::marvelmind::{Emulator, Family, SIM_UNIX_EPOCH_MS, default_hedges};
use super::scenario::LocoSpec;
use super::{ResolvedScenario, TruthSample, World};
use crate::hardware::ByteChunk;
use crate::measure::Measurement;
use crate::plan::TrackGraph;
use crate::time::Timestamp;
use crate::ultrasonic::pipeline::{
    FUSED_STREAM_REACQUIRE_AFTER, LocoHedges, MarvelmindPipeline, SensorClock, Stream,
};
use crate::ultrasonic::prefilter::{BodyOffset, HedgePair, PreFilterConfig, Rejections};
use crate::ultrasonic::registration::Registration;

/// The registration of the simulated lab (`yardmaster marvelmind register --sim` makes it).
pub const SIM_REGISTRATION: &str = include_str!("../../calibration/sim/marvelmind.toml");

/// Why the Marvelmind system could not be set up.
#[derive(Debug, thiserror::Error)]
pub enum MarvelmindSetupError {
    #[error("calibration/sim/marvelmind.toml: {0}")]
    Registration(#[from] crate::ultrasonic::registration::RegistrationFileError),
    #[error("hedges of loco {loco}: {source}")]
    Hedges {
        loco: u16,
        source: crate::ultrasonic::prefilter::HedgePairError,
    },
    #[error("pre-filter: {0}")]
    PreFilter(#[from] crate::ultrasonic::prefilter::PreFilterConfigError),
}

/// The simulated lab's Marvelmind system in a run: the emulator stepped by the truth, its bytes read
/// by the pipeline as they arrive.
pub struct SimMarvelmind {
    emulator: Emulator,
    pipeline: MarvelmindPipeline,
    previous: Vec<TruthSample>,
    /// Every fix the pipeline gave, in the order it gave them.
    fixes: Vec<Measurement>,
    /// The bytes read since the last [`MarvelmindRun::take_chunks`], as they arrived.
    chunks: Vec<ByteChunk>,
}

/// The Marvelmind pipeline of the simulated lab for `specs`' locomotives: each one's pair of hedges
/// as mounted in simulation, the lab's registration, the world's packet family. A replay of a
/// recording builds the same one.
pub fn sim_pipeline(
    graph: &TrackGraph,
    specs: &[LocoSpec],
    world: &World,
) -> Result<MarvelmindPipeline, MarvelmindSetupError> {
    let hedges = default_hedges(specs);
    let mut locos = Vec::with_capacity(specs.len());
    for spec in specs {
        let mounted: Vec<_> = hedges.iter().filter(|h| h.loco == spec.id).collect();
        if let [front, rear] = mounted.as_slice() {
            let pair = HedgePair::new(
                front.address,
                rear.address,
                BodyOffset::new(front.along_mm, front.across_mm),
                BodyOffset::new(rear.along_mm, rear.across_mm),
            )
            .map_err(|source| MarvelmindSetupError::Hedges {
                loco: spec.id.0,
                source,
            })?;
            locos.push(LocoHedges {
                loco: spec.id,
                pair,
            });
        }
    }
    let mut prefilter = PreFilterConfig::with_defaults(graph.plate().clone());
    // The IMU-fused stream runs at 100 Hz: a second of consecutive jumps before reacquiring.
    prefilter.reacquire_after = FUSED_STREAM_REACQUIRE_AFTER;
    prefilter.max_speed_mm_per_s = specs
        .iter()
        .map(|s| s.max_speed_mm_per_s)
        .fold(prefilter.max_speed_mm_per_s, f64::max);
    Ok(MarvelmindPipeline::new(
        Registration::from_toml_str(SIM_REGISTRATION)?,
        match world.marvelmind.emulator.family {
            Family::Realtime => SensorClock::UnixMs {
                run_start_unix_ms: SIM_UNIX_EPOCH_MS,
            },
            Family::Old => SensorClock::HedgeLocal,
        },
        Stream::FusedImu,
        locos,
        &prefilter,
    )?)
}

impl SimMarvelmind {
    pub fn new(
        graph: &TrackGraph,
        scenario: &ResolvedScenario,
        world: &World,
        initial_truth: Vec<TruthSample>,
        seed: u64,
    ) -> Result<Self, MarvelmindSetupError> {
        let specs: Vec<_> = scenario.locos.iter().map(|l| l.spec.clone()).collect();
        let pipeline = sim_pipeline(graph, &specs, world)?;
        let emulator = Emulator::new(
            world.marvelmind.emulator.clone(),
            world.marvelmind.frame,
            world.beacons.clone(),
            default_hedges(&specs),
            graph.room().clone(),
            seed,
        );
        Ok(Self {
            emulator,
            pipeline,
            previous: initial_truth,
            fixes: Vec::new(),
            chunks: Vec::new(),
        })
    }

    /// Emulates the period the new truth samples cover and reads what has arrived by `now`;
    /// returns the locomotives' new fixes.
    pub fn step(&mut self, new_truth: &[TruthSample], now: Timestamp) -> Vec<Measurement> {
        let mut measurements = Vec::new();
        let per_step = self.previous.len().max(1);
        for group in new_truth.chunks(per_step) {
            self.emulator.step(&self.previous, group);
            self.previous.clear();
            self.previous.extend_from_slice(group);
        }
        for chunk in self.emulator.drain_arrived(now) {
            for output in self.pipeline.push(&chunk) {
                measurements.push(output.measurement);
                self.fixes.push(output.measurement);
            }
            self.chunks.push(chunk);
        }
        measurements
    }

    /// The bytes read since the last call, as they arrived.
    pub fn take_chunks(&mut self) -> Vec<ByteChunk> {
        std::mem::take(&mut self.chunks)
    }

    /// Every fix the pipeline gave, in the order it gave them.
    pub fn fixes(&self) -> &[Measurement] {
        &self.fixes
    }

    /// The fixes the pre-filter refused, by reason.
    pub fn rejections(&self) -> Rejections {
        self.pipeline.counts().rejections
    }
}
