//! The JSON payloads of the bus, defined once with their JSON Schemas.
//!
//! Requests reject unknown fields, so that a misspelt field is an error
//! rather than silently ignored. Every reply carries `ok`; a refused
//! request gets [`ErrorReply`] with the reason and its kind.

use schemars::JsonSchema;
use serde::de::DeserializeOwned;
use serde::{Deserialize, Serialize};

use twin::model::Analysis;
use twin::params::{Axis, Config, Gains};
use twin::sim::{AxisState, SimState, Timing};

pub use crate::refusal::{ErrorReply, RequestError};

/// Whether the twin's clock is running.
#[derive(Debug, Clone, Copy, PartialEq, Eq, Serialize, Deserialize, JsonSchema)]
#[serde(rename_all = "lowercase")]
pub enum Mode {
    /// Paced in real time.
    Running,
    /// Stopped; `cmd/run` `step_once` advances it by hand.
    Paused,
}

/// `twin/state`: the twin at one instant, at the state rate (200 Hz by
/// default).
#[derive(Debug, Clone, Copy, PartialEq, Serialize, Deserialize, JsonSchema)]
pub struct StateMsg {
    /// Message number, from 0, one more for each message (a gap means a
    /// lost message).
    pub seq: u64,
    /// Running or paused.
    pub mode: Mode,
    /// Simulated time, s (keeps counting through resets).
    pub t_s: f64,
    /// Plant steps since the start.
    pub step: u64,
    /// Horizontal axis (x on the screen).
    pub yaw: AxisState,
    /// Vertical axis (y on the screen).
    pub pitch: AxisState,
    /// The simulation diverged (a state became infinite or NaN): the twin
    /// is paused and shows its last finite state until `cmd/run` `reset`
    /// or `cmd/params`. False when absent.
    #[serde(default)]
    pub diverged: bool,
    /// The base's rate and attitude, when it moves (the coupled gimbal);
    /// absent on a still base.
    #[serde(default, skip_serializing_if = "Option::is_none")]
    pub base: Option<twin::sim::BaseState>,
}

impl StateMsg {
    /// The message for a state of the simulation.
    #[must_use]
    pub fn new(seq: u64, mode: Mode, state: &SimState) -> Self {
        Self {
            seq,
            mode,
            t_s: state.t_s,
            step: state.step,
            yaw: state.yaw,
            pitch: state.pitch,
            diverged: false,
            base: state.base,
        }
    }

    /// Whether every number of the message is finite, so that it reads
    /// back as the schema says (JSON has no NaN: serde writes `null`).
    #[must_use]
    pub fn is_finite(&self) -> bool {
        self.t_s.is_finite()
            && finite_axis(&self.yaw)
            && finite_axis(&self.pitch)
            && self.base.is_none_or(|b| {
                b.rate_dps
                    .iter()
                    .chain(&b.attitude_deg)
                    .all(|v| v.is_finite())
            })
    }

    /// The state of one axis.
    #[must_use]
    pub fn axis(&self, axis: Axis) -> &AxisState {
        match axis {
            Axis::Yaw => &self.yaw,
            Axis::Pitch => &self.pitch,
        }
    }
}

/// Whether every number of an axis's state is finite (options that are
/// `None` count as finite).
fn finite_axis(a: &AxisState) -> bool {
    let optional = [
        a.measured_cm,
        a.measured_px,
        a.dot_cm,
        a.error_cm,
        a.error_px,
    ];
    [
        a.aim_cm,
        a.aim_px,
        a.theta_rad,
        a.omega_rad_s,
        a.v_c,
        a.v_pwm,
        a.current_a,
    ]
    .iter()
    .chain(optional.iter().flatten())
    .all(|v| v.is_finite())
}

/// `twin/info`: what the twin runs with; published at start and whenever
/// gains, parameters or mode change, and answered on a get.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize, JsonSchema)]
pub struct TwinInfo {
    /// The unit name (the second chunk of every key).
    pub unit: String,
    /// Version of the program that runs the twin.
    pub version: String,
    /// Running or paused.
    pub mode: Mode,
    /// Simulated time of the twin's last change or command, s (the info
    /// is put at each change and again every 2 s).
    pub t_s: f64,
    /// Rate of `twin/state`, Hz: the plant rate over the whole number of
    /// plant steps between two messages (at most the rate asked for).
    pub state_rate_hz: f64,
    /// The simulation diverged: the twin is paused at its last finite
    /// state until `cmd/run` `reset` or `cmd/params`. False when absent.
    #[serde(default)]
    pub diverged: bool,
    /// The sensor delay the published analyses assume, ms: the camera
    /// latency plus half the camera and controller periods (zero-order
    /// holds); 0 for the `paper` profile.
    pub delay_ms: f64,
    /// Sampling in force, resolved from the `[sim]` table.
    pub timing: Timing,
    /// The parameters in force, with the present gains.
    pub config: Config,
    /// Which model the twin runs (`paper` when absent).
    #[serde(default)]
    pub model: ModelInfo,
}

