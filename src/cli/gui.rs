//! `yardmaster gui [--scenario FILE | --lab lab.toml | --replay FILE.mcap]`: the operator's window.
//!
//! The backend runs on threads of its own exactly as headless — the simulated yard in real time, the
//! live controller, or a recording's player — and the window reads its snapshots and sends it
//! commands (`yardmaster::gui`). In the lab, the emergency stop does not go through the controller:
//! a router thread takes it off the window's commands and stops every bridge on sessions of its own
//! (`yardmaster::io::estop`, as `yardmaster estop` does), so it works while the controller is busy
//! or could not start. A file that cannot be read is shown in the window (and said on the terminal);
//! the command then exits 2 once the window is closed.
//!
//! `--screenshot OUT.png --screenshot-after-s S` writes one screenshot of the window after S seconds
//! and exits (for the docs and the rendered check in CI); `--frame-stats` prints the UI's frame
//! times at the end.

use std::path::{Path, PathBuf};
use std::sync::atomic::{AtomicBool, Ordering};
use std::sync::mpsc::sync_channel;
use std::sync::{Arc, Mutex, PoisonError};
use std::thread::JoinHandle;

use anyhow::{Context, anyhow};
use clap::Args;
use tracing::warn;

use crate::cli::run::{CameraResArg, DEFAULT_SEED, Simulated, stop_on_signal};
use crate::cli::{Failure, InputContext};
use yardmaster::config::DEFAULT_SCALE;
use yardmaster::fusion::FusionConfig;
use yardmaster::gui::app::CentralView;
use yardmaster::gui::channel::CHANNEL_BOUND;
use yardmaster::gui::replay::{open_replay, spawn_player};
use yardmaster::gui::{GuiSource, YardmasterApp, gui_link};
use yardmaster::io::files::{Overwrite, write_atomic};
use yardmaster::io::lab_files::LabSource;
use yardmaster::io::recording::RecordingError;
use yardmaster::runtime::camera::{CameraMode, CameraOptions, DEFAULT_CAMERA_RATE_HZ};
use yardmaster::runtime::lab_gui::{ControllerObserver, route_lab_commands};
use yardmaster::runtime::live::LiveController;
use yardmaster::runtime::recording::ReplayError;
use yardmaster::runtime::recording::RunSources;
use yardmaster::runtime::{RecordingPlace, SimRunOptions, run_simulated};
use yardmaster::vision::jpeg::DecoderKind;

/// The window's size when it opens (the 1280×800 at least).
const WINDOW_SIZE: [f32; 2] = [1440.0, 900.0];

#[derive(Debug, Args)]
pub struct GuiArgs {
    /// A simulated yard's scenario (the built-in default one without it).
    #[arg(long, conflicts_with_all = ["lab", "replay"])]
    scenario: Option<PathBuf>,
    /// The live lab, as `run --lab` runs it.
    #[arg(long, conflicts_with = "replay")]
    lab: Option<PathBuf>,
    /// A recording, with a timeline.
    #[arg(long, value_name = "FILE.mcap")]
    replay: Option<PathBuf>,
    /// The simulated yard's seed.
    #[arg(long, default_value_t = DEFAULT_SEED)]
    seed: u64,
    /// The simulated ceiling cameras' frame size.
    #[arg(long, value_enum, default_value_t = CameraResArg::R540p)]
    camera_res: CameraResArg,
    /// Run the simulated yard without its ceiling cameras.
    #[arg(long)]
    no_camera: bool,
    /// Write one screenshot of the window to this PNG file, then exit.
    #[arg(long, value_name = "OUT.png")]
    screenshot: Option<PathBuf>,
    /// When to take the screenshot, seconds after the window opened.
    #[arg(long, default_value_t = 5.0, requires = "screenshot")]
    screenshot_after_s: f64,
    /// The view in the middle of the window when it opens.
    #[arg(long, value_enum, default_value_t = ViewArg::Map)]
    view: ViewArg,
    /// Print the UI's frame times (egui's, CPU per frame) when the window closes.
    #[arg(long)]
    frame_stats: bool,
}

#[derive(Clone, Copy, Debug, clap::ValueEnum)]
enum ViewArg {
    Map,
    Cameras,
    Comparison,
}

