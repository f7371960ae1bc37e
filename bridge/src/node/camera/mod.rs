//! `laser camera`: the paper's sensor. Frames from a folder (`file:DIR`)
//! or the virtual webcam (`render`: the screen drawn from the twin's dot
//! on the bus, or offline from a path of its own); the dot by blob
//! analysis, on the paper's screen pixels through the calibration; each
//! frame's sample on `hw/camera` (not with `--offline`) and, with
//! `--json`, on a line of its own with the blob's figures, the reason when
//! there is no dot, and for rendered frames the truth.
//!
//! Frames are read on a thread of their own and handed over through a
//! bounded queue; a frame that cannot be decoded is counted and said, and
//! the next one is read. A folder is played by its capture times
//! (`timestamps.csv`, else frame / `--fps`), as fast as it goes with
//! `--offline`.

use std::collections::VecDeque;
use std::path::{Path, PathBuf};
use std::sync::atomic::{AtomicBool, Ordering};
use std::sync::{Arc, Mutex, PoisonError};
use std::time::{Duration, Instant};

use anyhow::{Context, Result, bail};
use laser_bus::hw::HwCamera;
use laser_bus::{Keys, StateMsg};
use laser_kit::ConfigArgs;
use laser_kit::connect::{self, BusArgs, wait_for_stop, zerr};
use serde::Serialize;
use twin::ScreenParams;
use twin::rng::Noise;
use zenoh::Wait;
use zenoh::bytes::Encoding;

use crate::camera::calib::{Calibration, CalibrationFile};
use crate::camera::render::{Look, Truth, render};
use crate::camera::source::{SourceSpec, timestamps};
use crate::camera::track::{REASONS, Tracked, track};
use crate::camera::{BlobParams, Frame, decode};

/// Arguments of `laser camera`.
#[derive(Debug, Clone, clap::Args)]
#[command(args_conflicts_with_subcommands = true, subcommand_negates_reqs = true)]
pub struct CameraArgs {
    /// `calibrate`: find the screen's corners.
    #[command(subcommand)]
    pub action: Option<Action>,
    /// How to reach the bus.
    #[command(flatten)]
    pub bus: BusArgs,
    /// The parameter file (its `[screen]`).
    #[command(flatten)]
    pub model: ConfigArgs,
    /// Where the frames come from: file:DIR (PNG or JPEG, in name order),
    /// render (the virtual webcam) or v4l:/dev/videoN[:WxH][@FPS][:mjpeg|yuyv].
    #[arg(long, value_name = "SRC", required = true)]
    pub source: Option<SourceSpec>,
    /// The image pixels of the screen's corners at (0,0), (S,0), (S,S)
    /// and (0,S) cm: bottom left, bottom right, top right, top left.
    #[arg(
        long,
        value_name = "X,Y;X,Y;X,Y;X,Y",
        value_parser = parse_corners,
        conflicts_with = "calib",
        allow_hyphen_values = true
    )]
    pub corners: Option<[[f64; 2]; 4]>,
    /// A calibration file (TOML: width_px, height_px, corners_px, k1).
    #[arg(long, value_name = "FILE")]
    pub calib: Option<PathBuf>,
    /// Frames per second: of a folder without timestamps.csv, and of the
    /// virtual webcam [default: 30].
    #[arg(long, value_name = "HZ")]
    pub fps: Option<f64>,
    /// Open no bus: read, track and print.
    #[arg(long)]
    pub offline: bool,
    /// Each frame's result as a JSON line on stdout.
    #[arg(long)]
    pub json: bool,
    /// Frames to take, at most (the virtual webcam offline: 300).
    #[arg(long, value_name = "N")]
    pub frames: Option<u64>,
    /// The virtual webcam's JPEG quality, 1-100 (none: lossless frames).
    #[arg(long, value_name = "Q", value_parser = clap::value_parser!(u8).range(1..=100))]
    pub jpeg: Option<u8>,
    /// Seed of the virtual webcam's sensor noise.
    #[arg(long, value_name = "N", default_value_t = 1)]
    pub seed: u64,
    /// Stop after this many seconds.
    #[arg(long, value_name = "S")]
    pub duration: Option<f64>,
    /// Send a small grey picture of the frames with the dot and the
    /// screen's outline on hw/camera/preview (5 a second at most, and only
    /// while something subscribes: the dashboard's camera view).
    #[arg(long)]
    pub preview: bool,
    /// Keep the frames in this folder (a new one): PNG, exactly the
    /// frames tracked (a rendered JPEG's decoded pixels), with timestamps.csv, the calibration (calib.toml) and,
    /// for the virtual webcam, each frame's truth (truth.csv); what
    /// `--source file:DIR` reads back.
    #[arg(long, value_name = "DIR")]
    pub save: Option<PathBuf>,
}

