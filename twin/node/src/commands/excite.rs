//! `cmd/excite`: an excitation experiment started, checked against the
//! screen and the amplifier, and described on `twin/excite` when it
//! starts, once a second while it runs, and when it ends (then again once
//! a second, [`END_AGAIN`] times: a subscriber may have lost one).

use std::time::{Duration, Instant};

use laser_bus::excite::{ExciteMsg, ExciteReply, ExciteRequest, Inject};
use laser_bus::{Refusal, parse_request};
use twin::Axis;
use twin::excite::{Excitation, ExciteSpec};

use super::super::engine::{ExcitePlan, Request, Snapshot};
use super::{Server, Sink, to_json};

/// How often a running excitation is described again (for a recorder
/// that starts late).
const REPUBLISH: Duration = Duration::from_secs(1);

/// How many times an excitation's end is described again after it.
pub(super) const END_AGAIN: u32 = 3;

/// The excitation the server last described, and when.
#[derive(Debug, Clone)]
pub(super) struct Described {
    pub msg: ExciteMsg,
    pub at: Instant,
    /// How many more times its end is described (once it ended).
    pub again: u32,
}

/// Whether `aim_cm ± peak_cm` stays on a screen of `size_cm`, with room
/// for the loop's own overshoot (half the peak again).
fn on_screen(aim_cm: f64, peak_cm: f64, size_cm: f64) -> bool {
    let room = 1.5 * peak_cm;
    aim_cm - room >= 0.0 && aim_cm + room <= size_cm
}

impl<S: Sink> Server<S> {
    pub(super) fn excite(&mut self, payload: Option<&[u8]>) -> Result<String, Refusal> {
        let r: ExciteRequest = parse_request(
            payload,
            r#"{"axis": "yaw", "signal": "multisine", "band_hz": [0.5, 20], "amplitude_cm": 1.0}"#,
        )?;
        if r.stop {
            let running = self.view.excite.is_some();
            let s = self.ask(Request::Excite(None))?;
            self.describe_end(&s);
            return match (&self.excite, running) {
                (Some(d), true) => Ok(to_json(&ExciteReply {
                    ok: true,
                    excite: d.msg.clone(),
                })),
                _ => Err(Refusal::NotRunning),
            };
        }
        let spec = r.spec();
        // The cheap checks first: building a multisine lowers its crest
        // factor, which takes a while.
        spec.check()?;
        let (axes_scale, amplitude_v) = self.check_plan(&r, &spec)?;
        let excitation = Excitation::new(&spec)?;
        let plan = ExcitePlan {
            excitation,
            axes: r.axis,
            inject: r.inject,
            scale: axes_scale,
        };
        let lines_hz = plan.excitation.lines_hz().to_vec();
        let spec = plan.excitation.spec().clone();
        let (period_s, settle_s) = (plan.excitation.period_s(), plan.excitation.settle_s());
        let s = self.ask(Request::Excite(Some(Box::new(plan))))?;
        let run = s.excite.ok_or_else(|| {
            Refusal::Internal("the twin's loop did not start the excitation".to_owned())
        })?;
        // The one it replaced ended as this one started.
        if let Some(d) = &mut self.excite
            && d.msg.active
        {
            d.msg.active = false;
            d.msg.ended_by = Some("replaced".into());
            d.msg.end_s = run.start_s.min(d.msg.end_s);
            let json = to_json(&d.msg);
            self.sink.put(&self.keys.excite(), &json);
        }
        let msg = ExciteMsg {
            seq: run.seq,
            active: true,
            axis: r.axis,
            inject: r.inject,
            spec,
            amplitude_v,
            start_s: run.start_s,
            end_s: run.end_s,
            period_s,
            settle_s,
            lines_hz,
            ended_by: None,
        };
        self.sink.put(&self.keys.excite(), &to_json(&msg));
        self.excite = Some(Described {
            msg: msg.clone(),
            at: Instant::now(),
            again: END_AGAIN,
        });
        Ok(to_json(&ExciteReply {
            ok: true,
            excite: msg,
        }))
    }