pub fn run(args: GuiArgs) -> Result<(), Failure> {
    if args.screenshot.is_some()
        && !(args.screenshot_after_s.is_finite()
            && (0.0..=3600.0).contains(&args.screenshot_after_s))
    {
        return Err(Failure::Input(anyhow!(
            "--screenshot-after-s {}: must be between 0 and 3600",
            args.screenshot_after_s
        )));
    }
    let stop = stop_on_signal().map_err(Failure::Other)?;
    let backend = start_backend(&args, &stop);
    let (mut app, threads, input_error) = match backend {
        Ok(Backend {
            app,
            threads,
            error,
        }) => (app, threads, error),
        Err((source, failure)) => {
            let message = crate::one_line(failure.error());
            tracing::error!("{message} (shown in the window; exit status 2 once it is closed)");
            (
                YardmasterApp::failed(source, message),
                Vec::new(),
                Some(failure),
            )
        }
    };
    app.ui.central = match args.view {
        ViewArg::Map => CentralView::Map,
        ViewArg::Cameras => CentralView::Cameras,
        ViewArg::Comparison => CentralView::Comparison,
    };
    let shell = Shell {
        app,
        screenshot: args.screenshot.clone().map(|path| PendingShot {
            path,
            after_s: args.screenshot_after_s,
            requested: false,
        }),
        shot_result: Arc::new(Mutex::new(None)),
        frame_times_ms: Arc::new(Mutex::new(Vec::new())),
        stop: Arc::clone(&stop),
        wake_set: false,
    };
    let shot_result = Arc::clone(&shell.shot_result);
    let frame_times = Arc::clone(&shell.frame_times_ms);
    let options = eframe::NativeOptions {
        viewport: egui::ViewportBuilder::default()
            .with_inner_size(WINDOW_SIZE)
            .with_min_inner_size([1280.0, 800.0])
            .with_title("yardmaster"),
        renderer: eframe::Renderer::Glow,
        ..eframe::NativeOptions::default()
    };
    let outcome = eframe::run_native("yardmaster", options, Box::new(|_| Ok(Box::new(shell))));
    stop.store(true, Ordering::Relaxed);
    for thread in threads {
        // A backend thread that panicked has said so on stderr; the window is closed anyway.
        let _ = thread.join();
    }
    outcome
        .map_err(|e| anyhow!("cannot open the window: {e}"))
        .map_err(Failure::Other)?;
    if args.frame_stats {
        let times = frame_times.lock().unwrap_or_else(PoisonError::into_inner);
        println!("{}", frame_stats(&times));
    }
    if let Some(result) = shot_result
        .lock()
        .unwrap_or_else(PoisonError::into_inner)
        .take()
    {
        result.map_err(Failure::Other)?;
    } else if let Some(path) = &args.screenshot {
        return Err(Failure::Other(anyhow!(
            "the window closed before the screenshot for {} was taken",
            path.display()
        )));
    }
    match input_error {
        Some(failure) => Err(failure),
        None => Ok(()),
    }
}

/// The UI frame times' summary line: count, median, p95 and the longest, ms.
fn frame_stats(times_ms: &[f32]) -> String {
    let mut sorted = times_ms.to_vec();
    sorted.sort_by(f32::total_cmp);
    let at = |q: f64| {
        sorted
            .get(((sorted.len() as f64 - 1.0) * q).round() as usize)
            .copied()
            .unwrap_or(f32::NAN)
    };
    format!(
        "UI frame time over {} frames: median {:.2} ms, p95 {:.2} ms, max {:.2} ms",
        sorted.len(),
        at(0.5),
        at(0.95),
        at(1.0)
    )
}

/// What runs behind the window.
struct Backend {
    app: YardmasterApp,
    threads: Vec<JoinHandle<()>>,
    /// A file that could not be read, shown in the window; the exit status once it is closed.
    error: Option<Failure>,
}

fn start_backend(args: &GuiArgs, stop: &Arc<AtomicBool>) -> Result<Backend, (GuiSource, Failure)> {
    if let Some(lab) = &args.lab {
        return start_lab(lab, stop);
    }
    if let Some(recording) = &args.replay {
        return start_replay(recording);
    }
    start_simulated(args, stop)
}

