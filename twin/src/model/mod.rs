//! The paper's loop for one axis, assembled from the blocks, and the
//! complete analysis behind `laser analyze`.

use nalgebra::Complex;
use serde::{Deserialize, Serialize};

use crate::analysis::{
    BodePoint, DelayedStability, DiskMargin, MAX_DELAY_S, Margins, Peak, Result, StepInfo,
    TimeGrid, TransferFunction, bode, delay_margin_s, delayed_stability, disk_margin, impulse_peak,
    log_space, margins, step_metrics, step_response,
};
use crate::blocks::{Gear, MotorGimbal, Pidf, ServoAmplifier};
use crate::params::{Axis, Gains, InvalidValue, PlantParams};

pub mod disturbance;
mod sampled;
pub mod uncertainty;

pub(crate) use sampled::sampled_stability_costed;
pub use sampled::{
    MAX_PERIOD_SAMPLES, MAX_SAMPLED_STATES, MAX_SAMPLED_WORK, SampledStability, sampled_stability,
};

/// The plant from command voltage `v_c` to motor speed omega (amplifier,
/// armature circuit and gimbal).
#[must_use]
pub fn velocity_plant(p: &PlantParams) -> TransferFunction {
    let amp = ServoAmplifier::new(p.amp_gain, p.amp_tau_s, p.amp_limit_v);
    amp.transfer_function()
        .series(&MotorGimbal::new(p).transfer_function())
}

/// The plant from command voltage `v_c` to laser angle theta (eq. 63/64).
#[must_use]
pub fn position_plant(p: &PlantParams) -> TransferFunction {
    velocity_plant(p).series(
        &Gear {
            ratio: p.gear_ratio,
        }
        .transfer_function(),
    )
}

/// A feedback loop: controller and plant in series, unity negative feedback,
/// and a pure delay in the measurement.
#[derive(Debug, Clone, PartialEq)]
pub struct LoopModel {
    /// Controller `Gc(s)`.
    pub controller: TransferFunction,
    /// Plant `P(s)`.
    pub plant: TransferFunction,
    /// Measurement delay, s.
    pub delay_s: f64,
}

impl LoopModel {
    /// The paper's loop for one axis: PIDF on the full plant, no delay.
    #[must_use]
    pub fn paper(p: &PlantParams, gains: &Gains) -> Self {
        Self {
            controller: Pidf::new(*gains).transfer_function(),
            plant: position_plant(p),
            delay_s: 0.0,
        }
    }

    /// The same loop with a measurement delay, s.
    #[must_use]
    pub fn with_delay(mut self, delay_s: f64) -> Self {
        self.delay_s = delay_s;
        self
    }

    /// The loop transfer function `Gc P` (without the delay).
    #[must_use]
    pub fn open_loop(&self) -> TransferFunction {
        self.controller.series(&self.plant)
    }

    /// The closed loop `Gc P / (1 + Gc P)` (without the delay).
    pub fn closed_loop(&self) -> Result<TransferFunction> {
        self.open_loop().unity_feedback()
    }

    /// Stability and margins of the loop with its delay.
    pub fn delayed_stability(&self) -> Result<DelayedStability> {
        delayed_stability(&self.open_loop(), self.delay_s)
    }
}

/// What the analysis of a loop finds.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize, schemars::JsonSchema)]
pub struct LoopAnalysis {
    /// Whether every closed-loop pole is in the open left half-plane.
    pub stable: bool,
    /// Closed-loop poles as `[re, im]`, rad/s, fastest first.
    pub poles: Vec<[f64; 2]>,
    /// Margins of the loop without delay.
    pub margins: Margins,
    /// Closed-loop unit step metrics; `None` when the loop is unstable.
    pub step: Option<StepInfo>,
    /// The pure delay the loop tolerates before losing stability, ms
    /// (`None` when unstable or without a gain crossover).
    pub delay_margin_ms: Option<f64>,
    /// The disk margin of the loop: the simultaneous gain and phase
    /// change it survives (balanced, skew 0, unless asked otherwise; alpha
    /// 0 when unstable; `None` for a loop of zero gain).
    #[serde(default)]
    pub disk_margin: Option<DiskMargin>,
}

