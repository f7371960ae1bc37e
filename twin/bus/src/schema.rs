//! JSON Schemas of the published payloads, generated from their types, so
//! that recordings and other tools can describe every field.

use schemars::JsonSchema;
use schemars::generate::SchemaSettings;

use super::hw::{
    BridgeStatus, ControllerDatagram, HwAimReply, HwAmp, HwCamera, HwControllerAim,
    HwControllerGains, HwEvent, HwGains, HwGainsReply, Residual,
};
use super::keys::ROOT;
use super::messages::{
    AimReply, AimRequest, ErrorReply, GainsReply, GainsRequest, ParamsReply, ParamsRequest,
    RunReply, RunRequest, StateMsg, StepRequest, TuneRequest, TwinInfo,
};
use twin::model::Analysis;

/// The schema of one payload type.
#[derive(Debug, Clone, PartialEq)]
pub struct Schema {
    /// Name of the type, as recordings name the schema (`laser.TwinState`).
    pub name: &'static str,
    /// The JSON Schema, as JSON text.
    pub json: String,
}

/// Subschemas are written in place, without `$ref`, so that simple
/// readers (plotting tools) see every field where it is.
fn schema<T: JsonSchema>(name: &'static str) -> Schema {
    let generator = SchemaSettings::draft2020_12()
        .with(|s| s.inline_subschemas = true)
        .into_generator();
    let json = serde_json::to_string_pretty(&generator.into_root_schema_for::<T>())
        .unwrap_or_else(|e| format!("{{\"description\": \"schema unavailable: {e}\"}}"));
    Schema { name, json }
}

/// The published payloads: (key below `laser/<unit>/`, schema).
#[must_use]
pub fn published() -> Vec<(&'static str, Schema)> {
    vec![
        ("twin/state", schema::<StateMsg>("laser.TwinState")),
        ("twin/info", schema::<TwinInfo>("laser.TwinInfo")),
        ("twin/analysis/<axis>", schema::<Analysis>("laser.Analysis")),
        (
            "twin/excite",
            schema::<super::excite::ExciteMsg>("laser.Excite"),
        ),
        (
            "twin/frf/<axis>",
            schema::<super::frf::FrfResult>("laser.Frf"),
        ),
        ("twin/lock", schema::<super::lock::LockMsg>("laser.Lock")),
        (
            "twin/changes",
            schema::<super::lock::Change>("laser.Change"),
        ),
        ("hw/changes", schema::<super::lock::Change>("laser.Change")),
        ("hw/amp/<axis>", schema::<HwAmp>("laser.HwAmp")),
        ("hw/camera", schema::<HwCamera>("laser.HwCamera")),
        (
            "hw/camera/status",
            schema::<super::hw::HwCameraStatus>("laser.HwCameraStatus"),
        ),
        (
            "hw/camera/preview",
            schema::<super::hw::HwCameraPreview>("laser.HwCameraPreview"),
        ),
        (
            "hw/camera/truth",
            schema::<super::hw::HwCameraTruth>("laser.HwCameraTruth"),
        ),
        ("hw/imu", schema::<super::hw::HwImu>("laser.HwImu")),
        (
            "bridge/status",
            schema::<BridgeStatus>("laser.BridgeStatus"),
        ),
        ("bridge/residual", schema::<Residual>("laser.Residual")),
        ("hw/gains", schema::<HwGains>("laser.HwGains")),
        ("hw/events", schema::<HwEvent>("laser.HwEvent")),
        (
            "hw/controller/gains",
            schema::<HwControllerGains>("laser.HwControllerGains"),
        ),
        (
            "hw/controller/aim",
            schema::<HwControllerAim>("laser.HwControllerAim"),
        ),
    ]
}