/// A recording indexed once, played by a thread of its own that the window's timeline steers.
fn start_replay(path: &Path) -> Result<Backend, (GuiSource, Failure)> {
    let source = GuiSource::Replay {
        recording: path.display().to_string(),
    };
    // As `replay` says it: a file that cannot be opened names itself, anything found inside it is
    // named by the file.
    let index = open_replay(path).map_err(|e| {
        let error = match e {
            ReplayError::File(_) | ReplayError::Open(RecordingError::File(_)) => {
                anyhow::Error::from(e)
            }
            e => anyhow::Error::from(e).context(path.display().to_string()),
        };
        (source.clone(), Failure::Input(error))
    })?;
    if let Some(damage) = index.damage() {
        warn!(
            "{}: {damage}; the replay shows what comes before it",
            path.display()
        );
    }
    if index.frames_over_budget() > 0 {
        warn!(
            "{}: {} camera frames are not shown: the replay keeps {} MiB of them",
            path.display(),
            index.frames_over_budget(),
            yardmaster::gui::replay::FRAME_BUDGET_BYTES >> 20
        );
    }
    let graph = index.graph();
    let (gui, runtime) = gui_link();
    let player = spawn_player(index, runtime)
        .context("cannot start the replay's player")
        .map_err(|e| (source.clone(), Failure::Other(e)))?;
    Ok(Backend {
        app: YardmasterApp::new(source, graph, gui),
        threads: vec![player],
        error: None,
    })
}

/// The simulated yard in real time on a thread of its own, the window as its observer.
fn start_simulated(
    args: &GuiArgs,
    stop: &Arc<AtomicBool>,
) -> Result<Backend, (GuiSource, Failure)> {
    let mut source = GuiSource::Simulated {
        scenario: args
            .scenario
            .as_ref()
            .map_or_else(|| "default".to_owned(), |p| p.display().to_string()),
    };
    let simulated = Simulated::load(args.scenario.as_deref()).map_err(|f| (source.clone(), f))?;
    source = GuiSource::Simulated {
        scenario: simulated.scenario.name.clone(),
    };
    let options = SimRunOptions {
        seed: args.seed,
        duration_s: None,
        realtime: true,
        scale: DEFAULT_SCALE,
        scenario_name: simulated.scenario.name.clone(),
        marvelmind: true,
        camera: (!args.no_camera).then_some(CameraOptions {
            mode: CameraMode::PerCamera,
            scale: args.camera_res.scale(),
            rate_hz: DEFAULT_CAMERA_RATE_HZ,
            mjpeg: false,
            decoder: DecoderKind::Zune,
        }),
        link_cut: None,
        fusion: FusionConfig::default(),
        record: None,
        stop: Some(Arc::clone(stop)),
        operated: true,
        // The window's Record: recordings/sim-NNN.mcap in the working directory.
        recordings: Some(RecordingPlace {
            folder: PathBuf::new(),
            sources: RunSources {
                layout_toml: simulated.layout_toml.clone(),
                scenario_toml: simulated.scenario_toml.clone(),
                world_toml: simulated.world_toml.clone(),
            },
        }),
    };
    let (gui, mut runtime) = gui_link();
    let graph = Arc::clone(&simulated.graph);
    let thread = std::thread::Builder::new()
        .name("simulated yard".to_owned())
        .spawn(move || {
            if let Err(e) = run_simulated(
                Arc::clone(&simulated.graph),
                &simulated.resolved,
                &simulated.world,
                &options,
                &mut runtime,
            ) {
                warn!("the simulated yard stopped: {e}");
            }
        })
        .context("cannot start the simulated yard")
        .map_err(|e| (source.clone(), Failure::Other(e)))?;
    Ok(Backend {
        app: YardmasterApp::new(source, graph, gui),
        threads: vec![thread],
        error: None,
    })
}

