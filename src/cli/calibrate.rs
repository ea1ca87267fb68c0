//! `yardmaster calibrate intrinsics|stereo|plate|sim`: the cameras' calibration from chessboard
//! images, written as calibration/ files (docs/calibration-format.md).

use std::path::{Path, PathBuf};

use anyhow::anyhow;
use clap::{Args, Subcommand, ValueEnum};
use nalgebra::IsometryMatrix3;
use serde_json::json;
use tracing::warn;

use crate::cli::progress::{Progress, Unit};
use crate::cli::{Failure, InputContext, load_plan};
use yardmaster::io::files::{Overwrite, write_atomic};
use yardmaster::io::image_files::read_gray_image;
use yardmaster::sim::lab_calibration::{
    SIM_BOARD, SimCalibrationOptions, SimCalibrationStep, calibrate_simulated_lab,
};
use yardmaster::sim::{BUILTIN_WORLDS, World};
use yardmaster::vision::calib::board_orientation::{
    board_corners_in_yard, plate_rms_mm, yard_from_lying_board,
};
use yardmaster::vision::calib::chessboard::{BoardSize, DetectOptions, find_chessboard_corners};
use yardmaster::vision::calib::file::{
    self as calibration_file, CalibrationQuality, CameraCalibration, StereoCalibration,
};
use yardmaster::vision::calib::gates::{GateFailures, intrinsics_gate, plate_gate, stereo_gate};
use yardmaster::vision::calib::intrinsics::calibrate_intrinsics_without_outliers;
use yardmaster::vision::calib::pnp::{
    PLATE_OUTLIER_THRESHOLD_PX, robust_plate_pose_from_board, robust_plate_pose_from_points,
};
use yardmaster::vision::calib::stereo::calibrate_stereo;
use yardmaster::vision::calib::{Board, BoardView, CalibrationOptions, ImageSize, StereoView};
use yardmaster::vision::camera::DistortionModel;
use yardmaster::vision::geometry::rotation::isometry_matrix;

#[derive(Debug, Subcommand)]
pub enum CalibrateCommand {
    /// A camera's intrinsics and lens from chessboard images.
    Intrinsics(IntrinsicsArgs),
    /// The pose between two calibrated cameras from image pairs of one board.
    Stereo(StereoArgs),
    /// A calibrated camera's pose in the yard, from a board lying at a known place or marked points.
    Plate(PlateArgs),
    /// Calibrate the simulated lab from rendered views, as the real one is calibrated.
    Sim(SimArgs),
    /// Write a camera's calibration as OpenCV FileStorage YAML (camera_matrix, distortion_coefficients).
    ExportOpencv(ExportArgs),
    /// Make a camera's calibration file from OpenCV FileStorage YAML (OpenCV's or MATLAB's values).
    ImportOpencv(ImportArgs),
}

#[derive(Debug, Args)]
pub struct ImportArgs {
    /// The FileStorage YAML with camera_matrix (or K) and distortion_coefficients (or D).
    yaml: PathBuf,
    /// The camera's id, which names its calibration file.
    #[arg(long)]
    camera_id: String,
    /// The board the calibration was made with (recorded in the file).
    #[command(flatten)]
    board: BoardArgs,
    /// The distortion vector is OpenCV's fisheye model (4 coefficients are Brown–Conrady otherwise).
    #[arg(long)]
    fisheye: bool,
    /// The calibration's RMS reprojection error, when the file has no avg_reprojection_error.
    #[arg(long)]
    rms_px: Option<f64>,
    /// Where to write the calibration (default: calibration/<camera-id>.toml).
    #[arg(long)]
    out: Option<PathBuf>,
    /// Replace the file when it exists.
    #[arg(long)]
    force: bool,
}

#[derive(Debug, Args)]
pub struct ExportArgs {
    /// The camera's calibration file.
    calibration: PathBuf,
    /// The YAML file to write (default: print it).
    #[arg(long)]
    out: Option<PathBuf>,
    /// Replace the file when it exists.
    #[arg(long)]
    force: bool,
}

/// The lens model to fit.
#[derive(Clone, Copy, Debug, ValueEnum)]
enum Model {
    /// OpenCV's default: k1, k2, p1, p2, k3.
    #[value(name = "brown_conrady", alias = "brown-conrady")]
    BrownConrady,
    /// OpenCV's CALIB_RATIONAL_MODEL: k1–k6, p1, p2.
    Rational,
    /// OpenCV's fisheye (cv::fisheye, Kannala–Brandt): k1–k4.
    #[value(name = "kannala_brandt", alias = "fisheye")]
    KannalaBrandt,
}