    /// The loop's plan for a request, checked: the dot stays on the screen
    /// and the amplifier inside its limit on every driven axis.
    /// Returns the scale (V of command per cm of signal; 1 for the aim
    /// point) and a command excitation's peak, V.
    fn check_plan(
        &self,
        r: &ExciteRequest,
        spec: &ExciteSpec,
    ) -> Result<(f64, Option<f64>), Refusal> {
        let config = &self.view.config;
        let screen = &config.screen;
        let delay_s = self.view.timing.equivalent_delay_ms() * 1e-3;
        let band = spec.band_hz;
        let peak_cm = spec.amplitude_cm;
        // The states carry the response: lines they sample too coarsely
        // cannot be measured from a recording of them.
        let rate = self.view.state_rate_hz;
        if band[1] > 0.4 * rate {
            return Err(Refusal::OutOfRange {
                field: "band_hz",
                message: format!(
                    "band_hz up to {} Hz: the twin publishes its states at {rate:.0} Hz, which \
                     measures lines up to {:.0} Hz (0.4 times the rate); lower the band or \
                     raise `laser twin --rate-hz`",
                    band[1],
                    0.4 * rate
                ),
            });
        }
        let axes = r.axis.axes();
        if r.inject == Inject::Command
            && r.amplitude_v.is_none()
            && axes.len() > 1
            && config.yaw.gains.kp != config.pitch.gains.kp
        {
            return Err(Refusal::OutOfRange {
                field: "amplitude_v",
                message: "axis both with inject command: the axes' Kp differ, so give \
                          amplitude_v (V)"
                    .to_owned(),
            });
        }
        let mut amplitude_v = None;
        for &axis in &axes {
            let c = config.axis(axis);
            let aim = match axis {
                Axis::Yaw => self.view.aim.x_cm,
                Axis::Pitch => self.view.aim.y_cm,
            };
            let peak_rad = (peak_cm / (100.0 * screen.distance_m)).atan();
            let (to_amp, what, field) = match r.inject {
                Inject::Aim => {
                    if !on_screen(aim, peak_cm, screen.size_cm) {
                        return Err(Refusal::OutOfRange {
                            field: "amplitude_cm",
                            message: format!(
                                "amplitude_cm {peak_cm}: the {axis} aim point {aim:.2} cm with \
                                 1.5 times the peak on either side leaves the screen (0 to {} \
                                 cm); move the aim point to the center or lower the amplitude",
                                screen.size_cm
                            ),
                        });
                    }
                    let g = twin::model::excitation_gain_to_amplifier(
                        &c.plant, &c.gains, delay_s, band, false,
                    );
                    (g * peak_rad, "aim", "amplitude_cm")
                }
                Inject::Command => {
                    let v = r.amplitude_v.unwrap_or(c.gains.kp * peak_rad);
                    if !(v.is_finite() && v > 0.0) {
                        return Err(Refusal::OutOfRange {
                            field: "amplitude_v",
                            message: format!(
                                "amplitude_v {v}: must be a positive number of V (the {axis} \
                                 axis's Kp is {}; give amplitude_v)",
                                c.gains.kp
                            ),
                        });
                    }
                    amplitude_v = Some(v);
                    let g = twin::model::excitation_gain_to_amplifier(
                        &c.plant, &c.gains, delay_s, band, true,
                    );
                    (g * v, "command", "amplitude_v")
                }
            };
            if let Some(limit) = c.plant.amp_limit_v
                && to_amp > limit
            {
                return Err(Refusal::OutOfRange {
                    field,
                    message: format!(
                        "the {what} excitation would drive the {axis} amplifier to about \
                         {to_amp:.2} V in its band, past its limit of {limit} V: lower the \
                         amplitude"
                    ),
                });
            }
        }
        let scale = match r.inject {
            Inject::Aim => 1.0,
            Inject::Command => amplitude_v.unwrap_or(0.0) / peak_cm,
        };
        Ok((scale, amplitude_v))
    }

    /// Describes the end of the excitation last described, once the loop
    /// says it is over.
    pub(super) fn describe_end(&mut self, s: &Snapshot) {
        let Some(d) = &mut self.excite else { return };
        if !d.msg.active || s.excite.is_some_and(|run| run.seq == d.msg.seq) {
            return;
        }
        d.msg.active = false;
        let why = s
            .excite_ended
            .filter(|(seq, _)| *seq == d.msg.seq)
            .map_or("finished", |(_, why)| why);
        d.msg.ended_by = Some(why.to_owned());
        if why != "finished" {
            d.msg.end_s = s.t_s.min(d.msg.end_s);
        }
        d.at = Instant::now();
        let json = to_json(&d.msg);
        self.sink.put(&self.keys.excite(), &json);
    }

    /// Describes a running excitation again when it was last described a
    /// while ago, and one that ended [`END_AGAIN`] times.
    pub(super) fn describe_again(&mut self) {
        let Some(d) = &mut self.excite else { return };
        if (d.msg.active || d.again > 0) && d.at.elapsed() >= REPUBLISH {
            if !d.msg.active {
                d.again -= 1;
            }
            d.at = Instant::now();
            let json = to_json(&d.msg);
            self.sink.put(&self.keys.excite(), &json);
        }
    }
}
