//! The ceiling cameras in the simulated run: rendered frames through the calibrated pipeline,
//! against the simulated truth; lighting drift; the fast background model against the reference
//! Gaussian mixture on the same rendered frames.

#![allow(
    clippy::unwrap_used,
    reason = "a test fails loudly on the first surprise"
)]

use std::sync::{Arc, OnceLock};

use yardmaster::measure::MeasurementKind;
use yardmaster::plan::{TrackGraph, builtin_layout};
use yardmaster::runtime::camera::{CameraMode, CameraOptions, SimCamera, sim_cameras};
use yardmaster::runtime::{ClosedLoop, SimRun};
use yardmaster::sim::frames::{
    FrameOptions, LOCO_BOTTOM_MM, LOCO_WIDTH_MM, LocoBody, WagonBody, YardFrameRenderer,
    scaled_camera,
};
use yardmaster::sim::render::PlateTexture;
use yardmaster::sim::{
    BUILTIN_SCENARIOS, BUILTIN_WORLDS, ResolvedScenario, Scenario, TruthSample, World,
};
use yardmaster::stats::series::TruthIndex;
use yardmaster::time::{Duration, Timestamp};
use yardmaster::vision::detect::blobs::{Mask, components};
use yardmaster::vision::detect::foreground::{ForegroundDetector, ForegroundDetectorOptions};
use yardmaster::vision::detect::pipeline::{BlobKind, NoStageClock};

/// The simulated seconds of the accuracy run: both locomotives drive, through switches, in both
/// cameras and across their overlap.
const ACCURACY_RUN_S: f64 = 30.0;

struct Setup {
    graph: Arc<TrackGraph>,
    scenario: ResolvedScenario,
    world: World,
}

fn setup() -> &'static Setup {
    static SETUP: OnceLock<Setup> = OnceLock::new();
    SETUP.get_or_init(|| {
        let (_, text) = BUILTIN_SCENARIOS
            .iter()
            .find(|(n, _)| *n == "default")
            .unwrap();
        let scenario = Scenario::parse("default", text).unwrap();
        let graph = Arc::new(builtin_layout(&scenario.layout).unwrap().unwrap());
        let resolved = scenario.resolve(&graph).unwrap();
        let world = World::parse("test-field", BUILTIN_WORLDS[0].1).unwrap();
        Setup {
            graph,
            scenario: resolved,
            world,
        }
    })
}

fn accuracy_run() -> &'static SimRun {
    static RUN: OnceLock<SimRun> = OnceLock::new();
    RUN.get_or_init(|| {
        let s = setup();
        let options = yardmaster::runtime::SimRunOptions {
            seed: 1,
            duration_s: Some(ACCURACY_RUN_S),
            realtime: false,
            scale: 32.0,
            scenario_name: "default".into(),
            marvelmind: false,
            camera: Some(CameraOptions::default()),
            link_cut: None,
            fusion: yardmaster::fusion::FusionConfig::default(),
            record: None,
            stop: None,
            operated: false,
            recordings: None,
        };
        yardmaster::runtime::run_simulated(
            Arc::clone(&s.graph),
            &s.scenario,
            &s.world,
            &options,
            &mut yardmaster::runtime::Unobserved,
        )
        .unwrap()
    })
}

/// Whether every corner of the locomotive's box, with a margin, is inside the camera's image: in
/// view and not cut by the border.
fn fully_in_view(camera: &yardmaster::sim::world::TrueCamera, truth: &TruthSample) -> bool {
    let (model, pose) = (camera.model(), camera.pose());
    let margin_px = 4.0;
    let (sin, cos) = truth.front_heading_rad.sin_cos();
    let half = [230.0, LOCO_WIDTH_MM / 2.0 + 10.0];
    [-1.0, 1.0].iter().all(|&a| {
        [-1.0, 1.0].iter().all(|&b| {
            [LOCO_BOTTOM_MM, 150.0].iter().all(|&z| {
                let (dx, dy) = (a * half[0], b * half[1]);
                let p = [
                    truth.xy.x_mm + dx * cos - dy * sin,
                    truth.xy.y_mm + dx * sin + dy * cos,
                    z,
                ];
                pose.pixel_from_yard(&model, p).is_some_and(|[u, v]| {
                    u > margin_px
                        && v > margin_px
                        && u < f64::from(model.intrinsics.width_px) - margin_px
                        && v < f64::from(model.intrinsics.height_px) - margin_px
                })
            })
        })
    })
}