#[derive(Debug, Args)]
struct BoardArgs {
    /// Inner corners, per row × rows (OpenCV's pattern size), e.g. 9x6.
    #[arg(long, value_parser = parse_board_size)]
    board: BoardSize,
    /// Side of one square.
    #[arg(long)]
    square_mm: f64,
}

impl BoardArgs {
    fn board(&self) -> Result<Board, Failure> {
        if !(self.square_mm.is_finite() && self.square_mm > 0.0) {
            return Err(Failure::Input(anyhow!(
                "--square-mm must be a positive length, not {}",
                self.square_mm
            )));
        }
        Ok(Board {
            size: self.board,
            square_mm: self.square_mm,
        })
    }
}

pub(super) fn parse_board_size(text: &str) -> Result<BoardSize, String> {
    let (columns, rows) = text
        .split_once(['x', 'X', '×'])
        .ok_or_else(|| format!("\"{text}\" is not COLUMNSxROWS, e.g. 9x6"))?;
    let parse = |part: &str| {
        part.trim()
            .parse::<u32>()
            .map_err(|_| format!("\"{part}\" in \"{text}\" is not a count of corners"))
    };
    let size = BoardSize {
        columns: parse(columns)?,
        rows: parse(rows)?,
    };
    if size.columns < 2 || size.rows < 2 {
        return Err(format!(
            "a board needs at least 2×2 inner corners, not {text}"
        ));
    }
    Ok(size)
}

#[derive(Debug, Args)]
pub struct IntrinsicsArgs {
    #[command(flatten)]
    board: BoardArgs,
    /// The chessboard images (PNG, JPEG, PGM/PPM, BMP or TIFF, recognised by their content).
    #[arg(required = true)]
    images: Vec<PathBuf>,
    #[arg(long, value_enum, default_value = "brown_conrady")]
    model: Model,
    /// The camera's id, which names its calibration file.
    #[arg(long, default_value = "camera")]
    camera_id: String,
    /// Where to write the calibration (default: calibration/<camera-id>.toml).
    #[arg(long)]
    out: Option<PathBuf>,
    /// Write even when the fit fails its quality gate, and replace an existing file.
    #[arg(long)]
    force: bool,
    /// Print the result as JSON.
    #[arg(long)]
    json: bool,
}

#[derive(Debug, Args)]
pub struct StereoArgs {
    #[command(flatten)]
    board: BoardArgs,
    /// The left camera's calibration file.
    #[arg(long)]
    left: PathBuf,
    /// The right camera's calibration file.
    #[arg(long)]
    right: PathBuf,
    /// Images of the left camera, in the order of --right-images.
    #[arg(long, num_args = 1.., required = true)]
    left_images: Vec<PathBuf>,
    /// Images of the right camera, each taken with the left one of the same place.
    #[arg(long, num_args = 1.., required = true)]
    right_images: Vec<PathBuf>,
    /// Where to write the stereo calibration (default: stereo.toml beside the left calibration).
    #[arg(long)]
    out: Option<PathBuf>,
    /// Write even when the fit fails its quality gate, and replace an existing file.
    #[arg(long)]
    force: bool,
    #[arg(long)]
    json: bool,
}

#[derive(Debug, Args)]
pub struct PlateArgs {
    /// The camera's calibration file; its plate pose is written into it (a pose it already has is
    /// replaced only with --force), or into --out.
    #[arg(long)]
    calibration: PathBuf,
    /// Write the camera's file with its plate pose here instead (refused if it exists, unless
    /// --force).
    #[arg(long)]
    out: Option<PathBuf>,
    /// Write even when the fit fails its quality gate, and replace an existing pose or file.
    #[arg(long)]
    force: bool,
    /// Inner corners of the board lying on the plate (with --board-at).
    #[arg(long, value_parser = parse_board_size, requires = "board_at")]
    board: Option<BoardSize>,
    #[arg(long, requires = "board")]
    square_mm: Option<f64>,
    /// Where the board lies: its first inner corner's yard x, y (mm) and the yard heading of its
    /// rows (degrees), e.g. 1200,800,90.
    #[arg(long, value_parser = parse_board_at, requires = "image", conflicts_with = "points")]
    board_at: Option<[f64; 3]>,
    /// The image of the board lying on the plate.
    #[arg(long)]
    image: Option<PathBuf>,
    /// Marked yard points with their pixels instead: CSV x_mm,y_mm,z_mm,u_px,v_px (4 or more).
    #[arg(long, required_unless_present = "board_at")]
    points: Option<PathBuf>,
    #[arg(long)]
    json: bool,
}

