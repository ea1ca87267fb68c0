//! Corner candidates on a search level: the saddle response, its non-maximum suppression with
//! sub-pixel peaks, and the check on a ring of samples that a maximum is an X-junction (four
//! alternating sectors whose two lines cross).

use crate::vision::calib::chessboard::{
    MIN_LINE_ANGLE_RAD, NMS_RADIUS_PX, Plane, RING_HYSTERESIS, RING_MAX_ASYMMETRY,
    RING_MAX_OPPOSITION_ERROR_RAD, RING_RADIUS_PX, RING_SAMPLES, SADDLE_THRESHOLD_FRACTION,
    SEARCH_SIGMA_PX, cross,
};

// ---------------------------------------------------------------------------------------------
// Candidates: verified X-junctions
// ---------------------------------------------------------------------------------------------

/// A verified X-junction on a search level.
#[derive(Debug, Clone, Copy)]
pub(super) struct Candidate {
    /// Position, pixels of the search level.
    pub(super) p: [f64; 2],
    /// Unit directions of the two board lines through it (signs arbitrary).
    pub(super) lines: [[f64; 2]; 2],
    /// Saddle response at the maximum.
    pub(super) strength: f64,
}

/// Saddle response `Ixy² − Ixx·Iyy` of a smoothed plane (zero on the outermost pixels).
pub(super) fn saddle_response(plane: &Plane) -> Vec<f32> {
    let (w, h) = (plane.width, plane.height);
    let mut out = vec![0.0f32; w * h];
    if w < 3 || h < 3 {
        return out;
    }
    let d = &plane.data;
    let mut y = 1;
    while y < h - 1 {
        let mut i = y * w + 1;
        let end = y * w + w - 1;
        while i < end {
            let c = d[i];
            let ixx = d[i + 1] - 2.0 * c + d[i - 1];
            let iyy = d[i + w] - 2.0 * c + d[i - w];
            let ixy = 0.25 * (d[i + w + 1] - d[i + w - 1] - d[i - w + 1] + d[i - w - 1]);
            out[i] = ixy * ixy - ixx * iyy;
            i += 1;
        }
        y += 1;
    }
    out
}

/// Non-maximum suppressed saddle maxima of a smoothed plane, verified on the ring, strongest first.
pub(super) fn detect_candidates(smooth: &Plane, min_contrast: f64) -> Vec<Candidate> {
    let (w, h) = (smooth.width, smooth.height);
    let response = saddle_response(smooth);
    // An ideal X-junction of contrast C smoothed by σ has Ixy = C/(πσ²) and Ixx = Iyy = 0.
    let ideal = min_contrast / (std::f64::consts::PI * SEARCH_SIGMA_PX * SEARCH_SIGMA_PX);
    let threshold = (SADDLE_THRESHOLD_FRACTION * ideal * ideal) as f32;
    let margin = (RING_RADIUS_PX.ceil() as usize + 2).max(NMS_RADIUS_PX + 1);
    let ring = Ring::new(RING_RADIUS_PX);
    let mut out = Vec::new();
    if w <= 2 * margin || h <= 2 * margin {
        return out;
    }
    let mut y = margin;
    while y < h - margin {
        let mut x = margin;
        while x < w - margin {
            let s = response[y * w + x];
            x += 1;
            if s <= threshold || !is_local_maximum(&response, w, x - 1, y, s) {
                continue;
            }
            let x = x - 1;
            let at = |xx: usize, yy: usize| f64::from(response[yy * w + xx]);
            let dx = peak_offset(at(x - 1, y), f64::from(s), at(x + 1, y));
            let dy = peak_offset(at(x, y - 1), f64::from(s), at(x, y + 1));
            let p = [x as f64 + dx, y as f64 + dy];
            if let Some(lines) = ring_lines(smooth, p, &ring, min_contrast) {
                out.push(Candidate {
                    p,
                    lines,
                    strength: f64::from(s),
                });
            }
        }
        y += 1;
    }
    out.sort_by(|a, b| b.strength.total_cmp(&a.strength));
    out
}

/// Whether `s` at `(x, y)` is the maximum of its window (ties: the first in raster order wins).
pub(super) fn is_local_maximum(response: &[f32], w: usize, x: usize, y: usize, s: f32) -> bool {
    let r = NMS_RADIUS_PX;
    let centre = y * w + x;
    let mut yy = y - r;
    while yy <= y + r {
        let mut i = yy * w + x - r;
        let end = yy * w + x + r;
        while i <= end {
            let v = response[i];
            if v > s || (v == s && i < centre) {
                return false;
            }
            i += 1;
        }
        yy += 1;
    }
    true
}

