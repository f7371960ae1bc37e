//! `laser bridge --emulate`: an emulated gimbal that follows the twin's
//! aim point (or steps by itself, or goes where `hw/controller/aim` says)
//! and sends its telemetry to the bus, to UDP or to a CSV file. It plays the
//! real controller: it takes gains on `hw/controller/gains` and as UDP
//! datagrams (`--gains-udp`), applies them, and echoes the gains in force on
//! `hw/gains` and to the datagram's sender.

use std::net::SocketAddr;
use std::sync::{Arc, Mutex};
use std::time::{Duration, Instant};

use anyhow::{Context, Result, bail};
use laser_bus::hw::{
    ControllerDatagram, HwAmp, HwCamera, HwControllerAim, HwControllerGains, HwGains,
};
use laser_bus::{Keys, StateMsg};
use laser_kit::connect::{self, wait_for_stop, zerr};
use twin::Axis;
use zenoh::bytes::Encoding;

use super::Args;
use super::config::layout_of;
use crate::decode;
use crate::{Emulator, EmulatorOptions, Layout, Sample};

/// Where the emulator sends.
enum Target {
    Zenoh(zenoh::Session, Keys),
    UdpJson(tokio::net::UdpSocket),
    /// The socket, the layout, and a camera frame that came after the
    /// last amplifier row of a step (it goes with the next row).
    UdpBinary(tokio::net::UdpSocket, Layout, Option<HwCamera>),
    Csv(std::io::BufWriter<std::fs::File>, Layout, Option<HwCamera>),
}

fn parse_target(to: &str) -> Result<(&str, Option<&str>)> {
    match to.split_once(':') {
        None if to == "zenoh" => Ok(("zenoh", None)),
        Some((kind @ ("udp-json" | "udp-binary" | "csv"), rest)) if !rest.is_empty() => {
            Ok((kind, Some(rest)))
        }
        _ => bail!("--to {to}: expected zenoh, udp-json:ADDR, udp-binary:ADDR or csv:FILE"),
    }
}

/// The emulator's options from the flags, checked.
fn options(args: &Args) -> Result<EmulatorOptions> {
    for (name, v, ok) in [
        (
            "--inertia-scale",
            args.inertia_scale,
            args.inertia_scale.is_finite() && args.inertia_scale > 0.0,
        ),
        (
            "--noise-px",
            args.noise_px,
            args.noise_px.is_finite() && args.noise_px >= 0.0,
        ),
        ("--drop", args.drop, (0.0..=1.0).contains(&args.drop)),
        (
            "--delay-ms",
            args.delay_ms.unwrap_or(0.0),
            args.delay_ms
                .is_none_or(|d| d.is_finite() && (0.0..=1000.0).contains(&d)),
        ),
    ] {
        if !ok {
            bail!("{name} {v}: out of range");
        }
    }
    let (plant, camera_latency_ms) = match &args.plant {
        Some(path) => {
            let text = std::fs::read_to_string(path)
                .with_context(|| format!("--plant {}: cannot read it", path.display()))?;
            let c = twin::Config::from_toml(&text, &path.display().to_string())?;
            let latency = c.sim.camera_latency_ms;
            if let Some(ms) = latency
                && !(0.0..=1000.0).contains(&ms)
            {
                bail!(
                    "--plant {}: [sim] camera_latency_ms = {ms}: the emulator takes 0 to 1000 ms",
                    path.display()
                );
            }
            (Some([c.yaw.plant, c.pitch.plant]), latency)
        }
        None => (None, None),
    };
    Ok(EmulatorOptions {
        plant,
        camera_latency_ms,
        inertia_scale: args.inertia_scale,
        noise_px: args.noise_px,
        drop_probability: args.drop,
        // The camera of a `--plant` file closes the loop: its latency is the
        // controller's delay too, unless --delay-ms says otherwise.
        delay_ms: args.delay_ms.or(camera_latency_ms).unwrap_or(0.0),
        render: (args.camera == "render").then(crate::camera::Look::default),
        ..EmulatorOptions::default()
    })
}