/// What else `laser camera` does.
#[derive(Debug, Clone, clap::Subcommand)]
pub enum Action {
    /// Find the screen's corners and the lens's k1 in a frame of the lit
    /// screen (no dot needed) and write them to a calibration file.
    Calibrate(CalibrateArgs),
}

/// Arguments of `laser camera calibrate`.
#[derive(Debug, Clone, clap::Args)]
pub struct CalibrateArgs {
    /// Where the frame comes from: file:DIR (its first frame, or
    /// `--frame`) or render (the virtual webcam, with `--corners`).
    #[arg(long, value_name = "SRC")]
    pub source: SourceSpec,
    /// Which frame of the folder, from 0.
    #[arg(long, value_name = "N", default_value_t = 0)]
    pub frame: usize,
    /// The lens's k1 when known (else it is found).
    #[arg(long, value_name = "K1", allow_hyphen_values = true)]
    pub k1: Option<f64>,
    /// The virtual webcam's corners (for `--source render`).
    #[arg(
        long,
        value_name = "X,Y;X,Y;X,Y;X,Y",
        value_parser = parse_corners,
        allow_hyphen_values = true
    )]
    pub corners: Option<[[f64; 2]; 4]>,
    /// The calibration file to write.
    #[arg(short, long, value_name = "FILE")]
    pub output: PathBuf,
    /// Write over an existing file.
    #[arg(long)]
    pub force: bool,
    /// What was found, as JSON on stdout.
    #[arg(long)]
    pub json: bool,
}

/// `laser camera calibrate`.
fn calibrate(args: &CalibrateArgs) -> Result<()> {
    if args.output.exists() && !args.force {
        bail!(
            "{} exists: give --force to write over it",
            args.output.display()
        );
    }
    let frame = match &args.source {
        SourceSpec::Dir(dir) => {
            let (files, _) = folder(dir, 30.0)?;
            let path = files.get(args.frame).with_context(|| {
                format!(
                    "--frame {}: the folder has {} frames",
                    args.frame,
                    files.len()
                )
            })?;
            let bytes =
                std::fs::read(path).with_context(|| format!("cannot read {}", path.display()))?;
            decode::decode(&bytes).with_context(|| format!("{}", path.display()))?
        }
        SourceSpec::Render => {
            let file = CalibrationFile {
                corners_px: args.corners.unwrap_or(RENDER_CAMERA.corners_px),
                ..RENDER_CAMERA
            };
            let cal = Calibration::new(file, &ScreenParams::PAPER).context("--corners")?;
            render(
                &Look::default(),
                &cal,
                &[(-100.0, -100.0)],
                &mut Noise::new(1),
            )?
            .0
        }
        SourceSpec::V4l { device, .. } => bail!(
            "--source v4l:{dev}: calibrate from a saved frame of the lit screen: `laser camera \
             --source v4l:{dev} --corners 0,0;1,0;1,1;0,1 --offline --frames 1 --save DIR`, then \
             --source file:DIR",
            dev = device.display()
        ),
    };
    let found = crate::camera::calibrate::find_screen(&frame, args.k1)?;
    let text = toml::to_string(&found.file)?;
    std::fs::write(&args.output, &text)
        .with_context(|| format!("cannot write {}", args.output.display()))?;
    if args.json {
        laser_kit::outln!(
            "{}",
            serde_json::json!({
                "calibration": found.file,
                "edge_rms_px": found.edge_rms_px,
                "edge_points": found.edge_points,
                "area_px": found.area_px,
            })
        )?;
    }
    tracing::info!(
        "the screen's corners {:?} px, k1 {:.4}, edges straight within {:.2} px RMS ({} points): \
         {}",
        found.file.corners_px,
        found.file.k1,
        found.edge_rms_px,
        found.edge_points,
        args.output.display()
    );
    Ok(())
}

/// `--corners`: four `X,Y` pairs separated by `;`.
fn parse_corners(text: &str) -> Result<[[f64; 2]; 4], String> {
    let pairs: Vec<&str> = text.split(';').map(str::trim).collect();
    let [a, b, c, d] = pairs.as_slice() else {
        return Err(format!(
            "{} corners given, 4 needed: X,Y;X,Y;X,Y;X,Y",
            pairs.len()
        ));
    };
    let pair = |p: &str| -> Result<[f64; 2], String> {
        let (x, y) = p
            .split_once(',')
            .ok_or_else(|| format!("corner {p:?} is not X,Y"))?;
        let n = |v: &str| {
            v.trim()
                .parse::<f64>()
                .ok()
                .filter(|v| v.is_finite())
                .ok_or_else(|| format!("corner {p:?}: {v:?} is no finite number"))
        };
        Ok([n(x)?, n(y)?])
    };
    Ok([pair(a)?, pair(b)?, pair(c)?, pair(d)?])
}