/// Analyses any unity-feedback loop (ignoring its delay; see
/// [`LoopModel::delayed_stability`] for that).
pub fn analyze_loop(l: &LoopModel) -> Result<LoopAnalysis> {
    let open = l.open_loop();
    let closed = open.unity_feedback()?;
    let mut poles = closed.poles()?;
    poles.sort_by(|a, b| b.norm().total_cmp(&a.norm()).then(b.im.total_cmp(&a.im)));
    let stable = poles.iter().all(|p| p.re < 0.0);
    let step = if stable { step_metrics(&closed)? } else { None };
    let delay_margin_ms = if stable {
        delay_margin_s(&open)?.map(|s| s * 1e3)
    } else {
        None
    };
    Ok(LoopAnalysis {
        stable,
        poles: poles.iter().map(|p: &Complex<f64>| [p.re, p.im]).collect(),
        margins: margins(&open)?,
        step,
        delay_margin_ms,
        disk_margin: disk_margin(&open, 0.0, 0.0, stable)?,
    })
}

/// Open-loop figures of the plant (the paper's Table II).
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize, schemars::JsonSchema)]
pub struct PlantAnalysis {
    /// Unit step of `v_c -> omega`, rad/s per V.
    pub velocity_step: Option<StepInfo>,
    /// Peak of the unit impulse response of `v_c -> omega`.
    pub velocity_impulse: Peak,
    /// Margins of the plant `v_c -> theta` closed with `Gc = 1`.
    pub open_loop_margins: Margins,
}

/// Everything `laser analyze` reports for one axis.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize, schemars::JsonSchema)]
pub struct Analysis {
    /// The axis analysed.
    pub axis: Axis,
    /// The controller gains.
    pub gains: Gains,
    /// The open-loop plant.
    pub plant: PlantAnalysis,
    /// The closed loop, unity feedback on theta, without the delay.
    pub closed_loop: LoopAnalysis,
    /// The measurement delay assumed for `closed_loop_with_delay`, ms.
    pub delay_ms: f64,
    /// Headline margins of the loop with that delay (the same values as
    /// `closed_loop_with_delay.margins`).
    pub margins_with_delay: Margins,
    /// Stability, margins and every crossing of the loop with the delay.
    pub closed_loop_with_delay: DelayedStability,
    /// The sampled loop analysed exactly as the simulation samples it (ZOH
    /// plant, the controller's recursion, the camera's frames and latency);
    /// `None` when the analysis was not given the sampling, or the loop is
    /// continuous (the `paper` profile). Where it is present it, not the
    /// equivalent delay of `closed_loop_with_delay`, is the verdict.
    #[serde(default, skip_serializing_if = "Option::is_none")]
    pub closed_loop_sampled: Option<SampledStability>,
    /// How the loop rejects base motion, and the jitter of a base profile
    /// (`laser analyze --base SPEC`); left out without one.
    #[serde(default, skip_serializing_if = "Option::is_none")]
    pub disturbance: Option<disturbance::Disturbance>,
    /// The figures over the units the parameters' uncertainty allows
    /// (`laser analyze --uncertainty`); left out without.
    #[serde(default, skip_serializing_if = "Option::is_none")]
    pub uncertainty: Option<uncertainty::Uncertainty>,
}

/// The longest measurement delay analysed, ms ([`MAX_DELAY_S`]).
pub const MAX_DELAY_MS: f64 = MAX_DELAY_S * 1e3;

pub(crate) fn check_delay(delay_ms: f64) -> std::result::Result<(), InvalidValue> {
    let reason = if !delay_ms.is_finite() || delay_ms < 0.0 {
        "must be a finite number, not negative"
    } else if delay_ms > MAX_DELAY_MS {
        "must be at most 1000 ms (1 s)"
    } else {
        return Ok(());
    };
    Err(InvalidValue {
        key: "delay_ms".into(),
        value: delay_ms,
        reason,
    })
}

/// The complete analysis of one axis: plant, closed loop, and stability and
/// margins with a measurement delay of `delay_ms` (at most
/// [`MAX_DELAY_MS`]).
pub fn analyze(axis: Axis, plant: &PlantParams, gains: &Gains, delay_ms: f64) -> Result<Analysis> {
    plant.validate()?;
    gains.validate()?;
    check_delay(delay_ms)?;
    let velocity = velocity_plant(plant);
    let position = position_plant(plant);
    let l = LoopModel::paper(plant, gains).with_delay(delay_ms * 1e-3);
    let mut with_delay = l.delayed_stability()?;
    with_delay.disk_margin = disk_margin(&l.open_loop(), delay_ms * 1e-3, 0.0, with_delay.stable)?;
    Ok(Analysis {
        axis,
        gains: *gains,
        plant: PlantAnalysis {
            velocity_step: step_metrics(&velocity)?,
            velocity_impulse: impulse_peak(&velocity)?,
            open_loop_margins: margins(&position)?,
        },
        closed_loop: analyze_loop(&l)?,
        delay_ms,
        margins_with_delay: with_delay.margins,
        closed_loop_with_delay: with_delay,
        closed_loop_sampled: None,
        disturbance: None,
        uncertainty: None,
    })
}