/// Opens where the emulator sends.
async fn open_target(
    to: (&str, Option<&str>),
    session: &zenoh::Session,
    keys: &Keys,
    layout: &Layout,
) -> Result<Target> {
    Ok(match to {
        ("zenoh", _) => Target::Zenoh(session.clone(), keys.clone()),
        (kind @ ("udp-json" | "udp-binary"), Some(addr)) => {
            let addr: SocketAddr = addr
                .parse()
                .with_context(|| format!("--to {kind}:{addr}: not an address"))?;
            let socket = tokio::net::UdpSocket::bind("0.0.0.0:0").await?;
            socket.connect(addr).await?;
            if kind == "udp-json" {
                Target::UdpJson(socket)
            } else {
                Target::UdpBinary(socket, layout.clone(), None)
            }
        }
        ("csv", Some(path)) => {
            use std::io::Write as _;
            let mut w = std::io::BufWriter::new(
                std::fs::File::create(path).with_context(|| format!("cannot write {path}"))?,
            );
            writeln!(w, "{}", decode::FULL_LAYOUT.join(","))?;
            Target::Csv(
                w,
                Layout::new(&decode::FULL_LAYOUT).map_err(anyhow::Error::msg)?,
                None,
            )
        }
        (kind, _) => bail!("--to {kind}: not understood"),
    })
}

/// The twin's latest aim point and when it came.
type TwinAim = Arc<Mutex<Option<(Instant, f64, f64)>>>;

/// Follows the twin's aim point from its state stream.
async fn follow_twin(
    session: &zenoh::Session,
    keys: &Keys,
) -> Result<(zenoh::pubsub::Subscriber<()>, TwinAim)> {
    let aim = TwinAim::default();
    let a = aim.clone();
    let sub = session
        .declare_subscriber(keys.state())
        .callback(move |s| {
            if let Ok(st) = serde_json::from_slice::<StateMsg>(&s.payload().to_bytes())
                && let Ok(mut l) = a.lock()
            {
                *l = Some((Instant::now(), st.yaw.aim_cm, st.pitch.aim_cm));
            }
        })
        .await
        .map_err(|e| zerr(&e))?;
    Ok((sub, aim))
}

/// The aim point at `ms` into the run: the twin's when it spoke within the
/// last `wait_ms` (at least a second); else, after waiting `wait_ms` at the
/// centre for one, a step by itself, 1 cm on yaw every 2 s and on pitch in
/// between.
fn aim_at(aim: &TwinAim, ms: u64, wait_ms: u64, center: f64) -> (f64, f64) {
    let patience = Duration::from_millis(wait_ms.max(1000));
    let twin = aim
        .lock()
        .ok()
        .and_then(|l| *l)
        .filter(|(at, ..)| at.elapsed() < patience);
    match twin {
        Some((_, x, y)) => (x, y),
        None if ms < wait_ms => (center, center),
        None => {
            // The first step comes as the wait ends.
            let phase = ((ms - wait_ms) / 1000 + 1) % 4;
            (
                center + if phase == 1 || phase == 2 { 1.0 } else { 0.0 },
                center + if phase >= 2 { 1.0 } else { 0.0 },
            )
        }
    }
}

/// A command for the emulated controller, and the UDP sender to echo to.
enum Control {
    Gains(HwControllerGains, Option<SocketAddr>),
    Aim(HwControllerAim),
}

/// Commands queued for the loop, at most.
const CONTROL_QUEUE: usize = 1024;

type ControlTx = tokio::sync::mpsc::Sender<Control>;

