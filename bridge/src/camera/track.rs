//! One frame to one camera sample: the dot found by blob analysis and put
//! on the paper's screen pixels by the calibration, or a verdict with a
//! reason (no dot, the dot off the calibrated screen, two candidates, a
//! frame too dark, overexposed or of another size than the calibration).

use serde::Serialize;

use super::blob::{Blob, BlobParams, detect};
use super::calib::Calibration;
use super::frame::Frame;

/// What one frame gave, as `laser camera --json` prints it beside the
/// `hw/camera` payload.
#[derive(Debug, Clone, PartialEq, Serialize)]
pub struct Tracked {
    /// Whether the dot was found on the screen.
    pub found: bool,
    /// The dot, the paper's screen px from the left (when found).
    pub x_px: Option<f64>,
    /// The dot, px from the bottom (when found).
    pub y_px: Option<f64>,
    /// Why not, in one word (when not found).
    #[serde(skip_serializing_if = "Option::is_none")]
    pub reason: Option<&'static str>,
    /// Why not, in words.
    #[serde(skip_serializing_if = "Option::is_none")]
    pub why: Option<String>,
    /// The blob taken (also when it is off the screen).
    #[serde(skip_serializing_if = "Option::is_none")]
    pub blob: Option<Blob>,
    /// The screen's red level, DN.
    pub background_dn: f64,
    /// The red excess's noise std, DN.
    pub noise_dn: f64,
    /// Candidates before the gates.
    pub candidates: usize,
}

impl Tracked {
    fn missed(reason: &'static str, why: String) -> Self {
        Self {
            found: false,
            x_px: None,
            y_px: None,
            reason: Some(reason),
            why: Some(why),
            blob: None,
            background_dn: 0.0,
            noise_dn: 0.0,
            candidates: 0,
        }
    }
}

/// The dot of `frame` on the screen of `calibration`.
#[must_use]
pub fn track(frame: &Frame, calibration: &Calibration, params: &BlobParams) -> Tracked {
    let file = calibration.file();
    if (frame.width(), frame.height()) != (file.width_px, file.height_px) {
        return Tracked::missed(
            "size",
            format!(
                "a {}x{} px frame, but the calibration is for {}x{} px",
                frame.width(),
                frame.height(),
                file.width_px,
                file.height_px
            ),
        );
    }
    let d = detect(frame, params);
    let mut t = match d.dot {
        Err(miss) => Tracked::missed(miss.name(), miss.to_string()),
        Ok(blob) => match calibration.to_screen_px((blob.x_img, blob.y_img)) {
            Some(p) if calibration.on_screen(p) => Tracked {
                found: true,
                x_px: Some(p.0),
                y_px: Some(p.1),
                reason: None,
                why: None,
                blob: Some(blob),
                background_dn: 0.0,
                noise_dn: 0.0,
                candidates: 0,
            },
            Some(p) => Tracked {
                blob: Some(blob),
                ..Tracked::missed(
                    "off_screen",
                    format!(
                        "the dot is off the calibrated screen, at ({:.1}, {:.1}) px",
                        p.0, p.1
                    ),
                )
            },
            None => Tracked {
                blob: Some(blob),
                ..Tracked::missed("off_screen", "the dot is on the screen's horizon".into())
            },
        },
    };
    t.background_dn = d.background_dn;
    t.noise_dn = d.noise_dn;
    t.candidates = d.candidates;
    t
}

/// The reasons a frame gives no dot, in the order a status lists them.
pub const REASONS: [&str; 8] = [
    "no_dot",
    "none_fit",
    "two_candidates",
    "dark",
    "overexposed",
    "off_screen",
    "size",
    "decode",
];
