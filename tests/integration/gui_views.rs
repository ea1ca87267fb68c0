//! The GUI's Cameras and Health views driven headless (egui_kittest, by label), and the detail a
//! simulated run gives an observer that wants it: the cameras' previews and the systems' health
//! filled, and the run's fused states the same as unobserved.

#![allow(
    clippy::unwrap_used,
    reason = "a test fails loudly on the first surprise"
)]

use std::sync::{Arc, OnceLock};

use egui::Color32;
use egui_kittest::Harness;
use egui_kittest::kittest::Queryable;
use yardmaster::gui::state::YardState;
use yardmaster::gui::views::cameras::{self, CamerasView, NO_CAMERA};
use yardmaster::gui::views::{health, palette};
use yardmaster::gui::{GuiCommand, GuiReply};
use yardmaster::measure::LocoId;
use yardmaster::plan::builtin_layout;
use yardmaster::runtime::camera::CameraOptions;
use yardmaster::runtime::control::RecordingChange;
use yardmaster::runtime::snapshot::{
    BlobMark, CalibrationAge, CalibrationFile, CameraDetail, GrayPreview, LinkState, LocoDetail,
    SnapshotDetail, SystemHealth,
};
use yardmaster::runtime::{
    Observer, RuntimeSnapshot, SimRun, SimRunOptions, Unobserved, run_simulated,
};
use yardmaster::sim::{BUILTIN_SCENARIOS, BUILTIN_WORLDS, Scenario, World};
use yardmaster::time::{Duration, Timestamp};

/// A state holding one snapshot at `t_s` with `detail`.
fn state_with(t_s: i64, detail: SnapshotDetail) -> YardState {
    let mut state = YardState::default();
    state.take_snapshot(Arc::new(RuntimeSnapshot {
        t: Timestamp::from_ms(t_s * 1000),
        end: Timestamp::from_ms(60_000),
        moves_total: 2,
        moves_completed: 0,
        truth: Vec::new(),
        bridges: Vec::new(),
        detail: Some(Arc::new(detail)),
    }));
    state
}

fn loco(id: u16, name: &str, link: LinkState, silence_ms: i64) -> LocoDetail {
    LocoDetail {
        loco: LocoId(id),
        name: name.to_owned(),
        length_mm: 420.0,
        width_mm: 110.0,
        order: None,
        move_index: None,
        cancelling: false,
        destination: None,
        ato: None,
        speed_mm_per_s: None,
        end_of_authority: None,
        to_go_mm: None,
        last_stop_error_mm: None,
        link,
        round_trip: Some(Duration::from_ms(3)),
        longest_silence: Duration::from_ms(silence_ms),
    }
}

/// The Health view of `state` under egui_kittest, with the commands it sends beside it;
/// `recordable` as for a running yard (not a replay).
fn health_view<'a>(
    state: YardState,
    recordable: bool,
) -> Harness<'a, (YardState, Vec<GuiCommand>)> {
    Harness::new_ui_state(
        move |ui, (state, commands): &mut (YardState, Vec<GuiCommand>)| {
            health::show(ui, state, recordable, commands);
        },
        (state, Vec::new()),
    )
}

/// The colours the frame painted `text` in (every text shape whose whole text it is).
fn text_colours(output: &egui::FullOutput, text: &str) -> Vec<Color32> {
    fn walk(shape: &egui::Shape, text: &str, out: &mut Vec<Color32>) {
        match shape {
            egui::Shape::Vec(shapes) => shapes.iter().for_each(|s| walk(s, text, out)),
            egui::Shape::Text(t) if t.galley.job.text == text => {
                out.extend(t.galley.job.sections.iter().map(|s| s.format.color));
                out.extend(t.override_text_color);
            }
            _ => {}
        }
    }
    let mut out = Vec::new();
    for clipped in &output.shapes {
        walk(&clipped.shape, text, &mut out);
    }
    out
}

