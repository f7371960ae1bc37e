//! `laser bridge`: hardware telemetry from Zenoh, UDP (JSON lines or
//! packed f64 frames) and CSV traces onto the bus, checked and counted per
//! source, with the model following the hardware; `laser bridge
//! --emulate`: an emulated gimbal that sends such telemetry.
//!
//! The inputs ([`inputs`]) only read and hand raw data to one task, the
//! hub (`hub`), which decodes, checks, republishes and compares.

mod bench;
pub mod camera;
mod config;
mod control;
mod emulate;
mod hub;
mod inputs;

use std::net::SocketAddr;
use std::path::PathBuf;
use std::time::{Duration, Instant};

use anyhow::{Context, Result, bail};
use laser_bus::hw::BridgeMode;
use laser_kit::ConfigArgs;
use laser_kit::connect::{self, BusArgs, wait_for_stop, zerr};

pub use bench::figures;
pub use config::{BridgeFile, CsvInput, UdpFormat, UdpInput};

use crate::{Layout, Sample, Source, WatchParams};
use config::{Direction, layout_of, load_file, read_csv};
use hub::Hub;
use twin::Axis;

/// Arguments of `laser bridge`.
#[derive(Debug, Clone, clap::Args)]
pub struct Args {
    /// How to reach the bus.
    #[command(flatten)]
    pub bus: BusArgs,
    /// The model's parameter file.
    #[command(flatten)]
    pub model: ConfigArgs,
    /// Inputs, mode and limits (TOML); the flags below add to it.
    #[arg(long = "bridge-config", value_name = "FILE")]
    pub bridge_config: Option<PathBuf>,
    /// How to compare hardware and model: follow (the model driven by the
    /// measured command) or shadow (the twin's own closed loop).
    #[arg(long, value_enum, value_name = "MODE")]
    pub compare: Option<ModeArg>,
    /// Receive JSON-line datagrams on this address (repeatable).
    #[arg(long, value_name = "ADDR")]
    pub udp_json: Vec<SocketAddr>,
    /// Receive packed little-endian f64 frames on this address (repeatable;
    /// the layout is `--layout`).
    #[arg(long, value_name = "ADDR")]
    pub udp_binary: Vec<SocketAddr>,
    /// Field layout of the binary frames, comma separated [default: t_s,
    /// yaw.v_cmd, yaw.v_out, yaw.current_a, yaw.omega_rad_s, pitch.*,
    /// camera.frame, camera.x_px, camera.y_px, camera.found].
    #[arg(long, value_name = "FIELDS", value_delimiter = ',')]
    pub layout: Vec<String>,
    /// Replay a CSV trace (header row of field names) by its time.
    #[arg(long, value_name = "FILE")]
    pub csv: Vec<PathBuf>,
    /// Replay CSV traces as fast as possible instead of by their time.
    #[arg(long)]
    pub csv_fast: bool,
    /// Seconds without data after which a source is stale.
    #[arg(long, value_name = "S")]
    pub stale_s: Option<f64>,
    /// Most messages a second taken from one source.
    #[arg(long, value_name = "HZ")]
    pub max_rate_hz: Option<f64>,
    /// Stop after this many seconds.
    #[arg(long, value_name = "S")]
    pub duration: Option<f64>,
    /// Be the hardware: run an emulated gimbal and send its telemetry.
    #[arg(long)]
    pub emulate: bool,
    /// Where the emulator sends: zenoh, udp-json:ADDR, udp-binary:ADDR or
    /// csv:FILE.
    #[arg(long, value_name = "TARGET", default_value = "zenoh")]
    pub to: String,
    /// Emulator: factor on the gimbal inertia (1: the twin's plant).
    #[arg(long, value_name = "X", default_value_t = 1.2)]
    pub inertia_scale: f64,
    /// Emulator: the gimbal's own plant, a parameter file (config/paper.toml's
    /// format): its plants of both axes, and its `[sim] camera_latency_ms` as
    /// the time from capture until a frame is reported (in place of
    /// `--inertia-scale` and one frame of latency).
    #[arg(long, value_name = "FILE")]
    pub plant: Option<PathBuf>,
    /// Emulator: camera noise, px.
    #[arg(long, value_name = "PX", default_value_t = 0.3)]
    pub noise_px: f64,
    /// Emulator: probability that a camera frame is lost.
    #[arg(long, value_name = "P", default_value_t = 0.02)]
    pub drop: f64,
    /// Emulator: how its camera sees the dot: model (the dot's position
    /// with --noise-px added) or render (a frame of the virtual webcam,
    /// the dot found in it by blob analysis).
    #[arg(long, value_name = "HOW", value_parser = ["model", "render"], default_value = "model")]
    pub camera: String,
    /// Emulator: seconds to wait at the centre for a twin before stepping
    /// by itself, and how long a twin may go quiet before it is gone (at
    /// least 1 s).
    #[arg(long, value_name = "S", default_value_t = 1.0)]
    pub wait_s: f64,
    /// Emulator: run as fast as possible (for `--to csv:FILE`).
    #[arg(long)]
    pub fast: bool,
    /// Emulator: how far its clock may fall behind the wall clock on a
    /// busy host before it skips ahead (the gimbal holding meanwhile, as a
    /// real-time target that misses deadlines does), s; below that it
    /// catches up, its telemetry unbroken on its own clock.
    #[arg(long, value_name = "S", default_value_t = 0.1)]
    pub max_lag_s: f64,
    /// Send gains and aim points to the real controller as JSON datagrams
    /// at this address too (they always go on `hw/controller/*`).
    #[arg(long, value_name = "ADDR")]
    pub udp_out: Option<SocketAddr>,
    /// The loop delay the gain guard assumes for the hardware, ms [default:
    /// the parameter file's `[sim]` equivalent delay]. Emulator: extra loop
    /// delay of the emulated gimbal, ms [default: 0].
    #[arg(long, value_name = "MS")]
    pub delay_ms: Option<f64>,
    /// Seconds of hardware time a gain change is watched for before it
    /// counts as good [default: 3].
    #[arg(long, value_name = "S")]
    pub watch_s: Option<f64>,
    /// Longest wait for the controller's echo of new gains, s [default: 1].
    #[arg(long, value_name = "S")]
    pub ack_timeout_s: Option<f64>,
    /// Emulator: take gains and aim points as JSON datagrams on this
    /// address, and echo the gains to their sender.
    #[arg(long, value_name = "ADDR")]
    pub gains_udp: Option<SocketAddr>,
    /// The controller's loop is not closed through the camera (an encoder,
    /// or a sensor of its own): the camera's latency measured here does not
    /// enter the guard's delay.
    #[arg(long)]
    pub camera_not_in_loop: bool,
}