/// Which model a twin runs: the paper's Table I, or a parameter file
/// (for one written by `laser identify`: what it was fitted from and how
/// well).
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize, JsonSchema)]
pub struct ModelInfo {
    /// `paper` (built in), the parameter file's path, or `cmd/params`.
    pub name: String,
    /// The `# identified:` line of a fitted file: the axis, the
    /// recording, when, and the fit of each signal.
    #[serde(default)]
    pub fitted: Option<String>,
}

impl Default for ModelInfo {
    fn default() -> Self {
        Self {
            name: "paper".into(),
            fitted: None,
        }
    }
}

/// The line a fitted parameter file starts its comment with.
pub const FITTED_MARK: &str = "# identified:";

impl ModelInfo {
    /// The model of a parameter file named `name` with this text.
    #[must_use]
    pub fn of_file(name: &str, text: &str) -> Self {
        Self {
            name: name.to_owned(),
            fitted: text
                .lines()
                .take_while(|l| l.starts_with('#') || l.trim().is_empty())
                .find_map(|l| l.strip_prefix(FITTED_MARK))
                .map(|rest| rest.trim().to_owned()),
        }
    }
}

/// `cmd/gains` request: new gains for one axis; gains left out keep their
/// present value.
#[derive(Debug, Clone, Copy, PartialEq, Serialize, Deserialize, JsonSchema)]
#[serde(deny_unknown_fields)]
pub struct GainsRequest {
    /// The axis whose gains change.
    pub axis: Axis,
    /// Proportional gain, V/rad.
    pub kp: Option<f64>,
    /// Integral gain, V/(rad s).
    pub ki: Option<f64>,
    /// Derivative gain, V s/rad.
    pub kd: Option<f64>,
    /// Derivative filter coefficient, rad/s.
    pub n: Option<f64>,
}

impl GainsRequest {
    /// `base` with the gains of the request (not yet checked).
    #[must_use]
    pub fn apply(&self, base: Gains) -> Gains {
        Gains {
            kp: self.kp.unwrap_or(base.kp),
            ki: self.ki.unwrap_or(base.ki),
            kd: self.kd.unwrap_or(base.kd),
            n: self.n.unwrap_or(base.n),
        }
    }
}

/// `cmd/gains` reply: the gains now in force and the analysis of the loop
/// with them.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize, JsonSchema)]
pub struct GainsReply {
    /// Always true.
    pub ok: bool,
    /// The axis.
    pub axis: Axis,
    /// The gains in force.
    pub gains: Gains,
    /// `laser analyze --json` for these gains and the twin's sensor delay.
    pub analysis: Analysis,
}

/// `cmd/aim` request: a new aim point; a coordinate left out stays.
#[derive(Debug, Clone, Copy, PartialEq, Serialize, Deserialize, JsonSchema)]
#[serde(deny_unknown_fields)]
pub struct AimRequest {
    /// Horizontal position (yaw), cm from the screen's left edge.
    pub x_cm: Option<f64>,
    /// Vertical position (pitch), cm from the screen's bottom edge.
    pub y_cm: Option<f64>,
}

/// `cmd/step` request: the aim point of one axis jumps by `step_cm` from
/// where it is.
#[derive(Debug, Clone, Copy, PartialEq, Serialize, Deserialize, JsonSchema)]
#[serde(deny_unknown_fields)]
pub struct StepRequest {
    /// The axis that steps.
    pub axis: Axis,
    /// Size of the step, cm (negative: left or down).
    pub step_cm: f64,
}

/// A point on the screen.
#[derive(Debug, Clone, Copy, PartialEq, Serialize, Deserialize, JsonSchema)]
pub struct AimPoint {
    /// Horizontal position, cm from the left edge.
    pub x_cm: f64,
    /// Vertical position, cm from the bottom edge.
    pub y_cm: f64,
}

