//! The pipeline on rendered frames: the dot found where it was drawn.

use twin::ScreenParams;
use twin::rng::Noise;

use super::*;

/// A 640x480 webcam below and to the left of the screen's axis, with a
/// slight barrel distortion.
fn camera(k1: f64) -> Calibration {
    Calibration::new(
        CalibrationFile {
            width_px: 640,
            height_px: 480,
            corners_px: [[142.0, 452.0], [515.0, 440.0], [498.0, 47.0], [165.0, 30.0]],
            k1,
        },
        &ScreenParams::PAPER,
    )
    .expect("calibration")
}

/// The RMS distance in image px between the found and the drawn centres
/// over `n` frames at positions spread over the screen, and the same in
/// the paper's screen px.
fn rms_error(look: &Look, calibration: &Calibration, n: usize, seed: u64) -> (f64, f64) {
    let mut noise = Noise::new(seed);
    let mut place = twin::rng::Rng::new(seed + 1);
    let (mut image2, mut screen2) = (0.0, 0.0);
    for _ in 0..n {
        let p = (place.range(2.0, 28.3), place.range(2.0, 28.3));
        let (frame, truth) = render(look, calibration, &[p], &mut noise).expect("frame");
        let dot = detect(&frame, &BlobParams::default()).dot.expect("a dot");
        image2 += (dot.x_img - truth.x_img).powi(2) + (dot.y_img - truth.y_img).powi(2);
        let s = calibration
            .to_screen_px((dot.x_img, dot.y_img))
            .expect("on the plane");
        screen2 += (s.0 - truth.x_px).powi(2) + (s.1 - truth.y_px).powi(2);
    }
    ((image2 / n as f64).sqrt(), (screen2 / n as f64).sqrt())
}

#[test]
fn a_rendered_dot_is_found_within_a_seventh_of_a_pixel_on_lossless_frames() {
    let (image, screen) = rms_error(&Look::default(), &camera(-0.08), 40, 1);
    assert!(image < 0.15, "RMS {image} image px");
    assert!(screen < 0.25, "RMS {screen} screen px");
}

#[test]
fn a_rendered_dot_is_found_within_a_third_of_a_pixel_on_jpeg_frames() {
    let look = Look {
        jpeg_quality: Some(80),
        ..Look::default()
    };
    let (image, _) = rms_error(&look, &camera(-0.08), 40, 2);
    assert!(image < 0.35, "RMS {image} image px");
}

#[test]
fn a_moving_dot_is_found_at_the_middle_of_its_smear() {
    let cal = camera(0.0);
    let mut noise = Noise::new(3);
    // 2 cm across the exposure: a streak, found at its middle.
    let (frame, truth) = render(
        &Look::default(),
        &cal,
        &[(10.0, 15.0), (12.0, 15.0)],
        &mut noise,
    )
    .expect("frame");
    let dot = detect(&frame, &BlobParams::default()).dot.expect("a dot");
    assert!(dot.elongation > 2.0, "{dot:?}");
    let s = cal.to_screen_px((dot.x_img, dot.y_img)).expect("plane");
    assert!((s.0 - truth.x_px).abs() < 0.5, "{s:?} {truth:?}");
    assert!((s.1 - truth.y_px).abs() < 0.5, "{s:?} {truth:?}");
}

#[test]
fn a_dot_off_the_screen_is_not_drawn_and_not_found() {
    let cal = camera(0.0);
    let mut noise = Noise::new(4);
    let (frame, truth) =
        render(&Look::default(), &cal, &[(-3.0, 15.0)], &mut noise).expect("frame");
    assert!(!truth.on_screen);
    // The screen's edges against the wall may leave candidates; none is
    // red.
    let miss = detect(&frame, &BlobParams::default())
        .dot
        .expect_err("none");
    assert!(
        matches!(miss, Miss::NoDot | Miss::NoneFit { .. }),
        "{miss:?}"
    );
}

#[test]
fn png_and_jpeg_bytes_decode_to_the_frame_and_damage_is_named() {
    let cal = camera(0.0);
    let mut noise = Noise::new(5);
    let (frame, _) = render(&Look::default(), &cal, &[(15.0, 15.0)], &mut noise).expect("frame");
    let png = render::encode_png(&frame).expect("png");
    assert_eq!(decode::decode(&png).expect("decoded"), frame);
    let jpeg = render::encode_jpeg(&frame, 90).expect("jpeg");
    let back = decode::decode(&jpeg).expect("decoded");
    assert_eq!((back.width(), back.height()), (640, 480));
    let cut = decode::decode(&png[..png.len() / 2]).expect_err("cut");
    assert!(cut.to_string().starts_with("a damaged image"), "{cut}");
    assert_eq!(
        decode::decode(b"P6 1 1 255 abc")
            .expect_err("ppm")
            .to_string(),
        "not a PNG or JPEG image"
    );
}

#[test]
fn a_tracked_frame_is_on_the_papers_screen_pixels_or_says_why_not() {
    let cal = camera(-0.08);
    let mut noise = Noise::new(6);
    let look = Look::default();
    let (frame, truth) = render(&look, &cal, &[(20.0, 10.0)], &mut noise).expect("frame");
    let t = track(&frame, &cal, &BlobParams::default());
    assert!(t.found, "{t:?}");
    // 20 cm and 10 cm are 316.8 px and 158.4 px on the paper's screen.
    assert!(
        (t.x_px.expect("x") - 20.0 * 480.0 / 30.3).abs() < 0.3,
        "{t:?}"
    );
    assert!((t.y_px.expect("y") - truth.y_px).abs() < 0.3, "{t:?}");
    // Drawn with another camera's corners, the same dot is off this
    // calibration's screen.
    let wide = Calibration::new(
        CalibrationFile {
            corners_px: [[42.0, 452.0], [415.0, 440.0], [398.0, 47.0], [65.0, 30.0]],
            ..*cal.file()
        },
        &ScreenParams::PAPER,
    )
    .expect("calibration");
    let (frame, _) = render(&look, &wide, &[(1.0, 15.0)], &mut noise).expect("frame");
    let t = track(&frame, &cal, &BlobParams::default());
    assert_eq!(t.reason, Some("off_screen"), "{t:?}");
    assert!(t.blob.is_some());
    let small = Frame::filled(320, 240, [180; 3]).expect("frame");
    let t = track(&small, &cal, &BlobParams::default());
    assert_eq!(t.reason, Some("size"));
    assert_eq!(
        t.why.as_deref(),
        Some("a 320x240 px frame, but the calibration is for 640x480 px")
    );
}
