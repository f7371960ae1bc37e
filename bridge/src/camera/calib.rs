//! Where the screen is in the image, and the lens: the map from image
//! pixels to the paper's screen pixels (480 px over 30.3 cm, x from the
//! left, y from the bottom) through the homography of the screen's four
//! corners, after undoing the lens's radial distortion.
//!
//! The lens: a point at `d` from the image's centre `c` (in units of half
//! the image's diagonal) is seen at `c + (p - c) (1 + k1 d^2)`, Brown's
//! first radial term; `k1 < 0` is barrel distortion, as most webcams
//! have.

use serde::{Deserialize, Serialize};
use thiserror::Error;
use twin::ScreenParams;

use super::homography::{Homography, HomographyError, Point};

/// The largest |k1| taken: beyond it, for barrel distortion, the model
/// cannot show the frame's corners (`r (1 + k1 r^2)` never reaches 1 for
/// k1 below -4/27), and no webcam is that bad.
pub const MAX_K1: f64 = 0.14;

/// Why a calibration cannot be used.
#[derive(Debug, Clone, PartialEq, Error)]
pub enum CalibrationError {
    /// The corners fix no homography.
    #[error("the screen's corners: {0}")]
    Corners(#[from] HomographyError),
    /// The distortion is out of range.
    #[error("k1 {0} is out of range: |k1| at most {MAX_K1}")]
    K1(f64),
    /// The frame's size is zero or not finite.
    #[error("a calibration for a {0}x{1} px frame: each side must be positive")]
    Size(usize, usize),
    /// The screen's parameters are not usable.
    #[error("the screen: {0}")]
    Screen(String),
}

/// The screen in the image: what `laser camera calibrate` finds and a
/// calibration file holds.
#[derive(Debug, Clone, Copy, PartialEq, Serialize, Deserialize, schemars::JsonSchema)]
#[serde(deny_unknown_fields)]
pub struct CalibrationFile {
    /// The frame's width, px.
    pub width_px: usize,
    /// The frame's height, px.
    pub height_px: usize,
    /// Image pixels of the screen's corners at (0, 0), (S, 0), (S, S) and
    /// (0, S) cm, S its side: bottom left, bottom right, top right, top
    /// left, as the camera sees them.
    pub corners_px: [[f64; 2]; 4],
    /// Radial distortion k1 [default: 0, none].
    #[serde(default)]
    pub k1: f64,
}

/// A usable calibration.
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct Calibration {
    file: CalibrationFile,
    screen: ScreenParams,
    /// Ideal image px to the paper's screen px.
    to_screen: Homography,
    /// And back.
    to_image: Homography,
}

impl Calibration {
    /// The calibration of `file` for `screen`.
    pub fn new(file: CalibrationFile, screen: &ScreenParams) -> Result<Self, CalibrationError> {
        screen
            .validate()
            .map_err(|e| CalibrationError::Screen(e.to_string()))?;
        if file.width_px == 0 || file.height_px == 0 {
            return Err(CalibrationError::Size(file.width_px, file.height_px));
        }
        if !(file.k1.is_finite() && file.k1.abs() <= MAX_K1) {
            return Err(CalibrationError::K1(file.k1));
        }
        let s = screen.resolution_px;
        let screen_px: [Point; 4] = [(0.0, 0.0), (s, 0.0), (s, s), (0.0, s)];
        let corners = file.corners_px.map(|[x, y]| (x, y));
        let undistorted = corners.map(|p| undistort(p, &file));
        let to_screen = Homography::from_points(&undistorted, &screen_px)?;
        let to_image = to_screen.inverse().ok_or(HomographyError::Degenerate)?;
        Ok(Self {
            file,
            screen: *screen,
            to_screen,
            to_image,
        })
    }

    /// What it was made of.
    #[must_use]
    pub fn file(&self) -> &CalibrationFile {
        &self.file
    }

    /// The screen it is for.
    #[must_use]
    pub fn screen(&self) -> &ScreenParams {
        &self.screen
    }

    /// The paper's screen px of the image point `p` (distorted, as the
    /// frame has it), or `None` on the horizon.
    #[must_use]
    pub fn to_screen_px(&self, p: Point) -> Option<Point> {
        self.to_screen.map(undistort(p, &self.file))
    }

    /// Whether the paper's screen px `p` is on the screen.
    #[must_use]
    pub fn on_screen(&self, p: Point) -> bool {
        let s = self.screen.resolution_px;
        (0.0..=s).contains(&p.0) && (0.0..=s).contains(&p.1)
    }

    /// The image point (distorted) of the paper's screen px `p`.
    #[must_use]
    pub fn screen_px_to_image(&self, p: Point) -> Option<Point> {
        self.to_image.map(p).map(|q| distort(q, &self.file))
    }

