//! `yardmaster lab check`: against the loopback lab (both bridges in-process, the emulated
//! Marvelmind modem streaming on a pty, both ceiling cameras as frame streams, the simulated lab's
//! calibration) every check passes; with
//! loco 1's key wrong, the modem's device missing, one camera's stream not there and the other
//! asked for a size it does not stream, those fail by name and the command exits 1.

#![allow(
    clippy::unwrap_used,
    reason = "a test fails loudly on the first surprise"
)]

use std::path::Path;

use firmware_bridge::secure::Psk;

use crate::common;
use crate::common::bridge::{LoopbackBridge, free_port, lab_dir, lab_toml_with, write_key};
use crate::common::cameras::StreamedCameras;
use crate::common::marvelmind::{Streaming, loco_1_standing_at, modem_pty};

/// `lab check --json` of `lab`: its exit status and its items as (item, ok, detail).
fn checked(lab: &Path) -> (Option<i32>, Vec<(String, bool, String)>) {
    let output = common::yardmaster(&["lab", "check", lab.to_str().unwrap(), "--json"]);
    let report: serde_json::Value = serde_json::from_slice(&output.stdout).unwrap_or_else(|e| {
        panic!(
            "not JSON ({e}): {}",
            String::from_utf8_lossy(&output.stderr)
        )
    });
    let items = report["items"]
        .as_array()
        .unwrap()
        .iter()
        .map(|i| {
            (
                i["item"].as_str().unwrap().to_owned(),
                i["ok"].as_bool().unwrap(),
                i["detail"].as_str().unwrap().to_owned(),
            )
        })
        .collect();
    (output.status.code(), items)
}

#[test]
fn the_loopback_lab_passes_every_check_and_a_wrong_key_and_a_missing_modem_fail_by_name() {
    let repo = Path::new(env!("CARGO_MANIFEST_DIR"));
    let (modem, _, _) = loco_1_standing_at("arrival-2-stop");
    let (master, port) = modem_pty();
    let streaming = Streaming::start(modem, master);
    let psk = Psk::from_hex(&"5a".repeat(32)).unwrap();
    let bridges = [
        LoopbackBridge::start(1, &psk, 1),
        LoopbackBridge::start(2, &psk, 2),
    ];
    let dir = lab_dir("lab-check");
    write_key(&dir.join("keys/loco-1.key"), &psk);
    write_key(&dir.join("keys/loco-2.key"), &psk);
    let calibration = repo.join("calibration/sim");
    let addresses = [bridges[0].address, bridges[1].address];
    let lab = dir.join("lab.toml");
    let (_, graph, origin) = loco_1_standing_at("arrival-2-stop");
    let mut cameras = StreamedCameras::start(&graph, origin, &dir);
    let sections = cameras.lab_sections(30);
    std::fs::write(
        &lab,
        lab_toml_with(free_port(), addresses, &calibration, &port) + &sections,
    )
    .unwrap();

    let (code, items) = checked(&lab);
    let failed: Vec<_> = items.iter().filter(|(_, ok, _)| !ok).collect();
    assert!(failed.is_empty(), "{failed:#?}");
    assert_eq!(code, Some(0));
    let names: Vec<&str> = items.iter().map(|(i, _, _)| i.as_str()).collect();
    assert_eq!(names[0], "plan");
    assert!(names[1].starts_with("marvelmind registration"), "{names:?}");
    assert_eq!(names[2], format!("marvelmind modem {port}"));
    assert_eq!(names[3], format!("loco 1 bridge {}", addresses[0]));
    assert_eq!(names[4], format!("loco 2 bridge {}", addresses[1]));
    assert!(items[2].2.contains("frames"), "{:?}", items[2]);
    assert!(
        items[3].2.contains("key accepted, ATO Idle"),
        "{:?}",
        items[3]
    );
    for (k, camera) in cameras.cameras.iter().enumerate() {
        let (item, _, detail) = &items[5 + 2 * k];
        assert_eq!(
            *item,
            format!("camera {} tcp://{}", camera.name, camera.address)
        );
        assert!(
            detail.starts_with("MJPG 960x540 at 10 Hz granted; a frame in"),
            "{detail}"
        );
        let (item, _, detail) = &items[6 + 2 * k];
        assert!(item.starts_with(&format!("camera {} calibration", camera.name)));
        assert_eq!(
            detail, "made at 3840x2160; the camera's 960x540 is 0.250 of it",
            "{item}"
        );
    }
    assert!(
        names[9..].iter().all(|n| n.starts_with("calibration ")),
        "{names:?}"
    );
    streaming.stop();

    // Loco 1's key is another one, and the modem's device is gone.
    let other = Psk::from_hex(&"6b".repeat(32)).unwrap();
    std::fs::remove_file(dir.join("keys/loco-1.key")).unwrap();
    write_key(&dir.join("keys/loco-1.key"), &other);
    let gone = dir.join("no-such-modem").display().to_string();
    // The west camera's stream is not there (nothing listens on its port), the east one is asked
    // for a size it does not stream.
    let west = &cameras.cameras[0];
    let nowhere = free_port();
    let sections = sections
        .replacen(&west.address.to_string(), &nowhere.to_string(), 1)
        .replacen(
            "width_px = 960\nheight_px = 540",
            "width_px = 1920\nheight_px = 1080",
            2,
        )
        .replacen(
            "width_px = 1920\nheight_px = 1080",
            "width_px = 960\nheight_px = 540",
            1,
        );
    std::fs::write(
        &lab,
        lab_toml_with(free_port(), addresses, &calibration, &gone) + &sections,
    )
    .unwrap();
    let (code, items) = checked(&lab);
    assert_eq!(code, Some(1));
    let failed: Vec<&str> = items
        .iter()
        .filter(|(_, ok, _)| !ok)
        .map(|(i, _, _)| i.as_str())
        .collect();
    let east = &cameras.cameras[1];
    assert_eq!(
        failed,
        [
            format!("marvelmind modem {gone}"),
            format!("loco 1 bridge {}", addresses[0]),
            format!("camera {} tcp://{nowhere}", west.name),
            format!("camera {} tcp://{}", east.name, east.address),
        ]
    );
    let detail = |name: &str| {
        items
            .iter()
            .find(|(i, _, _)| i == name)
            .map(|(_, _, d)| d.clone())
            .unwrap()
    };
    assert!(
        detail(&format!("loco 1 bridge {}", addresses[0])).contains("key"),
        "{items:#?}"
    );
    assert!(
        detail(&format!("marvelmind modem {gone}")).contains("cannot read it"),
        "{items:#?}"
    );
    assert!(
        detail(&format!("camera {} tcp://{nowhere}", west.name)).contains("nothing listens there"),
        "{items:#?}"
    );
    assert!(
        detail(&format!("camera {} tcp://{}", east.name, east.address))
            .contains("not the requested MJPG 1920x1080 at 10 Hz"),
        "{items:#?}"
    );
    cameras.stop();
    for bridge in bridges {
        bridge.stop();
    }
}
