//! The screen found in a frame of it (`laser camera calibrate`): the white
//! screen is the largest bright region (Otsu's threshold on the grey
//! level); its four sides are measured at sub-pixel edge points along
//! each side's middle, and the corners are where the fitted lines meet.
//! A lens bends straight sides: the lens's k1 is the one that makes the
//! edge points straightest (the plumb-line method), searched over
//! |k1| <= 0.14 unless given.
//!
//! The camera is taken to be upright: the screen's bottom-left corner is
//! the image's lower left.

use thiserror::Error;

use super::calib::{CalibrationFile, MAX_K1, distort, undistort};
use super::frame::Frame;
use super::homography::Point;

/// Why no screen was found.
#[derive(Debug, Clone, PartialEq, Error)]
pub enum CalibrateError {
    /// No bright region large enough to be the screen.
    #[error(
        "no screen in the frame: the largest bright region is {area_px} px, under 5 % of the \
         frame (is the screen lit and in view?)"
    )]
    NoScreen {
        /// Its area, px.
        area_px: usize,
    },
    /// The screen touches the frame's border: its corners are not all in
    /// view.
    #[error("the screen touches the frame's border: move the camera back until all of it is seen")]
    Cut,
    /// A side has too few edge points.
    #[error("the screen's {side} side has {points} edge points of 20 needed")]
    Side {
        /// Which side.
        side: &'static str,
        /// Points found.
        points: usize,
    },
    /// The given k1 is out of range.
    #[error("k1 {0} is out of range: |k1| at most {MAX_K1}")]
    K1(f64),
}

/// What the calibration found.
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct Found {
    /// The calibration.
    pub file: CalibrationFile,
    /// The edge points' distance from their sides' lines, RMS, px.
    pub edge_rms_px: f64,
    /// Edge points measured.
    pub edge_points: usize,
    /// The screen's area, px.
    pub area_px: usize,
}

const SIDES: [&str; 4] = ["bottom", "right", "top", "left"];

/// Finds the screen in `frame`, with the lens's `k1` if known.
pub fn find_screen(frame: &Frame, k1: Option<f64>) -> Result<Found, CalibrateError> {
    if let Some(k) = k1
        && !(k.is_finite() && k.abs() <= MAX_K1)
    {
        return Err(CalibrateError::K1(k));
    }
    let (w, h) = (frame.width(), frame.height());
    let grey: Vec<f32> = frame
        .rgb()
        .chunks_exact(3)
        .map(|p| (f32::from(p[0]) + f32::from(p[1]) + f32::from(p[2])) / 3.0)
        .collect();
    let threshold = otsu(&grey);
    let (area, pixels) = largest_region(&grey, w, h, threshold);
    if area * 20 < w * h {
        return Err(CalibrateError::NoScreen { area_px: area });
    }
    if pixels
        .iter()
        .any(|&i| i % w == 0 || i / w == 0 || i % w == w - 1 || i / w == h - 1)
    {
        return Err(CalibrateError::Cut);
    }
    // Rough corners: the region's extremes along the diagonals.
    let at = |i: usize| ((i % w) as f64, (i / w) as f64);
    let extreme = |score: &dyn Fn(Point) -> f64| {
        pixels
            .iter()
            .map(|&i| at(i))
            .max_by(|a, b| score(*a).total_cmp(&score(*b)))
            .unwrap_or_default()
    };
    let rough = [
        extreme(&|p| p.1 - p.0),  // bottom left
        extreme(&|p| p.0 + p.1),  // bottom right
        extreme(&|p| p.0 - p.1),  // top right
        extreme(&|p| -p.0 - p.1), // top left
    ];
    let centre = (
        rough.iter().map(|p| p.0).sum::<f64>() / 4.0,
        rough.iter().map(|p| p.1).sum::<f64>() / 4.0,
    );
    // Edge points along the middle of each side.
    let mut sides: Vec<Vec<Point>> = Vec::with_capacity(4);
    for (k, side) in SIDES.iter().enumerate() {
        let (a, b) = (rough[k], rough[(k + 1) % 4]);
        let points = edge_points(&grey, w, h, a, b, centre);
        if points.len() < 20 {
            return Err(CalibrateError::Side {
                side,
                points: points.len(),
            });
        }
        sides.push(points);
    }
    let size = (w, h);
    let k1 = match k1 {
        Some(k) => k,
        None => straightest(&sides, size),
    };
    let file0 = CalibrationFile {
        width_px: w,
        height_px: h,
        corners_px: [[0.0; 2]; 4],
        k1,
    };
    let (lines, rms) = fit_sides(&sides, &file0);
    let mut corners = [[0.0; 2]; 4];
    for k in 0..4 {
        // Corner k is where side k-1 meets side k.
        let p = meet(lines[(k + 3) % 4], lines[k]).unwrap_or(rough[k]);
        let q = distort(p, &file0);
        corners[k] = [q.0, q.1];
    }
    Ok(Found {
        file: CalibrationFile {
            corners_px: corners,
            ..file0
        },
        edge_rms_px: rms,
        edge_points: sides.iter().map(Vec::len).sum(),
        area_px: area,
    })
}

