//! `laser bridge --emulate`: an emulated gimbal that follows the twin's
//! aim point (or steps by itself) and sends its telemetry to the bus, to
//! UDP or to a CSV file.

use std::net::SocketAddr;
use std::sync::{Arc, Mutex};
use std::time::{Duration, Instant};

use anyhow::{Context, Result, bail};
use twin::Axis;
use twin::bus::connect::{self, wait_for_stop, zerr};
use twin::bus::hw::{HwAmp, HwCamera};
use twin::bus::{Keys, StateMsg};
use zenoh::bytes::Encoding;

use super::Args;
use super::config::layout_of;
use crate::decode;
use crate::{Emulator, EmulatorOptions, Layout, Sample};

/// Where the emulator sends.
enum Target {
    Zenoh(zenoh::Session, Keys),
    UdpJson(tokio::net::UdpSocket),
    UdpBinary(tokio::net::UdpSocket, Layout),
    Csv(std::io::BufWriter<std::fs::File>, Layout),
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
    ] {
        if !ok {
            bail!("{name} {v}: out of range");
        }
    }
    Ok(EmulatorOptions {
        inertia_scale: args.inertia_scale,
        noise_px: args.noise_px,
        drop_probability: args.drop,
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
                Target::UdpBinary(socket, layout.clone())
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
fn aim_at(aim: &TwinAim, ms: u64, wait_ms: u64, centre: f64) -> (f64, f64) {
    let patience = Duration::from_millis(wait_ms.max(1000));
    let twin = aim
        .lock()
        .ok()
        .and_then(|l| *l)
        .filter(|(at, ..)| at.elapsed() < patience);
    match twin {
        Some((_, x, y)) => (x, y),
        None if ms < wait_ms => (centre, centre),
        None => {
            // The first step comes as the wait ends.
            let phase = ((ms - wait_ms) / 1000 + 1) % 4;
            (
                centre + if phase == 1 || phase == 2 { 1.0 } else { 0.0 },
                centre + if phase >= 2 { 1.0 } else { 0.0 },
            )
        }
    }
}

/// Runs `laser bridge --emulate`.
pub fn run(args: &Args) -> Result<()> {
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
    let zenoh_config = zenoh::Config::try_from(&args.bus)?;
    let layout = layout_of(&args.layout)?;
    let runtime = connect::runtime()?;
    runtime.block_on(async move {
        let session = connect::open_session(zenoh_config).await?;
        let mut target = open_target(to, &session, &keys, &layout).await?;
        let (twin, aim) = follow_twin(&session, &keys).await?;
        let centre = model.screen.centre_cm();
        eprintln!(
            "laser bridge: emulating a gimbal (inertia x{}) to {}",
            args.inertia_scale, args.to
        );
        let mut tick = tokio::time::interval(Duration::from_millis(1));
        tick.set_missed_tick_behavior(tokio::time::MissedTickBehavior::Burst);
        let steps_per_ms = (1e-3 / emu_dt(&emu)).round() as u64;
        let stop = wait_for_stop(None);
        tokio::pin!(stop);
        let mut ms = 0u64;
        while (ms as f64) * 1e-3 < duration_s {
            if !args.fast {
                tokio::select! {
                    _ = tick.tick() => {}
                    why = &mut stop => {
                        eprintln!("laser bridge: {why}, stopping");
                        break;
                    }
                }
            }
            let (x, y) = aim_at(&aim, ms, wait_ms, centre);
            let _ = emu.set_aim(Axis::Yaw, x);
            let _ = emu.set_aim(Axis::Pitch, y);
            send(&mut target, &emu.advance(steps_per_ms)).await?;
            ms += 1;
            if args.fast && ms.is_multiple_of(1000) {
                tokio::task::yield_now().await;
            }
        }
        if let Target::Csv(w, _) = &mut target {
            use std::io::Write as _;
            w.flush()?;
        }
        drop(twin);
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
        Target::UdpBinary(socket, layout) => {
            for frame in frames(samples) {
                let _ = socket
                    .send(&decode::to_bytes(&layout.pack(frame.0, frame.1, frame.2)))
                    .await;
            }
        }
        Target::Csv(w, layout) => {
            use std::io::Write as _;
            for frame in frames(samples) {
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
fn frames(samples: &[Sample]) -> Vec<(f64, [Option<HwAmp>; 2], Option<HwCamera>)> {
    let mut out: Vec<(f64, [Option<HwAmp>; 2], Option<HwCamera>)> = Vec::new();
    let mut camera = None;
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
    out
}