/// The disk margins of `a` (of `plant` under its gains) again with
/// `skew`: without and with its delay.
///
/// # Errors
/// A skew out of range ([`crate::analysis::MAX_SKEW`]).
pub fn with_skew(mut a: Analysis, plant: &PlantParams, skew: f64) -> Result<Analysis> {
    let l = LoopModel::paper(plant, &a.gains);
    let open = l.open_loop();
    a.closed_loop.disk_margin = disk_margin(&open, 0.0, skew, a.closed_loop.stable)?;
    a.closed_loop_with_delay.disk_margin = disk_margin(
        &open,
        a.delay_ms * 1e-3,
        skew,
        a.closed_loop_with_delay.stable,
    )?;
    Ok(a)
}

/// The complete analysis of one axis as the twin runs it with `timing`:
/// [`analyze`] with the timing's equivalent delay (capped at
/// [`MAX_DELAY_MS`]), and, unless the loop is continuous, the exact
/// sampled loop ([`sampled_stability`]) in `closed_loop_sampled`.
pub fn analyze_timed(
    axis: Axis,
    plant: &PlantParams,
    gains: &Gains,
    timing: &crate::params::sim::Timing,
) -> Result<Analysis> {
    let mut a = analyze(
        axis,
        plant,
        gains,
        timing.equivalent_delay_ms().min(MAX_DELAY_MS),
    )?;
    if !timing.continuous() {
        a.closed_loop_sampled = Some(sampled_stability(plant, gains, timing)?);
    }
    Ok(a)
}

/// Margins of one axis's loop without and with a delay of `delay_ms` (the
/// latter as [`DelayedStability::margins`] defines them): the fast path for
/// live gain editing.
pub fn loop_margins(
    plant: &PlantParams,
    gains: &Gains,
    delay_ms: f64,
) -> Result<(Margins, Margins)> {
    plant.validate()?;
    gains.validate()?;
    check_delay(delay_ms)?;
    let open = LoopModel::paper(plant, gains).open_loop();
    let without = margins(&open)?;
    let with = delayed_stability(&open, delay_ms * 1e-3)?.margins;
    Ok((without, with))
}

/// What the dashboard shows for gains being edited: margins with and
/// without the sensor delay, closed-loop step metrics, and the curves to
/// draw.
#[derive(Debug, Clone, PartialEq)]
pub struct Preview {
    /// The gains previewed.
    pub gains: Gains,
    /// Whether the closed loop is stable (without the delay).
    pub stable: bool,
    /// Margins of the loop without delay.
    pub margins: Margins,
    /// Headline margins with the sensor delay (the same values as
    /// `closed_loop_with_delay.margins`).
    pub margins_with_delay: Margins,
    /// Stability, margins and every crossing with the sensor delay.
    pub closed_loop_with_delay: DelayedStability,
    /// The delay assumed, ms.
    pub delay_ms: f64,
    /// Closed-loop step metrics (`None` when unstable).
    pub step: Option<StepInfo>,
    /// Closed-loop unit step response `(t_s, y)`, on a window long enough to
    /// settle (empty when unstable).
    pub step_curve: Vec<(f64, f64)>,
    /// Bode points of the loop without the delay, 0.1 Hz to 1 kHz.
    pub bode: Vec<BodePoint>,
    /// Bode points of the loop with the delay (phase differs).
    pub bode_with_delay: Vec<BodePoint>,
}