fn parse_board_at(text: &str) -> Result<[f64; 3], String> {
    let values: Vec<f64> = text
        .split(',')
        .map(|v| v.trim().parse::<f64>())
        .collect::<Result<_, _>>()
        .map_err(|_| format!("\"{text}\" is not X_MM,Y_MM,HEADING_DEG"))?;
    match values.as_slice() {
        [x, y, heading] if values.iter().all(|v| v.is_finite()) => Ok([*x, *y, *heading]),
        _ => Err(format!("\"{text}\" is not X_MM,Y_MM,HEADING_DEG")),
    }
}

#[derive(Debug, Args)]
pub struct SimArgs {
    /// Seed of the rendered views and their noise.
    #[arg(long, default_value_t = 1)]
    seed: u64,
    /// Render at this fraction of the cameras' resolution (quick checks; the lab's files use 1).
    #[arg(long, default_value_t = 1.0)]
    image_scale: f64,
    /// Folder to write the calibration files into (`calibration/sim` regenerates the committed
    /// files, with --force).
    #[arg(long)]
    out: PathBuf,
    /// Replace calibration files already in the folder.
    #[arg(long)]
    force: bool,
    /// Print the comparison with the simulated truth as JSON.
    #[arg(long)]
    json: bool,
}

pub fn run(command: CalibrateCommand) -> Result<(), Failure> {
    match command {
        CalibrateCommand::Intrinsics(args) => intrinsics(args),
        CalibrateCommand::Stereo(args) => stereo(args),
        CalibrateCommand::Plate(args) => plate(args),
        CalibrateCommand::Sim(args) => sim(args),
        CalibrateCommand::ExportOpencv(args) => export_opencv(args),
        CalibrateCommand::ImportOpencv(args) => import_opencv(args),
    }
}

fn import_opencv(args: ImportArgs) -> Result<(), Failure> {
    let board = args.board.board()?;
    let text = crate::cli::read_input(&args.yaml)?;
    let lens = if args.fisheye {
        calibration_file::OpenCvLens::Fisheye
    } else {
        calibration_file::OpenCvLens::Pinhole
    };
    let imported = calibration_file::opencv_yaml::opencv_yaml_from_str_with_lens(
        &args.yaml.display().to_string(),
        &text,
        lens,
    )
    .input()?;
    let rms_px = match (args.rms_px, imported.avg_reprojection_error_px) {
        (Some(rms), _) | (None, Some(rms)) if rms.is_finite() && rms >= 0.0 => rms,
        (Some(rms), _) => {
            return Err(Failure::Input(anyhow!(
                "--rms-px must be zero or more, not {rms}"
            )));
        }
        _ => {
            return Err(Failure::Input(anyhow!(
                "{} has no avg_reprojection_error: give the calibration's RMS with --rms-px",
                args.yaml.display()
            )));
        }
    };
    let file = CameraCalibration {
        camera_id: args.camera_id.clone(),
        camera: imported.camera,
        quality: CalibrationQuality {
            rms_px,
            images_used: 0,
            per_image_rms_px: Vec::new(),
            board_inner_corners: [board.size.columns, board.size.rows],
            square_mm: board.square_mm,
            source: Some(format!("imported from {}", args.yaml.display())),
        },
        plate_pose: None,
    };
    // What is written must read back: the id and values are checked by the file's own parser.
    let text = file.to_toml_string();
    CameraCalibration::from_toml_str(&file.file_name(), &text).input()?;
    let out = args
        .out
        .unwrap_or_else(|| PathBuf::from("calibration").join(file.file_name()));
    write_file(&out, &text, Overwrite::when(args.force))
}

fn export_opencv(args: ExportArgs) -> Result<(), Failure> {
    let file = read_camera_file(&args.calibration)?;
    let text = calibration_file::opencv_yaml::opencv_yaml_to_string(
        &file.camera,
        Some(file.quality.rms_px),
    );
    match &args.out {
        Some(path) => write_file(path, &text, Overwrite::when(args.force)),
        None => {
            print!("{text}");
            Ok(())
        }
    }
}

