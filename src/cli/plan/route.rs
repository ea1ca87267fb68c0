//! `yardmaster plan route FILE FROM TO [--via PLACE]… [--json]`

use std::path::PathBuf;

use anyhow::{Context, anyhow};
use clap::Args;
use serde::Serialize;

use crate::cli::{Failure, InputContext, load_plan, route_edges};
use yardmaster::plan::{Route, TrackGraph};

#[derive(Debug, Args)]
pub struct RouteArgs {
    /// The track plan (a file, or the name of a built-in plan).
    file: PathBuf,
    /// Start: a place, a track (its middle) or TRACK@S_MM.
    from: String,
    /// Destination, written like FROM.
    to: String,
    /// Reverse here on the way (repeatable): each leg is a route of its own.
    #[arg(long)]
    via: Vec<String>,
    /// Print the route as JSON.
    #[arg(long)]
    json: bool,
}

#[derive(Debug, Serialize)]
struct LegOut {
    from: String,
    to: String,
    length_mm: f64,
    /// Edges in driving order, with `+` for increasing s and `-` for decreasing.
    edges: Vec<String>,
    switches: Vec<SwitchOut>,
}

#[derive(Debug, Serialize)]
struct SwitchOut {
    switch: String,
    position: String,
}

fn describe(graph: &TrackGraph, route: &Route, from: &str, to: &str) -> LegOut {
    LegOut {
        from: from.to_owned(),
        to: to.to_owned(),
        length_mm: route.length_mm,
        edges: route_edges(graph, route),
        switches: route
            .switches
            .iter()
            .map(|(id, position)| SwitchOut {
                switch: graph.switch(*id).name.clone(),
                position: position.to_string(),
            })
            .collect(),
    }
}

pub fn run(args: RouteArgs) -> Result<(), Failure> {
    let graph = load_plan(&args.file)?;
    let mut stops = vec![args.from.clone()];
    stops.extend(args.via.iter().cloned());
    stops.push(args.to.clone());
    let mut legs = Vec::with_capacity(stops.len() - 1);
    for pair in stops.windows(2) {
        let from = graph.locate(&pair[0]).input()?;
        let to = graph.locate(&pair[1]).input()?;
        let route = graph.route(from.pos, to.pos).ok_or_else(|| {
            Failure::Input(anyhow!(
                "no route from {} to {} without reversing; name a place to reverse at with --via",
                pair[0],
                pair[1]
            ))
        })?;
        legs.push(describe(&graph, &route, &pair[0], &pair[1]));
    }
    if args.json {
        let json = serde_json::to_string(&legs)
            .context("cannot write JSON")
            .map_err(Failure::Other)?;
        println!("{json}");
        return Ok(());
    }
    let total: f64 = legs.iter().map(|l| l.length_mm).sum();
    for (i, leg) in legs.iter().enumerate() {
        if legs.len() > 1 {
            println!("leg {}: {} → {}", i + 1, leg.from, leg.to);
        }
        println!("  length   {:.1} mm", leg.length_mm);
        println!("  edges    {}", leg.edges.join(" "));
        let switches: Vec<String> = leg
            .switches
            .iter()
            .map(|s| format!("{} {}", s.switch, s.position))
            .collect();
        println!(
            "  switches {}",
            if switches.is_empty() {
                "none".to_owned()
            } else {
                switches.join(", ")
            }
        );
    }
    if legs.len() > 1 {
        println!("total {total:.1} mm in {} legs", legs.len());
    }
    Ok(())
}