/// `cmd/aim` and `cmd/step` reply.
#[derive(Debug, Clone, Copy, PartialEq, Serialize, Deserialize, JsonSchema)]
pub struct AimReply {
    /// Always true.
    pub ok: bool,
    /// The aim point now in force.
    pub aim: AimPoint,
    /// Simulated time at which it took effect, s.
    pub t_s: f64,
}

/// What `cmd/run` asks for.
#[derive(Debug, Clone, Copy, PartialEq, Eq, Serialize, Deserialize, JsonSchema)]
#[serde(rename_all = "snake_case")]
pub enum RunAction {
    /// Stop the clock.
    Pause,
    /// Restart the clock, in real time from now.
    Resume,
    /// Back to rest at the centre, with the present gains; time goes on.
    Reset,
    /// Pause if running, then advance by `steps` plant steps.
    StepOnce,
}

/// `cmd/run` request.
#[derive(Debug, Clone, Copy, PartialEq, Eq, Serialize, Deserialize, JsonSchema)]
#[serde(deny_unknown_fields)]
pub struct RunRequest {
    /// What to do.
    pub action: RunAction,
    /// Plant steps for `step_once`; default 1, at most [`MAX_STEP_ONCE`]
    /// (fewer when an amplifier limit cuts plant steps into sub-steps).
    pub steps: Option<u64>,
}

/// Most plant sub-steps one `step_once` may ask for: 100 000, 10 s at the
/// default 10 kHz. The loop does them between two plant steps, so they are
/// bounded by time: at `laser bench`'s 0.05 us per plant step of both axes
/// they take 5 ms, and 50 ms on a machine ten times slower (an unoptimised
/// build is slower still: about 0.5 s). A limited amplifier cuts each plant step into sub-steps
/// (up to 1000), and then fewer plant steps are allowed.
pub const MAX_STEP_ONCE: u64 = 100_000;

/// `cmd/run` reply.
#[derive(Debug, Clone, Copy, PartialEq, Serialize, Deserialize, JsonSchema)]
pub struct RunReply {
    /// Always true.
    pub ok: bool,
    /// The mode now.
    pub mode: Mode,
    /// Simulated time now, s.
    pub t_s: f64,
    /// Plant steps now.
    pub step: u64,
}

/// `cmd/params` request: a whole parameter set, as the TOML text of a
/// parameter file or as the same tables in JSON. The twin restarts from
/// rest with it (time goes on). An empty payload only asks for the present
/// parameters.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize, JsonSchema)]
#[serde(deny_unknown_fields)]
pub struct ParamsRequest {
    /// The text of a parameter file (see config/paper.toml).
    pub toml: Option<String>,
    /// The parameters as JSON, in the parameter file's shape.
    pub config: Option<Config>,
}

/// `cmd/params` reply.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize, JsonSchema)]
pub struct ParamsReply {
    /// Always true.
    pub ok: bool,
    /// The parameters in force.
    pub config: Config,
}

/// `cmd/base` request: the base profile (the spec syntax of `--base`, not
/// `csv:`) and, optionally, the feed-forward of the base rates.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize, JsonSchema)]
#[serde(deny_unknown_fields)]
pub struct BaseRequest {
    /// `still`, `sine:axis=z,f=2,deg=1`, `sines:..` or `random:..`.
    pub profile: twin::base::BaseMotion,
    /// Feed the base rates forward (unchanged when left out).
    #[serde(default)]
    pub feedforward: Option<bool>,
}

/// `cmd/base` reply: the `[base]` table now in force.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize, JsonSchema)]
pub struct BaseReply {
    /// Always true.
    pub ok: bool,
    /// The base in force.
    pub base: twin::base::BaseParams,
}

