//! A virtual webcam: the screen drawn the way a camera off its axis sees
//! it, with the dot where the gimbal points. The screen in perspective
//! (the calibration's homography) through a lens with radial distortion,
//! dimmer towards the corners (vignetting), the wall around it darker;
//! the dot a Gaussian spot on the screen, red, so bright at its centre
//! that every channel saturates (a whitish core), averaged over the
//! positions it passes during the exposure (motion blur); sensor noise,
//! 8-bit quantisation and, if asked, JPEG compression. Each frame comes
//! with its truth: where the dot's centre is, on the screen and in the
//! image.

use serde::Serialize;
use twin::rng::Noise;

use super::calib::{Calibration, CalibrationFile};
use super::frame::{Frame, FrameError};
use super::homography::Point;

/// The virtual webcam's geometry when none is given: a 640x480 camera
/// below and to the left of the screen's axis, slightly barrel-distorted.
pub const DEFAULT_CAMERA: CalibrationFile = CalibrationFile {
    width_px: 640,
    height_px: 480,
    corners_px: [[142.0, 452.0], [515.0, 440.0], [498.0, 47.0], [165.0, 30.0]],
    k1: -0.08,
};

/// How the virtual camera sees.
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct Look {
    /// The white screen's level at the image's centre, DN [default: 190].
    pub screen_dn: f64,
    /// The wall around the screen, r g b, DN [default: 60, 55, 50].
    pub wall_dn: [f64; 3],
    /// Light lost at the image's corners, a fraction [default: 0.25].
    pub vignetting: f64,
    /// The dot's radius (std of its Gaussian) on the screen, cm
    /// [default: 0.12].
    pub dot_sigma_cm: f64,
    /// The dot's red at its centre over the screen's, DN [default: 600]:
    /// far above full scale, so that its centre saturates.
    pub dot_red_dn: f64,
    /// Its centre's green and blue over the screen's, DN [default: 250]:
    /// the whitish core.
    pub dot_core_dn: f64,
    /// Sensor noise, std per channel, DN [default: 2].
    pub noise_dn: f64,
    /// Positions averaged over the exposure [default: 8].
    pub exposure_samples: usize,
    /// JPEG quality 1-100, or none for a lossless frame [default: none].
    pub jpeg_quality: Option<u8>,
}

impl Default for Look {
    fn default() -> Self {
        Self {
            screen_dn: 190.0,
            wall_dn: [60.0, 55.0, 50.0],
            vignetting: 0.25,
            dot_sigma_cm: 0.12,
            dot_red_dn: 600.0,
            dot_core_dn: 250.0,
            noise_dn: 2.0,
            exposure_samples: 8,
            jpeg_quality: None,
        }
    }
}

/// Where the dot really was in a rendered frame.
#[derive(Debug, Clone, Copy, PartialEq, Serialize)]
pub struct Truth {
    /// The dot's centre over the exposure, the paper's screen px from
    /// the left.
    pub x_px: f64,
    /// And from the bottom.
    pub y_px: f64,
    /// Its centre in the image, px from the left.
    pub x_img: f64,
    /// And from the top.
    pub y_img: f64,
    /// Whether the centre is on the screen.
    pub on_screen: bool,
}