/// `--mode`.
#[derive(Debug, Clone, Copy, PartialEq, Eq, clap::ValueEnum)]
pub enum ModeArg {
    /// Drive the model with the measured command.
    Follow,
    /// Compare with the twin's own closed loop.
    Shadow,
}

/// One row of a CSV trace, decoded.
type Row = Result<Vec<Sample>, crate::DecodeError>;

/// What `laser bridge` was asked to do, checked.
struct Plan {
    mode: BridgeMode,
    stale: Duration,
    max_rate_hz: f64,
    zenoh_in: bool,
    udp: Vec<(SocketAddr, UdpFormat, Layout)>,
    csv: Vec<(PathBuf, bool, Vec<Row>)>,
    duration: Option<Duration>,
    control: control::ControlPlan,
}

impl Plan {
    /// The flags and the bridge file, merged (the flags win) and checked.
    fn new(args: &Args, model: &twin::Config) -> Result<Self> {
        let file = match &args.bridge_config {
            Some(p) => load_file(p)?,
            None => BridgeFile::default(),
        };
        let mode = match args.compare {
            Some(ModeArg::Follow) => BridgeMode::Follow,
            Some(ModeArg::Shadow) => BridgeMode::Shadow,
            None => file.compare,
        };
        let stale = args.stale_s.or(file.stale_s).unwrap_or(1.0);
        let stale = connect::seconds("stale_s =", stale, 3600.0)?;
        let max_rate_hz = args.max_rate_hz.or(file.max_rate_hz).unwrap_or(20_000.0);
        if !(max_rate_hz.is_finite() && max_rate_hz >= 1.0) {
            bail!("max_rate_hz = {max_rate_hz}: must be at least 1");
        }
        let cli_layout = layout_of(&args.layout)?;
        let mut udp = Vec::new();
        let mut udp_out = Vec::new();
        for u in &file.udp {
            match (u.direction, u.bind, u.address, u.format) {
                (Direction::In, Some(bind), None, Some(format)) => {
                    let layout = layout_of(u.layout.as_deref().unwrap_or_default())?;
                    udp.push((bind, format, layout));
                }
                (Direction::In, ..) => {
                    bail!("[[udp]]: an input needs `bind` and `format` (and no `address`)")
                }
                (Direction::Out, None, Some(address), None | Some(UdpFormat::Json))
                    if u.layout.is_none() =>
                {
                    udp_out.push(address);
                }
                (Direction::Out, ..) => bail!(
                    "[[udp]] direction = \"out\": needs the controller's `address` (JSON; no \
                     `bind` or `layout`)"
                ),
            }
        }
        udp_out.extend(args.udp_out);
        if udp_out.len() > 1 {
            bail!(
                "more than one UDP output (--udp-out, [[udp]] direction = \"out\"): one controller"
            );
        }
        let json = args.udp_json.iter().map(|a| (*a, UdpFormat::Json));
        let binary = args.udp_binary.iter().map(|a| (*a, UdpFormat::Binary));
        udp.extend(json.chain(binary).map(|(a, f)| (a, f, cli_layout.clone())));
        let mut csv: Vec<(PathBuf, bool)> = file
            .csv
            .iter()
            .map(|c| (c.path.clone(), c.realtime.unwrap_or(true)))
            .collect();
        csv.extend(args.csv.iter().map(|p| (p.clone(), !args.csv_fast)));
        let csv = csv
            .into_iter()
            .map(|(p, rt)| Ok((p.clone(), rt, read_csv(&p)?)))
            .collect::<Result<_>>()?;
        let duration = args
            .duration
            .map(|d| connect::seconds("--duration", d, connect::MAX_SECONDS))
            .transpose()?;
        let delay_ms = match args.delay_ms.or(file.delay_ms) {
            Some(d) if d.is_finite() && (0.0..=1000.0).contains(&d) => d,
            Some(d) => bail!("delay_ms = {d}: must be 0 to 1000"),
            None => model.sim.resolve()?.equivalent_delay_ms(),
        };
        let window = args.watch_s.or(file.watch_s).unwrap_or(3.0);
        let window = connect::seconds("watch_s =", window, 3600.0)?.as_secs_f64();
        let ack = args.ack_timeout_s.or(file.ack_timeout_s).unwrap_or(1.0);
        let ack_timeout = connect::seconds("ack_timeout_s =", ack, 60.0)?;
        let amp_limit_v = Axis::ALL
            .iter()
            .filter_map(|a| model.axis(*a).plant.amp_limit_v)
            .min_by(f64::total_cmp);
        let camera_in_loop = !(args.camera_not_in_loop || file.camera_not_in_loop);
        if let Some(w) = zero_delay_warning(delay_ms, camera_in_loop) {
            tracing::warn!("{w}");
        }
        let control = control::ControlPlan {
            udp_out: udp_out.first().copied(),
            delay_ms,
            camera_in_loop,
            watch: WatchParams::default()
                .window_s(window)
                .amp_limit_v(amp_limit_v),
            ack_timeout,
        };
        Ok(Self {
            mode,
            stale,
            max_rate_hz,
            zenoh_in: file.zenoh.unwrap_or(true),
            udp,
            csv,
            duration,
            control,
        })
    }
}

