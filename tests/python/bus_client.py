"""A Python client of the twin's bus, as a user would write one with
eclipse-zenoh: subscribe to the state, send a gains command, read the
analysis, meet refusals and act on their kind (another author's lock, a
bad value, an unreadable request), run a short excitation and follow it on
twin/excite. Prints what it saw as one JSON object.

Every payload is checked against the JSON Schema the project publishes
for it (docs/schemas).

usage: bus_client.py ENDPOINT UNIT SCHEMA_DIR
"""

import json
import pathlib
import sys
import time

import jsonschema
import zenoh


def validator(schema_dir: pathlib.Path, name: str):
    schema = json.loads((schema_dir / f"laser.{name}.json").read_text())
    return jsonschema.Draft202012Validator(schema).validate


def recv(sub, what: str, timeout_s: float = 30.0):
    """The next sample, or a clear failure after `timeout_s`."""
    deadline = time.monotonic() + timeout_s
    while True:
        sample = sub.try_recv()
        if sample is not None:
            return sample
        if time.monotonic() > deadline:
            sys.exit(f"no {what} in {timeout_s} s")
        time.sleep(0.002)


def command(session, key: str, request: dict, by: dict | None = None, attempts: int = 5) -> dict:
    """The reply to a command. A busy twin applied nothing, so the same
    request is sent again a little later; other refusals are the caller's."""
    payload = dict(request, by=by) if by else request
    for attempt in range(attempts):
        replies = [json.loads(r.ok.payload.to_string()) for r in session.get(key, payload=json.dumps(payload), timeout=10.0) if r.ok]
        if not replies:
            sys.exit(f"no reply on {key} to {payload}")
        reply = replies[0]
        if reply["ok"] or reply["kind"] != "busy":
            return reply
        time.sleep(0.2 * (attempt + 1))
    return reply


def next_step(reply: dict) -> str:
    """What a client does about a reply, by its kind, not its words."""
    if reply["ok"]:
        return "done"
    match reply["kind"]:
        case "locked":
            return f"wait for {reply['holder']['name']}"
        case "invalid_value":
            return f"fix {reply['field']}"
        case "bad_request":
            return "fix the request"
        case "diverged":
            return "reset"
        case other:
            return f"give up ({other})"


def main() -> None:
    endpoint, unit, schema_dir = sys.argv[1], sys.argv[2], pathlib.Path(sys.argv[3])
    check = {n: validator(schema_dir, n) for n in ["TwinState", "TwinInfo", "Analysis", "GainsReply", "ErrorReply", "Excite", "ExciteReply"]}
    prefix = f"laser/{unit}"
    conf = zenoh.Config()
    conf.insert_json5("mode", '"client"')
    conf.insert_json5("connect/endpoints", json.dumps([endpoint]))
    conf.insert_json5("scouting/multicast/enabled", "false")
    out = {}
    with zenoh.open(conf) as session:
        alive = list(session.liveliness().get(f"{prefix}/alive/twin", timeout=10.0))
        out["alive"] = [str(r.ok.key_expr) for r in alive if r.ok is not None]

        sub = session.declare_subscriber(f"{prefix}/twin/state")
        states = [json.loads(recv(sub, "state").payload.to_string()) for _ in range(50)]
        for s in states:
            check["TwinState"](s)
        out["seq"] = [s["seq"] for s in states]
        out["t_s"] = [s["t_s"] for s in states]
        out["last_state"] = states[-1]
        out["state_encoding"] = str(recv(sub, "state").encoding)

        request = json.dumps({"axis": "pitch", "kp": 0.03})
        replies = list(session.get(f"{prefix}/twin/cmd/gains", payload=request, timeout=10.0))
        out["gains_reply"] = [json.loads(r.ok.payload.to_string()) for r in replies if r.ok]
        bad = list(session.get(f"{prefix}/twin/cmd/gains", payload='{"axis": "pitch", "kp": -1}', timeout=10.0))
        out["bad_reply"] = [json.loads(r.ok.payload.to_string()) for r in bad if r.ok]

        # Refusals by kind: Ann holds the lock, Bob is refused and waits;
        # Ann's own bad requests are hers to fix.
        ann = {"name": "Ann", "id": "python:ann", "from": "python"}
        bob = {"name": "Bob", "id": "python:bob", "from": "python"}
        cmd_gains, cmd_lock = f"{prefix}/twin/cmd/gains", f"{prefix}/twin/cmd/lock"
        took = command(session, cmd_lock, {"action": "take"}, by=ann)
        if not took["ok"]:
            sys.exit(f"Ann could not take the lock: {took}")
        refusals = [
            command(session, cmd_gains, {"axis": "yaw", "kp": 0.04}, by=bob),
            command(session, cmd_gains, {"axis": "yaw", "kp": -0.5}, by=ann),
        ]
        released = command(session, cmd_lock, {"action": "release"}, by=ann)
        if not released["ok"]:
            sys.exit(f"Ann could not release the lock: {released}")
        out["bob_after_release"] = next_step(command(session, cmd_gains, {"axis": "pitch", "kp": 0.03}, by=bob))
        command(session, cmd_lock, {"action": "release"}, by=bob)
        # NaN is not JSON: nobody can read the request, nor its author.
        refusals.append(command(session, cmd_gains, {"axis": "yaw", "kp": float("nan")}))
        out["refusals"] = refusals
        out["next_steps"] = [next_step(r) for r in refusals]

        analysis = list(session.get(f"{prefix}/twin/analysis/pitch", timeout=10.0))
        out["analysis"] = [json.loads(r.ok.payload.to_string()) for r in analysis if r.ok]
        info = [json.loads(r.ok.payload.to_string()) for r in session.get(f"{prefix}/twin/info", timeout=10.0) if r.ok]
        for a in out["analysis"]:
            check["Analysis"](a)
        for r in out["gains_reply"]:
            check["GainsReply"](r)
        for r in out["bad_reply"] + refusals:
            check["ErrorReply"](r)
        for i in info:
            check["TwinInfo"](i)
        # A short excitation, followed to its end.
        excite_sub = session.declare_subscriber(f"{prefix}/twin/excite")
        request = json.dumps({"axis": "yaw", "band_hz": [2, 20], "amplitude_cm": 0.5, "periods": 1})
        started = [json.loads(r.ok.payload.to_string()) for r in session.get(f"{prefix}/twin/cmd/excite", payload=request, timeout=10.0) if r.ok]
        for r in started:
            check["ExciteReply"](r)
        out["excite_reply"] = started
        if not started:
            sys.exit(f"the excitation was not started: {request}")
        excited = []
        while True:
            m = json.loads(recv(excite_sub, "twin/excite until its end").payload.to_string())
            check["Excite"](m)
            excited.append(m)
            if not m["active"]:
                break
        out["excite_end"] = excited[-1]
        out["validated"] = len(started) + len(excited) + len(states) + len(out["analysis"]) + len(out["gains_reply"]) + len(out["bad_reply"]) + len(refusals) + len(info)
    print(json.dumps(out))


if __name__ == "__main__":
    main()