/// Otsu's threshold of grey levels.
fn otsu(grey: &[f32]) -> f32 {
    let mut hist = [0u64; 256];
    for &g in grey {
        hist[g.clamp(0.0, 255.0) as usize] += 1;
    }
    let total = grey.len() as f64;
    let sum: f64 = hist
        .iter()
        .enumerate()
        .map(|(v, &c)| v as f64 * c as f64)
        .sum();
    let (mut w0, mut sum0, mut best, mut at) = (0.0, 0.0, -1.0, 128);
    for (v, &c) in hist.iter().enumerate() {
        w0 += c as f64;
        sum0 += v as f64 * c as f64;
        let w1 = total - w0;
        if w0 == 0.0 || w1 == 0.0 {
            continue;
        }
        let (m0, m1) = (sum0 / w0, (sum - sum0) / w1);
        let between = w0 * w1 * (m0 - m1).powi(2);
        if between > best {
            best = between;
            at = v;
        }
    }
    at as f32 + 0.5
}

/// The largest 4-connected region brighter than `threshold`: its area
/// and pixels.
fn largest_region(grey: &[f32], w: usize, h: usize, threshold: f32) -> (usize, Vec<usize>) {
    let mut seen = vec![false; w * h];
    let mut best: Vec<usize> = Vec::new();
    let mut region = Vec::new();
    let mut stack = Vec::new();
    for start in 0..w * h {
        if seen[start] || grey[start] <= threshold {
            continue;
        }
        region.clear();
        seen[start] = true;
        stack.push(start);
        while let Some(i) = stack.pop() {
            region.push(i);
            let (x, y) = (i % w, i / w);
            let mut visit = |j: usize| {
                if !seen[j] && grey[j] > threshold {
                    seen[j] = true;
                    stack.push(j);
                }
            };
            if x > 0 {
                visit(i - 1);
            }
            if x + 1 < w {
                visit(i + 1);
            }
            if y > 0 {
                visit(i - w);
            }
            if y + 1 < h {
                visit(i + w);
            }
        }
        if region.len() > best.len() {
            std::mem::swap(&mut best, &mut region);
        }
    }
    (best.len(), best)
}

/// The grey level at (x, y), bilinear, or `None` outside the frame.
fn sample(grey: &[f32], w: usize, h: usize, p: Point) -> Option<f64> {
    if !(p.0 >= 0.0 && p.1 >= 0.0 && p.0 <= (w - 1) as f64 && p.1 <= (h - 1) as f64) {
        return None;
    }
    let (ix, iy) = (p.0.floor() as usize, p.1.floor() as usize);
    let (jx, jy) = ((ix + 1).min(w - 1), (iy + 1).min(h - 1));
    let (tx, ty) = (p.0 - ix as f64, p.1 - iy as f64);
    let g = |x: usize, y: usize| f64::from(grey[y * w + x]);
    let top = g(ix, iy) * (1.0 - tx) + g(jx, iy) * tx;
    let bottom = g(ix, jy) * (1.0 - tx) + g(jx, jy) * tx;
    Some(top * (1.0 - ty) + bottom * ty)
}