/// An image of a command over many that was left out, and why.
struct LeftOut {
    image: String,
    reason: String,
}

/// What [`find_boards`] found: per image its board (`None` when left out), the images' size.
struct Boards {
    views: Vec<Option<BoardView>>,
    image_size: ImageSize,
    left_out: Vec<LeftOut>,
}

/// Finds the board in each image; an image that cannot be read (missing, damaged, too large) or
/// shows no board is named, left out and listed.
fn find_boards(paths: &[PathBuf], size: BoardSize) -> Result<Boards, Failure> {
    let mut views = Vec::new();
    let mut image_size: Option<ImageSize> = None;
    let mut left_out = Vec::new();
    for path in paths {
        let name = path.display().to_string();
        let image = match read_gray_image(path) {
            Ok(image) => image,
            Err(error) => {
                warn!("{error}; left out");
                left_out.push(LeftOut {
                    image: name,
                    reason: error.to_string(),
                });
                views.push(None);
                continue;
            }
        };
        let this_size = ImageSize {
            width_px: image.width(),
            height_px: image.height(),
        };
        match image_size {
            None => image_size = Some(this_size),
            Some(size) if size != this_size => {
                return Err(Failure::Input(anyhow!(
                    "{} is {}×{}, the first image is {}×{}: one camera's images share a size",
                    path.display(),
                    this_size.width_px,
                    this_size.height_px,
                    size.width_px,
                    size.height_px
                )));
            }
            Some(_) => {}
        }
        match find_chessboard_corners(&image, size, &DetectOptions::default()) {
            Ok(corners_px) => views.push(Some(BoardView { name, corners_px })),
            Err(e) => {
                warn!("{name}: no board found ({e}); left out");
                left_out.push(LeftOut {
                    image: name,
                    reason: format!("no board found ({e})"),
                });
                views.push(None);
            }
        }
    }
    let image_size = image_size.ok_or_else(|| {
        Failure::Input(anyhow!(
            "none of the {} images given could be read",
            paths.len()
        ))
    })?;
    Ok(Boards {
        views,
        image_size,
        left_out,
    })
}

fn left_out_json(left_out: &[LeftOut]) -> serde_json::Value {
    left_out
        .iter()
        .map(|l| json!({"image": l.image, "reason": l.reason}))
        .collect()
}

/// Refuses a fit that failed its quality gate, unless `force`; a forced one is said on stderr.
fn pass_gate(what: &str, failures: &GateFailures, force: bool) -> Result<(), Failure> {
    if failures.passed() {
        return Ok(());
    }
    if force {
        warn!("{what}: {failures}; written anyway (--force)");
        return Ok(());
    }
    Err(Failure::Input(anyhow!(
        "{what} not written: {failures} (--force writes it anyway)"
    )))
}

/// Refuses an image whose size is not the camera's calibrated one.
fn check_image_size(
    image: &str,
    size: ImageSize,
    camera: &CameraCalibration,
) -> Result<(), Failure> {
    let intrinsics = &camera.camera.intrinsics;
    if (size.width_px, size.height_px) != (intrinsics.width_px, intrinsics.height_px) {
        return Err(Failure::Input(anyhow!(
            "{image} is {}×{} px, camera {} is calibrated at {}×{} px",
            size.width_px,
            size.height_px,
            camera.camera_id,
            intrinsics.width_px,
            intrinsics.height_px
        )));
    }
    Ok(())
}

/// Writes a camera's calibration once its text reads back: a value beyond the file's ranges
/// (docs/calibration-format.md) is refused here, not by the next command that reads it.
fn write_camera_file(
    path: &Path,
    file: &CameraCalibration,
    overwrite: Overwrite,
) -> Result<(), Failure> {
    let text = file.to_toml_string();
    CameraCalibration::from_toml_str(&path.display().to_string(), &text).input()?;
    write_file(path, &text, overwrite)
}

/// Writes `text` to `path` whole (a temporary file renamed into place).
fn write_file(path: &Path, text: &str, overwrite: Overwrite) -> Result<(), Failure> {
    write_atomic(path, text.as_bytes(), overwrite)?;
    eprintln!("wrote {}", path.display());
    Ok(())
}