/// Takes gains and aim points from the bus (`hw/controller/*`).
async fn control_from_bus(
    session: &zenoh::Session,
    keys: &Keys,
    tx: &ControlTx,
) -> Result<Vec<zenoh::pubsub::Subscriber<()>>> {
    let t = tx.clone();
    let gains = session
        .declare_subscriber(keys.hw_controller_gains())
        .callback(move |s| {
            match serde_json::from_slice::<HwControllerGains>(&s.payload().to_bytes()) {
                Ok(g) => {
                    let _ = t.try_send(Control::Gains(g, None));
                }
                Err(e) => tracing::warn!(error = %e, "emulator: bad hw/controller/gains"),
            }
        })
        .await
        .map_err(|e| zerr(&e))?;
    let t = tx.clone();
    let aim = session
        .declare_subscriber(keys.hw_controller_aim())
        .callback(move |s| {
            match serde_json::from_slice::<HwControllerAim>(&s.payload().to_bytes()) {
                Ok(a) => {
                    let _ = t.try_send(Control::Aim(a));
                }
                Err(e) => tracing::warn!(error = %e, "emulator: bad hw/controller/aim"),
            }
        })
        .await
        .map_err(|e| zerr(&e))?;
    Ok(vec![gains, aim])
}

/// Takes gains and aim datagrams on `socket`; echoes go back through it.
fn control_from_udp(socket: Arc<tokio::net::UdpSocket>, tx: ControlTx) {
    tokio::spawn(async move {
        let mut buf = vec![0u8; 65_536];
        loop {
            let (n, from) = match socket.recv_from(&mut buf).await {
                Ok(r) => r,
                Err(e) if e.kind() != std::io::ErrorKind::NotConnected => continue,
                Err(_) => break,
            };
            let control = match serde_json::from_slice::<ControllerDatagram>(&buf[..n]) {
                Ok(ControllerDatagram::Gains(g)) => Control::Gains(g, Some(from)),
                Ok(ControllerDatagram::Aim(a)) => Control::Aim(a),
                Err(e) => {
                    tracing::warn!(%from, error = %e, "emulator: bad datagram");
                    continue;
                }
            };
            if tx.send(control).await.is_err() {
                break;
            }
        }
    });
}

/// The emulated controller's side: what it was told, and where it echoes.
struct Controller {
    rx: tokio::sync::mpsc::Receiver<Control>,
    udp: Option<Arc<tokio::net::UdpSocket>>,
    /// The aim point commanded on `hw/controller/aim` (it wins over the
    /// twin's and the emulator's own steps).
    aim: Option<(f64, f64)>,
    last_seq: Option<u64>,
}

impl Controller {
    /// Applies what came since the last call; echoes each gains command.
    async fn apply(
        &mut self,
        emu: &mut Emulator,
        session: &zenoh::Session,
        keys: &Keys,
        now_aim: (f64, f64),
    ) {
        while let Ok(c) = self.rx.try_recv() {
            match c {
                Control::Gains(g, from) => {
                    if let Err(e) = emu.set_gains(g.axis, g.gains) {
                        tracing::warn!(error = %e, "emulator: gains refused");
                    } else {
                        self.last_seq = Some(g.seq);
                    }
                    self.echo(emu, session, keys, Some(g.seq), from).await;
                }
                Control::Aim(a) => {
                    let (x, y) = self.aim.unwrap_or(now_aim);
                    self.aim = Some((a.x_cm.unwrap_or(x), a.y_cm.unwrap_or(y)));
                }
            }
        }
    }

    /// The gains in force, on `hw/gains` and to `to`.
    async fn echo(
        &self,
        emu: &Emulator,
        session: &zenoh::Session,
        keys: &Keys,
        seq: Option<u64>,
        to: Option<SocketAddr>,
    ) {
        let echo = HwGains {
            seq: seq.or(self.last_seq),
            t_s: Some(emu.t_s()),
            yaw: emu.gains(Axis::Yaw),
            pitch: emu.gains(Axis::Pitch),
        };
        let Ok(json) = serde_json::to_vec(&echo) else {
            return;
        };
        if let (Some(socket), Some(to)) = (&self.udp, to) {
            let _ = socket.send_to(&json, to).await;
        }
        if let Err(e) = session
            .put(keys.hw_gains(), json)
            .encoding(Encoding::APPLICATION_JSON)
            .timestamp(session.new_timestamp())
            .await
        {
            tracing::warn!(error = %e, "emulator: cannot publish hw/gains");
        }
    }
}