use crate::camera::render::DEFAULT_CAMERA as RENDER_CAMERA;

pub mod bench;
#[cfg(feature = "webcam")]
mod webcam;
pub use bench::{bench_previews, figures};

/// What the frame reader says of its source: a webcam that failed and
/// was opened again, and why.
#[derive(Debug, Default)]
pub(super) struct Health {
    reopened: std::sync::atomic::AtomicU64,
    last_error: Mutex<Option<String>>,
}

impl Health {
    /// The source failed for `why` (and is opened again).
    #[cfg_attr(not(feature = "webcam"), allow(dead_code))]
    fn failed(&self, why: String) {
        self.reopened.fetch_add(1, Ordering::Relaxed);
        *self
            .last_error
            .lock()
            .unwrap_or_else(PoisonError::into_inner) = Some(why);
    }
}

/// The longest frame queue between the reader and the tracker.
const QUEUE: usize = 8;

/// A frame as read, with its capture time.
struct Captured {
    index: u64,
    t_s: f64,
    /// Time spent decoding it, ms.
    decode_ms: f64,
    frame: Result<Frame, String>,
    truth: Option<Truth>,
    name: Option<String>,
    /// `t_s` is on CLOCK_MONOTONIC (a driver's buffer timestamp).
    monotonic: bool,
}

/// One line of `--json`.
#[derive(Serialize)]
struct Line<'a> {
    t_s: f64,
    frame: u64,
    #[serde(flatten)]
    tracked: &'a Tracked,
    #[serde(skip_serializing_if = "Option::is_none")]
    file: Option<&'a str>,
    #[serde(skip_serializing_if = "Option::is_none")]
    truth: Option<&'a Truth>,
    #[serde(skip_serializing_if = "Option::is_none")]
    latency_ms: Option<f64>,
}

/// The most previews a second.
const PREVIEW_HZ: f64 = 5.0;

/// The latencies the summary's percentiles are taken over, at most (the
/// newest).
const LATENCIES: usize = 10_000;

/// Counts of the frames, by what they gave.
#[derive(Debug, Default)]
struct Counts {
    frames: u64,
    found: u64,
    previews: u64,
    missed: [u64; REASONS.len()],
    /// The newest [`LATENCIES`] latencies, ms (a bound on a long run).
    latency_ms: VecDeque<f64>,
}

impl Counts {
    fn take(&mut self, t: &Tracked) {
        self.frames += 1;
        if t.found {
            self.found += 1;
        } else if let Some(i) = t.reason.and_then(|r| REASONS.iter().position(|&n| n == r)) {
            self.missed[i] += 1;
        }
    }

    /// The status of `hw/camera/status`, with the spreads of the last
    /// second's `window` (when, latency, processing).
    fn status(
        &self,
        source: String,
        last_t_s: f64,
        window: &VecDeque<(Instant, Option<f64>, f64)>,
    ) -> laser_bus::hw::HwCameraStatus {
        let spread = |mut v: Vec<f64>| {
            if v.is_empty() {
                return None;
            }
            v.sort_by(f64::total_cmp);
            let at = |q: f64| v[((v.len() - 1) as f64 * q).round() as usize];
            Some(laser_bus::hw::Spread {
                p50: at(0.5),
                p99: at(0.99),
                max: v[v.len() - 1],
            })
        };
        laser_bus::hw::HwCameraStatus {
            source,
            frames: self.frames,
            found: self.found,
            previews: self.previews,
            missed: REASONS
                .iter()
                .zip(self.missed)
                .filter(|(_, n)| *n > 0)
                .map(|(r, n)| ((*r).to_owned(), n))
                .collect(),
            last_t_s: Some(last_t_s),
            latency_ms: spread(window.iter().filter_map(|w| w.1).collect()),
            processing_ms: spread(window.iter().map(|w| w.2).collect()),
            reopened: 0,
            last_error: None,
        }
    }

    fn summary(&self) -> String {
        let mut parts = vec![format!(
            "{} frames, {} with the dot",
            self.frames, self.found
        )];
        for (name, n) in REASONS.iter().zip(self.missed) {
            if n > 0 {
                parts.push(format!("{name} {n}"));
            }
        }
        if !self.latency_ms.is_empty() {
            let mut l: Vec<f64> = self.latency_ms.iter().copied().collect();
            l.sort_by(f64::total_cmp);
            let at = |q: f64| l[((l.len() - 1) as f64 * q).round() as usize];
            parts.push(format!(
                "latency from capture to the bus (the newest {} frames) p50 {:.2} ms, p99 {:.2} ms",
                l.len(),
                at(0.5),
                at(0.99)
            ));
        }
        parts.join(", ")
    }
}

