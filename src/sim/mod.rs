//! The simulated yard (pure): scenarios, the locomotive plant, the world's true sensor set-up.
//!
//! Seeded and stepped by virtual time; the runtime owns the clock.

pub mod arduino;
pub mod boards;
pub mod frames;
pub mod lab_calibration;
pub mod marvelmind;
pub mod marvelmind_lab;
pub mod plant;
pub mod render;
pub mod scenario;
pub mod world;
mod yard;

pub use scenario::{BUILTIN_SCENARIOS, ResolvedScenario, Scenario, ScenarioError, ScenarioProblem};
pub use scenario::{ResolvedLoco, ResolvedMove, ResolvedWagon};
pub use world::{BUILTIN_WORLDS, World, WorldError};
pub use yard::{
    CONTROL_PERIOD, ExpectedMove, PLANT_SUBSTEPS, SimYard, TrueStop, TruthSample, YardEvent,
    sim_ato_config, sim_link_key,
};
