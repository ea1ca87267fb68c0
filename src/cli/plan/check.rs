//! `yardmaster plan check FILE [--json]`

use std::path::PathBuf;

use anyhow::Context;
use clap::Args;

use crate::cli::{Failure, load_plan};

#[derive(Debug, Args)]
pub struct CheckArgs {
    /// The track plan (a file, or the name of a built-in plan such as test-field).
    file: PathBuf,
    /// Print the counts as one JSON object.
    #[arg(long)]
    json: bool,
}

pub fn run(args: CheckArgs) -> Result<(), Failure> {
    let graph = load_plan(&args.file)?;
    let summary = graph.summary();
    if args.json {
        let json = serde_json::to_string(&summary)
            .context("cannot write JSON")
            .map_err(Failure::Other)?;
        println!("{json}");
    } else {
        println!(
            "{}: valid plan \"{}\": {} nodes, {} edges, {} switches + {} three-way, {} buffer stops, {:.2} m of track, {} tracks, {} places",
            args.file.display(),
            summary.name,
            summary.nodes,
            summary.edges,
            summary.switches,
            summary.three_way_switches,
            summary.buffer_stops,
            summary.track_length_mm / 1000.0,
            summary.tracks,
            summary.places,
        );
    }
    Ok(())
}
