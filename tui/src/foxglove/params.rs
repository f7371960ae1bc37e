//! The gains and the aim point of each watched unit as Foxglove
//! parameters: gets answered from what the twins said, sets sent to them
//! with their author, so that the twin's checks, the guard and the lock
//! apply as for the dashboard.

use std::collections::BTreeMap;
use std::sync::{Arc, Mutex};

use foxglove::remote_common::{
    AnyClient, GetParametersResponder, ParameterHandler, SetParametersResponder,
};
use foxglove::websocket::{Parameter, ParameterValue};
use laser_bus::{Command, Keys, StateMsg, TwinInfo};
use laser_kit::connect::BusArgs;
use twin::{Axis, Gains};

use super::{author, request_reply};

/// The gains named by a parameter.
const GAINS: [&str; 4] = ["kp", "ki", "kd", "n"];

/// What a watched unit's parameters are now: its gains (from its
/// `twin/info`) and its aim point (from its states).
#[derive(Debug, Clone, Copy, Default, PartialEq)]
pub(super) struct UnitParams {
    gains: Option<[Gains; 2]>,
    aim_cm: Option<[f64; 2]>,
}

/// Each watched unit's parameters.
pub(super) type Known = Arc<Mutex<BTreeMap<String, UnitParams>>>;

/// What a parameter names.
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
enum Named<'a> {
    /// A gain of an axis.
    Gain(Axis, &'a str),
    /// The aim point along an axis (`x_cm` for yaw, `y_cm` for pitch).
    Aim(Axis),
}

/// `laser/<unit>/<axis>/<gain>` or `laser/<unit>/aim/<x_cm|y_cm>` split.
fn parse_name(name: &str) -> Option<(&str, Named<'_>)> {
    let mut it = name.split('/');
    let (root, unit, group, leaf) = (it.next()?, it.next()?, it.next()?, it.next()?);
    if root != "laser" || it.next().is_some() || unit.is_empty() {
        return None;
    }
    let named = match (group, leaf) {
        ("aim", "x_cm") => Named::Aim(Axis::Yaw),
        ("aim", "y_cm") => Named::Aim(Axis::Pitch),
        ("yaw", g) if GAINS.contains(&g) => Named::Gain(Axis::Yaw, g),
        ("pitch", g) if GAINS.contains(&g) => Named::Gain(Axis::Pitch, g),
        _ => return None,
    };
    Some((unit, named))
}

fn gain_of(g: &Gains, gain: &str) -> f64 {
    match gain {
        "kp" => g.kp,
        "ki" => g.ki,
        "kd" => g.kd,
        _ => g.n,
    }
}

impl UnitParams {
    /// The value of what `named` names, when known.
    fn value(&self, named: Named<'_>) -> Option<f64> {
        match named {
            Named::Gain(axis, gain) => self.gains.map(|g| gain_of(&g[axis as usize], gain)),
            Named::Aim(axis) => self.aim_cm.map(|a| a[axis as usize]),
        }
    }
}

/// The parameters of one unit: its gains and its aim point.
pub(super) fn parameters(unit: &str, p: &UnitParams) -> Vec<Parameter> {
    let mut out = Vec::new();
    if let Some(gains) = &p.gains {
        for axis in Axis::ALL {
            for gain in GAINS {
                out.push(Parameter::float64(
                    format!("laser/{unit}/{axis}/{gain}"),
                    gain_of(&gains[axis as usize], gain),
                ));
            }
        }
    }
    if let Some([x, y]) = p.aim_cm {
        out.push(Parameter::float64(format!("laser/{unit}/aim/x_cm"), x));
        out.push(Parameter::float64(format!("laser/{unit}/aim/y_cm"), y));
    }
    out
}

/// The parameters: gets answered from what the twins said, sets sent to
/// them.
pub(super) struct Params {
    pub(super) known: Known,
    pub(super) session: zenoh::Session,
    pub(super) rt: tokio::runtime::Handle,
    pub(super) bus: BusArgs,
}

impl ParameterHandler for Params {
    fn get(
        &self,
        _client: AnyClient,
        names: Vec<String>,
        _request_id: Option<String>,
        responder: GetParametersResponder,
    ) {
        let known = self.known.lock().map(|k| k.clone()).unwrap_or_default();
        let all: Vec<Parameter> = known
            .iter()
            .flat_map(|(unit, g)| parameters(unit, g))
            .filter(|p| names.is_empty() || names.contains(&p.name))
            .collect();
        responder.respond(all);
    }

