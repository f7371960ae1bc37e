//! `laser bench --only camera`: the blob analysis timed on the virtual
//! webcam's frames and its centre measured against their truth; the same
//! frames through OpenCV's threshold-and-moments pipeline in Python
//! (`opencv_dot.py`, when a Python with OpenCV is there), side by side in
//! the same run; and the previews the dashboard's camera view is benched
//! on.

use std::path::{Path, PathBuf};
use std::time::Instant;

use anyhow::{Context, Result, bail};
use twin::ScreenParams;
use twin::bench::Figure;
use twin::rng::Noise;

use super::{PREVIEW_HZ, RENDER_CAMERA, offline_path};
use crate::camera::calib::{Calibration, CalibrationFile};
use crate::camera::render::{Look, render};
use crate::camera::track::track;
use crate::camera::{BlobParams, decode};

/// OpenCV's pipeline, run by the bench with the Python it is given.
const OPENCV_DOT: &str = include_str!("opencv_dot.py");

/// `laser bench --only camera`: the blob analysis alone and with JPEG
/// decoding on 640x480 and 1280x720 frames of the virtual webcam (each a
/// median of `rounds`), and the centre's accuracy against the truth on 40
/// frames, lossless and JPEG quality 80.
pub fn figures(rounds: usize) -> Result<Vec<Figure>> {
    use twin::bench::time_it;
    let screen = ScreenParams::PAPER;
    let hd = hd_camera();
    let params = BlobParams::default();
    let mut out = Vec::new();
    // A 120 fps budget on one core at 640x480, 30 fps at 1280x720.
    for (file, detect_name, decode_name, budget_us) in [
        (
            RENDER_CAMERA,
            "camera: find the dot in a 640x480 frame",
            "camera: decode a 640x480 JPEG (q80) and find the dot",
            8333.0,
        ),
        (
            hd,
            "camera: find the dot in a 1280x720 frame",
            "camera: decode a 1280x720 JPEG (q80) and find the dot",
            33333.0,
        ),
    ] {
        let cal = Calibration::new(file, &screen)?;
        let (frame, _) = render(&Look::default(), &cal, &[(12.0, 17.0)], &mut Noise::new(3))?;
        let jpeg = crate::camera::render::encode_jpeg(&frame, 80)?;
        if track(&frame, &cal, &params).found {
            let timed = time_it(rounds, || {
                std::hint::black_box(track(std::hint::black_box(&frame), &cal, &params));
            });
            out.push(Figure::us(detect_name, timed, budget_us));
        } else {
            bail!("the bench's frame has no dot");
        }
        let timed = time_it(rounds, || {
            if let Ok(f) = decode::decode(std::hint::black_box(&jpeg)) {
                std::hint::black_box(track(&f, &cal, &params));
            }
        });
        out.push(Figure::us(decode_name, timed, budget_us));
    }
    for (quality, name, target) in [
        (
            None,
            "camera: the dot's centre against the truth, lossless, RMS",
            0.15,
        ),
        (Some(80), "camera: the same, JPEG quality 80, RMS", 0.35),
    ] {
        let cal = Calibration::new(RENDER_CAMERA, &screen)?;
        let look = Look {
            jpeg_quality: quality,
            ..Look::default()
        };
        let mut noise = Noise::new(5);
        let mut place = twin::rng::Rng::new(6);
        let mut sum2 = 0.0;
        let n = 40;
        for _ in 0..n {
            let p = (place.range(2.0, 28.3), place.range(2.0, 28.3));
            let (frame, truth) = render(&look, &cal, &[p], &mut noise)?;
            let dot = crate::camera::detect(&frame, &params)
                .dot
                .map_err(|m| anyhow::anyhow!("a bench frame has no dot: {m}"))?;
            sum2 += (dot.x_img - truth.x_img).powi(2) + (dot.y_img - truth.y_img).powi(2);
        }
        out.push(Figure::at_most(
            name,
            (sum2 / f64::from(n)).sqrt(),
            "px",
            target,
        ));
    }
    Ok(out)
}

