//! Grey-box identification of one axis's plant from a servo amplifier's
//! telemetry, and of the camera's latency from its frames.
//!
//! The model is the simulator's (amplifier lag, armature, mechanics,
//! gear). An equation-error least-squares fit on the discretised
//! equations starts output-error fits by Levenberg-Marquardt over the
//! log-parameters, block by block and then of the whole plant simulated
//! from the measured command against every measured channel (so that the
//! noise of the measured amplifier output never drives the motor's
//! model). Each estimate comes with its standard deviation and says
//! whether the data determine it; residuals that are model error rather
//! than noise, a clipped amplifier output and a parameter that ran off
//! flag the fit. The camera's latency and scale come from variable
//! projection against the laser angle integrated from the measured speed.

mod camera;
mod clip;
mod data;
mod fit;
pub mod lm;
mod model;
mod param;
mod quality;
mod report;
mod start;
pub mod synthetic;
#[cfg(test)]
mod tests;

use std::collections::{BTreeMap, BTreeSet};

use serde::Serialize;
use thiserror::Error;

pub use data::{MIN_FRAMES, MIN_SAMPLES};
pub use param::{Param, UnknownParam};
pub use report::{
    CameraFrames, Estimate, FitProblem, Identified, LatencyEstimate, RESIDUAL_POINTS,
};

use crate::params::{InvalidValue, PlantParams};
use data::Channel;
use fit::Plan;

/// Telemetry of one axis's amplifier: sample `k` at hardware time
/// `t_s[k]` holds the output, current and speed measured then, and the
/// command applied (held) from then to the next sample. About 1 kHz.
#[derive(Debug, Clone, Default, PartialEq, Serialize)]
pub struct AmpSeries {
    /// Hardware time of each sample, s (increasing).
    pub t_s: Vec<f64>,
    /// Amplifier command held from this sample to the next, V.
    pub v_cmd: Vec<f64>,
    /// Amplifier output voltage, V (all one value: not measured).
    pub v_out: Vec<f64>,
    /// Armature current, A (all one value: not measured).
    pub current_a: Vec<f64>,
    /// Motor speed, rad/s.
    pub omega_rad_s: Vec<f64>,
}

/// Camera frames of one axis.
#[derive(Debug, Clone, Default, PartialEq, Serialize)]
pub struct CameraSeries {
    /// Stamp of each frame on the telemetry's clock, s (increasing).
    pub t_s: Vec<f64>,
    /// Position of the dot along this axis, px (any offset, scale and
    /// sign).
    pub px: Vec<f64>,
    /// Delivery delay measured elsewhere (stamp to use), added to the
    /// latency, s. Default 0.
    pub delivery_s: f64,
    /// Standard deviation of `delivery_s`, s (a delay read off samples a
    /// period apart is known to about that period over sqrt(12)). Default
    /// 0.
    pub delivery_std_s: f64,
}
/// What [`identify`] fits and how.
#[derive(Debug, Clone, PartialEq)]
pub struct IdentOptions {
    /// Parameters kept at the start file's values. Default none.
    pub fixed: BTreeSet<Param>,
    /// Fit one constant for Kt and Kb (equal in SI units). Default true.
    pub tie_kt_kb: bool,
    /// Longest camera latency searched, s (at least 0.002). Default 0.2.
    pub max_latency_s: f64,
}

impl Default for IdentOptions {
    fn default() -> Self {
        Self {
            fixed: BTreeSet::new(),
            tie_kt_kb: true,
            max_latency_s: 0.2,
        }
    }
}

impl IdentOptions {
    /// The defaults.
    #[must_use]
    pub fn new() -> Self {
        Self::default()
    }

    /// Keeps `param` at the start file's value.
    #[must_use]
    pub fn fix(mut self, param: Param) -> Self {
        self.fixed.insert(param);
        self
    }

    /// Sets [`IdentOptions::tie_kt_kb`].
    #[must_use]
    pub fn tie_kt_kb(mut self, tie: bool) -> Self {
        self.tie_kt_kb = tie;
        self
    }

