//! The screen as the camera sees it, for Foxglove's Image panel: the
//! camera's preview (`hw/camera/preview`) as a `foxglove.RawImage`, and
//! what the tracker made of it as `foxglove.ImageAnnotations` over it: the
//! calibrated screen's outline, the blob taken (green on the screen, red
//! off it) and a line of text (the dot's screen px, or why there is none).
//! `laser foxglove` serves them live and `laser record --scene` writes
//! them beside the bus (`/laser/<unit>/camera/image`,
//! `/laser/<unit>/camera/annotations`).

use foxglove::messages::{
    CircleAnnotation, Color, ImageAnnotations, Point2, PointsAnnotation, RawImage, TextAnnotation,
    Timestamp, points_annotation,
};
use laser_bus::hw::{HwCameraPreview, PreviewError};

/// The topic of `unit`'s camera image.
#[must_use]
pub fn image_topic(unit: &str) -> String {
    format!("/laser/{unit}/camera/image")
}

/// The topic of the annotations over it.
#[must_use]
pub fn annotations_topic(unit: &str) -> String {
    format!("/laser/{unit}/camera/annotations")
}

/// The camera's frame name for `unit`.
#[must_use]
pub fn frame_id(unit: &str) -> String {
    format!("{unit}/camera")
}

const fn rgba(r: f64, g: f64, b: f64, a: f64) -> Color {
    Color { r, g, b, a }
}

/// The screen's outline.
const SCREEN: Color = rgba(0.3, 0.6, 1.0, 1.0);
/// The dot, found on the screen.
const FOUND: Color = rgba(0.1, 0.9, 0.2, 1.0);
/// The blob, off the screen or not taken.
const OFF: Color = rgba(1.0, 0.2, 0.2, 1.0);
/// The text, on its shade.
const INK: Color = rgba(1.0, 1.0, 1.0, 1.0);
const SHADE: Color = rgba(0.0, 0.0, 0.0, 0.6);

/// A count of pixels as a float (exact below 2^53).
#[allow(clippy::cast_precision_loss)]
fn area(px: usize) -> f64 {
    px as f64
}

/// The preview's picture.
///
/// # Errors
/// Its pixels cannot be read (not base64, not `mono8`, not its size).
pub fn image(unit: &str, p: &HwCameraPreview, t: Timestamp) -> Result<RawImage, PreviewError> {
    let pixels = p.pixels()?;
    Ok(RawImage {
        timestamp: Some(t),
        frame_id: frame_id(unit),
        width: p.width,
        height: p.height,
        encoding: "mono8".into(),
        step: p.width,
        data: pixels.into(),
    })
}

/// What the tracker made of the preview's frame, in the picture's px
/// (origin at the top-left corner of the top-left pixel: the preview's
/// pixel centres are half a pixel in).
#[must_use]
pub fn annotations(p: &HwCameraPreview, t: Timestamp) -> ImageAnnotations {
    let at = |[x, y]: [f64; 2]| Point2 {
        x: x + 0.5,
        y: y + 0.5,
    };
    let mut points = Vec::new();
    if p.screen.len() >= 3 {
        points.push(PointsAnnotation {
            timestamp: Some(t),
            r#type: points_annotation::Type::LineLoop as i32,
            points: p.screen.iter().copied().map(at).collect(),
            outline_color: Some(SCREEN),
            thickness: 1.0,
            ..PointsAnnotation::default()
        });
    }
    let colour = if p.found { FOUND } else { OFF };
    let circles = p
        .dot
        .map(|dot| {
            // The blob's size in the picture, at least a few px to be seen.
            let diameter = p
                .blob
                .as_ref()
                .map_or(0.0, |b| {
                    2.0 * (area(b.area_px) / std::f64::consts::PI).sqrt() / p.scale
                })
                .max(6.0);
            CircleAnnotation {
                timestamp: Some(t),
                position: Some(at(dot)),
                diameter: diameter + 4.0,
                thickness: 2.0,
                fill_color: None,
                outline_color: Some(colour),
                metadata: Vec::new(),
            }
        })
        .into_iter()
        .collect();
    let text = match (p.found, p.x_px, p.y_px) {
        (true, Some(x), Some(y)) => format!("frame {}: dot at ({x:.1}, {y:.1}) px", p.frame),
        _ => format!(
            "frame {}: {}",
            p.frame,
            p.reason.as_deref().unwrap_or("no dot")
        ),
    };
    ImageAnnotations {
        timestamp: Some(t),
        circles,
        points,
        texts: vec![TextAnnotation {
            timestamp: Some(t),
            position: Some(Point2 { x: 4.0, y: 14.0 }),
            text,
            font_size: 12.0,
            text_color: Some(INK),
            background_color: Some(SHADE),
            metadata: Vec::new(),
        }],
        metadata: Vec::new(),
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    fn preview() -> HwCameraPreview {
        let mut p =
            HwCameraPreview::mono8(4, 3, &[0, 10, 20, 30, 40, 50, 60, 70, 80, 90, 100, 110]);
        p.frame = 7;
        p.scale = 2.0;
        p.screen = vec![[0.0, 0.0], [3.0, 0.0], [3.0, 2.0], [0.0, 2.0], [0.0, 0.0]];
        p.dot = Some([1.0, 2.0]);
        p.found = true;
        p.x_px = Some(320.25);
        p.y_px = Some(240.0);
        p
    }

    #[test]
    fn the_image_is_the_previews_pixels_row_by_row() {
        let t = Timestamp::new(5, 6);
        let img = image("gm6", &preview(), t).expect("readable");
        assert_eq!((img.width, img.height, img.step), (4, 3, 4));
        assert_eq!(img.encoding, "mono8");
        assert_eq!(img.frame_id, "gm6/camera");
        assert_eq!(img.data.len(), 12);
        assert_eq!(img.data[5], 50);
        assert_eq!(img.timestamp, Some(t));
    }

    #[test]
    fn a_preview_whose_pixels_do_not_fit_its_size_is_no_image() {
        let mut p = preview();
        p.width = 5;
        assert!(matches!(
            image("gm6", &p, Timestamp::new(0, 0)),
            Err(PreviewError::Size { .. })
        ));
    }

    #[test]
    fn the_annotations_place_the_screen_and_the_dot_on_pixel_centres() {
        let a = annotations(&preview(), Timestamp::new(0, 0));
        assert_eq!(a.points.len(), 1);
        assert_eq!(a.points[0].points.len(), 5);
        assert_eq!(a.points[0].points[2], Point2 { x: 3.5, y: 2.5 });
        assert_eq!(a.circles.len(), 1);
        assert_eq!(a.circles[0].position, Some(Point2 { x: 1.5, y: 2.5 }));
        assert_eq!(a.circles[0].outline_color, Some(FOUND));
        assert_eq!(a.texts[0].text, "frame 7: dot at (320.2, 240.0) px");
    }

    #[test]
    fn a_dot_off_the_screen_is_red_and_says_why() {
        let mut p = preview();
        p.found = false;
        p.x_px = None;
        p.y_px = None;
        p.reason = Some("off_screen".into());
        let a = annotations(&p, Timestamp::new(0, 0));
        assert_eq!(a.circles[0].outline_color, Some(OFF));
        assert_eq!(a.texts[0].text, "frame 7: off_screen");
        p.dot = None;
        p.screen.clear();
        let a = annotations(&p, Timestamp::new(0, 0));
        assert!(a.circles.is_empty() && a.points.is_empty());
    }
}
