//! What Foxglove reads from a recording (docs/recording.md), checked from Rust on a recording the
//! binary makes: every channel's schema, the plan's scene and its redraw when the switch is set,
//! the locomotives and fixes, the cameras' transforms and calibrations, the events as log lines.
//! tests/python/check_recording.py checks the same file with the Python `mcap` and `jsonschema`
//! packages in CI.

#![allow(
    clippy::unwrap_used,
    reason = "a test fails loudly on the first surprise"
)]

use std::collections::BTreeMap;

use foxglove::schemas::{CameraCalibration, CompressedImage, FrameTransform, Log, SceneUpdate};

use crate::common;

/// A channel's messages as they are in the file: log times and bytes.
struct Channel {
    schema_name: String,
    schema_encoding: String,
    message_encoding: String,
    schema: Vec<u8>,
    messages: Vec<(u64, Vec<u8>)>,
}

/// Reads every channel of a finished recording with the `mcap` crate.
fn channels(bytes: &[u8]) -> BTreeMap<String, Channel> {
    let mut out: BTreeMap<String, Channel> = BTreeMap::new();
    let summary = mcap::Summary::read(bytes)
        .unwrap()
        .unwrap_or_else(|| panic!("no summary"));
    for channel in summary.channels.values() {
        let schema = channel
            .schema
            .as_ref()
            .unwrap_or_else(|| panic!("{}: schema id 0", channel.topic));
        out.insert(
            channel.topic.clone(),
            Channel {
                schema_name: schema.name.clone(),
                schema_encoding: schema.encoding.clone(),
                message_encoding: channel.message_encoding.clone(),
                schema: schema.data.to_vec(),
                messages: Vec::new(),
            },
        );
    }
    for message in mcap::MessageStream::new(bytes).unwrap() {
        let message = message.unwrap();
        let channel = out.get_mut(&message.channel.topic).unwrap();
        channel
            .messages
            .push((message.log_time, message.data.to_vec()));
    }
    out
}

fn decoded<M: prost::Message + Default>(channel: &Channel) -> Vec<(u64, M)> {
    channel
        .messages
        .iter()
        .map(|(t, data)| (*t, M::decode(data.as_slice()).unwrap()))
        .collect()
}

fn json(channel: &Channel) -> Vec<serde_json::Value> {
    channel
        .messages
        .iter()
        .map(|(_, data)| serde_json::from_slice(data).unwrap())
        .collect()
}

