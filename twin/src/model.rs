//! The paper's loop for one axis, assembled from the blocks, and the
//! complete analysis behind `laser analyze`.

use nalgebra::Complex;
use serde::{Deserialize, Serialize};

use crate::analysis::{
    Margins, Peak, Result, StepInfo, TransferFunction, delay_margin_s, impulse_peak, margins,
    margins_with_delay, step_metrics,
};
use crate::blocks::{Gear, MotorGimbal, Pidf, ServoAmplifier};
use crate::params::{Axis, Gains, InvalidValue, PlantParams};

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
}

/// Analyses any unity-feedback loop (ignoring its delay; see
/// [`margins_with_delay`] for that).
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
    /// The closed loop, unity feedback on theta.
    pub closed_loop: LoopAnalysis,
    /// The measurement delay assumed for `margins_with_delay`, ms.
    pub delay_ms: f64,
    /// Margins of the loop with that delay.
    pub margins_with_delay: Margins,
}

fn check_delay(delay_ms: f64) -> std::result::Result<(), InvalidValue> {
    if delay_ms.is_finite() && delay_ms >= 0.0 {
        Ok(())
    } else {
        Err(InvalidValue {
            key: "delay_ms".into(),
            value: delay_ms,
            reason: "must be a finite number, not negative",
        })
    }
}

/// The complete analysis of one axis: plant, closed loop, and margins with
/// a measurement delay of `delay_ms`.
pub fn analyze(axis: Axis, plant: &PlantParams, gains: &Gains, delay_ms: f64) -> Result<Analysis> {
    plant.validate()?;
    gains.validate()?;
    check_delay(delay_ms)?;
    let velocity = velocity_plant(plant);
    let position = position_plant(plant);
    let l = LoopModel::paper(plant, gains).with_delay(delay_ms * 1e-3);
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
        margins_with_delay: margins_with_delay(&l.open_loop(), l.delay_s)?,
    })
}

/// Margins of one axis's loop without and with a delay of `delay_ms`: the
/// fast path for live gain editing.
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
    let with = if delay_ms == 0.0 {
        without
    } else {
        margins_with_delay(&open, delay_ms * 1e-3)?
    };
    Ok((without, with))
}