/// Sub-pixel edge points across the side from `a` to `b` (its middle
/// 90 %, off the corners), each where the grey level crosses half
/// way between the screen's inside and the wall outside.
fn edge_points(grey: &[f32], w: usize, h: usize, a: Point, b: Point, centre: Point) -> Vec<Point> {
    let (dx, dy) = (b.0 - a.0, b.1 - a.1);
    let len = dx.hypot(dy);
    if len < 10.0 {
        return Vec::new();
    }
    // The normal that points out of the screen.
    let mut n = (-dy / len, dx / len);
    let mid = ((a.0 + b.0) / 2.0, (a.1 + b.1) / 2.0);
    if (mid.0 - centre.0) * n.0 + (mid.1 - centre.1) * n.1 < 0.0 {
        n = (-n.0, -n.1);
    }
    let count = (len / 2.0).clamp(20.0, 400.0) as usize;
    // Far enough to reach a side the lens bows from the corners' chord.
    let reach = 30.0;
    let step = 0.25;
    let mut out = Vec::with_capacity(count);
    for k in 0..count {
        let t = 0.05 + 0.9 * (k as f64 + 0.5) / count as f64;
        let p = (a.0 + dx * t, a.1 + dy * t);
        // From inside the screen outwards, as far as the frame goes.
        let profile: Vec<f64> = (0..=(2.0 * reach / step) as usize)
            .map_while(|j| {
                let s = -reach + j as f64 * step;
                sample(grey, w, h, (p.0 + n.0 * s, p.1 + n.1 * s))
            })
            .collect();
        if profile.len() < 48 {
            continue;
        }
        let inside = profile[..8].iter().sum::<f64>() / 8.0;
        let outside = profile[profile.len() - 8..].iter().sum::<f64>() / 8.0;
        if inside - outside < 20.0 {
            continue;
        }
        let level = (inside + outside) / 2.0;
        if let Some(j) = profile
            .windows(2)
            .position(|v| v[0] >= level && v[1] < level)
        {
            let f = (profile[j] - level) / (profile[j] - profile[j + 1]);
            let s = -reach + (j as f64 + f) * step;
            out.push((p.0 + n.0 * s, p.1 + n.1 * s));
        }
    }
    out
}

/// A line `a x + b y = c` with `a^2 + b^2 = 1`.
type Line = (f64, f64, f64);

/// The total-least-squares line through `points` and its residuals'
/// sum of squares.
fn fit_line(points: &[Point]) -> (Line, f64) {
    let n = points.len() as f64;
    let (mx, my) = (
        points.iter().map(|p| p.0).sum::<f64>() / n,
        points.iter().map(|p| p.1).sum::<f64>() / n,
    );
    let (mut sxx, mut syy, mut sxy) = (0.0, 0.0, 0.0);
    for p in points {
        let (x, y) = (p.0 - mx, p.1 - my);
        sxx += x * x;
        syy += y * y;
        sxy += x * y;
    }
    // The normal is the eigenvector of the smaller eigenvalue.
    let angle = 0.5 * (2.0 * sxy).atan2(sxx - syy);
    let (a, b) = (-angle.sin(), angle.cos());
    let c = a * mx + b * my;
    let ss = points.iter().map(|p| (a * p.0 + b * p.1 - c).powi(2)).sum();
    ((a, b, c), ss)
}

/// The four sides' lines with the lens of `file` undone, and the RMS of
/// the edge points about them.
fn fit_sides(sides: &[Vec<Point>], file: &CalibrationFile) -> ([Line; 4], f64) {
    let mut lines = [(0.0, 0.0, 0.0); 4];
    let (mut ss, mut n) = (0.0, 0usize);
    for (k, side) in sides.iter().enumerate() {
        let ideal: Vec<Point> = side.iter().map(|&p| undistort(p, file)).collect();
        let (line, s) = fit_line(&ideal);
        lines[k] = line;
        ss += s;
        n += ideal.len();
    }
    (lines, (ss / n.max(1) as f64).sqrt())
}

