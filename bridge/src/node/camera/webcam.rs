//! `--source v4l:/dev/videoN[:WxH][@FPS][:mjpeg|yuyv]`: a V4L2 webcam
//! through the `v4l` crate (built with `--features webcam`: its bindings
//! need libclang at build time), memory-mapped buffers, each frame's
//! capture time the driver's buffer timestamp (CLOCK_MONOTONIC, on which
//! the latency to the bus is measured). A device that fails or goes is
//! closed and opened again every second until it comes back or `laser
//! camera` stops; the status counts the reopenings and says the last
//! error.

use std::path::Path;
use std::sync::atomic::{AtomicBool, Ordering};
use std::time::{Duration, Instant};

use anyhow::{Context, Result};
use v4l::buffer::Type;
use v4l::io::traits::CaptureStream;
use v4l::video::Capture;

use super::{Captured, Health};
use crate::camera::decode;
use crate::camera::source::V4lFormat;

/// Buffers the driver fills in turn.
const BUFFERS: u32 = 4;

/// Now on the clock of the drivers' buffer timestamps, s.
pub(super) fn monotonic_s() -> Option<f64> {
    let t = nix::time::clock_gettime(nix::time::ClockId::CLOCK_MONOTONIC).ok()?;
    Some(t.tv_sec() as f64 + t.tv_nsec() as f64 * 1e-9)
}

/// The webcam asked for: `v4l:DEVICE[:WxH][@FPS][:mjpeg|yuyv]`.
pub(super) struct Ask<'a> {
    /// The device.
    pub device: &'a Path,
    /// The frame size, px.
    pub size: Option<(u32, u32)>,
    /// The frame rate, Hz.
    pub fps: Option<f64>,
    /// The pixel format (MJPEG when not said).
    pub format: Option<V4lFormat>,
}

/// The frames of the webcam asked for, until `limit` frames, `stop`, or
/// the receiver goes.
pub(super) fn frames(
    ask: &Ask<'_>,
    limit: u64,
    stop: &AtomicBool,
    health: &Health,
    tx: &std::sync::mpsc::SyncSender<Captured>,
) -> Result<()> {
    let device = ask.device;
    let mut index = 0u64;
    let mut opened = false;
    while index < limit && !stop.load(Ordering::Relaxed) {
        match stream(ask, limit, stop, tx, &mut index) {
            Ok(Done::Finished) => return Ok(()),
            // Not there at the start: said at once (a wrong name).
            Err(why) if !opened => return Err(why),
            Ok(Done::Failed(why)) | Err(why) => {
                opened = true;
                let why = format!("{why:#}");
                tracing::warn!("{}: {why}; opening it again in 1 s", device.display());
                health.failed(why);
                std::thread::sleep(Duration::from_secs(1));
            }
        }
    }
    Ok(())
}

enum Done {
    Finished,
    Failed(anyhow::Error),
}

/// One opening of the device: its format set, its frames read until it
/// fails.
fn stream(
    ask: &Ask<'_>,
    limit: u64,
    stop: &AtomicBool,
    tx: &std::sync::mpsc::SyncSender<Captured>,
    index: &mut u64,
) -> Result<Done> {
    let Ask {
        device,
        size,
        fps,
        format,
    } = *ask;
    let dev = v4l::Device::with_path(device)
        .with_context(|| format!("cannot open {}", device.display()))?;
    let mut fmt = dev.format().context("cannot read its format")?;
    if let Some((w, h)) = size {
        (fmt.width, fmt.height) = (w, h);
    }
    fmt.fourcc = match format {
        Some(V4lFormat::Yuyv) => v4l::FourCC::new(b"YUYV"),
        Some(V4lFormat::Mjpeg) | None => v4l::FourCC::new(b"MJPG"),
    };
    let fmt = dev.set_format(&fmt).context("cannot set its format")?;
    let yuyv = match &fmt.fourcc.repr {
        b"YUYV" => true,
        b"MJPG" | b"JPEG" => false,
        other => anyhow::bail!(
            "it gives {} frames: give :mjpeg or :yuyv",
            String::from_utf8_lossy(other)
        ),
    };
    if let Some(hz) = fps {
        dev.set_params(&v4l::video::capture::Parameters::with_fps(hz.round() as u32))
            .context("cannot set its frame rate")?;
    }
    tracing::info!(
        "{}: {}x{} {}",
        device.display(),
        fmt.width,
        fmt.height,
        String::from_utf8_lossy(&fmt.fourcc.repr)
    );
    let mut stream = v4l::io::mmap::Stream::with_buffers(&dev, Type::VideoCapture, BUFFERS)
        .context("cannot map its buffers")?;
    let (w, h) = (fmt.width as usize, fmt.height as usize);
    while *index < limit && !stop.load(Ordering::Relaxed) {
        let (bytes, meta) = match stream.next() {
            Ok(next) => next,
            Err(e) => return Ok(Done::Failed(anyhow::anyhow!("the webcam stopped: {e}"))),
        };
        let t_s = meta.timestamp.sec as f64 + meta.timestamp.usec as f64 * 1e-6;
        let decoding = Instant::now();
        let bytes = &bytes[..(meta.bytesused as usize).min(bytes.len())];
        let frame = if yuyv {
            crate::camera::yuyv::to_frame(w, h, bytes).map_err(|e| e.to_string())
        } else {
            decode::decode(bytes).map_err(|e| e.to_string())
        };
        let c = Captured {
            index: *index,
            t_s,
            decode_ms: decoding.elapsed().as_secs_f64() * 1e3,
            frame: frame.map_err(|e| format!("frame {} (driver's {}): {e}", index, meta.sequence)),
            truth: None,
            name: None,
            monotonic: true,
        };
        *index += 1;
        if tx.send(c).is_err() {
            return Ok(Done::Finished);
        }
    }
    Ok(Done::Finished)
}