#[test]
fn rendered_frames_give_positions_within_the_targets() {
    let run = accuracy_run();
    let camera = &run.report.systems["camera"];
    println!("{}", serde_json::to_string(camera).unwrap());
    let lateral = camera.lateral_mm.unwrap();
    let along = camera.along_track_mm.unwrap();
    // The targets (the seed's cameras: 37 mm lateral).
    assert!(lateral.max <= 10.0, "lateral max {} mm", lateral.max);
    assert!(along.p95 <= 10.0, "along-track p95 {} mm", along.p95);
    // Two cameras at 25 Hz, each locomotive in at least one.
    assert!(camera.rate_hz.unwrap() >= 24.0, "{:?}", camera.rate_hz);
    assert_eq!(camera.dropped_frames, Some(0));
}

#[test]
fn no_detection_is_missed_while_a_locomotive_is_in_view() {
    let s = setup();
    let run = accuracy_run();
    let cameras: Vec<_> = s
        .world
        .cameras
        .iter()
        .map(|c| scaled_camera(c, CameraOptions::default().scale))
        .collect();
    // The pipeline's camera instances follow stitch.toml: the `from` camera (east) first.
    let instance_of = |id: &str| -> u8 {
        let calibration =
            yardmaster::runtime::calibration::CameraSetCalibration::builtin_sim().unwrap();
        calibration
            .cameras
            .iter()
            .position(|c| c.camera_id == id)
            .unwrap() as u8
    };
    let period = Duration::from_ms(40);
    let mut expected = 0;
    let mut missed = Vec::new();
    for frame in 1..(ACCURACY_RUN_S * 25.0) as i64 {
        let t = Timestamp::ZERO + period * frame;
        for truth in run.truth.iter().filter(|s| s.t == t) {
            for camera in &cameras {
                if !fully_in_view(camera, truth) {
                    continue;
                }
                expected += 1;
                let instance = instance_of(&camera.id);
                let seen = run.camera_measurements.iter().any(|m| {
                    m.t_capture == t && m.loco == truth.loco && m.sensor.instance == instance
                });
                if !seen {
                    missed.push((t.as_secs_f64(), truth.loco, camera.id.clone()));
                }
            }
        }
    }
    assert!(expected > 1000, "only {expected} views expected");
    assert!(
        missed.is_empty(),
        "{} of {expected} views missed, first {:?}",
        missed.len(),
        &missed[..missed.len().min(5)]
    );
}

#[test]
fn every_fix_is_the_right_locomotive_and_carries_a_covariance() {
    let run = accuracy_run();
    let truth = TruthIndex::new(&run.truth);
    assert!(!run.camera_measurements.is_empty());
    for m in &run.camera_measurements {
        m.check().unwrap();
        let MeasurementKind::Fix2d { xy, cov } = m.kind else {
            panic!("a camera gives fixes");
        };
        let at = truth.at(m.loco, m.t_capture).unwrap();
        let error = xy.distance_to(at.xy);
        assert!(error < 30.0, "{m:?}: {error} mm from the truth");
        let sigma = cov.xx_mm2.max(cov.yy_mm2).sqrt();
        assert!((0.5..10.0).contains(&sigma), "{cov:?}");
    }
}

fn training(camera: &mut SimCamera, wagons: &[WagonBody]) {
    let frames = camera.pipeline.config().background.training_frames;
    for k in 0..frames {
        let t = Timestamp::ZERO - Duration::from_ms(40) * i64::from(frames - k);
        let frame = camera.renderer.render_gray(t, u64::from(k), &[], wagons);
        camera
            .pipeline
            .process(&frame, t, &[], &mut NoStageClock)
            .unwrap();
    }
}

fn standing_locos(s: &Setup) -> Vec<LocoBody> {
    s.scenario
        .locos
        .iter()
        .map(|l| {
            let truth = TruthSample::standing(&s.graph, l.spec.id, l.start, Timestamp::ZERO);
            LocoBody::from_truth(&truth, &l.spec)
        })
        .collect()
}