/// The warning when the gain guard would check the hardware's gains with
/// no loop delay while the camera closes the loop: a real camera is late
/// by tens of milliseconds, and the latency measured here sees it only
/// when the camera stamps its frames at capture.
fn zero_delay_warning(delay_ms: f64, camera_in_loop: bool) -> Option<String> {
    (delay_ms == 0.0 && camera_in_loop).then(|| {
        "the gain guard assumes no loop delay (the parameter file's [sim] gives 0 ms and no \
         --delay-ms is set) while the camera closes the loop: a camera's latency enters the \
         check only as measured here, which a camera that stamps its frames on arrival hides. \
         Give --delay-ms (or delay_ms in the bridge file), or --config the file laser identify \
         wrote (its [sim] camera_latency_ms), or --camera-not-in-loop"
            .to_owned()
    })
}

/// Runs `laser bridge` (or the emulator, with `--emulate`).
pub fn run(args: &Args) -> Result<()> {
    if args.emulate {
        return emulate::run(args);
    }
    let keys = args.bus.keys()?;
    let model = args.model.load()?;
    let plan = Plan::new(args, &model)?;
    let zenoh_config = zenoh::Config::try_from(&args.bus)?;
    let runtime = connect::runtime()?;
    runtime.block_on(async move {
        let session = connect::open_session(zenoh_config).await?;
        let result = serve(&session, &keys, &model, plan).await;
        session.close().await.map_err(|e| zerr(&e))?;
        result
    })
}

