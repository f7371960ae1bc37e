//! The command server: reads and checks requests from the bus, asks the
//! real-time loop to apply them and replies. Analyses are computed here,
//! off the loop.

use std::sync::atomic::{AtomicBool, Ordering};
use std::sync::mpsc::{Receiver, RecvTimeoutError, Sender, SyncSender, channel};
use std::sync::{Arc, Mutex, PoisonError};
use std::time::Duration;

use crate::bus::{
    AimReply, AimRequest, Command, ErrorReply, GainsReply, GainsRequest, Keys, Mode, ParamsReply,
    ParamsRequest, RunReply, RunRequest, StepRequest, TwinInfo, parse_request,
};
use crate::sim::{Sim, Timing};
use crate::{Analysis, Axis, Config};
use anyhow::Result;
use serde::Serialize;
use zenoh::Wait;
use zenoh::bytes::Encoding;
use zenoh::query::Query;

use super::engine::{Control, Outcome, Snapshot};

/// How long a command may wait for the loop.
const LOOP_TIMEOUT: Duration = Duration::from_secs(2);

/// What the twin tells askers without asking the loop: the info and the
/// analyses, as JSON, kept up to date by the command server.
#[derive(Debug, Default)]
pub struct Published {
    pub info: String,
    pub analyses: [String; 2],
}

pub type SharedPublished = Arc<Mutex<Published>>;

/// Serialises a reply; our types always serialise, but a failure still
/// gets an answer.
pub fn to_json<T: Serialize>(value: &T) -> String {
    serde_json::to_string(value).unwrap_or_else(|e| {
        serde_json::to_string(&ErrorReply::new(format!("cannot encode the reply: {e}")))
            .unwrap_or_default()
    })
}

pub struct Server {
    pub session: zenoh::Session,
    pub keys: Keys,
    pub loop_tx: SyncSender<Control>,
    pub published: SharedPublished,
    pub config: Config,
    pub timing: Timing,
    pub mode: Mode,
    pub t_s: f64,
    pub state_rate_hz: f64,
}

impl Server {
    fn info(&self) -> TwinInfo {
        TwinInfo {
            unit: self.keys.unit().to_owned(),
            version: env!("CARGO_PKG_VERSION").to_owned(),
            mode: self.mode,
            t_s: self.t_s,
            state_rate_hz: self.state_rate_hz,
            delay_ms: self.timing.equivalent_delay_ms(),
            timing: self.timing,
            config: self.config,
        }
    }

    /// The analysis of one axis with `config`, for the sensor delay of
    /// `timing`.
    fn analyse(axis: Axis, config: &Config, timing: &Timing) -> Result<Analysis, String> {
        let c = config.axis(axis);
        crate::analyze(axis, &c.plant, &c.gains, timing.equivalent_delay_ms())
            .map_err(|e| format!("cannot analyse the {axis} axis: {e}"))
    }

    /// Publishes the info and, when `axes` is not empty, the analyses of
    /// those axes.
    pub fn publish(&self, axes: &[(Axis, &Analysis)]) {
        let info = to_json(&self.info());
        self.put(&self.keys.info(), &info);
        let mut p = self
            .published
            .lock()
            .unwrap_or_else(PoisonError::into_inner);
        p.info = info;
        for (axis, analysis) in axes {
            let json = to_json(analysis);
            self.put(&self.keys.analysis(*axis), &json);
            p.analyses[*axis as usize] = json;
        }
    }

    fn put(&self, key: &str, json: &str) {
        let sent = self
            .session
            .put(key, json)
            .encoding(Encoding::APPLICATION_JSON)
            .timestamp(self.session.new_timestamp())
            .wait();
        if let Err(e) = sent {
            eprintln!("laser twin: cannot publish {key}: {e}");
        }
    }

    /// The analyses of both axes for the present config, published.
    pub fn publish_all(&self) -> Result<()> {
        let analyse = |axis| Self::analyse(axis, &self.config, &self.timing);
        let yaw = analyse(Axis::Yaw).map_err(anyhow::Error::msg)?;
        let pitch = analyse(Axis::Pitch).map_err(anyhow::Error::msg)?;
        self.publish(&[(Axis::Yaw, &yaw), (Axis::Pitch, &pitch)]);
        Ok(())
    }

    /// Asks the loop and waits for its answer.
    fn ask(&mut self, make: impl FnOnce(Sender<Outcome>) -> Control) -> Result<Snapshot, String> {
        let (tx, rx) = channel();
        self.loop_tx
            .send(make(tx))
            .map_err(|_| "the twin is shutting down".to_owned())?;
        let s = rx
            .recv_timeout(LOOP_TIMEOUT)
            .map_err(|_| "the twin's loop did not answer in time".to_owned())??;
        self.t_s = s.t_s;
        Ok(s)
    }

    /// Handles one request and returns the JSON reply.
    pub fn handle(&mut self, command: Command, payload: Option<&[u8]>) -> String {
        let reply = match command {
            Command::Gains => self.gains(payload),
            Command::Aim => self.aim(payload),
            Command::Step => self.step(payload),
            Command::Run => self.run(payload),
            Command::Params => self.params(payload),
        };
        reply.unwrap_or_else(|e| to_json(&ErrorReply::new(e)))
    }