/// The live controller on a thread of its own, and the router that takes the emergency stop off
/// the window's commands.
fn start_lab(path: &Path, stop: &Arc<AtomicBool>) -> Result<Backend, (GuiSource, Failure)> {
    let source = GuiSource::Lab {
        lab: path.display().to_string(),
    };
    let lab = LabSource::load(path)
        .input()
        .map_err(|f| (source.clone(), f))?;
    let (gui, runtime) = gui_link();
    let (to_controller, controller_commands) = sync_channel(CHANNEL_BOUND);
    let mut threads = Vec::new();
    let mut error = None;
    match LiveController::start(&lab.lab, Arc::clone(&lab.graph), FusionConfig::default()) {
        Ok(mut controller) => {
            // The window's Record: recordings/live-NNN.mcap beside lab.toml.
            controller.lab_files(lab.clone());
            let mut observer = ControllerObserver {
                snapshots: runtime.snapshots.clone(),
                commands: controller_commands,
                replies: runtime.replier(),
            };
            let stop = Arc::clone(stop);
            let thread = std::thread::Builder::new()
                .name("live controller".to_owned())
                .spawn(move || {
                    controller.run_observed(
                        None,
                        &stop,
                        &mut |event| {
                            tracing::info!("{event}");
                        },
                        &mut observer,
                    );
                })
                .context("cannot start the live controller")
                .map_err(|e| (source.clone(), Failure::Other(e)))?;
            threads.push(thread);
        }
        // The window still shows the plan and the emergency stop still works.
        Err(e) => {
            let failure = Failure::Input(anyhow!("the live controller cannot start: {e}"));
            tracing::error!(
                "{} (shown in the window, whose emergency stop still works)",
                crate::one_line(failure.error())
            );
            error = Some(failure);
        }
    }
    let locos = lab.lab.locos.clone();
    let stop = Arc::clone(stop);
    let router = std::thread::Builder::new()
        .name("gui commands".to_owned())
        .spawn(move || route_lab_commands(&runtime, &to_controller, locos, &stop))
        .context("cannot start the command router")
        .map_err(|e| (source.clone(), Failure::Other(e)))?;
    threads.push(router);
    let mut app = YardmasterApp::new(source, Arc::clone(&lab.graph), gui);
    if let Some(failure) = &error {
        app.set_error(crate::one_line(failure.error()));
    }
    Ok(Backend {
        app,
        threads,
        error,
    })
}

/// A screenshot asked for on the command line.
struct PendingShot {
    path: PathBuf,
    after_s: f64,
    requested: bool,
}

/// The window around the app: repaints, the screenshot, the frame times.
struct Shell {
    app: YardmasterApp,
    screenshot: Option<PendingShot>,
    /// The screenshot's outcome, once written.
    shot_result: Arc<Mutex<Option<anyhow::Result<()>>>>,
    /// egui's CPU time of each frame, ms.
    frame_times_ms: Arc<Mutex<Vec<f32>>>,
    stop: Arc<AtomicBool>,
    wake_set: bool,
}

impl eframe::App for Shell {
    fn ui(&mut self, ui: &mut egui::Ui, frame: &mut eframe::Frame) {
        let shell = self;
        let ctx = ui.ctx().clone();
        if !shell.wake_set {
            shell.app.on_snapshot({
                let ctx = ctx.clone();
                move || ctx.request_repaint()
            });
            shell.wake_set = true;
        }
        if let Some(cpu) = frame.info().cpu_usage {
            shell
                .frame_times_ms
                .lock()
                .unwrap_or_else(PoisonError::into_inner)
                .push(cpu * 1e3);
        }
        shell.app.frame(ui);
        if shell.stop.load(Ordering::Relaxed) {
            ctx.send_viewport_cmd(egui::ViewportCommand::Close);
        }
        if let Some(shot) = &mut shell.screenshot
            && !shot.requested
            && ui.input(|i| i.time) >= shot.after_s
        {
            shot.requested = true;
            let path = shot.path.clone();
            let result = Arc::clone(&shell.shot_result);
            let close = ctx.clone();
            ctx.request_screenshot(move |image| {
                let written = write_png(&path, &image);
                *result.lock().unwrap_or_else(PoisonError::into_inner) = Some(written);
                close.send_viewport_cmd(egui::ViewportCommand::Close);
                close.request_repaint();
            });
        }
        // Live views move without input: at least the snapshot rate.
        ctx.request_repaint_after(std::time::Duration::from_millis(100));
    }
}

/// Writes the window's pixels as a PNG.
fn write_png(path: &Path, image: &egui::ColorImage) -> anyhow::Result<()> {
    let [width, height] = image.resolution();
    let rgba: Vec<u8> = image.pixels().iter().flat_map(|c| c.to_array()).collect();
    let buffer = image::RgbaImage::from_raw(width as u32, height as u32, rgba)
        .ok_or_else(|| anyhow!("the screenshot's size does not match its pixels"))?;
    let mut png = Vec::new();
    buffer
        .write_to(&mut std::io::Cursor::new(&mut png), image::ImageFormat::Png)
        .context("cannot encode the screenshot")?;
    write_atomic(path, &png, Overwrite::Replace)
        .with_context(|| format!("cannot write {}", path.display()))?;
    eprintln!("screenshot {} ({width}×{height})", path.display());
    Ok(())
}