#[test]
fn lighting_drift_makes_no_false_blob() {
    let s = setup();
    let scale = 0.125;
    let (mut cameras, wagons) = sim_cameras(&s.graph, &s.scenario, &s.world, scale, 7).unwrap();
    let plate = PlateTexture::of_plan(&s.graph, 7);
    let locos = standing_locos(s);
    let mut false_blobs = Vec::new();
    let mut frames = 0;
    for camera in &mut cameras {
        // Twice the default drift: ±20 % over the minutes, ±10 % across the plate.
        let options = FrameOptions {
            drift_amplitude: 0.2,
            gradient_amplitude: 0.1,
            seed: 7,
            ..FrameOptions::default()
        };
        let id = camera.renderer.camera().id.clone();
        let truth = s.world.cameras.iter().find(|c| c.id == id).unwrap();
        camera.renderer = YardFrameRenderer::new(truth, scale, &plate, options).unwrap();
        training(camera, &wagons);
        // Ten minutes of light, a frame every two seconds, the locomotives standing.
        for k in 0..300_i64 {
            let t = Timestamp::ZERO + Duration::from_ms(2000) * k;
            let frame = camera
                .renderer
                .render_gray(t, 1000 + k as u64, &locos, &wagons);
            let detections = camera
                .pipeline
                .process(&frame, t, &[], &mut NoStageClock)
                .unwrap();
            frames += 1;
            for blob in &detections.blobs {
                if matches!(blob.kind, BlobKind::Unknown) {
                    false_blobs.push((id.clone(), t.as_secs_f64(), blob.rough_xy));
                }
            }
            for fix in &detections.fixes {
                let start = locos.iter().find(|l| l.loco == fix.loco).unwrap().xy;
                assert!(fix.xy.distance_to(start) < 30.0, "{fix:?} at {t}");
            }
        }
    }
    assert_eq!(frames, 600);
    assert!(false_blobs.is_empty(), "false blobs: {false_blobs:?}");
}

/// The blobs of a binary mask as the pipeline would take them: opened and closed, at least
/// `min_area` cells; their centroids and areas `[x, y, area]`.
fn blob_centroids(width: usize, height: usize, cells: &[bool], min_area: usize) -> Vec<[f64; 3]> {
    let mask = Mask::from_data(width, height, cells.to_vec())
        .unwrap()
        .open(1)
        .close(1);
    components(&mask)
        .into_iter()
        .filter(|b| b.area_cells >= min_area)
        .map(|b| {
            [
                b.shape.centroid[0],
                b.shape.centroid[1],
                b.area_cells as f64,
            ]
        })
        .collect()
}

/// Frames of the rendered run on which the two background models are compared.
const COMPARED_FRAMES: i64 = 45;

