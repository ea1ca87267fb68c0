//! `yardmaster plan project FILE X_MM Y_MM`

use std::path::PathBuf;

use anyhow::{Context, anyhow};
use clap::Args;
use serde::Serialize;

use crate::cli::{Failure, load_plan};
use yardmaster::geom::YardPoint;

#[derive(Debug, Args)]
#[command(allow_negative_numbers = true)]
pub struct ProjectArgs {
    /// The track plan (a file, or the name of a built-in plan).
    file: PathBuf,
    /// x of the point in the yard frame, mm.
    x_mm: f64,
    /// y of the point in the yard frame, mm.
    y_mm: f64,
}

/// The nearest track position, as printed.
#[derive(Debug, Serialize)]
struct Projected {
    edge: String,
    s_mm: f64,
    lateral_mm: f64,
    /// The foot point on the centreline.
    x_mm: f64,
    y_mm: f64,
    distance_mm: f64,
}

pub fn run(args: ProjectArgs) -> Result<(), Failure> {
    let graph = load_plan(&args.file)?;
    let q = YardPoint::new(args.x_mm, args.y_mm);
    if !q.is_finite() || !graph.room().contains(q) {
        return Err(Failure::Input(anyhow!(
            "the point ({}, {}) mm lies outside the room of plan \"{}\"",
            args.x_mm,
            args.y_mm,
            graph.name()
        )));
    }
    let projection = graph
        .project(q)
        .ok_or_else(|| Failure::Input(anyhow!("plan \"{}\" has no track", graph.name())))?;
    let out = Projected {
        edge: graph.edge(projection.pos.edge).name.clone(),
        s_mm: projection.pos.s_mm,
        lateral_mm: projection.lateral_mm,
        x_mm: projection.foot.x_mm,
        y_mm: projection.foot.y_mm,
        distance_mm: projection.distance_mm,
    };
    let json = serde_json::to_string(&out)
        .context("cannot write JSON")
        .map_err(Failure::Other)?;
    println!("{json}");
    Ok(())
}