/// The k1 that makes the sides straightest (golden-section search).
fn straightest(sides: &[Vec<Point>], (w, h): (usize, usize)) -> f64 {
    let cost = |k1: f64| {
        let file = CalibrationFile {
            width_px: w,
            height_px: h,
            corners_px: [[0.0; 2]; 4],
            k1,
        };
        fit_sides(sides, &file).1
    };
    let g = (5f64.sqrt() - 1.0) / 2.0;
    let (mut a, mut b) = (-MAX_K1, MAX_K1);
    let (mut c, mut d) = (b - g * (b - a), a + g * (b - a));
    let (mut fc, mut fd) = (cost(c), cost(d));
    for _ in 0..40 {
        if fc < fd {
            b = d;
            (d, fd) = (c, fc);
            c = b - g * (b - a);
            fc = cost(c);
        } else {
            a = c;
            (c, fc) = (d, fd);
            d = a + g * (b - a);
            fd = cost(d);
        }
    }
    (a + b) / 2.0
}

/// Where two lines meet, unless they are parallel.
fn meet(l: Line, m: Line) -> Option<Point> {
    let det = l.0 * m.1 - l.1 * m.0;
    (det.abs() > 1e-9).then(|| ((l.2 * m.1 - l.1 * m.2) / det, (l.0 * m.2 - l.2 * m.0) / det))
}

#[cfg(test)]
mod tests {
    use super::*;
    use crate::camera::calib::Calibration;
    use crate::camera::render::{Look, render};
    use twin::ScreenParams;
    use twin::rng::Noise;

    fn pose(corners: [[f64; 2]; 4], k1: f64) -> Calibration {
        Calibration::new(
            CalibrationFile {
                width_px: 640,
                height_px: 480,
                corners_px: corners,
                k1,
            },
            &ScreenParams::PAPER,
        )
        .expect("calibration")
    }

    #[test]
    fn the_screens_corners_are_found_within_half_a_pixel_at_several_poses() {
        let poses = [
            (
                [[142.0, 452.0], [515.0, 440.0], [498.0, 47.0], [165.0, 30.0]],
                -0.08,
            ),
            (
                [[100.0, 420.0], [560.0, 455.0], [540.0, 25.0], [120.0, 60.0]],
                0.0,
            ),
            (
                [[200.0, 400.0], [470.0, 410.0], [480.0, 90.0], [190.0, 70.0]],
                0.05,
            ),
            (
                [[60.0, 470.0], [600.0, 430.0], [590.0, 20.0], [80.0, 45.0]],
                -0.12,
            ),
        ];
        let mut noise = Noise::new(11);
        for (corners, k1) in poses {
            let cal = pose(corners, k1);
            // No dot: the screen alone, off the screen's edge of the world.
            let (frame, _) =
                render(&Look::default(), &cal, &[(-50.0, -50.0)], &mut noise).expect("frame");
            let found = find_screen(&frame, None).expect("the screen");
            for (got, want) in found.file.corners_px.iter().zip(corners) {
                let d = (got[0] - want[0]).hypot(got[1] - want[1]);
                assert!(d < 0.5, "{got:?} for {want:?} (k1 {k1}): {found:?}");
            }
            assert!((found.file.k1 - k1).abs() < 0.02, "{found:?} for k1 {k1}");
        }
    }

    #[test]
    fn a_dark_frame_or_a_screen_cut_by_the_border_is_no_calibration() {
        let dark = Frame::filled(64, 48, [20, 20, 20]).expect("frame");
        assert!(matches!(
            find_screen(&dark, None),
            Err(CalibrateError::NoScreen { .. })
        ));
        let cal = pose(
            [
                [-20.0, 500.0],
                [660.0, 500.0],
                [660.0, -20.0],
                [-20.0, -20.0],
            ],
            0.0,
        );
        let (frame, _) = render(
            &Look::default(),
            &cal,
            &[(-50.0, -50.0)],
            &mut Noise::new(1),
        )
        .expect("frame");
        assert_eq!(find_screen(&frame, None), Err(CalibrateError::Cut));
        assert_eq!(find_screen(&frame, Some(0.5)), Err(CalibrateError::K1(0.5)));
    }
}
