#!/usr/bin/env python3
"""OpenCV's way of doing our per-frame camera stage, timed on the same frames.

    yardmaster bench camera --res 4k --frames 60 --write-frames /tmp/frames --json > ours.json
    python3 benches/opencv_camera.py /tmp/frames --json > opencv.json

For every JPEG of the folder, in name order and on one thread (cv2.setNumThreads(1)):
cv2.imdecode(..., IMREAD_GRAYSCALE), BackgroundSubtractorMOG2.apply (OpenCV's defaults: history 500,
varThreshold 16, shadow detection on), findContours on the foreground mask and the moments and
centroid of every contour. The first `--warm-up` frames (default: the folder's `training.txt` count,
else 10) train the model and are not timed; the rest are. Prints the median and p95 of each stage
and of the whole, in milliseconds, as one JSON object with --json.

Needs opencv-python-headless and numpy (pip install opencv-python-headless); it is a comparison
for the note and the docs, not part of the test suite.
"""

import argparse
import json
import pathlib
import sys
import time

import cv2
import numpy as np


def percentile(values, q):
    return float(np.percentile(np.asarray(values), q)) if values else None


def main():
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("folder", type=pathlib.Path)
    parser.add_argument("--warm-up", type=int, default=None)
    parser.add_argument("--json", action="store_true")
    args = parser.parse_args()

    frames = sorted(args.folder.glob("*.jpg"))
    if not frames:
        sys.exit(f"{args.folder}: no .jpg frames")
    warm_up = args.warm_up
    if warm_up is None:
        count = args.folder / "training.txt"
        warm_up = int(count.read_text().strip()) if count.exists() else 10
    if warm_up >= len(frames):
        sys.exit(f"{args.folder}: {len(frames)} frames, but {warm_up} are for warm-up")

    cv2.setNumThreads(1)
    data = [f.read_bytes() for f in frames]
    mog2 = cv2.createBackgroundSubtractorMOG2()
    stages = {"decode": [], "mog2": [], "contours": [], "total": []}
    blobs = []
    for index, jpeg in enumerate(data):
        buffer = np.frombuffer(jpeg, dtype=np.uint8)
        t0 = time.perf_counter()
        grey = cv2.imdecode(buffer, cv2.IMREAD_GRAYSCALE)
        t1 = time.perf_counter()
        mask = mog2.apply(grey)
        t2 = time.perf_counter()
        _, foreground = cv2.threshold(mask, 200, 255, cv2.THRESH_BINARY)  # 127 marks shadows
        contours, _ = cv2.findContours(foreground, cv2.RETR_EXTERNAL, cv2.CHAIN_APPROX_SIMPLE)
        centroids = []
        for contour in contours:
            m = cv2.moments(contour)
            if m["m00"] > 0:
                centroids.append((m["m10"] / m["m00"], m["m01"] / m["m00"]))
        t3 = time.perf_counter()
        if index >= warm_up:
            stages["decode"].append((t1 - t0) * 1e3)
            stages["mog2"].append((t2 - t1) * 1e3)
            stages["contours"].append((t3 - t2) * 1e3)
            stages["total"].append((t3 - t0) * 1e3)
            blobs.append(len(centroids))

    height, width = grey.shape
    result = {
        "frames": len(stages["total"]),
        "width_px": width,
        "height_px": height,
        "opencv": cv2.__version__,
        "stages_ms": {
            name: {"p50": percentile(v, 50), "p95": percentile(v, 95)} for name, v in stages.items()
        },
        "contours_per_frame": {"p50": percentile(blobs, 50), "max": max(blobs)},
    }
    if args.json:
        print(json.dumps(result))
    else:
        print(f"{result['frames']} frames {width}x{height}, OpenCV {cv2.__version__}, one thread")
        for name, figures in result["stages_ms"].items():
            print(f"  {name:9} p50 {figures['p50']:8.2f} ms   p95 {figures['p95']:8.2f} ms")


if __name__ == "__main__":
    main()