/// `laser camera`.
pub fn run(args: &CameraArgs) -> Result<()> {
    if let Some(Action::Calibrate(c)) = &args.action {
        return calibrate(c);
    }
    let Some(source) = &args.source else {
        bail!("--source is needed");
    };
    let fps = args.fps.unwrap_or(30.0);
    if !(fps.is_finite() && fps > 0.0 && fps <= 1000.0) {
        bail!("--fps {fps}: a frame rate from 0 to 1000 Hz");
    }
    let duration = args
        .duration
        .map(|s| connect::seconds("--duration", s, connect::MAX_SECONDS))
        .transpose()?;
    let model = args.model.load()?;
    let screen = model.screen;
    let calibration = match (&args.calib, args.corners, source) {
        (Some(path), _, _) => Some(load_calibration(path, &screen)?),
        (None, Some(corners), SourceSpec::Render) => Some(
            Calibration::new(
                CalibrationFile {
                    corners_px: corners,
                    ..RENDER_CAMERA
                },
                &screen,
            )
            .context("--corners")?,
        ),
        (None, None, SourceSpec::Render) => Some(Calibration::new(RENDER_CAMERA, &screen)?),
        // The frame's size is known once the first is read.
        (None, Some(_), _) => None,
        (None, None, _) => bail!(
            "--source {}: where is the screen? Give --corners X,Y;X,Y;X,Y;X,Y or --calib FILE",
            describe(source)
        ),
    };
    #[cfg(not(feature = "webcam"))]
    if let SourceSpec::V4l { device, .. } = source {
        bail!(
            "--source v4l:{}: this build reads no V4L2 webcam (build laser with --features \
             webcam); record its frames to a folder (file:DIR) or use the virtual webcam (render)",
            device.display()
        );
    }
    if args.offline && matches!(source, SourceSpec::Render) && args.frames == Some(0) {
        bail!("--frames 0: nothing to draw");
    }
    let mut saving = match &args.save {
        Some(dir) => Some(Saving::new(dir)?),
        None => None,
    };
    let stop = Arc::new(AtomicBool::new(false));
    let (session, keys) = if args.offline {
        (None, None)
    } else {
        let keys = args.bus.keys()?;
        let config = zenoh::Config::try_from(&args.bus)?;
        let runtime = connect::runtime()?;
        let session = runtime.block_on(connect::open_session(config))?;
        let stopping = stop.clone();
        std::thread::Builder::new()
            .name("camera-stop".into())
            .spawn(move || {
                let why = runtime.block_on(wait_for_stop(duration));
                tracing::info!("{why}, stopping");
                stopping.store(true, Ordering::Relaxed);
            })?;
        (Some(session), Some(keys))
    };
    let dots = match (&session, &keys, source) {
        (Some(s), Some(k), SourceSpec::Render) => Some(follow_dot(s, k)?),
        _ => None,
    };
    let (tx, rx) = std::sync::mpsc::sync_channel::<Captured>(QUEUE);
    let health = Arc::new(Health::default());
    let reader = {
        let (args, stop, calibration) = (args.clone(), stop.clone(), calibration);
        let health = health.clone();
        std::thread::Builder::new()
            .name("camera-frames".into())
            .spawn(move || {
                read_frames(&args, fps, calibration.as_ref(), dots, &stop, &health, &tx)
            })?
    };
    let preview = match (&session, &keys) {
        (Some(s), Some(k)) if args.preview => Some(
            s.declare_publisher(k.hw_camera_preview())
                .encoding(Encoding::APPLICATION_JSON)
                .congestion_control(zenoh::qos::CongestionControl::Drop)
                .wait()
                .map_err(|e| zerr(&e))?,
        ),
        _ => None,
    };
    let mut preview_at: Option<Instant> = None;
    let mut calibration = calibration;
    let params = BlobParams::default();
    let mut counts = Counts::default();
    let started = Instant::now();
    let mut said = Instant::now();
    let mut first_t: Option<f64> = None;
    let mut window: VecDeque<(Instant, Option<f64>, f64)> = VecDeque::new();
    let mut status_at = Instant::now();
    for c in rx {
        if stop.load(Ordering::Relaxed) {
            break;
        }
        let tracking = Instant::now();
        let tracked = match &c.frame {
            Err(why) => {
                tracing::warn!("frame {}: {why}", c.index);
                Tracked {
                    found: false,
                    x_px: None,
                    y_px: None,
                    reason: Some("decode"),
                    why: Some(why.clone()),
                    blob: None,
                    background_dn: 0.0,
                    noise_dn: 0.0,
                    candidates: 0,
                }
            }
            Ok(frame) => {
                if calibration.is_none()
                    && let Some(corners) = args.corners
                {
                    calibration = Some(
                        Calibration::new(
                            CalibrationFile {
                                width_px: frame.width(),
                                height_px: frame.height(),
                                corners_px: corners,
                                k1: 0.0,
                            },
                            &screen,
                        )
                        .context("--corners")?,
                    );
                }
                match &calibration {
                    Some(cal) => track(frame, cal, &params),
                    None => bail!("no calibration"),
                }
            }
        };
        let processing_ms = c.decode_ms + tracking.elapsed().as_secs_f64() * 1e3;
        counts.take(&tracked);
        if let (Some(saving), Ok(frame)) = (&mut saving, &c.frame) {
            saving.keep(&c, frame)?;
        }
        // A folder's frames by their own clock: the capture is when the
        // frame is due after the first.
        let t0 = *first_t.get_or_insert(c.t_s);
        let latency_ms = if c.monotonic {
            monotonic_s().map(|now| (now - c.t_s) * 1e3)
        } else {
            (!args.offline && !matches!(source, SourceSpec::Render))
                .then(|| (started.elapsed().as_secs_f64() - (c.t_s - t0)) * 1e3)
        };
        if let (Some(s), Some(k)) = (&session, &keys) {
            let sample = HwCamera {
                t_s: c.t_s,
                frame: c.index,
                x_px: tracked.x_px,
                y_px: tracked.y_px,
                found: tracked.found,
            };
            put_json(s, &k.hw_camera(), &sample)?;
        }
        if let (Some(s), Some(k), Some(t)) = (&session, &keys, &c.truth) {
            let truth = laser_bus::hw::HwCameraTruth {
                t_s: c.t_s,
                frame: c.index,
                x_px: t.x_px,
                y_px: t.y_px,
                x_img: t.x_img,
                y_img: t.y_img,
                on_screen: t.on_screen,
            };
            put_json(s, &k.hw_camera_truth(), &truth)?;
        }
        if let (Some(publisher), Ok(frame)) = (&preview, &c.frame)
            && preview_at.is_none_or(|at| at.elapsed().as_secs_f64() >= 1.0 / PREVIEW_HZ)
            // Nobody looking: nothing drawn or sent.
            && publisher
                .matching_status()
                .wait()
                .is_ok_and(|m| m.matching())
        {
            preview_at = Some(Instant::now());
            let p = crate::camera::preview::preview(
                frame,
                c.t_s,
                c.index,
                calibration.as_ref(),
                &tracked,
            );
            match publisher.put(serde_json::to_vec(&p)?).wait() {
                Ok(()) => counts.previews += 1,
                Err(e) => {
                    tracing::warn!(key = %publisher.key_expr(), error = %e, "cannot publish");
                }
            }
        }
        if let Some(l) = latency_ms {
            if counts.latency_ms.len() == LATENCIES {
                counts.latency_ms.pop_front();
            }
            counts.latency_ms.push_back(l);
        }
        let now = Instant::now();
        window.push_back((now, latency_ms, processing_ms));
        while window
            .front()
            .is_some_and(|w| now.duration_since(w.0) > Duration::from_secs(1))
        {
            window.pop_front();
        }
        if let (Some(s), Some(k)) = (&session, &keys)
            && status_at.elapsed() >= Duration::from_secs(1)
        {
            status_at = Instant::now();
            let mut status = counts.status(describe(source), c.t_s, &window);
            status.reopened = health.reopened.load(Ordering::Relaxed);
            status.last_error.clone_from(
                &health
                    .last_error
                    .lock()
                    .unwrap_or_else(PoisonError::into_inner),
            );
            put_json(s, &k.hw_camera_status(), &status)?;
        }
        if args.json {
            let line = Line {
                t_s: c.t_s,
                frame: c.index,
                tracked: &tracked,
                file: c.name.as_deref(),
                truth: c.truth.as_ref(),
                latency_ms,
            };
            laser_kit::outln!("{}", serde_json::to_string(&line)?)?;
        }
        if said.elapsed() >= Duration::from_secs(10) {
            tracing::info!("{}", counts.summary());
            said = Instant::now();
        }
    }
    stop.store(true, Ordering::Relaxed);
    match reader.join() {
        Ok(result) => result?,
        Err(_) => bail!("the frame reader panicked"),
    }
    tracing::info!("{}", counts.summary());
    if let Some(saving) = saving {
        saving.finish(calibration.as_ref())?;
    }
    if let Some(s) = session {
        s.close().wait().map_err(|e| zerr(&e))?;
    }
    Ok(())
}