/// Offset of a parabola's vertex through three samples at −1, 0, 1, within ±0.5.
pub(super) fn peak_offset(left: f64, centre: f64, right: f64) -> f64 {
    let curvature = left - 2.0 * centre + right;
    if curvature < 0.0 {
        (0.5 * (left - right) / curvature).clamp(-0.5, 0.5)
    } else {
        0.0
    }
}

/// The offsets of the verification ring's samples.
pub(super) struct Ring {
    pub(super) offsets: [[f64; 2]; RING_SAMPLES],
}

impl Ring {
    pub(super) fn new(radius: f64) -> Self {
        let mut offsets = [[0.0; 2]; RING_SAMPLES];
        for (k, offset) in offsets.iter_mut().enumerate() {
            let angle = k as f64 * std::f64::consts::TAU / RING_SAMPLES as f64;
            *offset = [radius * angle.cos(), radius * angle.sin()];
        }
        Self { offsets }
    }
}

/// Verifies an X-junction at `p` on a ring (of radius [`RING_RADIUS_PX`]) and returns the unit directions of
/// its two lines: exactly four dark/light transitions, pairwise opposite, point-symmetric samples,
/// and at least `min_contrast`.
pub(super) fn ring_lines(
    smooth: &Plane,
    p: [f64; 2],
    ring: &Ring,
    min_contrast: f64,
) -> Option<[[f64; 2]; 2]> {
    let step = std::f64::consts::TAU / RING_SAMPLES as f64;
    let mut values = [0.0f64; RING_SAMPLES];
    // The two lowest and the two highest samples, in one pass.
    let (mut low, mut lowest) = (f64::INFINITY, f64::INFINITY);
    let (mut high, mut highest) = (f64::NEG_INFINITY, f64::NEG_INFINITY);
    for (v, offset) in values.iter_mut().zip(&ring.offsets) {
        *v = smooth.bilinear(p[0] + offset[0], p[1] + offset[1]);
        if *v < lowest {
            low = lowest;
            lowest = *v;
        } else if *v < low {
            low = *v;
        }
        if *v > highest {
            high = highest;
            highest = *v;
        } else if *v > high {
            high = *v;
        }
    }
    let contrast = high - low;
    if contrast < min_contrast {
        return None;
    }
    let half = RING_SAMPLES / 2;
    let asymmetry: f64 = (0..half)
        .map(|k| (values[k] - values[k + half]).abs())
        .sum::<f64>()
        / (half as f64 * contrast);
    if asymmetry > RING_MAX_ASYMMETRY {
        return None;
    }
    let middle = 0.5 * (low + high);
    let hysteresis = RING_HYSTERESIS * contrast;
    let class = |v: f64| {
        if v > middle + hysteresis {
            1i8
        } else if v < middle - hysteresis {
            -1
        } else {
            0
        }
    };
    let start = (0..RING_SAMPLES).find(|&k| class(values[k]) != 0)?;
    let mut last_sign = class(values[start]);
    let mut last_index = start;
    let mut transitions = Vec::with_capacity(4);
    for offset in 1..=RING_SAMPLES {
        let k = (start + offset) % RING_SAMPLES;
        let c = class(values[k]);
        if c == 0 {
            continue;
        }
        if c != last_sign {
            if transitions.len() == 4 {
                return None;
            }
            // The crossing of the middle between the last sample of the old sign and this one.
            let span = (k + RING_SAMPLES - last_index) % RING_SAMPLES;
            let mut angle = None;
            for j in 0..span {
                let a = (last_index + j) % RING_SAMPLES;
                let b = (a + 1) % RING_SAMPLES;
                let (va, vb) = (values[a] - middle, values[b] - middle);
                if va * vb <= 0.0 && va != vb {
                    let t = va / (va - vb);
                    angle = Some((last_index + j) as f64 * step + t * step);
                    break;
                }
            }
            transitions.push(angle?.rem_euclid(std::f64::consts::TAU));
        }
        last_sign = c;
        last_index = k;
    }
    if transitions.len() != 4 {
        return None;
    }
    transitions.sort_by(f64::total_cmp);
    let pi = std::f64::consts::PI;
    let opposed = |a: f64, b: f64| ((b - a) - pi).abs() <= RING_MAX_OPPOSITION_ERROR_RAD;
    if !opposed(transitions[0], transitions[2]) || !opposed(transitions[1], transitions[3]) {
        return None;
    }
    let line = |a: f64, b: f64| {
        let angle =
            0.5 * ((2.0 * a).sin() + (2.0 * b).sin()).atan2((2.0 * a).cos() + (2.0 * b).cos());
        [angle.cos(), angle.sin()]
    };
    let first = line(transitions[0], transitions[2]);
    let second = line(transitions[1], transitions[3]);
    if cross(first, second).abs() < MIN_LINE_ANGLE_RAD.sin() {
        return None;
    }
    Some([first, second])
}