/// Every payload of the bus, published ones first, then the requests and
/// replies of the commands.
#[must_use]
pub fn all() -> Vec<Schema> {
    let mut out: Vec<Schema> = published().into_iter().map(|(_, s)| s).collect();
    out.extend([
        schema::<GainsRequest>("laser.GainsRequest"),
        schema::<GainsReply>("laser.GainsReply"),
        schema::<AimRequest>("laser.AimRequest"),
        schema::<StepRequest>("laser.StepRequest"),
        schema::<AimReply>("laser.AimReply"),
        schema::<RunRequest>("laser.RunRequest"),
        schema::<RunReply>("laser.RunReply"),
        schema::<ParamsRequest>("laser.ParamsRequest"),
        schema::<ParamsReply>("laser.ParamsReply"),
        schema::<ErrorReply>("laser.ErrorReply"),
        schema::<TuneRequest>("laser.TuneRequest"),
        schema::<super::messages::BaseRequest>("laser.BaseRequest"),
        schema::<super::messages::BaseReply>("laser.BaseReply"),
        schema::<twin::tune::Tuned>("laser.TuneReply"),
        schema::<super::excite::ExciteRequest>("laser.ExciteRequest"),
        schema::<super::excite::ExciteReply>("laser.ExciteReply"),
        schema::<super::lock::LockRequest>("laser.LockRequest"),
        schema::<super::lock::LockReply>("laser.LockReply"),
        schema::<HwGainsReply>("laser.HwGainsReply"),
        schema::<HwAimReply>("laser.HwAimReply"),
        // The bridge refuses with the same object as the twin.
        schema::<ErrorReply>("laser.HwRefusal"),
        schema::<ControllerDatagram>("laser.ControllerDatagram"),
    ]);
    out
}

/// The schema of what is published on `key`, if the key is one of ours.
#[must_use]
pub fn for_key(key: &str) -> Option<Schema> {
    let mut chunks = key.split('/');
    if chunks.next() != Some(ROOT) {
        return None;
    }
    let _unit = chunks.next()?;
    let rest: Vec<&str> = chunks.collect();
    match rest.as_slice() {
        ["twin", "state"] => Some(schema::<StateMsg>("laser.TwinState")),
        ["twin", "info"] => Some(schema::<TwinInfo>("laser.TwinInfo")),
        ["twin", "excite"] => Some(schema::<super::excite::ExciteMsg>("laser.Excite")),
        ["twin", "lock"] => Some(schema::<super::lock::LockMsg>("laser.Lock")),
        ["twin" | "hw", "changes"] => Some(schema::<super::lock::Change>("laser.Change")),
        ["twin", "frf", axis] if axis.parse::<twin::Axis>().is_ok() => {
            Some(schema::<super::frf::FrfResult>("laser.Frf"))
        }
        ["twin", "analysis", axis] if axis.parse::<twin::Axis>().is_ok() => {
            Some(schema::<Analysis>("laser.Analysis"))
        }
        ["hw", "amp", axis] if axis.parse::<twin::Axis>().is_ok() => {
            Some(schema::<HwAmp>("laser.HwAmp"))
        }
        ["hw", "camera"] => Some(schema::<HwCamera>("laser.HwCamera")),
        ["hw", "camera", "status"] => {
            Some(schema::<super::hw::HwCameraStatus>("laser.HwCameraStatus"))
        }
        ["hw", "camera", "preview"] => Some(schema::<super::hw::HwCameraPreview>(
            "laser.HwCameraPreview",
        )),
        ["hw", "camera", "truth"] => {
            Some(schema::<super::hw::HwCameraTruth>("laser.HwCameraTruth"))
        }
        ["hw", "imu"] => Some(schema::<super::hw::HwImu>("laser.HwImu")),
        ["bridge", "status"] => Some(schema::<BridgeStatus>("laser.BridgeStatus")),
        ["bridge", "residual"] => Some(schema::<Residual>("laser.Residual")),
        ["hw", "gains"] => Some(schema::<HwGains>("laser.HwGains")),
        ["hw", "events"] => Some(schema::<HwEvent>("laser.HwEvent")),
        ["hw", "controller", "gains"] => {
            Some(schema::<HwControllerGains>("laser.HwControllerGains"))
        }
        ["hw", "controller", "aim"] => Some(schema::<HwControllerAim>("laser.HwControllerAim")),
        _ => None,
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn state_schema_describes_every_axis_field() {
        let s = for_key("laser/gm6/twin/state").expect("our key");
        assert_eq!(s.name, "laser.TwinState");
        let v: serde_json::Value = serde_json::from_str(&s.json).expect("JSON");
        let text = v.to_string();
        for field in ["seq", "t_s", "error_px", "on_screen", "v_pwm", "current_a"] {
            assert!(text.contains(&format!("\"{field}\"")), "{field} missing");
        }
    }

    #[test]
    fn keys_that_are_not_ours_have_no_schema() {
        assert!(for_key("laser/gm6/twin/analysis/yaw").is_some());
        assert!(for_key("laser/gm6/twin/analysis/roll").is_none());
        assert!(for_key("other/gm6/twin/state").is_none());
        assert!(for_key("laser/gm6/twin/state/x").is_none());
    }
}