#[test]
fn a_recording_shows_the_plan_the_locomotives_the_fixes_and_the_cameras() {
    let dir = common::scratch_dir("foxglove-scene");
    let path = dir.join("tiny-switch.mcap");
    let output = common::yardmaster(&[
        "run",
        "--scenario",
        "tiny-switch",
        "--camera-mjpeg",
        "--camera-res",
        "270p",
        "--duration-s",
        "3",
        "--record",
        path.to_str().unwrap(),
        "--record-frames-every",
        "10",
    ]);
    assert!(output.status.success(), "{}", common::stderr(&output));
    let bytes = std::fs::read(&path).unwrap();
    let channels = channels(&bytes);
    let topic = |name: &str| {
        channels
            .get(name)
            .unwrap_or_else(|| panic!("no topic {name} among {:?}", channels.keys()))
    };

    // Every channel's schema is its messages' own: protobuf descriptors, or a JSON Schema of an
    // object with its fields, written out in place.
    for (name, channel) in &channels {
        match channel.message_encoding.as_str() {
            "protobuf" => assert_eq!(channel.schema_encoding, "protobuf", "{name}"),
            "json" => {
                assert_eq!(channel.schema_encoding, "jsonschema", "{name}");
                let schema: serde_json::Value = serde_json::from_slice(&channel.schema).unwrap();
                let properties = schema["properties"].as_object();
                assert!(
                    properties.is_some_and(|p| !p.is_empty()),
                    "{name}: {schema}"
                );
                assert_eq!(schema["type"], "object", "{name}");
                let text = schema.to_string();
                assert!(
                    !text.contains("$ref") && !text.contains("\"oneOf\""),
                    "{name}: {text}"
                );
            }
            other => panic!("{name}: message encoding {other}"),
        }
    }
    assert_eq!(topic("/scene/plan").schema_name, "foxglove.SceneUpdate");
    assert_eq!(topic("/fused/state").schema_name, "yardmaster.FusedState");

    // The plan: at 0 with the switch not set, again when it is, its set leg highlighted.
    let plan = decoded::<SceneUpdate>(topic("/scene/plan"));
    assert_eq!(plan.len(), 2, "once at the start, once when W1 is set");
    assert_eq!(plan[0].0, 0);
    let ids: Vec<&str> = plan[0].1.entities.iter().map(|e| e.id.as_str()).collect();
    for id in [
        "edge/stem",
        "edge/straight",
        "edge/branch",
        "switch/W1",
        "buffer-stops",
        "labels",
    ] {
        assert!(ids.contains(&id), "{id} not among {ids:?}");
    }
    for entity in &plan[0].1.entities {
        assert_eq!(entity.frame_id, "yard");
        if entity.id.starts_with("edge/") {
            let points = &entity.lines[0].points;
            assert!(points.len() > 10, "{}: {} points", entity.id, points.len());
            // Metres: the tiny switch fits on a 2 m plate.
            assert!(points.iter().all(|p| p.x.abs() < 5.0 && p.y.abs() < 5.0));
        }
    }
    let switch = |update: &SceneUpdate| {
        update
            .entities
            .iter()
            .find(|e| e.id == "switch/W1")
            .cloned()
            .unwrap()
    };
    assert!(switch(&plan[0].1).lines.is_empty());
    assert_eq!(switch(&plan[0].1).texts[0].text, "W1 (not set)");
    assert_eq!(switch(&plan[1].1).lines.len(), 1, "the set leg");
    assert_eq!(switch(&plan[1].1).texts[0].text, "W1 (left)");
    let labels: Vec<String> = plan[0]
        .1
        .entities
        .iter()
        .flat_map(|e| e.texts.iter().map(|t| t.text.clone()))
        .collect();
    for name in ["stem", "straight", "branch", "branch-stop", "stem-stop"] {
        assert!(labels.iter().any(|l| l == name), "{name} not in {labels:?}");
    }

    // The locomotive at every fused state, a box of its length (the scenario's 420 mm) with its
    // covariance's ellipse.
    let locos = decoded::<SceneUpdate>(topic("/scene/locos"));
    let fused = json(topic("/fused/state"));
    assert_eq!(
        locos.len(),
        fused.len(),
        "one locomotive, one update per tick"
    );
    for ((_, update), state) in locos.iter().zip(&fused) {
        let loco = &update.entities[0];
        assert_eq!(loco.id, "loco-1");
        let cube = &loco.cubes[0];
        let at = cube.pose.unwrap().position.unwrap();
        assert_eq!(at.x * 1000.0, state["xy"]["x_mm"].as_f64().unwrap());
        assert!((cube.size.unwrap().x - 0.42).abs() < 1e-12);
        assert_eq!(loco.cylinders.len(), 1, "the covariance's ellipse");
    }

    // Each fix as a sphere on its system's topic, and its lateral deviation.
    for system in ["marvelmind", "camera"] {
        let fixes = topic(&format!("/{system}/fix")).messages.len();
        assert!(fixes > 0, "{system}");
        let spheres = decoded::<SceneUpdate>(topic(&format!("/scene/fixes/{system}")));
        assert_eq!(spheres.len(), fixes, "{system}");
        assert!(
            spheres
                .iter()
                .all(|(_, u)| u.entities[0].spheres.len() == 1)
        );
        let lateral = json(topic(&format!("/lateral/{system}")));
        assert_eq!(lateral.len(), fixes, "{system}");
        assert!(
            lateral
                .iter()
                .all(|l| l["lateral_mm"].as_f64().unwrap().abs() < 100.0),
            "{system}"
        );
    }

    // Each camera placed in the yard and calibrated at the size of its delivered frames, in the
    // frame its images name.
    for camera in ["ceiling-west", "ceiling-east"] {
        let transforms = decoded::<FrameTransform>(topic(&format!("/camera/{camera}/transform")));
        assert_eq!(transforms.len(), 1);
        assert_eq!(transforms[0].1.parent_frame_id, "yard");
        assert_eq!(transforms[0].1.child_frame_id, camera);
        let height_m = transforms[0].1.translation.unwrap().z;
        assert!(height_m > 1.0 && height_m < 4.0, "{camera} at {height_m} m");
        let calibration =
            decoded::<CameraCalibration>(topic(&format!("/camera/{camera}/calibration")));
        let calibration = &calibration[0].1;
        let images = decoded::<CompressedImage>(topic(&format!("/camera/{camera}/image")));
        assert_eq!(calibration.frame_id, images[0].1.frame_id);
        let jpeg = image::load_from_memory(&images[0].1.data).unwrap();
        assert_eq!(
            (calibration.width, calibration.height),
            (jpeg.width(), jpeg.height())
        );
        assert_eq!(calibration.k.len(), 9);
        assert_eq!(calibration.p.len(), 12);
    }

    // The events as log lines.
    let log = decoded::<Log>(topic("/yard/log"));
    assert_eq!(log.len(), topic("/yard/events").messages.len());
    assert!(
        log[0].1.message.starts_with("0.")
            && log[0].1.message.contains(" s: loco 1 starts move 0 to "),
        "{}",
        log[0].1.message
    );
    let _ = std::fs::remove_dir_all(&dir);
}