    fn set(
        &self,
        client: AnyClient,
        parameters: Vec<Parameter>,
        _request_id: Option<String>,
        responder: SetParametersResponder,
    ) {
        let known = self.known.clone();
        let session = self.session.clone();
        let who = author(&self.bus, client.id());
        self.rt.spawn(async move {
            let mut answered = Vec::new();
            for p in parameters {
                let value = match &p.value {
                    Some(ParameterValue::Float64(v)) => Some(*v),
                    Some(ParameterValue::Integer(v)) => Some(*v as f64),
                    _ => None,
                };
                let Some((unit, named)) = parse_name(&p.name) else {
                    client.send_warning(format!(
                        "{}: no such parameter (laser/<unit>/<yaw|pitch>/<kp|ki|kd|n>, \
                         laser/<unit>/aim/<x_cm|y_cm>)",
                        p.name
                    ));
                    continue;
                };
                let old = known
                    .lock()
                    .ok()
                    .and_then(|k| k.get(unit).and_then(|u| u.value(named)));
                let Some(old) = old else {
                    client.send_warning(format!("{}: no twin of unit {unit} seen", p.name));
                    continue;
                };
                let Some(value) = value else {
                    client.send_warning(format!("{}: must be a number", p.name));
                    answered.push(Parameter::float64(p.name.clone(), old));
                    continue;
                };
                match ask(&session, unit, named, value, &who).await {
                    Ok(now) => answered.push(Parameter::float64(p.name.clone(), now)),
                    Err(why) => {
                        client.send_warning(format!("{}: {why}", p.name));
                        answered.push(Parameter::float64(p.name.clone(), old));
                    }
                }
            }
            responder.respond(answered);
        });
    }
}

/// Sends one gain or one coordinate of the aim point to the twin of
/// `unit`; the value in force after, or the twin's reason.
async fn ask(
    session: &zenoh::Session,
    unit: &str,
    named: Named<'_>,
    value: f64,
    who: &laser_bus::lock::Who,
) -> Result<f64, String> {
    let keys = Keys::new(unit).map_err(|e| e.to_string())?;
    let (command, field, request) = match named {
        Named::Gain(axis, gain) => (
            Command::Gains,
            ("gains", gain),
            serde_json::json!({"axis": axis, gain: value, "by": who}),
        ),
        Named::Aim(axis) => {
            let field = if axis == Axis::Yaw { "x_cm" } else { "y_cm" };
            (
                Command::Aim,
                ("aim", field),
                serde_json::json!({field: value, "by": who}),
            )
        }
    };
    let key = who.command_key(&keys.cmd(command));
    // The request is the twin's: no reply means no twin of the unit.
    let bytes = request_reply(session, &key, &request).await.map_err(|e| {
        if e.starts_with("no reply") {
            format!("no twin of unit {unit} answered")
        } else {
            e
        }
    })?;
    let v: serde_json::Value =
        serde_json::from_slice(&bytes).map_err(|e| format!("an unreadable reply: {e}"))?;
    if v["ok"] != true {
        return Err(v["error"]
            .as_str()
            .map_or_else(|| v.to_string(), str::to_owned));
    }
    v[field.0][field.1]
        .as_f64()
        .ok_or_else(|| format!("a reply without the {}: {v}", field.0))
}

/// A `twin/info`, read; an unreadable one is said.
pub(super) fn read_info(bytes: &[u8]) -> Option<TwinInfo> {
    serde_json::from_slice::<TwinInfo>(bytes)
        .map_err(|e| tracing::warn!("an unreadable twin/info: {e}"))
        .ok()
}

/// Takes a twin's info: the unit's parameters when its gains changed.
pub(super) fn take_info(known: &Known, info: &TwinInfo) -> Option<UnitParams> {
    let gains = [info.config.yaw.gains, info.config.pitch.gains];
    let mut k = known.lock().ok()?;
    let u = k.entry(info.unit.clone()).or_default();
    (u.gains != Some(gains)).then(|| {
        u.gains = Some(gains);
        *u
    })
}

/// Takes a state: the unit's parameters when its aim point moved.
pub(super) fn take_aim(known: &Known, unit: &str, state: &StateMsg) -> Option<UnitParams> {
    let aim = [state.yaw.aim_cm, state.pitch.aim_cm];
    let mut k = known.lock().ok()?;
    let u = k.entry(unit.to_owned()).or_default();
    (u.aim_cm != Some(aim)).then(|| {
        u.aim_cm = Some(aim);
        *u
    })
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn only_gain_names_are_parameters() {
        assert_eq!(
            parse_name("laser/gm6/yaw/kp"),
            Some(("gm6", Named::Gain(Axis::Yaw, "kp")))
        );
        assert_eq!(
            parse_name("laser/gm6/aim/y_cm"),
            Some(("gm6", Named::Aim(Axis::Pitch)))
        );
        for bad in [
            "laser/gm6/yaw/kq",
            "laser/gm6/roll/kp",
            "laser/gm6/yaw/kp/x",
            "lasers/gm6/yaw/kp",
            "laser/gm6",
            "laser/gm6/aim/z_cm",
            "laser//yaw/kp",
        ] {
            assert_eq!(parse_name(bad), None, "{bad}");
        }
    }
}
