//! `yardmaster stitch homography A B` and `yardmaster stitch panorama --calibration DIR A B`.

use std::path::{Path, PathBuf};

use anyhow::{Context, anyhow};
use clap::{Args, Subcommand};
use image::DynamicImage;
use serde_json::json;
use tracing::warn;

use crate::cli::{Failure, InputContext};
use yardmaster::io::files::{Overwrite, write_atomic};
use yardmaster::io::image_files::read_image;
use yardmaster::runtime::calibration::CameraSetCalibration;
use yardmaster::vision::calib::gates::homography_gate;
use yardmaster::vision::features::surf::{Surf, SurfOptions};
use yardmaster::vision::features::{FeatureExtractor, MatchOptions, match_features};
use yardmaster::vision::geometry::homography::{
    HOMOGRAPHY_DEFAULT_THRESHOLD_PX, estimate_homography,
};
use yardmaster::vision::geometry::ransac::RansacOptions;
use yardmaster::vision::geometry::two_view::Correspondence;
use yardmaster::vision::stitch::{PanoramaGrid, StitchCamera, StitchTable};

#[derive(Debug, Subcommand)]
pub enum StitchCommand {
    /// The homography between two overlapping images from SURF matches and RANSAC.
    Homography(HomographyArgs),
    /// Stitch a frame pair of the two ceiling cameras into the yard-aligned panorama.
    Panorama(PanoramaArgs),
}

#[derive(Debug, Args)]
pub struct HomographyArgs {
    /// The image whose pixels the homography maps.
    a: PathBuf,
    /// The image it maps them into.
    b: PathBuf,
    /// RANSAC inlier threshold, in pixels of B.
    #[arg(long, default_value_t = HOMOGRAPHY_DEFAULT_THRESHOLD_PX)]
    threshold_px: f64,
    /// Seed of RANSAC's sampling.
    #[arg(long, default_value_t = 0)]
    seed: u64,
    /// Print the homography even when it fails its quality gate (too few inliers).
    #[arg(long)]
    force: bool,
    #[arg(long)]
    json: bool,
}

/// How much better the frames must agree swapped than as given for `stitch panorama` to refuse
/// them as given the wrong way round (a difference of correlations, each −1 … 1).
const SWAPPED_CORRELATION_MARGIN: f64 = 0.2;

#[derive(Debug, Args)]
pub struct PanoramaArgs {
    /// The calibration folder (stitch.toml and the two cameras' files).
    #[arg(long)]
    calibration: PathBuf,
    /// A frame of stitch.toml's `from` camera.
    a: PathBuf,
    /// A frame of its `to` camera, taken at the same time.
    b: PathBuf,
    /// The panorama PNG to write.
    #[arg(long)]
    out: PathBuf,
    /// Stitch frames that look swapped, and replace an existing panorama.
    #[arg(long)]
    force: bool,
}

pub fn run(command: StitchCommand) -> Result<(), Failure> {
    match command {
        StitchCommand::Homography(args) => homography(args),
        StitchCommand::Panorama(args) => panorama(args),
    }
}

fn open_image(path: &Path) -> Result<DynamicImage, Failure> {
    read_image(path).input()
}

fn homography(args: HomographyArgs) -> Result<(), Failure> {
    let a = open_image(&args.a)?.to_luma8();
    let b = open_image(&args.b)?.to_luma8();
    let surf = Surf::new(SurfOptions::default()).map_err(|e| Failure::Other(e.into()))?;
    let features_a = surf.extract(&a);
    let features_b = surf.extract(&b);
    let matches = match_features(&features_a, &features_b, MatchOptions::default())
        .map_err(|e| Failure::Other(e.into()))?;
    let correspondences: Vec<Correspondence> = matches
        .iter()
        .filter_map(|m| {
            Some(Correspondence {
                a: features_a.keypoint(m.query)?.position_px,
                b: features_b.keypoint(m.train)?.position_px,
            })
        })
        .collect();
    let mut options = RansacOptions::new(args.threshold_px);
    options.seed = args.seed;
    let estimate = estimate_homography(&correspondences, &options)
        .with_context(|| {
            format!(
                "{} and {}: {} features and {} features gave {} matches",
                args.a.display(),
                args.b.display(),
                features_a.len(),
                features_b.len(),
                correspondences.len()
            )
        })
        .input()?;
    let gate = homography_gate(estimate.inliers.len(), correspondences.len());
    if !gate.passed() {
        let failure = format!(
            "{} and {}: no overlap homography: {gate}",
            args.a.display(),
            args.b.display()
        );
        if !args.force {
            return Err(Failure::Input(anyhow!(
                "{failure} (--force prints it anyway)"
            )));
        }
        warn!("{failure}; printed anyway (--force)");
    }
    let h = estimate.model;
    let rows: Vec<[f64; 3]> = (0..3).map(|r| [h[(r, 0)], h[(r, 1)], h[(r, 2)]]).collect();
    if args.json {
        let report = json!({
            "h": rows,
            "inliers": estimate.inliers.len(),
            "matches": correspondences.len(),
            "features": [features_a.len(), features_b.len()],
            "iterations": estimate.iterations,
            "gate_failures": gate.0,
        });
        println!("{report:#}");
    } else {
        println!(
            "{} inliers of {} matches ({} and {} features), {} RANSAC trials",
            estimate.inliers.len(),
            correspondences.len(),
            features_a.len(),
            features_b.len(),
            estimate.iterations
        );
        for row in rows {
            println!("[{:>14.8e} {:>14.8e} {:>14.8e}]", row[0], row[1], row[2]);
        }
    }
    Ok(())
}