/// Starts every input and runs the hub until stopped.
async fn serve(
    session: &zenoh::Session,
    keys: &laser_bus::Keys,
    model: &twin::Config,
    plan: Plan,
) -> Result<()> {
    let start = Instant::now();
    let mut names = Vec::new();
    let mut sources = Vec::new();
    let mut layouts = Vec::new();
    let count = usize::from(plan.zenoh_in) + plan.udp.len() + plan.csv.len();
    let (queue, mut inbox) = inputs::queue(count);
    let mut keep = Vec::new();
    if plan.zenoh_in {
        names.push("zenoh".to_owned());
        keep.extend(inputs::zenoh(session, keys, sources.len(), &queue).await?);
        sources.push(Source::new("zenoh", plan.stale, plan.max_rate_hz));
        layouts.push(None);
    }
    for (addr, format, layout) in plan.udp {
        let name = format!("{}:{addr}", format.name());
        let socket =
            inputs::udp_socket(addr).with_context(|| format!("cannot listen on {addr}"))?;
        inputs::spawn_udp(socket, addr, format, sources.len(), queue.clone());
        names.push(name.clone());
        sources.push(Source::new(&name, plan.stale, plan.max_rate_hz));
        layouts.push(Some(layout));
    }
    for (path, realtime, rows) in plan.csv {
        let name = format!("csv:{}", path.display());
        inputs::spawn_csv(rows, realtime, sources.len(), queue.clone());
        names.push(name.clone());
        sources.push(Source::new(&name, plan.stale, f64::INFINITY));
        layouts.push(None);
    }
    drop(queue);
    let drops = inbox.drops.clone();
    let (
        mut control,
        listeners,
        control::Inputs {
            mut commands,
            mut echoes,
        },
    ) = control::Control::new(session, keys, model, plan.control, start).await?;
    let mut hub = Hub::new(
        session,
        keys,
        plan.mode,
        model,
        sources,
        layouts,
        (plan.stale, drops),
    )?;
    if plan.mode == BridgeMode::Shadow {
        keep.push(hub.shadow_input(session, keys, start).await?);
    }
    tracing::info!(
        "{} mode on {}/**, sources: {}; gains to the controller on {}{}",
        mode_name(plan.mode),
        keys.prefix(),
        names.join(", "),
        keys.hw_controller_gains(),
        plan.control
            .udp_out
            .map(|a| format!(" and udp-json:{a}"))
            .unwrap_or_default()
    );
    // Presence is checked four times per timeout; the status goes out
    // once a second and at each change.
    let mut status = tokio::time::interval(
        (plan.stale / 4).clamp(Duration::from_millis(20), Duration::from_secs(1)),
    );
    let stop = wait_for_stop(plan.duration);
    tokio::pin!(stop);
    loop {
        tokio::select! {
            // The controller's echoes, on a channel of their own: no
            // flood of commands or telemetry drops one.
            Some(echo) = echoes.recv() => control.echo(echo).await,
            input = inbox.recv() => match input {
                Some(i) => {
                    let now = start.elapsed();
                    let followed = hub.take(i, now).await;
                    control.samples(&followed, now.as_secs_f64()).await;
                }
                None => std::future::pending::<()>().await,
            },
            Some(c) = commands.recv() => control.take(c).await,
            () = ack_due(control.deadline()) => control.timeout().await,
            _ = status.tick() => hub.check(start.elapsed(), Duration::from_secs(1)).await,
            why = &mut stop => {
                tracing::info!("{why}, stopping");
                break;
            }
        }
    }
    hub.status(start.elapsed()).await;
    drop(keep);
    drop(listeners);
    Ok(())
}

/// When the pending gains request is due (never without one).
async fn ack_due(deadline: Option<tokio::time::Instant>) {
    match deadline {
        Some(at) => tokio::time::sleep_until(at).await,
        None => std::future::pending().await,
    }
}

fn mode_name(mode: BridgeMode) -> &'static str {
    match mode {
        BridgeMode::Follow => "follow",
        BridgeMode::Shadow => "shadow",
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn a_guard_without_delay_on_a_camera_loop_is_warned_of() {
        let w = zero_delay_warning(0.0, true).expect("a warning");
        assert!(
            w.contains("--delay-ms") && w.contains("camera_latency_ms"),
            "{w}"
        );
        assert_eq!(zero_delay_warning(40.1, true), None);
        assert_eq!(zero_delay_warning(0.0, false), None);
    }
}