/// Puts `value` as JSON on `key`; a put that fails is said, and the
/// frames go on.
fn put_json(session: &zenoh::Session, key: &str, value: &impl Serialize) -> Result<()> {
    if let Err(e) = session
        .put(key, serde_json::to_vec(value)?)
        .encoding(Encoding::APPLICATION_JSON)
        .wait()
    {
        tracing::warn!(%key, error = %e, "cannot publish");
    }
    Ok(())
}

/// Now on CLOCK_MONOTONIC, s (the webcam's timestamps' clock).
#[cfg(feature = "webcam")]
use webcam::monotonic_s;
#[cfg(not(feature = "webcam"))]
fn monotonic_s() -> Option<f64> {
    None
}

fn describe(source: &SourceSpec) -> String {
    match source {
        SourceSpec::Dir(p) => format!("file:{}", p.display()),
        SourceSpec::Render => "render".into(),
        SourceSpec::V4l { device, .. } => format!("v4l:{}", device.display()),
    }
}

/// The frames kept by `--save`.
struct Saving {
    dir: PathBuf,
    times: std::io::BufWriter<std::fs::File>,
    truth: Option<std::io::BufWriter<std::fs::File>>,
}

impl Saving {
    fn new(dir: &Path) -> Result<Self> {
        std::fs::create_dir(dir).with_context(|| {
            format!(
                "--save {}: cannot make the folder (it must be new)",
                dir.display()
            )
        })?;
        let file = |name: &str| -> Result<std::io::BufWriter<std::fs::File>> {
            let path = dir.join(name);
            Ok(std::io::BufWriter::new(
                std::fs::File::create(&path)
                    .with_context(|| format!("cannot write {}", path.display()))?,
            ))
        };
        let mut times = file("timestamps.csv")?;
        std::io::Write::write_all(&mut times, b"frame,t_s\n")?;
        Ok(Self {
            dir: dir.to_owned(),
            times,
            truth: None,
        })
    }

