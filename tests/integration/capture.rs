//! `yardmaster capture`: two cameras as frame streams on loopback, showing OpenCV's stereo pairs of
//! its 9×6 board (tests/data/opencv/left*.jpg, right*.jpg: real photographs) as a person moving the
//! board would, each pair at one instant; the shots kept are the pairs with the board whole in
//! both, written as delivered for `calibrate stereo`. Without a board nothing is kept (exit 3); a
//! camera lab.toml lacks and a folder holding a capture are refused (exit 2).

#![allow(
    clippy::unwrap_used,
    reason = "a test fails loudly on the first surprise"
)]

use std::path::Path;
use std::sync::Arc;
use std::sync::atomic::{AtomicBool, Ordering};

use yardmaster::hardware::frame_stream::{StreamFrame, StreamHello};
use yardmaster::io::camera_stream::FrameStreamServer;

use crate::common::bridge::{free_port, lab_dir, lab_toml};
use crate::common::{stderr, yardmaster};

/// The pairs shown, in turn, each for 300 ms.
const PAIRS: [&str; 3] = ["01", "02", "03"];

/// Both streams: `left` and `right` sending the frames of `pairs()` (one JPEG each) at 20 Hz, the
/// same pair on both at once, the next pair every 6 frames; until `stop`.
fn serve_pairs(
    pairs: Vec<(Vec<u8>, Vec<u8>)>,
    stop: Arc<AtomicBool>,
) -> (
    std::net::SocketAddr,
    std::net::SocketAddr,
    std::thread::JoinHandle<()>,
) {
    let hello = StreamHello {
        width_px: 640,
        height_px: 480,
        rate_mhz: 20_000,
    };
    let any = "127.0.0.1:0".parse().unwrap();
    let mut left = FrameStreamServer::bind(any, hello).unwrap();
    let mut right = FrameStreamServer::bind(any, hello).unwrap();
    let addresses = (left.local_addr().unwrap(), right.local_addr().unwrap());
    let thread = std::thread::Builder::new()
        .name("stereo streams".to_owned())
        .spawn(move || {
            let mut sequence = 0_u64;
            while !stop.load(Ordering::Acquire) {
                let (l, r) = &pairs[(sequence / 6) as usize % pairs.len()];
                let t_capture_ns = yardmaster::io::clock_monotonic_ns();
                for (server, jpeg) in [(&mut left, l), (&mut right, r)] {
                    let frame = StreamFrame {
                        sequence,
                        t_capture_ns,
                        damaged: false,
                        jpeg: jpeg.clone(),
                    };
                    server.send(&frame).unwrap();
                }
                sequence += 1;
                std::thread::sleep(std::time::Duration::from_millis(50));
            }
        })
        .unwrap();
    (addresses.0, addresses.1, thread)
}

fn lab_with_cameras(dir: &Path, left: std::net::SocketAddr, right: std::net::SocketAddr) -> String {
    let calibration = Path::new(env!("CARGO_MANIFEST_DIR")).join("calibration/sim");
    let mut lab = lab_toml(free_port(), free_port(), &calibration, "/dev/null");
    for (name, address) in [("left", left), ("right", right)] {
        lab.push_str(&format!(
            "\n[[camera]]\nname = \"{name}\"\ndevice = \"tcp://{address}\"\nwidth_px = 640\n\
             height_px = 480\nrate_hz = 20\n"
        ));
    }
    let path = dir.join("lab.toml");
    std::fs::write(&path, lab).unwrap();
    path.display().to_string()
}

