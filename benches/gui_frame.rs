//! The operator's window's frame time with the simulated yard live: the default scenario with the
//! Marvelmind system and both ceiling cameras at 540p in real time on its own thread, its
//! snapshots (with the detail) through the GUI's snapshot slot, and the window — the Cameras view,
//! both previews and their masks visible — drawn at 60 Hz into a 1280×800 screen by
//! [`YardmasterApp::frame`]: egui's pass and the tessellation of its shapes, what eframe does on
//! the CPU before it hands the meshes to OpenGL (the GPU's part is not in this figure).
//!
//! ```sh
//! cargo bench --bench gui_frame                  # a minute of frames, p50/p95/max
//! cargo bench --bench gui_frame -- --seconds 10  # shorter
//! ```
//!
//! Not a criterion bench: the figure is the spread of single frames fed live snapshots, not the
//! mean of a repeated call. The comparison, measured in the same run after it for a sixth as long,
//! is the window with the map in the middle instead of the previews.

use std::sync::Arc;
use std::sync::atomic::{AtomicBool, Ordering};

use yardmaster::gui::app::{CentralView, GuiSource, YardmasterApp};
use yardmaster::gui::{SnapshotSlot, gui_link};
use yardmaster::plan::builtin_layout;
use yardmaster::runtime::camera::CameraOptions;
use yardmaster::runtime::{Observer, RuntimeSnapshot, SimRunOptions, run_simulated};
use yardmaster::sim::{BUILTIN_SCENARIOS, BUILTIN_WORLDS, Scenario, World};
use yardmaster::time::{Clock, Duration, MonotonicClock};

/// The window's size, points.
const SCREEN: [f32; 2] = [1280.0, 800.0];
/// The frame period of a 60 Hz display.
const FRAME: Duration = Duration::from_ns(16_666_667);
/// 540p: a quarter of the cameras' 4K.
const CAMERA_SCALE: f64 = 0.25;
/// How long the cameras' training may take before the first preview.
const WARM_UP_LIMIT: Duration = Duration::from_ms(600_000);

/// The GUI's observer: every snapshot, with the detail, into the slot (the newest wins).
struct SlotObserver {
    slot: SnapshotSlot,
}

impl Observer for SlotObserver {
    fn wants_detail(&self) -> bool {
        true
    }

    fn snapshot(&mut self, snapshot: &RuntimeSnapshot) {
        self.slot.publish(Arc::new(snapshot.clone()));
    }
}

fn seconds_asked() -> f64 {
    let args: Vec<String> = std::env::args().collect();
    args.iter()
        .position(|a| a == "--seconds")
        .and_then(|i| args.get(i + 1))
        .and_then(|s| s.parse().ok())
        .unwrap_or(60.0)
}

fn percentile(sorted_ms: &[f64], p: usize) -> f64 {
    sorted_ms
        .get((sorted_ms.len() * p / 100).min(sorted_ms.len().saturating_sub(1)))
        .copied()
        .unwrap_or(f64::NAN)
}