    fn keep(&mut self, c: &Captured, frame: &Frame) -> Result<()> {
        use std::io::Write as _;
        let bytes = crate::camera::render::encode_png(frame)?;
        let path = self.dir.join(format!("frame-{:06}.png", c.index));
        std::fs::write(&path, bytes).with_context(|| format!("cannot write {}", path.display()))?;
        writeln!(self.times, "{},{}", c.index, c.t_s)?;
        if let Some(t) = &c.truth {
            if self.truth.is_none() {
                let path = self.dir.join("truth.csv");
                let mut f = std::io::BufWriter::new(
                    std::fs::File::create(&path)
                        .with_context(|| format!("cannot write {}", path.display()))?,
                );
                writeln!(f, "frame,x_px,y_px,x_img,y_img,on_screen")?;
                self.truth = Some(f);
            }
            if let Some(f) = &mut self.truth {
                writeln!(
                    f,
                    "{},{},{},{},{},{}",
                    c.index, t.x_px, t.y_px, t.x_img, t.y_img, t.on_screen
                )?;
            }
        }
        Ok(())
    }

    fn finish(mut self, calibration: Option<&Calibration>) -> Result<()> {
        use std::io::Write as _;
        self.times.flush()?;
        if let Some(f) = &mut self.truth {
            f.flush()?;
        }
        if let Some(cal) = calibration {
            let path = self.dir.join("calib.toml");
            std::fs::write(&path, toml::to_string(cal.file())?)
                .with_context(|| format!("cannot write {}", path.display()))?;
        }
        Ok(())
    }
}

/// A calibration file, checked.
fn load_calibration(path: &Path, screen: &ScreenParams) -> Result<Calibration> {
    let text =
        std::fs::read_to_string(path).with_context(|| format!("cannot read {}", path.display()))?;
    let file: CalibrationFile =
        toml::from_str(&text).with_context(|| format!("{}: not a calibration", path.display()))?;
    Calibration::new(file, screen).with_context(|| format!("{}", path.display()))
}

/// The twin's dot as it moves: the newest second of (t_s, x cm, y cm)
/// from `twin/state`, `None` where the dot is off the screen.
type Dots = Arc<Mutex<VecDeque<(f64, Option<(f64, f64)>)>>>;

fn follow_dot(
    session: &zenoh::Session,
    keys: &Keys,
) -> Result<(Dots, zenoh::pubsub::Subscriber<()>)> {
    let dots: Dots = Arc::default();
    let into = dots.clone();
    let sub = session
        .declare_subscriber(keys.state())
        .callback(move |sample| {
            let Ok(state) = serde_json::from_slice::<StateMsg>(&sample.payload().to_bytes()) else {
                return;
            };
            let dot = state.yaw.dot_cm.zip(state.pitch.dot_cm);
            let mut d = into.lock().unwrap_or_else(PoisonError::into_inner);
            d.push_back((state.t_s, dot));
            while d
                .front()
                .is_some_and(|f| state.t_s - f.0 > 1.0 || f.0 > state.t_s)
            {
                d.pop_front();
            }
        })
        .wait()
        .map_err(|e| zerr(&e))?;
    Ok((dots, sub))
}