/// Runs `laser bridge --emulate`.
pub(super) fn run(args: &Args) -> Result<()> {
    let keys = args.bus.keys()?;
    let model = args.model.load()?;
    let to = parse_target(&args.to)?;
    let mut emu = Emulator::new(&model, options(args)?)?;
    let duration_s = match args.duration {
        Some(d) => connect::seconds("--duration", d, connect::MAX_SECONDS)?.as_secs_f64(),
        None if args.fast => 10.0,
        None => f64::INFINITY,
    };
    let wait_ms = connect::seconds("--wait-s", args.wait_s.max(1e-3), 3600.0)?.as_millis();
    let wait_ms = u64::try_from(wait_ms).unwrap_or(u64::MAX);
    let max_lag_ms = connect::seconds("--max-lag-s", args.max_lag_s, 3600.0)?.as_millis();
    let max_lag_ms = u64::try_from(max_lag_ms).unwrap_or(u64::MAX).max(1);
    let zenoh_config = zenoh::Config::try_from(&args.bus)?;
    let layout = layout_of(&args.layout)?;
    let runtime = connect::runtime()?;
    runtime.block_on(async move {
        let session = connect::open_session(zenoh_config).await?;
        let mut target = open_target(to, &session, &keys, &layout).await?;
        let (twin, aim) = follow_twin(&session, &keys).await?;
        let (tx, rx) = tokio::sync::mpsc::channel(CONTROL_QUEUE);
        let bus_control = control_from_bus(&session, &keys, &tx).await?;
        let udp = match args.gains_udp {
            Some(addr) => {
                let socket = Arc::new(
                    tokio::net::UdpSocket::bind(addr)
                        .await
                        .with_context(|| format!("--gains-udp {addr}: cannot listen"))?,
                );
                control_from_udp(socket.clone(), tx.clone());
                Some(socket)
            }
            None => None,
        };
        drop(tx);
        let mut controller = Controller {
            rx,
            udp,
            aim: None,
            last_seq: None,
        };
        // The gains in force at start, for whoever listens already.
        controller.echo(&emu, &session, &keys, None, None).await;
        let center = model.screen.center_cm();
        let plant = args.plant.as_ref().map_or_else(
            || format!("inertia x{}", args.inertia_scale),
            |p| format!("plant of {}", p.display()),
        );
        tracing::info!(
            "emulating a gimbal ({plant}, {} ms more delay) to {}",
            emu.delay_ms(),
            args.to
        );
        let mut tick = tokio::time::interval(Duration::from_millis(1));
        tick.set_missed_tick_behavior(tokio::time::MissedTickBehavior::Burst);
        let steps_per_ms = (1e-3 / emu_dt(&emu)).round() as u64;
        let stop = wait_for_stop(None);
        tokio::pin!(stop);
        let mut ms = 0u64;
        let begun = std::time::Instant::now();
        while (ms as f64) * 1e-3 < duration_s {
            if !args.fast {
                tokio::select! {
                    _ = tick.tick() => {}
                    why = &mut stop => {
                        tracing::info!("{why}, stopping");
                        break;
                    }
                }
                // Its clock is the wall clock: a host too busy to keep up
                // (more than --max-lag-s behind) skips ahead, as a
                // real-time target that misses deadlines does, instead of
                // running late for ever.
                let wall_ms = u64::try_from(begun.elapsed().as_millis()).unwrap_or(u64::MAX);
                if wall_ms > ms + max_lag_ms {
                    emu.skip((wall_ms - ms) as f64 * 1e-3);
                    ms = wall_ms;
                    tick.reset();
                }
            }
            let (x, y) = aim_at(&aim, ms, wait_ms, center);
            controller.apply(&mut emu, &session, &keys, (x, y)).await;
            let (x, y) = controller.aim.unwrap_or((x, y));
            let _ = emu.set_aim(Axis::Yaw, x);
            let _ = emu.set_aim(Axis::Pitch, y);
            send(&mut target, &emu.advance(steps_per_ms)).await?;
            ms += 1;
            if args.fast && ms.is_multiple_of(1000) {
                tokio::task::yield_now().await;
            }
        }
        if let Target::Csv(w, _, _) = &mut target {
            use std::io::Write as _;
            w.flush()?;
        }
        drop(twin);
        drop(bus_control);
        session.close().await.map_err(|e| zerr(&e))?;
        Ok(())
    })
}