/// `n` previews of the virtual webcam's frames a fifth of a second apart,
/// the dot on the offline path (what the dashboard's camera view is
/// benched on).
///
/// # Errors
/// A frame cannot be drawn.
pub fn bench_previews(n: usize) -> Result<Vec<laser_bus::hw::HwCameraPreview>> {
    let cal = Calibration::new(RENDER_CAMERA, &ScreenParams::PAPER)?;
    let look = Look {
        jpeg_quality: Some(80),
        ..Look::default()
    };
    let mut noise = Noise::new(9);
    let params = BlobParams::default();
    (0..n)
        .map(|i| {
            let t = i as f64 / PREVIEW_HZ;
            let (frame, _) = render(&look, &cal, &offline_path(t, 1.0 / 30.0), &mut noise)?;
            let tracked = track(&frame, &cal, &params);
            Ok(crate::camera::preview::preview(
                &frame,
                t,
                i as u64,
                Some(&cal),
                &tracked,
            ))
        })
        .collect()
}

/// The 1280x720 camera: the default one's corners scaled.
fn hd_camera() -> CalibrationFile {
    CalibrationFile {
        width_px: 1280,
        height_px: 720,
        corners_px: RENDER_CAMERA.corners_px.map(|[x, y]| [x * 2.0, y * 1.5]),
        ..RENDER_CAMERA
    }
}

/// A set of encoded frames with the truth of their dot (image px).
struct Frames {
    files: Vec<Vec<u8>>,
    truth: Vec<(f64, f64)>,
    calibration: Calibration,
}

/// `n` frames of `camera` with the dot at random places, encoded as JPEG
/// of `quality` (else PNG) and written to `dir`.
fn frames(camera: CalibrationFile, quality: Option<u8>, n: usize, dir: &Path) -> Result<Frames> {
    let calibration = Calibration::new(camera, &ScreenParams::PAPER)?;
    let mut noise = Noise::new(11);
    let mut place = twin::rng::Rng::new(12);
    std::fs::create_dir_all(dir).with_context(|| format!("cannot make {}", dir.display()))?;
    let (mut files, mut truth) = (Vec::new(), Vec::new());
    for i in 0..n {
        let p = (place.range(2.0, 28.3), place.range(2.0, 28.3));
        let (frame, t) = render(&Look::default(), &calibration, &[p], &mut noise)?;
        let (bytes, ext) = match quality {
            Some(q) => (crate::camera::render::encode_jpeg(&frame, q)?, "jpg"),
            None => (crate::camera::render::encode_png(&frame)?, "png"),
        };
        let path = dir.join(format!("frame-{i:04}.{ext}"));
        std::fs::write(&path, &bytes)
            .with_context(|| format!("cannot write {}", path.display()))?;
        files.push(bytes);
        truth.push((t.x_img, t.y_img));
    }
    Ok(Frames {
        files,
        truth,
        calibration,
    })
}

/// What one pipeline made of a set: the time per frame to decode and find
/// the dot, to find it alone (ms, medians of the rounds), and the centre's
/// RMS distance from the truth, px (a frame without the dot is an error).
#[derive(Debug, Clone, Copy)]
struct Run {
    decode_detect_ms: f64,
    detect_ms: f64,
    rms_px: f64,
}

fn median(mut v: Vec<f64>) -> f64 {
    v.sort_by(f64::total_cmp);
    v.get(v.len() / 2).copied().unwrap_or(f64::NAN)
}

fn rms(found: &[Option<(f64, f64)>], truth: &[(f64, f64)]) -> Result<f64> {
    let mut sum2 = 0.0;
    for (i, (f, t)) in found.iter().zip(truth).enumerate() {
        let (x, y) = f.with_context(|| format!("no dot found in bench frame {i}"))?;
        sum2 += (x - t.0).powi(2) + (y - t.1).powi(2);
    }
    Ok((sum2 / truth.len().max(1) as f64).sqrt())
}