/// The preview of one axis's loop for `gains`, with `points` samples per
/// curve.
pub fn preview(
    plant: &PlantParams,
    gains: &Gains,
    delay_ms: f64,
    points: usize,
) -> Result<Preview> {
    plant.validate()?;
    gains.validate()?;
    check_delay(delay_ms)?;
    let l = LoopModel::paper(plant, gains);
    let open = l.open_loop();
    let closed = open.unity_feedback()?;
    let poles = closed.poles()?;
    let stable = poles.iter().all(|p| p.re < 0.0);
    let margins = margins(&open)?;
    let mut with_delay = delayed_stability(&open, delay_ms * 1e-3)?;
    with_delay.disk_margin = disk_margin(&open, delay_ms * 1e-3, 0.0, with_delay.stable)?;
    let (step, step_curve) = if stable {
        let info = step_metrics(&closed)?;
        // Twice the settling time (or 0.5 s) shows the whole transient.
        let horizon = info
            .and_then(|i| i.settling_time_s)
            .map_or(0.5, |t| (2.0 * t).clamp(0.02, 20.0));
        let grid = TimeGrid::new(horizon, points.max(2));
        let y = step_response(&closed, &grid)?;
        let curve = (0..grid.len).map(|k| (grid.time(k), y[k])).collect();
        (info, curve)
    } else {
        (None, Vec::new())
    };
    let freqs = log_space(0.1, 1000.0, points.max(2));
    Ok(Preview {
        gains: *gains,
        stable,
        margins,
        margins_with_delay: with_delay.margins,
        closed_loop_with_delay: with_delay,
        delay_ms,
        step,
        step_curve,
        bode: bode(&open, 0.0, &freqs),
        bode_with_delay: bode(&open, delay_ms * 1e-3, &freqs),
    })
}

/// The largest gain from an excitation to the amplifier's output over a
/// band, with the loop closed (and its delay): V per rad of aim point for
/// `at_command = false` (`A C / (1 + L)`), V per V of command for `true`
/// (`A / (1 + L)`). What a signal of a given peak asks of the amplifier,
/// line by line.
#[must_use]
pub fn excitation_gain_to_amplifier(
    p: &PlantParams,
    gains: &Gains,
    delay_s: f64,
    band_hz: [f64; 2],
    at_command: bool,
) -> f64 {
    let amp = ServoAmplifier::new(p.amp_gain, p.amp_tau_s, None).transfer_function();
    let l = LoopModel::paper(p, gains).open_loop();
    let c = Pidf::new(*gains).transfer_function();
    log_space(band_hz[0], band_hz[1], 200)
        .into_iter()
        .map(|f| {
            let w = 2.0 * std::f64::consts::PI * f;
            let delay = Complex::from_polar(1.0, -w * delay_s);
            let s = Complex::new(1.0, 0.0) / (Complex::new(1.0, 0.0) + l.freq_response(w) * delay);
            let g = amp.freq_response(w) * s;
            if at_command {
                g.norm()
            } else {
                (g * c.freq_response(w)).norm()
            }
        })
        .fold(0.0, f64::max)
}