fn intrinsics(args: IntrinsicsArgs) -> Result<(), Failure> {
    let board = args.board.board()?;
    let Boards {
        views,
        image_size,
        left_out,
    } = find_boards(&args.images, board.size)?;
    let views: Vec<BoardView> = views.into_iter().flatten().collect();
    let model = match args.model {
        Model::BrownConrady => DistortionModel::BrownConrady,
        Model::Rational => DistortionModel::Rational,
        Model::KannalaBrandt => DistortionModel::KannalaBrandt,
    };
    let (calibration, outliers) = calibrate_intrinsics_without_outliers(
        &board,
        views,
        image_size,
        model,
        &CalibrationOptions::default(),
    )
    .input()?;
    for outlier in &outliers {
        eprintln!(
            "{}: an outlier at {:.3} px RMS (median {:.3} px); left out",
            outlier.name, outlier.rms_px, outlier.median_rms_px
        );
    }
    let intrinsics = calibration.camera.intrinsics;
    let per_image: Vec<f64> = calibration.views.iter().map(|v| v.rms_px).collect();
    let file = CameraCalibration {
        camera_id: args.camera_id.clone(),
        camera: calibration.camera,
        quality: CalibrationQuality {
            rms_px: calibration.rms_px,
            images_used: u32::try_from(calibration.views_used).unwrap_or(u32::MAX),
            per_image_rms_px: per_image.clone(),
            board_inner_corners: [board.size.columns, board.size.rows],
            square_mm: board.square_mm,
            source: Some(format!(
                "yardmaster calibrate intrinsics, {} of {} images",
                calibration.views_used,
                args.images.len()
            )),
        },
        plate_pose: None,
    };
    let gate = intrinsics_gate(calibration.rms_px);
    pass_gate("the intrinsics calibration", &gate, args.force)?;
    let out = args
        .out
        .unwrap_or_else(|| PathBuf::from("calibration").join(file.file_name()));
    write_camera_file(&out, &file, Overwrite::when(args.force))?;
    if args.json {
        let report = json!({
            "left_out": left_out_json(&left_out),
            "outliers": outliers.iter().map(|o| json!({"image": o.name, "rms_px": o.rms_px})).collect::<Vec<_>>(),
            "gate_failures": gate.0,
            "rms_px": calibration.rms_px,
            "fx": intrinsics.fx_px,
            "fy": intrinsics.fy_px,
            "cx": intrinsics.cx_px,
            "cy": intrinsics.cy_px,
            "dist": calibration.camera.distortion.coefficients(),
            "images_used": calibration.views_used,
            "per_image_rms_px": per_image,
        });
        println!("{report:#}");
    } else {
        for view in &calibration.views {
            println!("{}: {:.3} px", view.name, view.rms_px);
        }
        println!(
            "RMS {:.3} px over {} images: fx {:.2}, fy {:.2}, cx {:.2}, cy {:.2}, dist {:?}",
            calibration.rms_px,
            calibration.views_used,
            intrinsics.fx_px,
            intrinsics.fy_px,
            intrinsics.cx_px,
            intrinsics.cy_px,
            calibration.camera.distortion.coefficients()
        );
    }
    Ok(())
}

fn read_camera_file(path: &Path) -> Result<CameraCalibration, Failure> {
    let text = crate::cli::read_input(path)?;
    CameraCalibration::from_toml_str(&path.display().to_string(), &text).input()
}

fn isometry_json(isometry: &IsometryMatrix3<f64>) -> serde_json::Value {
    let r = isometry.rotation.matrix();
    json!({
        "rotation": [[r[(0, 0)], r[(0, 1)], r[(0, 2)]], [r[(1, 0)], r[(1, 1)], r[(1, 2)]], [r[(2, 0)], r[(2, 1)], r[(2, 2)]]],
        "translation_mm": [isometry.translation.x, isometry.translation.y, isometry.translation.z],
    })
}