    fn gains(&mut self, payload: Option<&[u8]>) -> Result<String, String> {
        let r: GainsRequest = parse_request(
            payload,
            r#"{"axis": "yaw", "kp": 0.0375, "ki": 0.139, "kd": 0.0016, "n": 343.64}"#,
        )
        .map_err(|e| e.to_string())?;
        let gains = r.apply(self.config.axis(r.axis).gains);
        gains.validate().map_err(|e| e.to_string())?;
        let mut next = self.config;
        next.axis_mut(r.axis).gains = gains;
        let analysis = Self::analyse(r.axis, &next, &self.timing)?;
        self.ask(|tx| Control::Gains(r.axis, gains, tx))?;
        self.config = next;
        self.publish(&[(r.axis, &analysis)]);
        Ok(to_json(&GainsReply {
            ok: true,
            axis: r.axis,
            gains,
            analysis,
        }))
    }

    fn aim(&mut self, payload: Option<&[u8]>) -> Result<String, String> {
        let r: AimRequest = parse_request(payload, r#"{"x_cm": 16.0, "y_cm": 15.15}"#)
            .map_err(|e| e.to_string())?;
        if r.x_cm.is_none() && r.y_cm.is_none() {
            return Err("give x_cm, y_cm or both".into());
        }
        let s = self.ask(|tx| Control::Aim(r.x_cm, r.y_cm, tx))?;
        Ok(to_json(&AimReply {
            ok: true,
            aim: s.aim,
            t_s: s.t_s,
        }))
    }

    fn step(&mut self, payload: Option<&[u8]>) -> Result<String, String> {
        let r: StepRequest = parse_request(payload, r#"{"axis": "yaw", "step_cm": 1.0}"#)
            .map_err(|e| e.to_string())?;
        let s = self.ask(|tx| Control::Step(r.axis, r.step_cm, tx))?;
        Ok(to_json(&AimReply {
            ok: true,
            aim: s.aim,
            t_s: s.t_s,
        }))
    }

    fn run(&mut self, payload: Option<&[u8]>) -> Result<String, String> {
        let r: RunRequest =
            parse_request(payload, r#"{"action": "pause"}"#).map_err(|e| e.to_string())?;
        let s = self.ask(|tx| Control::Run(r.action, r.steps, tx))?;
        if s.mode != self.mode {
            self.mode = s.mode;
            self.publish(&[]);
        }
        Ok(to_json(&RunReply {
            ok: true,
            mode: s.mode,
            t_s: s.t_s,
            step: s.step,
        }))
    }

    fn params(&mut self, payload: Option<&[u8]>) -> Result<String, String> {
        let empty = payload.is_none_or(|p| p.iter().all(u8::is_ascii_whitespace));
        if empty {
            return Ok(to_json(&ParamsReply {
                ok: true,
                config: self.config,
            }));
        }
        let r: ParamsRequest =
            parse_request(payload, r#"{"toml": "<parameter file>"}"#).map_err(|e| e.to_string())?;
        let config = match (r.toml, r.config) {
            (Some(text), None) => {
                Config::from_toml(&text, "cmd/params").map_err(|e| e.to_string())?
            }
            (None, Some(config)) => config,
            _ => return Err("give exactly one of `toml` and `config`".into()),
        };
        // Building the simulation checks everything, including `[sim]`.
        let timing = *Sim::new(&config).map_err(|e| e.to_string())?.timing();
        let yaw = Self::analyse(Axis::Yaw, &config, &timing)?;
        let pitch = Self::analyse(Axis::Pitch, &config, &timing)?;
        self.ask(|tx| Control::Restart(Box::new(config), tx))?;
        self.config = config;
        self.timing = timing;
        self.publish(&[(Axis::Yaw, &yaw), (Axis::Pitch, &pitch)]);
        Ok(to_json(&ParamsReply { ok: true, config }))
    }

    /// Serves requests until `stop` is set or every queryable is gone.
    pub fn serve(mut self, requests: &Receiver<(Command, Query)>, stop: &AtomicBool) {
        while !stop.load(Ordering::Relaxed) {
            match requests.recv_timeout(Duration::from_millis(100)) {
                Ok((command, query)) => {
                    let payload = query.payload().map(|p| p.to_bytes().into_owned());
                    let reply = self.handle(command, payload.as_deref());
                    send_reply(&query, reply);
                }
                Err(RecvTimeoutError::Timeout) => {}
                Err(RecvTimeoutError::Disconnected) => break,
            }
        }
    }
}

/// Replies to a query on its own key.
pub fn send_reply(query: &Query, json: String) {
    let sent = query
        .reply(query.key_expr().clone(), json)
        .encoding(Encoding::APPLICATION_JSON)
        .wait();
    if let Err(e) = sent {
        eprintln!("laser twin: cannot reply on {}: {e}", query.key_expr());
    }
}
