//! `yardmaster plan …`: check, project, route, render.

mod check;
mod project;
mod render;
mod route;

use clap::Subcommand;

use super::Failure;

#[derive(Debug, Subcommand)]
pub enum PlanCommand {
    /// Validate a track plan and print its counts.
    Check(check::CheckArgs),
    /// Project a yard point onto the nearest track.
    Project(project::ProjectArgs),
    /// Find a route between two places or tracks.
    Route(route::RouteArgs),
    /// Draw the plan with its track names and switch ids as a PNG.
    Render(render::RenderArgs),
}

pub fn run(command: PlanCommand) -> Result<(), Failure> {
    match command {
        PlanCommand::Check(args) => check::run(args),
        PlanCommand::Project(args) => project::run(args),
        PlanCommand::Route(args) => route::run(args),
        PlanCommand::Render(args) => render::run(args),
    }
}
