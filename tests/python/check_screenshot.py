"""The rendered check of the operator's window (docs/gui.md): a screenshot that `yardmaster gui
--screenshot` wrote of the real window under Xvfb, with Mesa's software OpenGL, must show the plan.

The map draws the plate in its plate colour and every edge of the plan in the track colour
(src/gui/views/mod.rs, `palette`). The check: the plate is there and large; track-coloured pixels
are there, inside the plate, and spread over it as the U-shaped test field is (its long straights
along the plate, its ends up both sides); the emergency stop button's red is at the top left.

    python tests/python/check_screenshot.py SCREENSHOT.png
"""

import sys

from PIL import Image

TRACK = (60, 60, 72)
PLATE = (214, 200, 170)
BACKGROUND = (236, 236, 232)
ESTOP = (210, 20, 20)


def near(p, colour, tolerance=12):
    """Within `tolerance` of `colour` in every channel (antialiased lines blend at their edges)."""
    return all(abs(a - b) <= tolerance for a, b in zip(p, colour))


def bbox(points):
    xs = [p[0] for p in points]
    ys = [p[1] for p in points]
    return min(xs), min(ys), max(xs), max(ys)


def main(path):
    image = Image.open(path).convert("RGB")
    width, height = image.size
    failures = []
    if width < 1280 or height < 800:
        failures.append(f"the window is {width}x{height}, smaller than 1280x800")
    pixels = image.load()
    track, plate, estop, map_area = [], [], [], []
    for y in range(height):
        for x in range(width):
            p = pixels[x, y]
            if near(p, TRACK):
                track.append((x, y))
            elif near(p, PLATE):
                plate.append((x, y))
            elif near(p, ESTOP):
                estop.append((x, y))
            elif p == BACKGROUND:
                map_area.append((x, y))
    print(f"{path}: {width}x{height}, {len(plate)} plate, {len(track)} track, {len(estop)} e-stop pixels")
    if len(plate) < 0.1 * width * height:
        failures.append(f"the plate covers {len(plate)} pixels, under a tenth of the window")
    if len(track) < 2000:
        failures.append(f"only {len(track)} pixels of the track colour")
    if map_area:
        # Only the map's own pixels: the panels' widgets and text have greys of their own.
        mx0, my0, mx1, my1 = bbox(map_area)
        track = [(x, y) for x, y in track if mx0 <= x <= mx1 and my0 <= y <= my1]
    else:
        failures.append("no map background")
    if plate and track:
        px0, py0, px1, py1 = bbox(plate)
        tx0, ty0, tx1, ty1 = bbox(track)
        inside = sum(1 for x, y in track if px0 <= x <= px1 and py0 <= y <= py1)
        if inside < 0.95 * len(track):
            failures.append(f"{len(track) - inside} track pixels outside the plate")
        if (tx1 - tx0) < 0.8 * (px1 - px0):
            failures.append(f"the track spans {tx1 - tx0} of the plate's {px1 - px0} pixels across")
        if (ty1 - ty0) < 0.6 * (py1 - py0):
            failures.append(f"the track spans {ty1 - ty0} of the plate's {py1 - py0} pixels up")
        # The long straights: track in the plate's lowest fifth across most of its width.
        bottom = [x for x, y in track if y > py1 - (py1 - py0) / 5]
        if not bottom or (max(bottom) - min(bottom)) < 0.6 * (px1 - px0):
            failures.append("no long straight along the bottom of the plate")
    if len(estop) < 500 or any(x > width / 3 or y > 60 for x, y in estop[:50]):
        failures.append("no emergency stop button at the top left")
    for failure in failures:
        print(f"FAIL: {failure}")
    checks = 8
    print(f"{checks - len(failures)} passed, {len(failures)} failed")
    return 1 if failures else 0


if __name__ == "__main__":
    sys.exit(main(sys.argv[1]))