fn main() -> Result<(), Box<dyn std::error::Error>> {
    let seconds = seconds_asked();
    let name = "default";
    let (_, text) = BUILTIN_SCENARIOS
        .iter()
        .find(|(n, _)| *n == name)
        .ok_or("no default scenario")?;
    let scenario = Scenario::parse(name, text)?;
    let graph = Arc::new(builtin_layout(&scenario.layout).ok_or("no built-in plan")??);
    let resolved = scenario.resolve(&graph)?;
    let (_, world_text) = BUILTIN_WORLDS
        .iter()
        .find(|(n, _)| *n == scenario.world)
        .ok_or("no world")?;
    let world = World::parse(&scenario.world, world_text)?;
    let stop = Arc::new(AtomicBool::new(false));
    let options = SimRunOptions {
        seed: 1,
        duration_s: None,
        realtime: true,
        scale: 32.0,
        scenario_name: name.to_owned(),
        marvelmind: true,
        camera: Some(CameraOptions {
            scale: CAMERA_SCALE,
            ..CameraOptions::default()
        }),
        link_cut: None,
        fusion: yardmaster::fusion::FusionConfig::default(),
        record: None,
        stop: Some(Arc::clone(&stop)),
        operated: false,
        recordings: None,
    };
    let (gui, runtime) = gui_link();
    let mut app = YardmasterApp::new(
        GuiSource::Simulated {
            scenario: name.to_owned(),
        },
        Arc::clone(&graph),
        gui,
    );
    app.ui.central = CentralView::Cameras;
    app.ui.cameras.mask = true;
    let wall = MonotonicClock::start();
    let frames_ms = std::thread::scope(|scope| {
        let run = scope.spawn(|| {
            let mut observer = SlotObserver {
                slot: runtime.snapshots.clone(),
            };
            run_simulated(graph, &resolved, &world, &options, &mut observer)
        });
        let ctx = egui::Context::default();
        let draw = |app: &mut YardmasterApp| {
            let input = egui::RawInput {
                screen_rect: Some(egui::Rect::from_min_size(
                    egui::Pos2::ZERO,
                    egui::Vec2::from(SCREEN),
                )),
                ..egui::RawInput::default()
            };
            let start = wall.now();
            let mut output = ctx.run_ui(input, |ui| app.frame(ui));
            let meshes = ctx.tessellate(output.shapes, output.pixels_per_point);
            std::hint::black_box(meshes);
            // The textures' uploads are the renderer's (not measured here).
            output.textures_delta.clear();
            (wall.now() - start).as_ms_f64()
        };
        // The cameras train before the run's time 0: wait for their first previews.
        let warm_up = wall.now();
        while app
            .state
            .detail
            .as_ref()
            .is_none_or(|d| d.cameras.iter().all(|c| c.preview.pixels.is_empty()))
            && wall.now() - warm_up < WARM_UP_LIMIT
            && !run.is_finished()
        {
            draw(&mut app);
            std::thread::sleep(std::time::Duration::from_millis(50));
        }
        let seen_before = app.state.snapshots_seen;
        let uploads_before = app.ui.cameras.uploads();
        let start = wall.now();
        let mut next = start;
        let mut frames_ms = Vec::new();
        while (wall.now() - start).as_secs_f64() < seconds && !run.is_finished() {
            frames_ms.push(draw(&mut app));
            next = next + FRAME;
            let ahead = next - wall.now();
            if ahead.ns > 0 {
                std::thread::sleep(std::time::Duration::from_nanos(ahead.ns.unsigned_abs()));
            }
        }
        let elapsed_s = (wall.now() - start).as_secs_f64();
        // The comparison in the same run: the map instead of the previews, a sixth as long.
        app.ui.central = CentralView::Map;
        let map_start = wall.now();
        let mut map_ms = Vec::new();
        while (wall.now() - map_start).as_secs_f64() < seconds / 6.0 && !run.is_finished() {
            map_ms.push(draw(&mut app));
            next = next + FRAME;
            let ahead = next - wall.now();
            if ahead.ns > 0 {
                std::thread::sleep(std::time::Duration::from_nanos(ahead.ns.unsigned_abs()));
            }
        }
        stop.store(true, Ordering::Relaxed);
        let run = run.join();
        println!(
            "{} frames over {elapsed_s:.1} s; {} snapshots taken ({:.1} Hz), {} preview textures \
             made; run: {}",
            frames_ms.len(),
            app.state.snapshots_seen - seen_before,
            (app.state.snapshots_seen - seen_before) as f64 / elapsed_s,
            app.ui.cameras.uploads() - uploads_before,
            match &run {
                Ok(Ok(r)) => format!("{:.1} s simulated", r.report.sim_duration_s),
                Ok(Err(e)) => format!("failed: {e}"),
                Err(_) => "panicked".to_owned(),
            }
        );
        (frames_ms, map_ms)
    });
    let (mut sorted, mut map) = frames_ms;
    sorted.sort_by(f64::total_cmp);
    map.sort_by(f64::total_cmp);
    let camera_names: Vec<String> = app
        .state
        .detail
        .as_ref()
        .map(|d| {
            d.cameras
                .iter()
                .map(|c| format!("{} {}×{}", c.name, c.preview.width_px, c.preview.height_px))
                .collect()
        })
        .unwrap_or_default();
    println!("previews: {}", camera_names.join(", "));
    println!(
        "frame time (egui pass + tessellation), ms: p50 {:.2}  p95 {:.2}  p99 {:.2}  max {:.2}",
        percentile(&sorted, 50),
        percentile(&sorted, 95),
        percentile(&sorted, 99),
        sorted.last().copied().unwrap_or(f64::NAN),
    );
    println!(
        "the map instead, {} frames, ms: p50 {:.2}  p95 {:.2}; cameras / map at p95: {:.2}",
        map.len(),
        percentile(&map, 50),
        percentile(&map, 95),
        percentile(&sorted, 95) / percentile(&map, 95),
    );
    Ok(())
}