#[test]
fn the_fast_model_and_the_reference_mixture_agree_on_a_rendered_run() {
    let s = setup();
    let scale = 0.125;
    let (mut cameras, wagons) = sim_cameras(&s.graph, &s.scenario, &s.world, scale, 3).unwrap();
    let camera = &mut cameras[1];
    let (w, h) = (
        camera.renderer.camera().width_px,
        camera.renderer.camera().height_px,
    );
    let mut reference =
        ForegroundDetector::new(w, h, ForegroundDetectorOptions::default()).unwrap();
    // Both learn the empty yard: the reference its 150 training frames, the fast model its 30.
    let reference_training = ForegroundDetectorOptions::default().num_training_frames;
    for k in 0..reference_training {
        let t = Timestamp::ZERO - Duration::from_ms(40) * i64::from(reference_training - k);
        let frame = camera.renderer.render_gray(t, u64::from(k), &[], &wagons);
        reference.apply(&frame).unwrap();
        if reference_training - k <= camera.pipeline.config().background.training_frames {
            camera
                .pipeline
                .process(&frame, t, &[], &mut NoStageClock)
                .unwrap();
        }
    }
    let specs: Vec<_> = s.scenario.locos.iter().map(|l| l.spec.clone()).collect();
    let mut yard = ClosedLoop::new(Arc::clone(&s.graph), &s.scenario, 3, None).unwrap();
    let mut truth = Vec::new();
    let mut compared = 0;
    let mut largest = 0.0_f64;
    // With MATLAB's semantics the reference absorbs a body that stands or creeps into its
    // background after 62 frames at its learning rate (see vision::detect::foreground's tests); the fast
    // model never learns under a locomotive. The comparison covers the frames before that.
    for k in 1..=COMPARED_FRAMES {
        let t = Timestamp::ZERO + Duration::from_ms(40) * k;
        yard.advance_to(t, &mut truth);
        let bodies: Vec<LocoBody> = yard
            .truth_now()
            .iter()
            .map(|sample| {
                LocoBody::from_truth(sample, specs.iter().find(|p| p.id == sample.loco).unwrap())
            })
            .collect();
        let frame = camera
            .renderer
            .render_gray(t, 500 + k as u64, &bodies, &wagons);
        let mask = reference.apply(&frame).unwrap();
        let detections = camera
            .pipeline
            .process(&frame, t, &[], &mut NoStageClock)
            .unwrap();
        let mixture = blob_centroids(w as usize, h as usize, mask.as_slice(), 20);
        let in_rect = |m: &[f64; 3], r: &yardmaster::vision::detect::background::PixelRect| {
            let grow = 5.0;
            m[0] >= f64::from(r.x_px) - grow
                && m[0] <= f64::from(r.x_px + r.width_px) + grow
                && m[1] >= f64::from(r.y_px) - grow
                && m[1] <= f64::from(r.y_px + r.height_px) + grow
        };
        // Every locomotive the fast model found, the reference found as the same object: its
        // blobs in the fast model's box (it may split a body where a face matches the plate) have
        // their joint centroid within half a body's width (five pixels at this resolution: its
        // binary mask counts edge pixels whole and takes the shadows in; the fast model weighs
        // edges by coverage). The largest offset is printed.
        for blob in detections
            .blobs
            .iter()
            .filter(|b| matches!(b.kind, BlobKind::Loco(_)))
        {
            let pieces: Vec<&[f64; 3]> =
                mixture.iter().filter(|m| in_rect(m, &blob.rect)).collect();
            let mass: f64 = pieces.iter().map(|m| m[2]).sum();
            assert!(mass > 0.0, "frame {k}: the reference missed {blob:?}");
            let x = pieces.iter().map(|m| m[0] * m[2]).sum::<f64>() / mass;
            let y = pieces.iter().map(|m| m[1] * m[2]).sum::<f64>() / mass;
            let c = blob.centroid_px;
            let offset = (x - c[0]).hypot(y - c[1]);
            largest = largest.max(offset);
            assert!(offset < 5.0, "frame {k}: fast {c:?}, reference {mixture:?}");
            compared += 1;
        }
        // And the reference found nothing the fast model did not: each of its blobs (it may split
        // a body where a face matches the plate) lies in a box of the fast model's.
        for m in &mixture {
            let inside = detections.blobs.iter().any(|b| in_rect(m, &b.rect));
            assert!(
                inside,
                "frame {k}: reference {m:?}, fast {:?}",
                detections.blobs
            );
        }
    }
    println!("{compared} locomotive blobs compared, largest centroid offset {largest:.2} px");
    assert!(
        compared >= COMPARED_FRAMES as usize,
        "only {compared} locomotive blobs compared"
    );
}

#[test]
fn the_stitched_mode_reports_beside_the_per_camera_mode() {
    let s = setup();
    let options = yardmaster::runtime::SimRunOptions {
        seed: 2,
        duration_s: Some(8.0),
        realtime: false,
        scale: 32.0,
        scenario_name: "default".into(),
        marvelmind: false,
        camera: Some(CameraOptions {
            mode: CameraMode::Both,
            ..CameraOptions::default()
        }),
        link_cut: None,
        fusion: yardmaster::fusion::FusionConfig::default(),
        record: None,
        stop: None,
        operated: false,
        recordings: None,
    };
    let run = yardmaster::runtime::run_simulated(
        Arc::clone(&s.graph),
        &s.scenario,
        &s.world,
        &options,
        &mut yardmaster::runtime::Unobserved,
    )
    .unwrap();
    let per_camera = &run.report.systems["camera"];
    let stitched = &run.report.systems["camera_stitched"];
    println!(
        "per camera {}\nstitched {}",
        serde_json::to_string(per_camera).unwrap(),
        serde_json::to_string(stitched).unwrap()
    );
    assert!(stitched.samples > 100, "{stitched:?}");
    // The seed's way (the plate plane of the panorama) drifts with perspective; the silhouette
    // model does not.
    assert!(stitched.lateral_mm.unwrap().max > per_camera.lateral_mm.unwrap().max);
}