    /// Sets [`IdentOptions::max_latency_s`], s.
    #[must_use]
    pub fn max_latency_s(mut self, max_latency_s: f64) -> Self {
        self.max_latency_s = max_latency_s;
        self
    }
}
/// Telemetry or frames that cannot be identified from.
#[derive(Debug, Clone, PartialEq, Error)]
pub enum IdentError {
    /// Too short a record.
    #[error("{got} usable telemetry samples; at least {need} are needed")]
    TooFewSamples {
        /// Samples given (or left in segments long enough to use).
        got: usize,
        /// Fewest accepted.
        need: usize,
    },
    /// A channel of another length than `t_s`.
    #[error("{field} has {len} values but t_s has {expected}")]
    LengthMismatch {
        /// The channel.
        field: &'static str,
        /// Its length.
        len: usize,
        /// The length of the time stamps.
        expected: usize,
    },
    /// A value that is not a finite number.
    #[error("{field}[{index}] is {value}: every value must be a finite number")]
    NonFinite {
        /// The channel.
        field: &'static str,
        /// The sample, 0-based.
        index: usize,
        /// The value.
        value: f64,
    },
    /// Time stamps that do not increase.
    #[error("{field}[{index}] = {t_s} s is not after the previous stamp {previous} s")]
    NotIncreasing {
        /// The stamps' channel.
        field: &'static str,
        /// The sample, 0-based.
        index: usize,
        /// Its stamp, s.
        t_s: f64,
        /// The stamp before it, s.
        previous: f64,
    },
    /// A channel the fit needs is constant.
    #[error("{field} is constant ({value}) throughout: nothing excites the plant")]
    NoExcitation {
        /// The channel.
        field: &'static str,
        /// Its only value.
        value: f64,
    },
    /// Too few frames inside the telemetry.
    #[error(
        "{got} camera frames lie at least {max_latency_ms} ms inside the telemetry; at least \
         {need} are needed"
    )]
    TooFewFrames {
        /// Frames usable.
        got: usize,
        /// Fewest accepted.
        need: usize,
        /// Longest latency searched, ms.
        max_latency_ms: f64,
    },
    /// An option out of its range.
    #[error("{key} = {value}: {reason}")]
    InvalidOption {
        /// The option.
        key: &'static str,
        /// Its value.
        value: f64,
        /// What is wrong with it.
        reason: &'static str,
    },
    /// The start file's plant is not valid.
    #[error("start plant: {0}")]
    InvalidStart(#[from] InvalidValue),
    /// The output-error fit could not start.
    #[error("output-error fit: {0}")]
    Fit(#[from] lm::LmError),
}
/// Estimates the plant of one axis from its amplifier's telemetry, and the
/// camera's latency and scale from its frames, starting from `start` (whose
/// amplifier limit and gear ratio are kept). Frames that cannot be used
/// (too few inside the telemetry, on another clock) leave the latency not
/// measured, with a warning; the plant is identified all the same.
///
/// # Errors
///
/// Telemetry that is too short, of unequal lengths, not finite, not
/// increasing in time or without excitation; an invalid start plant or
/// search range.
pub fn identify(
    amp: &AmpSeries,
    camera: Option<&CameraSeries>,
    start: &PlantParams,
    options: &IdentOptions,
) -> Result<Identified, IdentError> {
    start.validate()?;
    let data = data::Prepared::new(amp)?;
    if !(options.max_latency_s.is_finite() && options.max_latency_s >= 2e-3) {
        return Err(IdentError::InvalidOption {
            key: "max_latency_s",
            value: options.max_latency_s,
            reason: "must be a finite number of at least 0.002 s (two grid steps)",
        });
    }
    let mut warnings = Vec::new();
    for (measured, field) in [(data.has_v, "v_out"), (data.has_i, "current_a")] {
        if !measured {
            warnings.push(format!(
                "{field} is constant throughout: taken as not measured"
            ));
        }
    }
    if data.dropped > 0 {
        warnings.push(format!(
            "{} samples in segments shorter than 3 samples were left out",
            data.dropped
        ));
    }
    if data.segments.len() > 1 {
        warnings.push(format!(
            "the telemetry has {} gaps (intervals over 1.5 x the median {:.3} ms): each \
             segment restarts from its measured state",
            data.segments.len() - 1,
            data.median_dt_s * 1e3
        ));
    }
    let plan = Plan::new(options, data.has_v, data.has_i);
    let base = plan.base(start, options);
    let guess = model::equation_error(&data, &base, |p| plan.is_free(p), plan.tie, &mut warnings);
    let fitted = fit::output_error(&plan, &guess, &data)?;
    let plant = fitted.plant;
    let mut params = report::estimates(&plan, &plant, &fitted.log_std, data.has_i);
    let mut problems = Vec::new();
    if let Some(c) = fitted.clip {
        problems.push(FitProblem::Clipped {
            limit_v: c.limit_v,
            clipped_pct: c.clipped_pct,
            start_limit_v: start.amp_limit_v,
        });
    }
    for (param, value) in quality::ran_off(&plan, &base, &plant) {
        if let Some(e) = params.get_mut(&param) {
            e.identifiable = false;
            e.std = None;
            e.note = Some("ran off: the fit failed".to_owned());
        }
        problems.push(FitProblem::RanOff {
            param,
            value,
            start: param.get(&base),
        });
    }
    let mut fit_pct = BTreeMap::new();
    let mut residuals = BTreeMap::new();
    for (channel, e) in fit::errors(&plant, &data, fit::Blocks::Chain, Some(&fitted.weights)) {
        let measured = match channel {
            Channel::V => &amp.v_out,
            Channel::I => &amp.current_a,
            Channel::W => &amp.omega_rad_s,
        };
        let rms = (e.iter().map(|v| v * v).sum::<f64>() / e.len() as f64).sqrt();
        let nrmse_pct = 100.0 * rms / data::std_dev(measured);
        let lag1 = quality::lag1(&e);
        if quality::misfit(nrmse_pct, lag1) {
            problems.push(FitProblem::Misfit {
                channel: channel.key(),
                nrmse_pct,
                lag1,
            });
        }
        fit_pct.insert(channel.key(), nrmse_pct);
        let times = data
            .segments
            .iter()
            .flat_map(Clone::clone)
            .map(|k| amp.t_s[k]);
        let every = e.len().div_ceil(report::RESIDUAL_POINTS).max(1);
        residuals.insert(
            channel.key(),
            times.zip(e.iter().copied()).step_by(every).collect(),
        );
    }
    let mut found = Identified {
        samples: data.segments.iter().map(ExactSizeIterator::len).sum(),
        params,
        camera_latency_ms: None,
        camera_scale_px_per_rad: None,
        camera: None,
        fit_pct,
        plant,
        warnings,
        problems,
        correlations: BTreeMap::new(),
        residuals,
    };
    found.correlations = fitted
        .log_corr
        .iter()
        .filter(|((a, b), _)| {
            [a, b].iter().all(|q| {
                found
                    .params
                    .get(q)
                    .is_some_and(|e| e.identifiable && e.std.is_some())
            })
        })
        .map(|((a, b), rho)| (format!("{},{}", a.key(), b.key()), *rho))
        .collect();
    if let Some(c) = camera {
        camera_part(
            &mut found,
            &data,
            start.gear_ratio,
            c,
            options.max_latency_s,
        );
    }
    Ok(found)
}

/// A camera fit whose normalised RMS error is above this, %, explains too
/// little of the frames' motion to measure a latency (less than 94 % of
/// its variance, where a camera's pixel noise is a few per cent of the
/// motion): the frames follow the laser's angle with a latency outside
/// the search, or not at all. (The residual of a good fit is not white:
/// the angle integrated from the measured speed wanders with its noise.)
const MAX_CAMERA_FIT_PCT: f64 = 25.0;

/// The camera's part of [`identify`]: its frame rate and quantisation,
/// and its latency and scale when the frames determine them; what stops
/// them goes into the warnings.
fn camera_part(
    found: &mut Identified,
    data: &data::Prepared,
    gear_ratio: f64,
    c: &CameraSeries,
    max_latency_s: f64,
) {
    let frames = match data::check_camera(c) {
        Ok(()) => camera::frames(c),
        Err(e) => {
            found.warnings.push(format!(
                "the camera's frames are not used ({e}): the latency is not measured"
            ));
            return;
        }
    };
    found.camera = frames;
    let fit = match camera::fit(data, gear_ratio, c, max_latency_s) {
        Ok(fit) => fit,
        Err(e) => {
            found.warnings.push(format!(
                "the camera's frames are not used ({e}; stamped on another clock?): the \
                 latency is not measured"
            ));
            return;
        }
    };
    if let Some(f) = &mut found.camera {
        f.used = fit.frames;
        f.residual_px = Some(fit.residual_px);
    }
    let value = (fit.latency_s + c.delivery_s) * 1e3;
    let std = fit
        .std_s
        .map(|s| s.hypot(c.delivery_std_s) * 1e3)
        .filter(|s| s.is_finite());
    let range = format!(
        "{:.0} to {:.0} ms",
        camera::EARLIEST_S * 1e3,
        max_latency_s * 1e3
    );
    let not_measured = if fit.at_edge {
        Some(format!(
            "the best shift ({:.2} ms) lies within {:.0} ms of the edge of the search ({range}): \
             the latency may lie beyond it (--max-latency-ms widens the search)",
            fit.latency_s * 1e3,
            camera::EDGE_S * 1e3
        ))
    } else if fit.fit_pct > MAX_CAMERA_FIT_PCT {
        Some(format!(
            "the laser's angle at the best shift ({:.2} ms) explains the frames poorly (fit \
             {:.1} %, residual {:.2} px, where a camera's pixel noise is a few per cent of \
             the motion): the latency lies outside the search ({range}; --max-latency-ms \
             widens it), or the frames do not follow this axis",
            fit.latency_s * 1e3,
            fit.fit_pct,
            fit.residual_px,
        ))
    } else if let Some(s) = std.filter(|s| value < -2.0 * s) {
        Some(format!(
            "the frames are stamped {:.2} ms (+- {s:.2}) before the telemetry shows the angle: \
             the camera's clock runs ahead of the amplifiers' by at least that, so its \
             latency cannot be read off the stamps",
            -value
        ))
    } else if std.is_none() {
        Some("the camera's fit has no curvature at its minimum".to_owned())
    } else {
        None
    };
    let note = not_measured.clone().or_else(|| {
        (value < 0.0).then(|| {
            "below 0 within its standard deviation (the clocks agree to that): a latency of 0"
                .to_owned()
        })
    });
    if let Some(why) = &not_measured {
        found
            .warnings
            .push(format!("the camera's latency is not measured: {why}"));
    }
    found.camera_latency_ms = Some(LatencyEstimate {
        value,
        std,
        measured: not_measured.is_none(),
        note,
    });
    found.camera_scale_px_per_rad = Some(fit.scale_px_per_rad);
    found.fit_pct.insert("camera_px", fit.fit_pct);
}