/// Ours on a set, `rounds` passes over it: each frame decoded and
/// tracked, as `laser camera` does (its pixels dropped after), then the
/// frames decoded beforehand tracked alone.
fn ours(set: &Frames, rounds: usize) -> Result<Run> {
    let params = BlobParams::default();
    let mut both = Vec::new();
    let mut alone = Vec::new();
    let decoded = set
        .files
        .iter()
        .map(|b| decode::decode(b))
        .collect::<Result<Vec<_>, _>>()?;
    for _ in 0..rounds.max(1) {
        let started = Instant::now();
        for bytes in &set.files {
            let f = decode::decode(std::hint::black_box(bytes))?;
            std::hint::black_box(track(&f, &set.calibration, &params));
        }
        both.push(started.elapsed().as_secs_f64() * 1e3 / set.files.len() as f64);
        let started = Instant::now();
        for f in &decoded {
            std::hint::black_box(track(std::hint::black_box(f), &set.calibration, &params));
        }
        alone.push(started.elapsed().as_secs_f64() * 1e3 / set.files.len() as f64);
    }
    let found: Vec<Option<(f64, f64)>> = decoded
        .iter()
        .map(|f| {
            crate::camera::detect(f, &params)
                .dot
                .ok()
                .map(|b| (b.x_img, b.y_img))
        })
        .collect();
    Ok(Run {
        decode_detect_ms: median(both),
        detect_ms: median(alone),
        rms_px: rms(&found, &set.truth)?,
    })
}

/// OpenCV's pipeline on the set written to `dir`, `rounds` passes.
fn opencv(python: &Path, script: &Path, dir: &Path, set: &Frames, rounds: usize) -> Result<Run> {
    let out = std::process::Command::new(python)
        .arg(script)
        .arg(dir)
        .arg(rounds.max(1).to_string())
        .stdin(std::process::Stdio::null())
        .output()
        .with_context(|| format!("cannot run {}", python.display()))?;
    if !out.status.success() {
        bail!(
            "{} {}: {}",
            python.display(),
            script.display(),
            String::from_utf8_lossy(&out.stderr).trim()
        );
    }
    let text = String::from_utf8_lossy(&out.stdout);
    let lines: Vec<serde_json::Value> = text
        .lines()
        .map(serde_json::from_str)
        .collect::<Result<_, _>>()
        .context("opencv_dot.py printed no JSON")?;
    let (times, frames) = lines
        .split_last()
        .context("opencv_dot.py printed nothing")?;
    let found: Vec<Option<(f64, f64)>> = frames
        .iter()
        .map(|l| l["x_img"].as_f64().zip(l["y_img"].as_f64()))
        .collect();
    if found.len() != set.truth.len() {
        bail!(
            "opencv_dot.py saw {} frames of {}",
            found.len(),
            set.truth.len()
        );
    }
    let ms = |key: &str| {
        times[key]
            .as_f64()
            .with_context(|| format!("opencv_dot.py gave no {key}"))
    };
    Ok(Run {
        decode_detect_ms: ms("decode_detect_ms")?,
        detect_ms: ms("detect_ms")?,
        rms_px: rms(&found, &set.truth)?,
    })
}

/// Why OpenCV's figures cannot be measured with `python`, if they cannot.
fn opencv_missing(python: &Path) -> Option<String> {
    let ok = std::process::Command::new(python)
        .args(["-c", "import cv2, numpy"])
        .stdin(std::process::Stdio::null())
        .stdout(std::process::Stdio::null())
        .stderr(std::process::Stdio::null())
        .status()
        .is_ok_and(|s| s.success());
    (!ok).then(|| {
        format!(
            "{} has no OpenCV (pip install opencv-python-headless numpy, or give --python)",
            python.display()
        )
    })
}

/// The Python the bench runs OpenCV with: `--python`, else the
/// repository's `.venv` when run from its root, else `python3`.
#[must_use]
pub fn default_python() -> PathBuf {
    let venv = PathBuf::from(".venv/bin/python");
    if venv.exists() {
        venv
    } else {
        PathBuf::from("python3")
    }
}