/// Why no frame was rendered.
#[derive(Debug, thiserror::Error)]
pub enum RenderError {
    /// No position to draw.
    #[error("no dot position over the exposure")]
    NoPath,
    /// A position is not finite.
    #[error("a dot position is not finite")]
    NotFinite,
    /// The frame could not be made.
    #[error(transparent)]
    Frame(#[from] FrameError),
    /// The image could not be encoded or decoded again.
    #[error("image: {0}")]
    Encode(String),
}

/// Renders the frame of the dot passing through `path_cm` (screen cm, x
/// from the left, y from the bottom; evenly over the exposure) as the
/// camera of `calibration` sees it, each pixel's noise drawn from `noise`.
pub fn render(
    look: &Look,
    calibration: &Calibration,
    path_cm: &[Point],
    noise: &mut Noise,
) -> Result<(Frame, Truth), RenderError> {
    Webcam::new(*look, *calibration).draw(path_cm, || noise.gaussian() as f32)
}

/// The virtual webcam with what does not change between its frames
/// worked out once: where each pixel looks on the screen and the lit
/// screen and wall without the dot.
#[derive(Debug, Clone)]
pub struct Webcam {
    look: Look,
    calibration: Calibration,
    /// Per pixel, the paper's screen px it sees (NaN off the screen).
    screen_px: Vec<(f32, f32)>,
    /// Per pixel, the lit screen or wall's r g b and the vignetting.
    backdrop: Vec<[f32; 4]>,
}

/// Gaussian samples a [`Webcam::frame`] draws its noise from.
const NOISE_TABLE: usize = 1 << 16;

impl Webcam {
    /// The webcam of `calibration` with `look`.
    #[must_use]
    pub fn new(look: Look, calibration: Calibration) -> Self {
        let file = calibration.file();
        let (w, h) = (file.width_px, file.height_px);
        let side = calibration.screen().resolution_px;
        let (cx, cy) = ((w as f64 - 1.0) / 2.0, (h as f64 - 1.0) / 2.0);
        let diag2 = cx * cx + cy * cy;
        let mut screen_px = Vec::with_capacity(w * h);
        let mut backdrop = Vec::with_capacity(w * h);
        for y in 0..h {
            for x in 0..w {
                let (fx, fy) = (x as f64, y as f64);
                let vig = 1.0 - look.vignetting * ((fx - cx).powi(2) + (fy - cy).powi(2)) / diag2;
                let s = calibration
                    .to_screen_px((fx, fy))
                    .filter(|s| (0.0..=side).contains(&s.0) && (0.0..=side).contains(&s.1));
                let base = match s {
                    Some(_) => [look.screen_dn * vig; 3],
                    None => look.wall_dn.map(|v| v * vig),
                };
                screen_px.push(s.map_or((f32::NAN, f32::NAN), |s| (s.0 as f32, s.1 as f32)));
                backdrop.push([base[0] as f32, base[1] as f32, base[2] as f32, vig as f32]);
            }
        }
        Self {
            look,
            calibration,
            screen_px,
            backdrop,
        }
    }

    /// The calibration it sees through.
    #[must_use]
    pub fn calibration(&self) -> &Calibration {
        &self.calibration
    }

    /// A frame of the dot along `path_cm`, its noise taken from a table of
    /// Gaussian samples at a place `noise` picks (fast enough for an
    /// emulated camera at its frame rate; [`render`] draws each pixel's
    /// noise afresh).
    pub fn frame(
        &self,
        path_cm: &[Point],
        noise: &mut Noise,
        table: &NoiseTable,
    ) -> Result<(Frame, Truth), RenderError> {
        let start = (noise.uniform() * NOISE_TABLE as f64) as usize;
        let stride = 2 * ((noise.uniform() * 4096.0) as usize) + 1;
        let mut k = start;
        self.draw(path_cm, || {
            k = (k + stride) & (NOISE_TABLE - 1);
            table.0[k]
        })
    }