/// The plant of one axis, `dx/dt = A x + B v_c` with `x = [v_pwm, i,
/// omega, shaft angle]`, the amplifier unlimited.
pub(crate) fn plant_model(p: &PlantParams) -> ([[f64; 4]; 4], [[f64; 1]; 4]) {
    let (a_amp, b_amp) = ServoAmplifier::new(p.amp_gain, p.amp_tau_s, None).state_space();
    // The armature sees the amplifier's output; the shaft angle integrates
    // the speed.
    let ([[aii, aiw], [awi, aww]], [[biv, _], [bwv, _]]) = MotorGimbal::new(p).state_space();
    (
        [
            [a_amp, 0.0, 0.0, 0.0],
            [biv, aii, aiw, 0.0],
            [bwv, awi, aww, 0.0],
            [0.0, 0.0, 1.0, 0.0],
        ],
        [[b_amp], [0.0], [0.0], [0.0]],
    )
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn preview_agrees_with_the_full_analysis() {
        let (p, g) = (PlantParams::PAPER, Gains::PAPER_TUNED);
        let full = analyze(Axis::Yaw, &p, &g, 33.0).expect("analysis");
        let pv = preview(&p, &g, 33.0, 200).expect("preview");
        assert!(pv.stable);
        assert_eq!(pv.margins, full.closed_loop.margins);
        assert_eq!(pv.margins_with_delay, full.margins_with_delay);
        assert_eq!(pv.closed_loop_with_delay, full.closed_loop_with_delay);
        assert_eq!(full.margins_with_delay, full.closed_loop_with_delay.margins);
        assert_eq!(pv.step, full.closed_loop.step);
        // The curve settles on 1 (unity feedback with an integrator).
        let last = pv.step_curve.last().expect("curve").1;
        assert!((last - 1.0).abs() < 0.02, "{last}");
        // The Bode magnitude crosses 0 dB at the gain crossover.
        let wc = pv.margins.gain_crossover_hz.expect("crossover");
        let near = pv
            .bode
            .iter()
            .min_by(|a, b| (a.freq_hz - wc).abs().total_cmp(&(b.freq_hz - wc).abs()))
            .expect("points");
        assert!(near.magnitude_db.abs() < 1.0, "{near:?}");
        // The delay only moves the phase: 33 ms is 360 deg at 30.3 Hz.
        let i = pv
            .bode
            .iter()
            .position(|b| b.freq_hz > 30.0)
            .expect("30 Hz");
        let lag = pv.bode[i].phase_deg - pv.bode_with_delay[i].phase_deg;
        assert!(
            (lag - 360.0 * pv.bode[i].freq_hz * 0.033).abs() < 1e-6,
            "{lag}"
        );
        assert_eq!(pv.bode[i].magnitude_db, pv.bode_with_delay[i].magnitude_db);
    }

    #[test]
    fn preview_of_an_unstable_loop_has_no_step() {
        let g = Gains {
            kp: 1.0,
            ..Gains::PAPER_TUNED
        };
        let pv = preview(&PlantParams::PAPER, &g, 0.0, 50).expect("preview");
        assert!(!pv.stable);
        assert!(pv.step.is_none() && pv.step_curve.is_empty());
        assert_eq!(pv.bode.len(), 50);
    }

    #[test]
    fn webcam_delay_is_reported_unstable_beside_the_stable_delay_free_loop() {
        let (p, g) = (PlantParams::PAPER, Gains::PAPER_TUNED);
        let a = analyze(Axis::Yaw, &p, &g, 50.45).expect("analysis");
        assert!(a.closed_loop.stable);
        let d = &a.closed_loop_with_delay;
        assert!(!d.stable);
        assert_eq!(d.unstable_poles, 2);
        assert_eq!(a.margins_with_delay, d.margins);
        // Delay margin 11.386 ms (python-control's PM 60.36 deg at 14.73 Hz).
        let left = d.delay_left_ms.expect("left");
        assert!((left - (11.386 - 50.45)).abs() < 0.01, "{left}");
        assert!(d.margins.gain_margin_db.expect("gm") < 0.0);
        assert!(d.margins.phase_margin_deg.expect("pm") < -180.0);
    }

    #[test]
    fn delayed_stability_json_has_the_documented_shape() {
        let (p, g) = (PlantParams::PAPER, Gains::PAPER_TUNED);
        let a = analyze(Axis::Pitch, &p, &g, 50.45).expect("analysis");
        let v = serde_json::to_value(&a).expect("json");
        let d = &v["closed_loop_with_delay"];
        assert_eq!(d["stable"], false);
        assert_eq!(d["unstable_poles"], 2);
        assert_eq!(d["delay_ms"], 50.45);
        assert!(d["delay_left_ms"].is_f64());
        for key in [
            "gain_margin_db",
            "phase_crossover_hz",
            "phase_margin_deg",
            "gain_crossover_hz",
        ] {
            assert!(d["margins"][key].is_f64(), "{key}");
        }
        assert_eq!(d["margins"], v["margins_with_delay"]);
        let gain = d["all"]["gain"].as_array().expect("gain");
        assert!(gain.len() > 2);
        assert!(gain.iter().all(|x| x["hz"].is_f64() && x["db"].is_f64()));
        let phase = d["all"]["phase"].as_array().expect("phase");
        assert!(phase.iter().all(|x| x["hz"].is_f64() && x["deg"].is_f64()));
        // What the bus carries reads back the same.
        let back: Analysis = serde_json::from_value(v).expect("read back");
        assert_eq!(back, a);
    }

    #[test]
    fn delays_above_the_bound_are_refused() {
        let (p, g) = (PlantParams::PAPER, Gains::PAPER_TUNED);
        for delay_ms in [1e12, MAX_DELAY_MS * 1.001, f64::NAN, -1.0] {
            assert!(analyze(Axis::Yaw, &p, &g, delay_ms).is_err(), "{delay_ms}");
            assert!(preview(&p, &g, delay_ms, 20).is_err(), "{delay_ms}");
            assert!(loop_margins(&p, &g, delay_ms).is_err(), "{delay_ms}");
        }
        assert!(loop_margins(&p, &g, MAX_DELAY_MS).is_ok());
    }
}