fn emu_dt(_emu: &Emulator) -> f64 {
    1.0 / twin::sim::PLANT_RATE_HZ
}

async fn send(target: &mut Target, samples: &[Sample]) -> Result<()> {
    match target {
        Target::Zenoh(session, keys) => {
            for s in samples {
                let (key, json) = match s {
                    Sample::Amp(axis, a) => (keys.hw_amp(*axis), serde_json::to_vec(a)?),
                    Sample::Camera(c) => (keys.hw_camera(), serde_json::to_vec(c)?),
                };
                session
                    .put(key, json)
                    .encoding(Encoding::APPLICATION_JSON)
                    .await
                    .map_err(|e| zerr(&e))?;
            }
        }
        Target::UdpJson(socket) => {
            for s in samples {
                let v = match s {
                    Sample::Amp(axis, a) => {
                        serde_json::json!({"type": "amp", "axis": axis, "t_s": a.t_s, "v_cmd": a.v_cmd, "v_out": a.v_out, "current_a": a.current_a, "omega_rad_s": a.omega_rad_s})
                    }
                    Sample::Camera(c) => {
                        serde_json::json!({"type": "camera", "t_s": c.t_s, "frame": c.frame, "x_px": c.x_px, "y_px": c.y_px, "found": c.found})
                    }
                };
                let _ = socket.send(v.to_string().as_bytes()).await;
            }
        }
        Target::UdpBinary(socket, layout, carry) => {
            for frame in frames(samples, carry) {
                let _ = socket
                    .send(&decode::to_bytes(&layout.pack(frame.0, frame.1, frame.2)))
                    .await;
            }
        }
        Target::Csv(w, layout, carry) => {
            use std::io::Write as _;
            for frame in frames(samples, carry) {
                let values = layout.pack(frame.0, frame.1, frame.2);
                let line: Vec<String> = values.iter().map(ToString::to_string).collect();
                writeln!(w, "{}", line.join(","))?;
            }
        }
    }
    Ok(())
}

/// Samples grouped into frames of one time: both amplifiers, and the
/// camera frame delivered with them (frame number 0: none).
fn frames(
    samples: &[Sample],
    carry: &mut Option<HwCamera>,
) -> Vec<(f64, [Option<HwAmp>; 2], Option<HwCamera>)> {
    let mut out: Vec<(f64, [Option<HwAmp>; 2], Option<HwCamera>)> = Vec::new();
    let mut camera = carry.take();
    for s in samples {
        match s {
            Sample::Camera(c) => camera = Some(*c),
            Sample::Amp(axis, a) => match out.last_mut() {
                Some(f) if f.0 == a.t_s => f.1[*axis as usize] = Some(*a),
                _ => {
                    let mut amps = [None, None];
                    amps[*axis as usize] = Some(*a);
                    out.push((a.t_s, amps, camera.take()));
                }
            },
        }
    }
    // A frame after the last row goes with the next one, not nowhere.
    *carry = camera;
    out
}