/// Reads (or draws) the frames and hands them on, until the source ends,
/// `--frames` or `--duration` is reached, or `stop`.
fn read_frames(
    args: &CameraArgs,
    fps: f64,
    calibration: Option<&Calibration>,
    dots: Option<(Dots, zenoh::pubsub::Subscriber<()>)>,
    stop: &AtomicBool,
    health: &Health,
    tx: &std::sync::mpsc::SyncSender<Captured>,
) -> Result<()> {
    let limit = args.frames.unwrap_or(u64::MAX);
    match args.source.as_ref().context("--source is needed")? {
        SourceSpec::Dir(path) if path.is_file() => {
            video(path, fps, limit, args.offline, stop, tx)?;
        }
        SourceSpec::Dir(dir) => {
            let (files, times) = folder(dir, fps)?;
            let started = Instant::now();
            let t0 = times.first().copied().unwrap_or(0.0);
            for (i, (path, t_s)) in files.iter().zip(&times).enumerate() {
                if i as u64 >= limit || stop.load(Ordering::Relaxed) {
                    break;
                }
                if !args.offline {
                    let due = Duration::from_secs_f64((t_s - t0).max(0.0));
                    if let Some(wait) = due.checked_sub(started.elapsed()) {
                        std::thread::sleep(wait);
                    }
                }
                let bytes =
                    std::fs::read(path).map_err(|e| format!("cannot read {}: {e}", path.display()));
                let decoding = Instant::now();
                let frame = bytes.and_then(|bytes| {
                    decode::decode(&bytes).map_err(|e| format!("{}: {e}", path.display()))
                });
                let decode_ms = decoding.elapsed().as_secs_f64() * 1e3;
                let name = path.file_name().map(|n| n.to_string_lossy().into_owned());
                let c = Captured {
                    index: i as u64,
                    t_s: *t_s,
                    decode_ms,
                    frame,
                    truth: None,
                    name,
                    monotonic: false,
                };
                if tx.send(c).is_err() {
                    break;
                }
            }
        }
        SourceSpec::Render => {
            let calibration = calibration.context("the virtual webcam has no calibration")?;
            let look = Look {
                jpeg_quality: args.jpeg,
                ..Look::default()
            };
            let mut noise = Noise::new(args.seed);
            let period = 1.0 / fps;
            let started = Instant::now();
            let limit = if dots.is_none() {
                args.frames.unwrap_or(300)
            } else {
                limit
            };
            let mut index = 0;
            while index < limit && !stop.load(Ordering::Relaxed) {
                let (t_s, path) = match &dots {
                    // Offline: a Lissajous path over the screen, half the
                    // frame period exposed.
                    None => {
                        let t = index as f64 * period;
                        (t, Some(offline_path(t, period)))
                    }
                    Some((dots, _)) => {
                        let due = Duration::from_secs_f64(index as f64 * period);
                        if let Some(wait) = due.checked_sub(started.elapsed()) {
                            std::thread::sleep(wait);
                        }
                        let d = dots.lock().unwrap_or_else(PoisonError::into_inner);
                        let Some(&(t_now, _)) = d.back() else {
                            drop(d);
                            index += 1;
                            continue;
                        };
                        // The exposure: half a frame period up to the newest state.
                        let path: Option<Vec<(f64, f64)>> = d
                            .iter()
                            .filter(|s| t_now - s.0 <= period * 0.5)
                            .map(|s| s.1)
                            .collect();
                        (t_now, path)
                    }
                };
                // A dot off the screen is drawn off it: no dot in the frame.
                let path = path.unwrap_or_else(|| vec![(-100.0, -100.0)]);
                let (frame, truth) = render(&look, calibration, &path, &mut noise)?;
                let c = Captured {
                    index,
                    t_s,
                    decode_ms: 0.0,
                    frame: Ok(frame),
                    truth: Some(truth),
                    name: None,
                    monotonic: false,
                };
                if tx.send(c).is_err() {
                    break;
                }
                index += 1;
            }
        }
        #[cfg(feature = "webcam")]
        SourceSpec::V4l {
            device,
            size,
            fps,
            format,
        } => webcam::frames(
            &webcam::Ask {
                device,
                size: *size,
                fps: *fps,
                format: *format,
            },
            limit,
            stop,
            health,
            tx,
        )?,
        #[cfg(not(feature = "webcam"))]
        SourceSpec::V4l { .. } => {
            let _ = health;
            bail!("no V4L2 webcam in this build")
        }
    }
    Ok(())
}