/// Ours beside OpenCV's pipeline (in `python`) on the same frames in the
/// same run: 40 640x480 JPEG (quality 80) and PNG frames, 20 1280x720
/// JPEG frames; times per frame (medians of `rounds` passes, at least 3)
/// and the centre against the truth. `Err` with a sentence when there is
/// no OpenCV to run.
///
/// # Errors
/// No Python with OpenCV (the sentence says so), or a frame cannot be
/// written, decoded or found.
pub fn opencv_figures(python: &Path, rounds: usize) -> Result<Vec<Figure>, String> {
    if let Some(why) = opencv_missing(python) {
        return Err(why);
    }
    side_by_side(python, rounds.clamp(3, 9)).map_err(|e| format!("{e:#}"))
}

fn side_by_side(python: &Path, rounds: usize) -> Result<Vec<Figure>> {
    let dir = std::env::temp_dir().join(format!("laser-bench-camera-{}", std::process::id()));
    let _ = std::fs::remove_dir_all(&dir);
    std::fs::create_dir_all(&dir).with_context(|| format!("cannot make {}", dir.display()))?;
    let script = dir.join("opencv_dot.py");
    std::fs::write(&script, OPENCV_DOT)
        .with_context(|| format!("cannot write {}", script.display()))?;
    let result = (|| -> Result<Vec<Figure>> {
        let sd_jpeg = frames(RENDER_CAMERA, Some(80), 40, &dir.join("sd-jpeg"))?;
        let sd_png = frames(RENDER_CAMERA, None, 40, &dir.join("sd-png"))?;
        let hd_jpeg = frames(hd_camera(), Some(80), 20, &dir.join("hd-jpeg"))?;
        let mut out = Vec::new();
        let us = |ms: f64| ms * 1e3;
        for (set, name, target_us, names) in [
            (
                &sd_jpeg,
                "sd-jpeg",
                8333.0,
                [
                    "camera, OpenCV in Python: find the dot in a 640x480 frame",
                    "camera, OpenCV in Python: decode a 640x480 JPEG (q80) and find the dot",
                    "camera: OpenCV's time over ours, find the dot, 640x480",
                    "camera: OpenCV's time over ours, decode and find, 640x480 JPEG",
                ],
            ),
            (
                &hd_jpeg,
                "hd-jpeg",
                33333.0,
                [
                    "camera, OpenCV in Python: find the dot in a 1280x720 frame",
                    "camera, OpenCV in Python: decode a 1280x720 JPEG (q80) and find the dot",
                    "camera: OpenCV's time over ours, find the dot, 1280x720",
                    "camera: OpenCV's time over ours, decode and find, 1280x720 JPEG",
                ],
            ),
        ] {
            let mine = ours(set, rounds)?;
            let cv = opencv(python, &script, &dir.join(name), set, rounds)?;
            out.push(Figure::at_most(names[0], us(cv.detect_ms), "us", target_us));
            out.push(Figure::at_most(
                names[1],
                us(cv.decode_detect_ms),
                "us",
                target_us,
            ));
            out.push(Figure::at_least(
                names[2],
                cv.detect_ms / mine.detect_ms,
                "x",
                1.0,
            ));
            out.push(Figure::at_least(
                names[3],
                cv.decode_detect_ms / mine.decode_detect_ms,
                "x",
                1.0,
            ));
        }
        for (set, name, names, target) in [
            (
                &sd_png,
                "sd-png",
                [
                    "camera, OpenCV in Python: the dot's centre against the truth, lossless, RMS",
                    "camera: our centre's RMS error over OpenCV's, lossless",
                ],
                0.15,
            ),
            (
                &sd_jpeg,
                "sd-jpeg",
                [
                    "camera, OpenCV in Python: the same, JPEG quality 80, RMS",
                    "camera: our centre's RMS error over OpenCV's, JPEG quality 80",
                ],
                0.35,
            ),
        ] {
            let mine = ours(set, 1)?;
            let cv = opencv(python, &script, &dir.join(name), set, 1)?;
            out.push(Figure::at_most(names[0], cv.rms_px, "px", target));
            out.push(Figure::at_most(names[1], mine.rms_px / cv.rms_px, "x", 1.0));
        }
        Ok(out)
    })();
    let _ = std::fs::remove_dir_all(&dir);
    result
}