fn stereo(args: StereoArgs) -> Result<(), Failure> {
    let board = args.board.board()?;
    if args.left_images.len() != args.right_images.len() {
        return Err(Failure::Input(anyhow!(
            "{} left images but {} right images: give them in pairs",
            args.left_images.len(),
            args.right_images.len()
        )));
    }
    let left = read_camera_file(&args.left)?;
    let right = read_camera_file(&args.right)?;
    let left_boards = find_boards(&args.left_images, board.size)?;
    let right_boards = find_boards(&args.right_images, board.size)?;
    check_image_size("the left images", left_boards.image_size, &left)?;
    check_image_size("the right images", right_boards.image_size, &right)?;
    let pairs: Vec<StereoView> = left_boards
        .views
        .into_iter()
        .zip(right_boards.views)
        .filter_map(|pair| match pair {
            (Some(left), Some(right)) => Some(StereoView { left, right }),
            _ => None,
        })
        .collect();
    let calibration = calibrate_stereo(
        &board,
        &left.camera,
        &right.camera,
        &pairs,
        &CalibrationOptions::default(),
    )
    .input()?;
    let right_from_left = isometry_matrix(&calibration.right_from_left);
    let file = StereoCalibration {
        left_camera_id: left.camera_id.clone(),
        right_camera_id: right.camera_id.clone(),
        right_from_left,
        rms_px: calibration.rms_px,
        epipolar_rms_px: calibration.epipolar_rms_px,
        pairs_used: u32::try_from(calibration.pairs_used).unwrap_or(u32::MAX),
    };
    let gate = stereo_gate(
        calibration.rms_px,
        calibration.epipolar_rms_px,
        calibration.pairs_used,
    );
    pass_gate("the stereo calibration", &gate, args.force)?;
    let out = args.out.unwrap_or_else(|| {
        crate::cli::folder_of(&args.left).join(calibration_file::STEREO_FILE_NAME)
    });
    let text = file.to_toml_string();
    StereoCalibration::from_toml_str(&out.display().to_string(), &text).input()?;
    write_file(&out, &text, Overwrite::when(args.force))?;
    let baseline_mm = calibration.right_from_left.translation.vector.norm();
    if args.json {
        let mut left_out = left_boards.left_out;
        left_out.extend(right_boards.left_out);
        let report = json!({
            "left_out": left_out_json(&left_out),
            "gate_failures": gate.0,
            "rms_px": calibration.rms_px,
            "epipolar_rms_px": calibration.epipolar_rms_px,
            "pairs_used": calibration.pairs_used,
            "baseline_mm": baseline_mm,
            "right_from_left": isometry_json(&right_from_left),
        });
        println!("{report:#}");
    } else {
        println!(
            "RMS {:.3} px, epipolar RMS {:.3} px over {} pairs; baseline {:.1} mm",
            calibration.rms_px, calibration.epipolar_rms_px, calibration.pairs_used, baseline_mm
        );
    }
    Ok(())
}

/// Marked yard points and the pixels they are seen at, in the same order.
struct MarkedPoints {
    yard_mm: Vec<[f64; 3]>,
    pixels_px: Vec<[f64; 2]>,
    /// The line of each point in its file.
    lines: Vec<usize>,
}

/// Reads marked points: `x_mm,y_mm,z_mm,u_px,v_px` per line (a header line and `#` comments allowed).
fn read_points_csv(path: &Path) -> Result<MarkedPoints, Failure> {
    let text = crate::cli::read_input(path)?;
    let mut yard = Vec::new();
    let mut pixels = Vec::new();
    let mut lines = Vec::new();
    for (number, line) in text.lines().enumerate() {
        let line = line.trim();
        if line.is_empty() || line.starts_with('#') {
            continue;
        }
        let values: Result<Vec<f64>, _> =
            line.split(',').map(|v| v.trim().parse::<f64>()).collect();
        match values {
            Ok(v) if v.len() == 5 && v.iter().all(|x| x.is_finite()) => {
                yard.push([v[0], v[1], v[2]]);
                pixels.push([v[3], v[4]]);
                lines.push(number + 1);
            }
            Err(_) if yard.is_empty() && number == 0 => {} // a header
            _ => {
                return Err(Failure::Input(anyhow!(
                    "{}:{}: expected x_mm,y_mm,z_mm,u_px,v_px, found \"{line}\"",
                    path.display(),
                    number + 1
                )));
            }
        }
    }
    Ok(MarkedPoints {
        yard_mm: yard,
        pixels_px: pixels,
        lines,
    })
}

