//! The preview of a frame for a person to look at: the frame in grey,
//! shrunk by a whole factor to at most [`PREVIEW_WIDTH`] px across (each
//! picture pixel the mean of the block it covers, which also averages the
//! sensor noise away), with the calibrated screen's outline and the blob
//! taken in picture pixels.

use laser_bus::hw::HwCameraPreview;

use super::calib::Calibration;
use super::frame::Frame;
use super::track::Tracked;

/// The widest preview, px: a terminal's camera view shows fewer.
pub const PREVIEW_WIDTH: usize = 160;

/// Points of the outline along each edge of the screen.
const EDGE_POINTS: usize = 12;

/// The preview of `frame` (captured at `t_s`, number `index`), what the
/// tracker made of it, and the screen's outline when calibrated.
#[must_use]
pub fn preview(
    frame: &Frame,
    t_s: f64,
    index: u64,
    calibration: Option<&Calibration>,
    tracked: &Tracked,
) -> HwCameraPreview {
    let (w, h) = (frame.width(), frame.height());
    let scale = w.div_ceil(PREVIEW_WIDTH).max(1);
    let (pw, ph) = (w / scale, h / scale);
    let rgb = frame.rgb();
    let mut sums = vec![0u32; pw * ph];
    for y in 0..ph * scale {
        let row = &rgb[y * w * 3..(y * w + pw * scale) * 3];
        let out = &mut sums[(y / scale) * pw..(y / scale + 1) * pw];
        for (x, px) in row.chunks_exact(3).enumerate() {
            // Luma (BT.601), in 1/1000ths.
            out[x / scale] +=
                299 * u32::from(px[0]) + 587 * u32::from(px[1]) + 114 * u32::from(px[2]);
        }
    }
    let n = (scale * scale * 1000) as u32;
    let pixels: Vec<u8> = sums
        .iter()
        .map(|&s| ((s + n / 2) / n).min(255) as u8)
        .collect();
    let mut p = HwCameraPreview::mono8(pw as u32, ph as u32, &pixels);
    let k = scale as f64;
    // Pixel centres: image px x maps to picture px (x + 0.5) / k - 0.5.
    let to_picture = |(x, y): (f64, f64)| [(x + 0.5) / k - 0.5, (y + 0.5) / k - 0.5];
    p.t_s = t_s;
    p.frame = index;
    p.scale = k;
    if let Some(cal) = calibration {
        let s = cal.screen().size_cm;
        let corners = [(0.0, 0.0), (s, 0.0), (s, s), (0.0, s)];
        for (i, a) in corners.iter().enumerate() {
            let b = corners[(i + 1) % 4];
            for j in 0..EDGE_POINTS {
                let f = j as f64 / EDGE_POINTS as f64;
                let at = (a.0 + (b.0 - a.0) * f, a.1 + (b.1 - a.1) * f);
                if let Some(q) = cal.screen_cm_to_image(at) {
                    p.screen.push(to_picture(q));
                }
            }
        }
        if let Some(&first) = p.screen.first() {
            p.screen.push(first);
        }
    }
    p.dot = tracked.blob.map(|b| to_picture((b.x_img, b.y_img)));
    p.found = tracked.found;
    p.x_px = tracked.x_px;
    p.y_px = tracked.y_px;
    p.reason = tracked.reason.map(str::to_owned);
    p.blob = tracked.blob;
    p
}

#[cfg(test)]
mod tests {
    use super::*;
    use crate::camera::render::{DEFAULT_CAMERA, Look, render};
    use crate::camera::{BlobParams, track};
    use twin::ScreenParams;
    use twin::rng::Noise;

    #[test]
    fn a_rendered_frame_shrinks_to_160_px_with_its_screen_and_dot_where_the_frame_has_them() {
        let cal = Calibration::new(DEFAULT_CAMERA, &ScreenParams::PAPER).expect("calibration");
        let (frame, truth) =
            render(&Look::default(), &cal, &[(10.0, 20.0)], &mut Noise::new(2)).expect("frame");
        let tracked = track(&frame, &cal, &BlobParams::default());
        assert!(tracked.found);
        let p = preview(&frame, 1.5, 7, Some(&cal), &tracked);
        assert_eq!((p.width, p.height, p.scale), (160, 120, 4.0));
        assert_eq!((p.t_s, p.frame, p.found), (1.5, 7, true));
        let pixels = p.pixels().expect("pixels");
        assert_eq!(pixels.len(), 160 * 120);
        // The dot where the truth is, a quarter of the way in picture px.
        let dot = p.dot.expect("dot");
        assert!(
            (dot[0] - ((truth.x_img + 0.5) / 4.0 - 0.5)).abs() < 0.1,
            "{dot:?}"
        );
        assert!(
            (dot[1] - ((truth.y_img + 0.5) / 4.0 - 0.5)).abs() < 0.1,
            "{dot:?}"
        );
        // The outline's first point is the screen's bottom left corner,
        // and it is closed.
        let c = DEFAULT_CAMERA.corners_px[0];
        let first = p.screen[0];
        assert!(
            (first[0] - ((c[0] + 0.5) / 4.0 - 0.5)).abs() < 0.01,
            "{first:?}"
        );
        assert!(
            (first[1] - ((c[1] + 0.5) / 4.0 - 0.5)).abs() < 0.01,
            "{first:?}"
        );
        assert_eq!(p.screen.first(), p.screen.last());
        assert_eq!(p.screen.len(), 4 * EDGE_POINTS + 1);
        // The lit screen is brighter than the wall around it.
        let at = |x: f64, y: f64| f64::from(pixels[y as usize * 160 + x as usize]);
        assert!(at(80.0, 60.0) > at(2.0, 2.0) + 50.0);
    }

    #[test]
    fn a_preview_keeps_what_the_tracker_said_of_a_frame_without_the_dot() {
        let frame = Frame::filled(64, 48, [10, 10, 10]).expect("frame");
        let tracked = Tracked {
            found: false,
            x_px: None,
            y_px: None,
            reason: Some("dark"),
            why: Some("dark".into()),
            blob: None,
            background_dn: 0.0,
            noise_dn: 0.0,
            candidates: 0,
        };
        let p = preview(&frame, 0.0, 0, None, &tracked);
        assert_eq!((p.width, p.height, p.scale), (64, 48, 1.0));
        assert_eq!(p.reason.as_deref(), Some("dark"));
        assert!(p.screen.is_empty() && p.dot.is_none());
        assert!(p.pixels().expect("pixels").iter().all(|&v| v == 10));
    }
}