    /// The image point (distorted) of a point on the screen in cm, x from
    /// the left and y from the bottom.
    #[must_use]
    pub fn screen_cm_to_image(&self, p: Point) -> Option<Point> {
        let k = self.screen.resolution_px / self.screen.size_cm;
        self.screen_px_to_image((p.0 * k, p.1 * k))
    }
}

/// The image's centre and half its diagonal, px.
fn centre(file: &CalibrationFile) -> (Point, f64) {
    let (w, h) = (file.width_px as f64, file.height_px as f64);
    (((w - 1.0) / 2.0, (h - 1.0) / 2.0), w.hypot(h) / 2.0)
}

/// Where the lens shows the ideal image point `p`.
#[must_use]
pub fn distort(p: Point, file: &CalibrationFile) -> Point {
    if file.k1 == 0.0 {
        return p;
    }
    let (c, r) = centre(file);
    let (dx, dy) = ((p.0 - c.0) / r, (p.1 - c.1) / r);
    let f = 1.0 + file.k1 * (dx * dx + dy * dy);
    (c.0 + dx * f * r, c.1 + dy * f * r)
}

/// The ideal image point the lens shows at `p`: the inverse of
/// [`distort`], the radius by Newton's method (the radial map is
/// increasing over the frame for |k1| <= [`MAX_K1`]).
#[must_use]
pub fn undistort(p: Point, file: &CalibrationFile) -> Point {
    if file.k1 == 0.0 {
        return p;
    }
    let (c, r) = centre(file);
    let (px, py) = ((p.0 - c.0) / r, (p.1 - c.1) / r);
    let rd = px.hypot(py);
    if rd == 0.0 {
        return p;
    }
    let k1 = file.k1;
    let mut ru = rd;
    for _ in 0..30 {
        let f = ru * (1.0 + k1 * ru * ru) - rd;
        let step = f / (1.0 + 3.0 * k1 * ru * ru).max(1e-3);
        ru -= step;
        if step.abs() < 1e-14 {
            break;
        }
    }
    let scale = ru / rd;
    (c.0 + px * scale * r, c.1 + py * scale * r)
}

#[cfg(test)]
mod tests {
    use super::*;
    use approx::assert_abs_diff_eq;

    fn file(k1: f64) -> CalibrationFile {
        CalibrationFile {
            width_px: 640,
            height_px: 480,
            corners_px: [[150.0, 440.0], [500.0, 455.0], [520.0, 40.0], [160.0, 30.0]],
            k1,
        }
    }

    #[test]
    fn the_corners_are_the_screens_corners_in_paper_pixels() {
        let c = Calibration::new(file(-0.1), &ScreenParams::PAPER).expect("calibration");
        let want = [(0.0, 0.0), (480.0, 0.0), (480.0, 480.0), (0.0, 480.0)];
        for (corner, w) in c.file().corners_px.iter().zip(want) {
            let s = c.to_screen_px((corner[0], corner[1])).expect("finite");
            assert_abs_diff_eq!(s.0, w.0, epsilon = 1e-6);
            assert_abs_diff_eq!(s.1, w.1, epsilon = 1e-6);
        }
        // The centre of the screen and back.
        let i = c.screen_cm_to_image((15.15, 15.15)).expect("finite");
        let s = c.to_screen_px(i).expect("finite");
        assert_abs_diff_eq!(s.0, 240.0, epsilon = 1e-6);
        assert_abs_diff_eq!(s.1, 240.0, epsilon = 1e-6);
        assert!(c.on_screen(s));
        assert!(!c.on_screen((-1.0, 240.0)));
    }

    #[test]
    fn undistort_inverts_distort_across_the_frame() {
        for k1 in [-0.14, -0.1, 0.05, 0.14] {
            let f = file(k1);
            for p in [(0.0, 0.0), (639.0, 479.0), (320.0, 10.0), (100.0, 400.0)] {
                let back = distort(undistort(p, &f), &f);
                assert_abs_diff_eq!(back.0, p.0, epsilon = 1e-7);
                assert_abs_diff_eq!(back.1, p.1, epsilon = 1e-7);
            }
        }
    }

    #[test]
    fn a_calibration_out_of_range_is_refused_with_why() {
        let e = Calibration::new(file(0.5), &ScreenParams::PAPER).expect_err("k1");
        assert_eq!(e.to_string(), "k1 0.5 is out of range: |k1| at most 0.14");
        let mut line = file(0.0);
        line.corners_px = [[0.0, 0.0], [1.0, 1.0], [2.0, 2.0], [0.0, 5.0]];
        let e = Calibration::new(line, &ScreenParams::PAPER).expect_err("line");
        assert!(e.to_string().contains("on a line"), "{e}");
    }
}