#[test]
fn the_health_view_shows_a_link_loss_highlighted() {
    let detail = SnapshotDetail {
        locos: vec![
            loco(1, "loco-1", LinkState::Up, 60),
            loco(2, "loco-2", LinkState::Down, 2400),
        ],
        health: vec![
            SystemHealth {
                system: "marvelmind".to_owned(),
                fixes: 812,
                rate_hz: 15.8,
                longest_gap: Duration::from_ms(180),
                latency: Some(Duration::from_ms(110)),
                rejections: vec![("jump".to_owned(), 4), ("no_fix".to_owned(), 0)],
                warning: None,
            },
            SystemHealth {
                system: "camera".to_owned(),
                fixes: 300,
                rate_hz: 0.0,
                longest_gap: Duration::from_ms(2300),
                latency: Some(Duration::from_ms(40)),
                rejections: vec![("gated".to_owned(), 2)],
                warning: Some("no fix for 2.3 s (the last captured at 9.7 s)".to_owned()),
            },
        ],
        recording: Some("recordings/run.mcap".to_owned()),
        ..SnapshotDetail::default()
    };
    let mut harness = health_view(state_with(12, detail), true);
    harness.run();
    harness.get_by_label("link down");
    harness.get_by_label("link up");
    harness.get_by_label("2400 ms");
    // Both links' round trip, 3 ms: to the hundredth below 10 ms.
    assert_eq!(harness.query_all_by_label("3.00 ms").count(), 2);
    assert_eq!(health::round_trip_text(Duration::from_ms(250)), "250 ms");
    harness.get_by_label("jump 4");
    harness.get_by_label("gated 2");
    harness.get_by_label("camera: no fix for 2.3 s (the last captured at 9.7 s)");
    harness.get_by_label("recording to recordings/run.mcap");
    harness.get_by_label(health::STOP_RECORDING_LABEL).click();
    harness.run();
    assert_eq!(harness.state().1, vec![GuiCommand::Record(false)]);
    let down = text_colours(harness.output(), "link down");
    assert!(!down.is_empty(), "\"link down\" was not painted");
    assert!(down.iter().all(|c| *c == palette::WARNING), "{down:?}");
    let up = text_colours(harness.output(), "link up");
    assert!(up.iter().all(|c| *c == palette::GOOD), "{up:?}");
    let warned = text_colours(
        harness.output(),
        "camera: no fix for 2.3 s (the last captured at 9.7 s)",
    );
    assert!(warned.iter().all(|c| *c == palette::WARNING) && !warned.is_empty());
}

/// Health lists the calibration files with their ages, one older than a month or of an unknown
/// age in the warning colour.
#[test]
fn health_shows_the_calibration_files_age_and_highlights_the_old_ones() {
    let day = Duration::from_ms(86_400_000);
    let file = |name: &str, age| CalibrationFile {
        name: name.to_owned(),
        age,
    };
    let detail = SnapshotDetail {
        calibration: vec![
            file(
                "marvelmind.toml",
                CalibrationAge::Since(Duration::from_ms(3 * 86_400_000)),
            ),
            file(
                "calibration/ceiling-west.toml",
                CalibrationAge::Since(Duration::from_ns(40 * day.ns)),
            ),
            file(
                "calibration/ceiling-east.toml",
                CalibrationAge::Unknown("no such file".to_owned()),
            ),
            file("calibration/sim.toml", CalibrationAge::BuiltIn),
        ],
        ..SnapshotDetail::default()
    };
    let mut harness = health_view(state_with(12, detail), true);
    harness.run();
    let fresh = "marvelmind.toml: 3 days old";
    let old = "calibration/ceiling-west.toml: 40 days old";
    let unknown = "calibration/ceiling-east.toml: age unknown (no such file)";
    harness.get_by_label(fresh);
    harness.get_by_label("calibration/sim.toml: built in (the simulated yard's)");
    for warned in [old, unknown] {
        let colours = text_colours(harness.output(), warned);
        assert!(!colours.is_empty() && colours.iter().all(|c| *c == palette::WARNING));
    }
    assert!(
        text_colours(harness.output(), fresh)
            .iter()
            .all(|c| *c != palette::WARNING)
    );
    assert_eq!(
        health::calibration_age_text(&CalibrationAge::Since(Duration::from_ms(150_000))),
        "2 min old"
    );
    assert_eq!(
        health::calibration_age_text(&CalibrationAge::Since(Duration::from_ms(5 * 3_600_000))),
        "5 h old"
    );
}

/// Not recording, the Health view offers Record, which asks the backend to start, and shows the
/// backend's answer; a replay offers neither button.
#[test]
fn health_offers_record_and_shows_the_answer_but_not_in_a_replay() {
    let mut state = state_with(12, SnapshotDetail::default());
    state.take_reply(GuiReply::Recording(Ok(RecordingChange::Finished {
        file: "recordings/sim-001.mcap".to_owned(),
    })));
    let mut harness = health_view(state.clone(), true);
    harness.run();
    harness.get_by_label("not recording");
    harness.get_by_label("recorded recordings/sim-001.mcap");
    harness.get_by_label(health::RECORD_LABEL).click();
    harness.run();
    assert_eq!(harness.state().1, vec![GuiCommand::Record(true)]);

    let replay = health_view(state, false);
    assert!(replay.query_by_label(health::RECORD_LABEL).is_none());
    assert!(
        replay
            .query_by_label("recorded recordings/sim-001.mcap")
            .is_none()
    );
    // A replay names the file it replays, not as a recording under way.
    let replaying = state_with(
        12,
        SnapshotDetail {
            recording: Some("runs/a.mcap".to_owned()),
            ..SnapshotDetail::default()
        },
    );
    let replaying = health_view(replaying, false);
    replaying.get_by_label("replaying runs/a.mcap");
    assert!(
        replaying
            .query_by_label(health::STOP_RECORDING_LABEL)
            .is_none()
    );
}

