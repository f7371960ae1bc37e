//! The twin's commands as Foxglove services: each request is the bus's
//! own payload, sent with its author; the reply is the twin's.

use anyhow::Result;
use foxglove::Schema;
use foxglove::websocket::service::{Request as ServiceRequest, Service, ServiceSchema};
use laser_bus::{Command, Keys};
use laser_kit::connect::BusArgs;

use super::{author, request_reply};

/// The twin's commands served as Foxglove services, with the schemas of
/// their request and reply: `laser/<unit>/cmd/<name>`.
const SERVICES: [(Command, &str, &str, &str); 6] = [
    (Command::Step, "step", "laser.StepRequest", "laser.AimReply"),
    (Command::Aim, "aim", "laser.AimRequest", "laser.AimReply"),
    (Command::Run, "run", "laser.RunRequest", "laser.RunReply"),
    (
        Command::Excite,
        "excite",
        "laser.ExciteRequest",
        "laser.ExciteReply",
    ),
    (
        Command::Tune,
        "tune",
        "laser.TuneRequest",
        "laser.TuneReply",
    ),
    (
        Command::Lock,
        "lock",
        "laser.LockRequest",
        "laser.LockReply",
    ),
];

/// The schema the bus names `name`, for Foxglove.
fn named_schema(name: &str) -> Option<Schema> {
    laser_bus::schema::all()
        .into_iter()
        .find(|s| s.name == name)
        .map(|s| Schema::new(s.name, "jsonschema", s.json.into_bytes()))
}

/// The services of `unit`: each request, the bus's own payload, goes to
/// the twin's command with its author; the twin's reply (accepted or
/// refused) is the response; no reply is a failed call.
pub(super) fn services(
    unit: &str,
    session: &zenoh::Session,
    bus: &BusArgs,
) -> Result<Vec<Service>> {
    let keys = Keys::new(unit)?;
    let mut out = Vec::new();
    for (command, name, request, reply) in SERVICES {
        let mut schema = ServiceSchema::new(format!("laser/{unit}/cmd/{name}"));
        if let Some(s) = named_schema(request) {
            schema = schema.with_request("json", s);
        }
        if let Some(s) = named_schema(reply) {
            schema = schema.with_response("json", s);
        }
        let session = session.clone();
        let key = keys.cmd(command);
        let bus = bus.clone();
        out.push(
            Service::builder(format!("laser/{unit}/cmd/{name}"), schema).async_handler_fn(
                move |req: ServiceRequest| {
                    let (session, key) = (session.clone(), key.clone());
                    let who = author(&bus, req.client_id());
                    async move { call(&session, &key, req.payload(), &who).await }
                },
            ),
        );
    }
    Ok(out)
}

/// One command to the twin: the request with its author, the reply's
/// bytes.
async fn call(
    session: &zenoh::Session,
    key: &str,
    payload: &[u8],
    who: &laser_bus::lock::Who,
) -> Result<Vec<u8>, String> {
    let text = if payload.iter().all(u8::is_ascii_whitespace) {
        "{}"
    } else {
        std::str::from_utf8(payload).map_err(|_| "the request is not UTF-8 JSON".to_owned())?
    };
    let mut request: serde_json::Value =
        serde_json::from_str(text).map_err(|e| format!("the request is not JSON: {e}"))?;
    let Some(map) = request.as_object_mut() else {
        return Err("the request must be a JSON object".to_owned());
    };
    map.insert("by".into(), serde_json::json!(who));
    request_reply(session, &who.command_key(key), &request).await
}
