//! The camera pipeline's stages on a rendered 4K MJPEG frame of the default scenario, one at a
//! time: the decode, the coarse foreground, the blobs, the full-resolution refinement of one blob,
//! the silhouette location of one blob, and the whole frame after the decode.

#![allow(
    clippy::unwrap_used,
    reason = "a bench fails loudly on the first surprise"
)]

use std::hint::black_box;
use std::sync::Arc;

use criterion::{Criterion, criterion_group, criterion_main};
use yardmaster::plan::builtin_layout;
use yardmaster::runtime::ClosedLoop;
use yardmaster::runtime::camera::sim_cameras;
use yardmaster::sim::frames::{LOCO_BOTTOM_MM, LOCO_WIDTH_MM, LocoBody};
use yardmaster::sim::{BUILTIN_SCENARIOS, BUILTIN_WORLDS, Scenario, World};
use yardmaster::time::{Duration, Timestamp};
use yardmaster::vision::detect::background::{
    FastBackground, FastBackgroundOptions, SoftMembership,
};
use yardmaster::vision::detect::blobs::{Mask, components};
use yardmaster::vision::detect::pipeline::NoStageClock;
use yardmaster::vision::detect::position::{BodyBox, locate_body};
use yardmaster::vision::jpeg::encode::encode_mjpeg;
use yardmaster::vision::jpeg::{DecodeScale, DecoderKind, GrayDecoder};

fn stages(c: &mut Criterion) {
    let (_, text) = BUILTIN_SCENARIOS
        .iter()
        .find(|(n, _)| *n == "default")
        .unwrap();
    let scenario = Scenario::parse("default", text).unwrap();
    let graph = Arc::new(builtin_layout(&scenario.layout).unwrap().unwrap());
    let resolved = scenario.resolve(&graph).unwrap();
    let world = World::parse("test-field", BUILTIN_WORLDS[0].1).unwrap();
    let (mut cameras, wagons) = sim_cameras(&graph, &resolved, &world, 1.0, 1).unwrap();
    let camera = &mut cameras[1];

    let training = camera.pipeline.config().background.training_frames;
    let mut background =
        FastBackground::new(3840, 2160, FastBackgroundOptions::default(), None).unwrap();
    for k in 0..training {
        let t = Timestamp::ZERO - Duration::from_ms(33) * i64::from(training - k);
        let frame = camera.renderer.render_gray(t, u64::from(k), &[], &wagons);
        camera
            .pipeline
            .process(&frame, t, &[], &mut NoStageClock)
            .unwrap();
        background.apply(&frame, &[]).unwrap();
    }
    let mut yard = ClosedLoop::new(Arc::clone(&graph), &resolved, 1, None).unwrap();
    let t = Timestamp::from_ms(1000);
    yard.advance_to(t, &mut Vec::new());
    let specs: Vec<_> = resolved.locos.iter().map(|l| l.spec.clone()).collect();
    let bodies: Vec<LocoBody> = yard
        .truth_now()
        .iter()
        .map(|s| LocoBody::from_truth(s, specs.iter().find(|p| p.id == s.loco).unwrap()))
        .collect();
    let rgb = camera.renderer.render_rgb(t, 99, &bodies, &wagons);
    let jpeg = encode_mjpeg(&rgb, 85).unwrap();
    let frame = camera.decoder.decode(&jpeg, DecodeScale::Full).unwrap();

    let mut group = c.benchmark_group("camera_stages_4k");
    group.sample_size(20);
    // Every decoder this build has (turbojpeg with `--features turbojpeg`), on the same frame.
    for kind in DecoderKind::built() {
        let mut decoder = GrayDecoder::new(kind).unwrap();
        group.bench_function(format!("decode_gray_{kind}"), |b| {
            let mut out = frame.clone();
            b.iter(|| {
                decoder
                    .decode_into(black_box(&jpeg), DecodeScale::Full, &mut out)
                    .unwrap()
            });
        });
    }
    group.bench_function("foreground_coarse", |b| {
        b.iter(|| {
            background.apply(black_box(&frame), &[]).unwrap();
        });
    });
    let mask = background.mask();
    let (cols, rows) = (mask.cells().width(), mask.cells().height());
    let cells = mask.cells().as_slice().to_vec();
    group.bench_function("blobs_open_close_components", |b| {
        b.iter(|| {
            let m = Mask::from_data(cols, rows, black_box(cells.clone()))
                .unwrap()
                .open(1)
                .close(1);
            black_box(components(&m));
        });
    });
    let blobs = components(&Mask::from_data(cols, rows, cells.clone()).unwrap());
    let largest = blobs.iter().max_by_key(|b| b.area_cells).unwrap();
    let step = mask.step_px();
    let rect = yardmaster::vision::detect::background::PixelRect {
        x_px: largest.bbox.x_min as u32 * step,
        y_px: largest.bbox.y_min as u32 * step,
        width_px: (largest.bbox.width_cells() as u32 + 1) * step,
        height_px: (largest.bbox.height_cells() as u32 + 1) * step,
    };
    let mut membership = SoftMembership::default();
    group.bench_function("refine_one_blob", |b| {
        b.iter(|| {
            background
                .foreground_in(black_box(&frame), rect, &mut membership)
                .unwrap();
        });
    });
    let config = camera.pipeline.config().clone();
    let body = BodyBox {
        length_mm: 420.0,
        width_mm: LOCO_WIDTH_MM,
        bottom_mm: LOCO_BOTTOM_MM,
        top_mm: 150.0,
    };
    let centroid = [
        largest.shape.centroid[0] * f64::from(step),
        largest.shape.centroid[1] * f64::from(step),
    ];
    group.bench_function("locate_one_body", |b| {
        b.iter(|| {
            black_box(locate_body(
                &config.model,
                &config.pose,
                &body,
                black_box(centroid),
                std::f64::consts::PI,
                None,
            ))
        });
    });
    group.bench_function("pipeline_after_decode", |b| {
        let mut k = 0;
        b.iter(|| {
            k += 1;
            camera
                .pipeline
                .process(
                    black_box(&frame),
                    t + Duration::from_ms(k),
                    &[],
                    &mut NoStageClock,
                )
                .unwrap()
        });
    });
    group.finish();
}

criterion_group!(benches, stages);
criterion_main!(benches);