fn plate(args: PlateArgs) -> Result<(), Failure> {
    let mut file = read_camera_file(&args.calibration)?;
    // Each point as a message names it: a mark by its line, a corner by its index.
    let (robust, yard_points, pixels, point_names) = match (&args.points, args.board_at) {
        (Some(points), _) => {
            let marked = read_points_csv(points)?;
            let robust =
                robust_plate_pose_from_points(&file.camera, &marked.yard_mm, &marked.pixels_px)
                    .input()?;
            let names = marked
                .lines
                .iter()
                .map(|line| format!("{}:{line}", points.display()))
                .collect::<Vec<_>>();
            (robust, marked.yard_mm, marked.pixels_px, names)
        }
        (None, Some([x_mm, y_mm, heading_deg])) => {
            let (Some(size), Some(square_mm), Some(image_path)) =
                (args.board, args.square_mm, &args.image)
            else {
                return Err(Failure::Input(anyhow!(
                    "--board-at needs --board, --square-mm and --image"
                )));
            };
            let board = BoardArgs {
                board: size,
                square_mm,
            }
            .board()?;
            let image = read_gray_image(image_path).input()?;
            check_image_size(
                &image_path.display().to_string(),
                ImageSize {
                    width_px: image.width(),
                    height_px: image.height(),
                },
                &file,
            )?;
            let corners_px = find_chessboard_corners(&image, board.size, &DetectOptions::default())
                .map_err(|e| {
                    Failure::Input(anyhow!(
                        "{}: no {}x{} board found ({e})",
                        image_path.display(),
                        board.size.columns,
                        board.size.rows
                    ))
                })?;
            let yard_from_board = yard_from_lying_board(x_mm, y_mm, heading_deg);
            let yard = board_corners_in_yard(&board, &yard_from_board);
            let robust =
                robust_plate_pose_from_board(&file.camera, &board, &corners_px, yard_from_board)
                    .input()?;
            let names = (0..corners_px.len())
                .map(|i| format!("corner {i}"))
                .collect::<Vec<_>>();
            (robust, yard, corners_px, names)
        }
        (None, None) => {
            return Err(Failure::Input(anyhow!(
                "give --points FILE or --board-at with --image"
            )));
        }
    };
    let pose = &robust.solution;
    for outlier in &robust.outliers {
        let name = point_names
            .get(outlier.index)
            .map_or("a point", String::as_str);
        eprintln!(
            "{name}: {:.1} px from where the pose puts it (outliers lie beyond {PLATE_OUTLIER_THRESHOLD_PX} px); left out",
            outlier.error_px
        );
    }
    let inlier_yard: Vec<[f64; 3]> = robust.inliers.iter().map(|&i| yard_points[i]).collect();
    let inlier_pixels: Vec<[f64; 2]> = robust.inliers.iter().map(|&i| pixels[i]).collect();
    let rms_mm = plate_rms_mm(&pose.pose, &file.camera, &inlier_yard, &inlier_pixels);
    let gate = plate_gate(pose.rms_px, robust.inliers.len(), pixels.len());
    pass_gate(
        &format!("the plate pose of {}", file.camera_id),
        &gate,
        args.force,
    )?;
    let had_pose = file.plate_pose.is_some();
    let yard_from_camera = isometry_matrix(&pose.pose.yard_from_camera);
    file.plate_pose = Some(calibration_file::PlatePose {
        yard_from_camera,
        fit_rms_px: Some(pose.rms_px),
        fit_rms_mm: Some(rms_mm),
    });
    match &args.out {
        Some(out) => write_camera_file(out, &file, Overwrite::when(args.force))?,
        None if had_pose && !args.force => {
            return Err(Failure::Input(anyhow!(
                "{} already has a plate pose; --force replaces it, --out FILE writes elsewhere",
                args.calibration.display()
            )));
        }
        // The file's intrinsics are written back as read: only the pose is added.
        None => write_camera_file(&args.calibration, &file, Overwrite::Replace)?,
    }
    if args.json {
        let report = json!({
            "rms_px": pose.rms_px,
            "rms_mm": rms_mm,
            "points": pixels.len(),
            "inliers": robust.inliers.len(),
            "outliers": robust.outliers.iter().map(|o| json!({
                "point": point_names.get(o.index),
                "error_px": o.error_px,
            })).collect::<Vec<_>>(),
            "gate_failures": gate.0,
            "yard_from_camera": isometry_json(&yard_from_camera),
        });
        println!("{report:#}");
    } else {
        println!(
            "plate pose of {}: RMS {:.3} px, {:.2} mm over {} of {} points; camera at ({:.1}, {:.1}, {:.1}) mm",
            file.camera_id,
            pose.rms_px,
            rms_mm,
            robust.inliers.len(),
            pixels.len(),
            yard_from_camera.translation.x,
            yard_from_camera.translation.y,
            yard_from_camera.translation.z
        );
    }
    Ok(())
}