fn panorama(args: PanoramaArgs) -> Result<(), Failure> {
    let calibration = CameraSetCalibration::load_dir(&args.calibration).input()?;
    let [from, to] = [&calibration.cameras[0], &calibration.cameras[1]];
    let Some(to_plate) = &to.plate_pose else {
        return Err(Failure::Input(anyhow!(
            "{} has no plate pose",
            to.camera_id
        )));
    };
    let to_pose = to_plate.pose();
    let panorama = &calibration.stitch.panorama;
    let grid = PanoramaGrid {
        origin_yard_mm: panorama.origin_mm,
        mm_per_px: panorama.mm_per_px,
        width_px: panorama.width_px,
        height_px: panorama.height_px,
        plane_z_mm: panorama.plane_z_mm,
    };
    let table = StitchTable::build(
        &grid,
        StitchCamera {
            model: &to.camera,
            pose: &to_pose,
        },
        &from.camera,
        &calibration.stitch.to_from_from,
    )
    .input()?;
    let frame_a = open_image(&args.a)?;
    let frame_b = open_image(&args.b)?;
    for (frame, camera, path) in [(&frame_a, from, &args.a), (&frame_b, to, &args.b)] {
        let intrinsics = camera.camera.intrinsics;
        if (frame.width(), frame.height()) != (intrinsics.width_px, intrinsics.height_px) {
            return Err(Failure::Input(anyhow!(
                "{} is {}×{}, camera {} is calibrated at {}×{}",
                path.display(),
                frame.width(),
                frame.height(),
                camera.camera_id,
                intrinsics.width_px,
                intrinsics.height_px
            )));
        }
    }
    check_order(&table, &calibration, &frame_a, &frame_b, &args)?;
    let colour = frame_a.color().has_color() && frame_b.color().has_color();
    let written = if colour {
        let pixels = table
            .stitch_rgb8(frame_b.to_rgb8().as_raw(), frame_a.to_rgb8().as_raw())
            .input()?;
        image::RgbImage::from_raw(grid.width_px, grid.height_px, pixels)
            .map(image::DynamicImage::ImageRgb8)
    } else {
        let pixels = table
            .stitch_gray8(frame_b.to_luma8().as_raw(), frame_a.to_luma8().as_raw())
            .input()?;
        image::GrayImage::from_raw(grid.width_px, grid.height_px, pixels)
            .map(image::DynamicImage::ImageLuma8)
    };
    let written =
        written.ok_or_else(|| Failure::Other(anyhow!("the panorama has the wrong size")))?;
    let mut png = std::io::Cursor::new(Vec::new());
    written
        .write_to(&mut png, image::ImageFormat::Png)
        .with_context(|| format!("cannot encode {}", args.out.display()))
        .map_err(Failure::Other)?;
    write_atomic(&args.out, png.get_ref(), Overwrite::when(args.force))?;
    let coverage = table.coverage();
    eprintln!(
        "wrote {} ({}×{} px at {} mm/px; {} px blended, {} px unseen)",
        args.out.display(),
        grid.width_px,
        grid.height_px,
        grid.mm_per_px,
        coverage.blended_px,
        coverage.unseen_px
    );
    Ok(())
}

/// Refuses frames that agree better in the overlap the other way round: `a` must be stitch.toml's
/// `from` camera's frame and `b` its `to` camera's (the reference's).
fn check_order(
    table: &StitchTable,
    calibration: &CameraSetCalibration,
    frame_a: &DynamicImage,
    frame_b: &DynamicImage,
    args: &PanoramaArgs,
) -> Result<(), Failure> {
    let (gray_a, gray_b) = (frame_a.to_luma8(), frame_b.to_luma8());
    let given = table
        .overlap_correlation(gray_b.as_raw(), gray_a.as_raw())
        .input()?;
    // Frames of another size than their cameras were refused already; swapped frames of two
    // cameras of different sizes were refused by that.
    let swapped = table
        .overlap_correlation(gray_a.as_raw(), gray_b.as_raw())
        .ok()
        .flatten();
    let (Some(given), Some(swapped)) = (given, swapped) else {
        return Ok(());
    };
    if swapped <= given + SWAPPED_CORRELATION_MARGIN {
        return Ok(());
    }
    let [from, to] = [
        &calibration.cameras[0].camera_id,
        &calibration.cameras[1].camera_id,
    ];
    let message = format!(
        "{} and {} look swapped: their overlap agrees with correlation {given:.2} as given and \
         {swapped:.2} the other way round; give stitch.toml's `from` camera ({from}) first, then \
         its `to` camera ({to})",
        args.a.display(),
        args.b.display()
    );
    if args.force {
        warn!("{message}; stitched as given (--force)");
        return Ok(());
    }
    Err(Failure::Input(anyhow!(
        "{message} (--force stitches them as given)"
    )))
}
