//! `yardmaster plan render FILE --out plan.png [--width-px N]`

use std::path::PathBuf;

use anyhow::Context;
use clap::Args;

use crate::cli::{Failure, InputContext, load_plan};
use yardmaster::stats::plot::render_plan_png;

/// Picture width when none is given.
const DEFAULT_WIDTH_PX: u32 = 2400;

#[derive(Debug, Args)]
pub struct RenderArgs {
    /// The track plan (a file, or the name of a built-in plan).
    file: PathBuf,
    /// Where to write the PNG.
    #[arg(long)]
    out: PathBuf,
    /// Width of the picture in pixels (200 to 8000).
    #[arg(long, default_value_t = DEFAULT_WIDTH_PX)]
    width_px: u32,
}

pub fn run(args: RenderArgs) -> Result<(), Failure> {
    let graph = load_plan(&args.file)?;
    let png = render_plan_png(&graph, args.width_px).input()?;
    std::fs::write(&args.out, png)
        .with_context(|| format!("cannot write {}", args.out.display()))
        .input()?;
    eprintln!("wrote {}", args.out.display());
    Ok(())
}