fn sim(args: SimArgs) -> Result<(), Failure> {
    if !(args.image_scale.is_finite() && args.image_scale > 0.0 && args.image_scale <= 1.0) {
        return Err(Failure::Input(anyhow!(
            "--image-scale must lie in (0, 1], not {}",
            args.image_scale
        )));
    }
    let Some((name, text)) = BUILTIN_WORLDS.first() else {
        return Err(Failure::Other(anyhow!("no simulated world is built in")));
    };
    let world = World::parse(&format!("layout/worlds/{name}.toml"), text).input()?;
    // What would be written, refused before the minutes of rendering.
    let mut names: Vec<String> = world
        .cameras
        .iter()
        .map(|camera| format!("{}.toml", camera.id))
        .collect();
    names.push(calibration_file::STEREO_FILE_NAME.to_owned());
    names.push(calibration_file::STITCH_FILE_NAME.to_owned());
    let overwrite = Overwrite::when(args.force);
    if overwrite == Overwrite::Refuse
        && let Some(existing) = names
            .iter()
            .map(|name| args.out.join(name))
            .find(|path| path.symlink_metadata().is_ok())
    {
        return Err(Failure::Input(anyhow!(
            "{} exists; --force replaces the calibration files in {}",
            existing.display(),
            args.out.display()
        )));
    }
    let graph = load_plan(Path::new(&world.layout))?;
    let options = SimCalibrationOptions {
        seed: args.seed,
        image_scale: args.image_scale,
        board: SIM_BOARD,
    };
    let mut progress = Progress::new(
        "calibrate sim",
        Unit::Items("views"),
        "{msg:48} [{bar:30}] {pos}/{len}",
    );
    let (mut view_done, mut views_total) = (0, 0);
    let calibration = calibrate_simulated_lab(&world, &graph, &options, &mut |step| match step {
        SimCalibrationStep::View {
            camera,
            purpose,
            view,
            views,
        } => {
            (view_done, views_total) = (*view as u64, *views as u64);
            progress.update(view_done, views_total, format!("{camera}: {purpose}"));
        }
        SimCalibrationStep::BoardNotFound { view, reason } => {
            progress.warn(&format!("{view}: {reason}"));
        }
        SimCalibrationStep::Fitting { what } => {
            progress.update(view_done, views_total, what.clone());
        }
    })
    .map_err(|e| Failure::Other(e.into()))?;
    progress.finish();
    for camera in &calibration.cameras {
        write_camera_file(&args.out.join(camera.file_name()), camera, overwrite)?;
    }
    write_file(
        &args.out.join(calibration_file::STEREO_FILE_NAME),
        &calibration.stereo.to_toml_string(),
        overwrite,
    )?;
    write_file(
        &args.out.join(calibration_file::STITCH_FILE_NAME),
        &calibration.stitch.to_toml_string(),
        overwrite,
    )?;
    let report = &calibration.report;
    if args.json {
        let text = serde_json::to_string_pretty(report).map_err(|e| Failure::Other(e.into()))?;
        println!("{text}");
    } else {
        for c in &report.cameras {
            println!(
                "{}: {}/{} views, RMS {:.3} px; fx {:+.3} %, fy {:+.3} %, cx {:+.2} px, cy {:+.2} px; yard error on the plate RMS {:.2} mm, max {:.2} mm; at {} mm RMS {:.2} mm, max {:.2} mm",
                c.camera,
                c.views_used,
                c.views_rendered,
                c.rms_px,
                c.fx_error_percent,
                c.fy_error_percent,
                c.cx_error_px,
                c.cy_error_px,
                c.plate_error_mm.rms,
                c.plate_error_mm.max,
                yardmaster::sim::lab_calibration::CHECK_MARKER_HEIGHT_MM,
                c.marker_error_mm.rms,
                c.marker_error_mm.max,
            );
        }
        let s = &report.stereo;
        println!(
            "stereo: {} pairs, RMS {:.3} px, epipolar RMS {:.3} px; baseline {:.1} mm (error {:.2} mm), rotation error {:.3}°",
            s.pairs_used,
            s.rms_px,
            s.epipolar_rms_px,
            s.baseline_mm,
            s.baseline_error_mm,
            s.rotation_error_deg
        );
        let h = &report.stitch;
        println!(
            "stitch: {} inliers of {} matches, RMS {:.3} px; over the overlap against the truth RMS {:.3} px, max {:.3} px ({} points)",
            h.inliers,
            h.matches,
            h.rms_px,
            h.overlap_error_px.rms,
            h.overlap_error_px.max,
            h.overlap_error_px.points
        );
    }
    Ok(())
}