#[test]
fn capture_keeps_the_stereo_pairs_with_the_board_whole_in_both_taken_at_one_instant() {
    let data = Path::new(env!("CARGO_MANIFEST_DIR")).join("tests/data/opencv");
    let pairs: Vec<(Vec<u8>, Vec<u8>)> = PAIRS
        .iter()
        .map(|k| {
            (
                std::fs::read(data.join(format!("left{k}.jpg"))).unwrap(),
                std::fs::read(data.join(format!("right{k}.jpg"))).unwrap(),
            )
        })
        .collect();
    let stop = Arc::new(AtomicBool::new(false));
    let (left, right, server) = serve_pairs(pairs.clone(), Arc::clone(&stop));
    let dir = lab_dir("capture");
    let lab = lab_with_cameras(&dir, left, right);
    let out = dir.join("shots");
    let out_arg = out.to_str().unwrap();

    let args = [
        "capture",
        "--lab",
        &lab,
        "--camera",
        "left,right",
        "--count",
        "3",
        "--out",
        out_arg,
        "--chessboard",
        "9x6",
        "--interval-s",
        "0.3",
    ];
    let output = yardmaster(&args);
    let stdout = String::from_utf8_lossy(&output.stdout);
    assert!(output.status.success(), "{stdout}\n{}", stderr(&output));
    assert!(
        stdout.contains("left board (54 corners) right board (54 corners) kept as shot 1 of 3"),
        "{stdout}"
    );
    assert!(stdout.contains("3 shots of left and right in"), "{stdout}");
    let csv = std::fs::read_to_string(out.join("captures.csv")).unwrap();
    let rows: Vec<Vec<&str>> = csv
        .lines()
        .skip(1)
        .map(|l| l.split(',').collect())
        .collect();
    assert_eq!(rows.len(), 6, "{csv}");
    for row in &rows {
        assert_eq!(row[5], "54", "{csv}");
        // One instant: the streams stamp a pair alike, so within a millisecond.
        assert!(row[4].parse::<f64>().unwrap() < 1.0, "{csv}");
    }
    for shot in 1..=3 {
        let name = format!("{shot:03}.jpg");
        let l = std::fs::read(out.join("left").join(&name)).unwrap();
        let r = std::fs::read(out.join("right").join(&name)).unwrap();
        // Written as delivered, and a pair is a pair: the left and right of one of OpenCV's.
        let k = pairs.iter().position(|(pl, _)| *pl == l).unwrap();
        assert_eq!(r, pairs[k].1, "shot {shot}");
    }

    // A folder that holds a capture is not written into again.
    let again = yardmaster(&args);
    assert_eq!(again.status.code(), Some(2), "{}", stderr(&again));
    assert!(
        stderr(&again).contains("holds a capture already; --force"),
        "{}",
        stderr(&again)
    );
    // A camera lab.toml does not have.
    let mut unknown = args;
    unknown[4] = "left,middle";
    let refused = yardmaster(&unknown);
    assert_eq!(refused.status.code(), Some(2));
    assert!(
        stderr(&refused).contains("has no camera \"middle\" (its cameras: left, right)"),
        "{}",
        stderr(&refused)
    );
    stop.store(true, Ordering::Release);
    server.join().unwrap();

    // No board in the frames: nothing kept, exit 3 with how many were tried.
    let blank = std::fs::read(data.join("left01.jpg")).unwrap();
    let cut = yardmaster::vision::image_file::decode_gray(&blank).unwrap();
    let plain = image::GrayImage::from_pixel(cut.width(), cut.height(), image::Luma([128]));
    let plain = yardmaster::vision::jpeg::encode::encode_mjpeg(&plain, 85).unwrap();
    let stop = Arc::new(AtomicBool::new(false));
    let (left, right, server) = serve_pairs(vec![(plain.clone(), plain)], Arc::clone(&stop));
    let lab = lab_with_cameras(&dir, left, right);
    let none = dir.join("none");
    let output = yardmaster(&[
        "capture",
        "--lab",
        &lab,
        "--count",
        "2",
        "--out",
        none.to_str().unwrap(),
        "--chessboard",
        "9x6",
        "--interval-s",
        "0",
        "--max-attempts",
        "3",
    ]);
    assert_eq!(output.status.code(), Some(3), "{}", stderr(&output));
    assert!(
        stderr(&output).contains("0 of 2 shots kept in 3 attempts"),
        "{}",
        stderr(&output)
    );
    assert!(
        String::from_utf8_lossy(&output.stdout).contains("left no board right no board; not kept"),
        "{}",
        String::from_utf8_lossy(&output.stdout)
    );
    stop.store(true, Ordering::Release);
    server.join().unwrap();
    std::fs::remove_dir_all(&dir).unwrap();
}
