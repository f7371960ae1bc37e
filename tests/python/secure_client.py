"""Python clients of the secured bus, as a lab user would write them with
eclipse-zenoh and the shipped client configurations: a guest watches, an
operator commands, and the router's policy decides. Prints one line per
check and exits non-zero on the first that fails.

usage: secure_client.py ENDPOINT UNIT CONFIG_DIR
"""

import json
import pathlib
import sys
import time

import zenoh


def config(config_dir: pathlib.Path, role: str, endpoint: str) -> zenoh.Config:
    conf = zenoh.Config.from_json5((config_dir / f"client-{role}.json5").read_text())
    conf.insert_json5("connect/endpoints", json.dumps([endpoint]))
    return conf


def open_retrying(conf: zenoh.Config) -> zenoh.Session:
    deadline = time.monotonic() + 20
    while True:
        try:
            return zenoh.open(conf)
        except zenoh.ZError:
            if time.monotonic() > deadline:
                raise
            time.sleep(0.1)


def replies(session: zenoh.Session, key: str, payload: str | None = None) -> list:
    got = session.get(key, payload=payload, timeout=10.0)
    return [json.loads(r.ok.payload.to_string()) for r in got if r.ok is not None]


def check(ok: bool, what: str) -> None:
    if not ok:
        print(f"FAILED: {what}")
        sys.exit(1)
    print(what)


def main() -> None:
    endpoint, unit, config_dir = sys.argv[1], sys.argv[2], pathlib.Path(sys.argv[3])
    prefix = f"laser/{unit}"
    guest = open_retrying(config(config_dir, "guest", endpoint))
    operator = open_retrying(config(config_dir, "operator", endpoint))
    deadline = time.monotonic() + 20
    while not list(guest.liveliness().get(f"{prefix}/alive/twin", timeout=1.0)):
        check(time.monotonic() < deadline, "the twin comes alive")
        time.sleep(0.1)

    sub = guest.declare_subscriber(f"{prefix}/twin/state")
    state = json.loads(sub.recv().payload.to_string())
    check(isinstance(state.get("seq"), int), "guest receives state")

    by = {"name": "py-operator", "id": "zenoh:operator", "from": "python"}
    ok = replies(operator, f"{prefix}/twin/cmd/gains", json.dumps({"axis": "pitch", "kp": 0.03, "by": by}))
    check(len(ok) == 1 and ok[0]["ok"] is True, "operator kp applied")

    got = replies(guest, f"{prefix}/twin/cmd/gains", json.dumps({"axis": "pitch", "kp": 0.01}))
    check(got == [], "guest command: no reply")
    info = replies(guest, f"{prefix}/twin/info")
    check(len(info) == 1 and info[0]["config"]["pitch"]["gains"]["kp"] == 0.03, "guest sees kp unchanged by its command")
    lock = replies(guest, f"{prefix}/twin/lock")
    check(len(lock) == 1 and lock[0]["holder"]["name"] == "py-operator", "guest sees who holds the lock")

    watcher = operator.declare_subscriber(f"{prefix}/twin/state")
    for _ in range(20):
        guest.put(f"{prefix}/twin/state", json.dumps({"seq": 999999999, "fake": True}))
        time.sleep(0.02)
    seen = [json.loads(watcher.recv().payload.to_string()) for _ in range(200)]
    check(all("fake" not in s for s in seen), "guest fake state: not delivered")

    wrong = config(config_dir, "operator", endpoint)
    wrong.insert_json5("transport/auth/usrpwd/password", '"not-the-password"')
    try:
        zenoh.open(wrong).close()
        refused = False
    except zenoh.ZError:
        refused = True
    check(refused, "wrong password: refused")
    guest.close()
    operator.close()


if __name__ == "__main__":
    main()