    fn draw(
        &self,
        path_cm: &[Point],
        mut noise: impl FnMut() -> f32,
    ) -> Result<(Frame, Truth), RenderError> {
        if path_cm.is_empty() {
            return Err(RenderError::NoPath);
        }
        if path_cm
            .iter()
            .any(|p| !(p.0.is_finite() && p.1.is_finite()))
        {
            return Err(RenderError::NotFinite);
        }
        let look = &self.look;
        let calibration = &self.calibration;
        let file = calibration.file();
        let (w, h) = (file.width_px, file.height_px);
        let screen = calibration.screen();
        let k = screen.resolution_px / screen.size_cm;
        // The exposure's positions, in screen px, at most
        // `exposure_samples`.
        let n = look.exposure_samples.clamp(1, path_cm.len() * 64);
        let at = |t: f64| {
            let f = t * (path_cm.len() - 1) as f64;
            let (i, u) = (f.floor() as usize, f.fract());
            let (a, b) = (path_cm[i], path_cm[(i + 1).min(path_cm.len() - 1)]);
            ((a.0 + (b.0 - a.0) * u) * k, (a.1 + (b.1 - a.1) * u) * k)
        };
        let samples: Vec<Point> = (0..n)
            .map(|i| {
                at(if n == 1 {
                    0.5
                } else {
                    i as f64 / (n - 1) as f64
                })
            })
            .collect();
        let centre = (
            samples.iter().map(|p| p.0).sum::<f64>() / n as f64,
            samples.iter().map(|p| p.1).sum::<f64>() / n as f64,
        );
        let sigma_px = (look.dot_sigma_cm * k).max(1e-3);
        let reach = 6.0 * sigma_px;
        let (lo, hi) = samples.iter().fold(
            (
                (f64::INFINITY, f64::INFINITY),
                (f64::NEG_INFINITY, f64::NEG_INFINITY),
            ),
            |(lo, hi), p| {
                (
                    (lo.0.min(p.0), lo.1.min(p.1)),
                    (hi.0.max(p.0), hi.1.max(p.1)),
                )
            },
        );
        let noise_dn = look.noise_dn as f32;
        let mut rgb = vec![0u8; w * h * 3];
        for ((out, s), base) in rgb
            .chunks_exact_mut(3)
            .zip(&self.screen_px)
            .zip(&self.backdrop)
        {
            let mut px = [base[0], base[1], base[2]];
            let (sx, sy) = (f64::from(s.0), f64::from(s.1));
            // NaN (off the screen) fails every comparison.
            if sx > lo.0 - reach && sx < hi.0 + reach && sy > lo.1 - reach && sy < hi.1 + reach {
                let vig = f64::from(base[3]);
                let i = samples
                    .iter()
                    .map(|d| {
                        let d2 = (sx - d.0).powi(2) + (sy - d.1).powi(2);
                        (-d2 / (2.0 * sigma_px * sigma_px)).exp()
                    })
                    .sum::<f64>()
                    / n as f64;
                px[0] += (look.dot_red_dn * i * vig) as f32;
                let core = (look.dot_core_dn * (i - 0.5).max(0.0) * 2.0 * vig) as f32;
                px[1] += core;
                px[2] += core;
            }
            for (o, v) in out.iter_mut().zip(px) {
                *o = quantise(v + noise_dn * noise());
            }
        }
        let frame = Frame::new(w, h, rgb)?;
        let frame = match look.jpeg_quality {
            Some(q) => jpeg_round_trip(&frame, q)?,
            None => frame,
        };
        let image = calibration
            .screen_px_to_image(centre)
            .unwrap_or((f64::NAN, f64::NAN));
        Ok((
            frame,
            Truth {
                x_px: centre.0,
                y_px: centre.1,
                x_img: image.0,
                y_img: image.1,
                on_screen: calibration.on_screen(centre),
            },
        ))
    }
}

/// Standard normal samples for [`Webcam::frame`].
#[derive(Debug, Clone)]
pub struct NoiseTable(Vec<f32>);

impl NoiseTable {
    /// The table from `seed`.
    #[must_use]
    pub fn new(seed: u64) -> Self {
        let mut n = Noise::new(seed);
        Self((0..NOISE_TABLE).map(|_| n.gaussian() as f32).collect())
    }
}

/// An 8-bit level: `v` rounded (halves up) and held to 0..=255 (NaN: 0).
fn quantise(v: f32) -> u8 {
    // A float to integer cast saturates, and takes NaN to 0.
    (v + 0.5) as u8
}

/// The frame as a JPEG of `quality` would give it back.
pub fn jpeg_round_trip(frame: &Frame, quality: u8) -> Result<Frame, RenderError> {
    let bytes = encode_jpeg(frame, quality)?;
    super::decode::decode(&bytes).map_err(|e| RenderError::Encode(e.to_string()))
}

/// The frame as JPEG bytes of `quality` (1-100).
pub fn encode_jpeg(frame: &Frame, quality: u8) -> Result<Vec<u8>, RenderError> {
    let mut bytes = Vec::new();
    let encoder =
        image::codecs::jpeg::JpegEncoder::new_with_quality(&mut bytes, quality.clamp(1, 100));
    encode(frame, encoder)?;
    Ok(bytes)
}

/// The frame as PNG bytes.
pub fn encode_png(frame: &Frame) -> Result<Vec<u8>, RenderError> {
    let mut bytes = Vec::new();
    encode(frame, image::codecs::png::PngEncoder::new(&mut bytes))?;
    Ok(bytes)
}

fn encode(frame: &Frame, encoder: impl image::ImageEncoder) -> Result<(), RenderError> {
    encoder
        .write_image(
            frame.rgb(),
            frame.width() as u32,
            frame.height() as u32,
            image::ExtendedColorType::Rgb8,
        )
        .map_err(|e| RenderError::Encode(e.to_string()))
}