/// A camera's detail with a `width_px` × `height_px` frame previewed at half size, one blob
/// fixed as loco 1 and one not.
fn camera(name: &str, rate_hz: f64, frames: u64) -> CameraDetail {
    let (width_px, height_px) = (960, 540);
    let preview = |value: u8| GrayPreview {
        width_px: width_px / 2,
        height_px: height_px / 2,
        scale: 0.5,
        pixels: vec![value; (width_px / 2 * height_px / 2) as usize],
    };
    CameraDetail {
        name: name.to_owned(),
        preview: preview(120),
        mask: Some(preview(255)),
        blobs: vec![
            BlobMark {
                rect_px: [100, 200, 80, 40],
                centroid_px: [140.0, 220.0],
                loco: Some(LocoId(1)),
                fixed: true,
            },
            BlobMark {
                rect_px: [600, 300, 30, 30],
                centroid_px: [615.0, 315.0],
                loco: None,
                fixed: false,
            },
        ],
        width_px,
        height_px,
        frames,
        dropped: 0,
        rate_hz,
        processing: Duration::from_ms(7),
    }
}

#[test]
fn the_cameras_view_shows_both_cameras_their_rates_and_uploads_a_frame_once() {
    let detail = SnapshotDetail {
        cameras: vec![
            camera("ceiling-west", 25.0, 100),
            camera("ceiling-east", 24.5, 98),
        ],
        ..SnapshotDetail::default()
    };
    let mut harness = Harness::builder()
        .with_size([1280.0, 800.0])
        .build_ui_state(
            |ui, (state, view): &mut (YardState, CamerasView)| cameras::show(ui, state, view),
            (state_with(4, detail.clone()), CamerasView::default()),
        );
    harness.run();
    harness.get_by_label("ceiling-west");
    harness.get_by_label("ceiling-east");
    let west = cameras::figures(&detail.cameras[0]);
    assert!(west.starts_with("25.0 Hz · 960 × 540 px · 100 frames, 0 dropped · 7.0 ms"));
    harness.get_by_label(&west);
    harness.get_by_label(&cameras::figures(&detail.cameras[1]));
    assert!(cameras::figures(&detail.cameras[1]).starts_with("24.5 Hz"));
    assert_eq!(harness.state().1.uploads(), 2, "one texture per camera");
    // The same frames again: no new texture; the mask shown: one more per camera.
    harness.run();
    assert_eq!(harness.state().1.uploads(), 2);
    harness.get_by_label(cameras::MASK_LABEL).click();
    harness.run();
    assert!(harness.state().1.mask);
    assert_eq!(harness.state().1.uploads(), 4);
    // A newer frame of one camera: its frame and mask again.
    let mut newer = detail;
    newer.cameras[0].frames = 101;
    harness.state_mut().0 = state_with(5, newer);
    harness.run();
    assert_eq!(harness.state().1.uploads(), 6);
}

#[test]
fn the_cameras_view_says_when_there_is_no_camera() {
    let mut harness = Harness::new_ui_state(
        |ui, (state, view): &mut (YardState, CamerasView)| cameras::show(ui, state, view),
        (
            state_with(1, SnapshotDetail::default()),
            CamerasView::default(),
        ),
    );
    harness.run();
    harness.get_by_label(NO_CAMERA);
}

/// What an observer that wants the detail kept of a run: the newest detail, and what the
/// previews showed over the run (kept as counts: the previews themselves are large).
#[derive(Default)]
struct DetailObserver {
    snapshots: usize,
    with_detail: usize,
    last: Option<Arc<SnapshotDetail>>,
    /// Snapshots in which a camera's preview had a blob that became a fix, and a mask with
    /// foreground.
    fixed_blobs: usize,
    masks_with_foreground: usize,
}

impl Observer for DetailObserver {
    fn wants_detail(&self) -> bool {
        true
    }

    fn snapshot(&mut self, snapshot: &RuntimeSnapshot) {
        self.snapshots += 1;
        let Some(detail) = &snapshot.detail else {
            return;
        };
        self.with_detail += 1;
        for c in &detail.cameras {
            self.fixed_blobs += usize::from(c.blobs.iter().any(|b| b.fixed));
            self.masks_with_foreground +=
                usize::from(c.mask.as_ref().is_some_and(|m| m.pixels.contains(&255)));
        }
        self.last = Some(Arc::clone(detail));
    }
}