/// The offline virtual webcam's dot over the exposure of the frame at
/// `t` s (half of `period`): a Lissajous path over the screen, cm.
fn offline_path(t: f64, period: f64) -> Vec<(f64, f64)> {
    let at = |t: f64| {
        let tau = std::f64::consts::TAU;
        (
            15.15 + 10.0 * (tau * 0.3 * t).sin(),
            15.15 + 8.0 * (tau * 0.2 * t + 1.0).sin(),
        )
    };
    (0..8)
        .map(|k| at(t + period * 0.5 * f64::from(k) / 7.0))
        .collect()
}

/// The frames of a Motion-JPEG AVI file, at the period of its header
/// (else `fps`), by their times unless `offline`.
fn video(
    path: &Path,
    fps: f64,
    limit: u64,
    offline: bool,
    stop: &AtomicBool,
    tx: &std::sync::mpsc::SyncSender<Captured>,
) -> Result<()> {
    use std::io::{Read as _, Seek as _};
    let mut file =
        std::fs::File::open(path).with_context(|| format!("cannot read {}", path.display()))?;
    let index = crate::camera::avi::index(&mut file).with_context(|| path.display().to_string())?;
    if index.cut {
        tracing::warn!(
            "{}: the file is cut short; its {} whole frames are read",
            path.display(),
            index.frames.len()
        );
    }
    let period = if index.us_per_frame > 0 {
        f64::from(index.us_per_frame) * 1e-6
    } else {
        1.0 / fps
    };
    let started = Instant::now();
    for (i, &(offset, len)) in index.frames.iter().enumerate() {
        if i as u64 >= limit || stop.load(Ordering::Relaxed) {
            break;
        }
        let t_s = i as f64 * period;
        if !offline {
            let due = Duration::from_secs_f64(t_s);
            if let Some(wait) = due.checked_sub(started.elapsed()) {
                std::thread::sleep(wait);
            }
        }
        let mut bytes = vec![0u8; len as usize];
        let read = file
            .seek(std::io::SeekFrom::Start(offset))
            .and_then(|_| file.read_exact(&mut bytes))
            .map_err(|e| format!("frame {i} of {}: {e}", path.display()));
        let decoding = Instant::now();
        let frame = read.and_then(|()| {
            decode::decode(&bytes).map_err(|e| format!("frame {i} of {}: {e}", path.display()))
        });
        let c = Captured {
            index: i as u64,
            t_s,
            decode_ms: decoding.elapsed().as_secs_f64() * 1e3,
            frame,
            truth: None,
            name: None,
            monotonic: false,
        };
        if tx.send(c).is_err() {
            break;
        }
    }
    Ok(())
}

/// The frames of `dir` in name order and their capture times.
fn folder(dir: &Path, fps: f64) -> Result<(Vec<PathBuf>, Vec<f64>)> {
    let mut files: Vec<PathBuf> = std::fs::read_dir(dir)
        .with_context(|| format!("cannot read the folder {}", dir.display()))?
        .filter_map(|e| e.ok().map(|e| e.path()))
        .filter(|p| {
            p.extension()
                .and_then(|e| e.to_str())
                .is_some_and(|e| ["png", "jpg", "jpeg"].contains(&e.to_ascii_lowercase().as_str()))
        })
        .collect();
    files.sort();
    if files.is_empty() {
        bail!("{}: no PNG or JPEG frames in the folder", dir.display());
    }
    let by_rate = || (0..files.len()).map(|i| i as f64 / fps).collect::<Vec<_>>();
    let stamps = dir.join("timestamps.csv");
    let times = match std::fs::read_to_string(&stamps) {
        Ok(text) => match timestamps(&text, files.len()) {
            Ok(t) => t,
            Err(why) => {
                tracing::warn!(
                    "{}: {why}; the frames are taken at {fps} fps instead",
                    stamps.display()
                );
                by_rate()
            }
        },
        Err(e) if e.kind() == std::io::ErrorKind::NotFound => by_rate(),
        Err(e) => bail!("cannot read {}: {e}", stamps.display()),
    };
    Ok((files, times))
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn corners_are_four_pairs_or_a_sentence_says_what_is_wrong() {
        assert_eq!(
            parse_corners("1,2;3,4;5,6;7,8"),
            Ok([[1.0, 2.0], [3.0, 4.0], [5.0, 6.0], [7.0, 8.0]])
        );
        assert_eq!(
            parse_corners("1,2;3,4;5,6").expect_err("three"),
            "3 corners given, 4 needed: X,Y;X,Y;X,Y;X,Y"
        );
        assert_eq!(
            parse_corners("1,2;3,4;5,6;7").expect_err("no y"),
            "corner \"7\" is not X,Y"
        );
        assert!(
            parse_corners("1,2;3,4;5,6;7,inf")
                .expect_err("inf")
                .contains("no finite number")
        );
    }
}