/// `cmd/tune` request: what to tune for; every field but `axis` may be
/// left out (the defaults of `laser tune`; the delay is the twin's own).
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize, JsonSchema)]
#[serde(deny_unknown_fields)]
pub struct TuneRequest {
    /// The axis to tune.
    pub axis: Axis,
    /// `pidtune` (default), `simc` or `max-bandwidth`.
    #[serde(default)]
    pub method: Option<twin::tune::Method>,
    /// Target phase margin with the delay, deg (default 60).
    #[serde(default)]
    pub pm_deg: Option<f64>,
    /// The crossover, Hz (default: the highest the constraints allow).
    #[serde(default)]
    pub wc_hz: Option<f64>,
    /// Sensor delay, ms (default: the twin's equivalent delay).
    #[serde(default)]
    pub delay_ms: Option<f64>,
    /// Largest sensitivity peak (default 1.7).
    #[serde(default)]
    pub ms_max: Option<f64>,
    /// Smallest gain margin with the delay, dB (default 6).
    #[serde(default)]
    pub min_gm_db: Option<f64>,
    /// The shape's `Ti/Td` (default 6.32).
    #[serde(default)]
    pub ti_td: Option<f64>,
    /// The shape's `Td/Tf` (default 14.66).
    #[serde(default)]
    pub td_tf: Option<f64>,
    /// SIMC's `tau_c`, ms (default: the effective dead time).
    #[serde(default)]
    pub tau_c_ms: Option<f64>,
}

impl TuneRequest {
    /// The tuner's request, with `delay_ms` where the request has none.
    #[must_use]
    pub fn to_request(&self, delay_ms: f64) -> twin::tune::Request {
        let d = twin::tune::Request::default();
        twin::tune::Request {
            method: self.method.unwrap_or(d.method),
            pm_deg: self.pm_deg.unwrap_or(d.pm_deg),
            wc_hz: self.wc_hz,
            delay_ms: self.delay_ms.unwrap_or(delay_ms),
            ms_max: self.ms_max.unwrap_or(d.ms_max),
            min_gm_db: self.min_gm_db.unwrap_or(d.min_gm_db),
            shape: twin::tune::Shape {
                ti_td: self.ti_td.unwrap_or(d.shape.ti_td),
                td_tf: self.td_tf.unwrap_or(d.shape.td_tf),
            },
            tau_c_ms: self.tau_c_ms,
            // The server's own controller.
            controller_rate_hz: None,
        }
    }
}

/// Reads a JSON request; `example` is a valid one, for the message.
pub fn parse_request<T: DeserializeOwned>(
    payload: Option<&[u8]>,
    example: &'static str,
) -> Result<T, RequestError> {
    let bytes = payload.unwrap_or_default();
    let text = std::str::from_utf8(bytes).map_err(|_| RequestError::NotText)?;
    if text.trim().is_empty() {
        return Err(RequestError::Empty { example });
    }
    serde_json::from_str(text).map_err(|e| RequestError::Invalid(e.to_string()))
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn gains_requests_refuse_unknown_fields_and_axes() {
        let ex = "{}";
        let bad = [
            r#"{"axis": "roll", "kp": 1}"#,
            r#"{"axis": "yaw", "kq": 1}"#,
            r#"{"axis": "yaw", "kp": "fast"}"#,
            r#"{"axis": "yaw", "kp": 1e999}"#,
            r#"{"axis": "yaw", "kp": NaN}"#,
            r#"{"axis": "yaw""#,
        ];
        for text in bad {
            let r = parse_request::<GainsRequest>(Some(text.as_bytes()), ex);
            assert!(matches!(r, Err(RequestError::Invalid(_))), "{text}: {r:?}");
        }
        let r = parse_request::<GainsRequest>(Some(b"  "), "{\"axis\": \"yaw\"}");
        assert_eq!(
            r.map_err(|e| e.to_string()),
            Err("empty payload: expected a JSON object, for example {\"axis\": \"yaw\"}".into())
        );
        assert_eq!(
            parse_request::<GainsRequest>(Some(&[0xff, 0xfe]), ex),
            Err(RequestError::NotText)
        );
    }

    #[test]
    fn gains_left_out_keep_their_value() {
        let r: GainsRequest =
            parse_request(Some(br#"{"axis": "pitch", "kd": 0.5}"#), "").expect("valid");
        let g = r.apply(Gains::PAPER_TUNED);
        assert_eq!(r.axis, Axis::Pitch);
        assert_eq!(
            (g.kp, g.ki, g.n),
            (
                Gains::PAPER_TUNED.kp,
                Gains::PAPER_TUNED.ki,
                Gains::PAPER_TUNED.n
            )
        );
        assert_eq!(g.kd, 0.5);
    }

    #[test]
    fn run_actions_are_snake_case() {
        let r: RunRequest =
            parse_request(Some(br#"{"action": "step_once", "steps": 10}"#), "").expect("valid");
        assert_eq!((r.action, r.steps), (RunAction::StepOnce, Some(10)));
        assert!(parse_request::<RunRequest>(Some(br#"{"action": "stop"}"#), "").is_err());
    }
}