/// The tiny switch for 8 s with the Marvelmind system and both cameras at 270p.
fn tiny_run(observer: &mut dyn Observer) -> SimRun {
    let name = "tiny-switch";
    let (_, text) = BUILTIN_SCENARIOS.iter().find(|(n, _)| *n == name).unwrap();
    let scenario = Scenario::parse(name, text).unwrap();
    let graph = Arc::new(builtin_layout(&scenario.layout).unwrap().unwrap());
    let resolved = scenario.resolve(&graph).unwrap();
    let (_, world_text) = BUILTIN_WORLDS
        .iter()
        .find(|(n, _)| *n == scenario.world)
        .unwrap();
    let world = World::parse(&scenario.world, world_text).unwrap();
    let options = SimRunOptions {
        seed: 11,
        duration_s: Some(8.0),
        realtime: false,
        scale: 32.0,
        scenario_name: name.to_owned(),
        marvelmind: true,
        camera: Some(CameraOptions {
            scale: 0.125,
            ..CameraOptions::default()
        }),
        link_cut: None,
        fusion: yardmaster::fusion::FusionConfig::default(),
        record: None,
        stop: None,
        operated: false,
        recordings: None,
    };
    run_simulated(graph, &resolved, &world, &options, observer).unwrap()
}

fn observed_run() -> &'static (SimRun, DetailObserver) {
    static RUN: OnceLock<(SimRun, DetailObserver)> = OnceLock::new();
    RUN.get_or_init(|| {
        let mut observer = DetailObserver::default();
        let run = tiny_run(&mut observer);
        (run, observer)
    })
}

#[test]
fn an_observer_that_wants_the_detail_gets_the_cameras_previews_and_the_systems_health() {
    let (_, observer) = observed_run();
    assert_eq!(observer.snapshots, 80, "10 Hz for 8 s");
    assert_eq!(observer.with_detail, observer.snapshots);
    let detail = observer.last.as_ref().unwrap();
    let mut names: Vec<&str> = detail.cameras.iter().map(|c| c.name.as_str()).collect();
    names.sort_unstable();
    assert_eq!(names, ["ceiling-east", "ceiling-west"]);
    for c in &detail.cameras {
        // 480 × 270 is at most 480 wide already: the preview is the frame.
        assert_eq!((c.width_px, c.height_px), (480, 270), "{}", c.name);
        let p = &c.preview;
        assert_eq!((p.width_px, p.height_px, p.scale), (480, 270, 1.0));
        assert_eq!(p.pixels.len(), 480 * 270);
        let mask = c.mask.as_ref().unwrap();
        assert_eq!((mask.width_px, mask.height_px), (480, 270));
        assert!(mask.pixels.iter().all(|&m| m == 0 || m == 255));
        // A frame every 40 ms of the 8 s (the first once the truth has a sample).
        assert_eq!((c.frames, c.dropped), (200, 0), "{}", c.name);
        assert!((c.rate_hz - 25.0).abs() < 1e-6, "{}: {}", c.name, c.rate_hz);
        assert!(c.processing > Duration::default(), "{}", c.name);
    }
    assert!(observer.fixed_blobs > 0, "no preview had a blob fixed");
    assert!(observer.masks_with_foreground > 0, "no mask had foreground");
    let systems: Vec<&str> = detail.health.iter().map(|h| h.system.as_str()).collect();
    assert_eq!(systems, ["marvelmind", "camera", "fused"]);
    for h in &detail.health {
        assert!(h.fixes > 0 && h.rate_hz > 0.0, "{h:?}");
        assert!(h.latency.is_some(), "{h:?}");
        assert!(h.longest_gap > Duration::default(), "{h:?}");
        assert!(!h.rejections.is_empty(), "{h:?}");
    }
    let fused = &detail.health[2];
    assert_eq!(fused.warning, None);
    // One locomotive, its fused state every 10 ms.
    assert!((fused.rate_hz - 100.0).abs() < 1.0, "{fused:?}");
}

#[test]
fn the_guis_observer_does_not_change_the_fused_states() {
    let (observed, _) = observed_run();
    let unobserved = tiny_run(&mut Unobserved);
    assert!(!observed.fused.is_empty());
    assert_eq!(observed.fused, unobserved.fused);
    // Exactly: the debug text tells -0 from 0 and every float to its last bit.
    assert_eq!(
        format!("{:?}", observed.fused),
        format!("{:?}", unobserved.fused)
    );
    assert_eq!(observed.camera_measurements, unobserved.camera_measurements);
}
