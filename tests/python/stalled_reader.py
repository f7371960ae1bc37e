"""A Zenoh session that stops reading, as a careless or hostile watcher
would: it subscribes to everything under laser/ and its callback never
returns once the first sample came, so that the session reads nothing
more while its keepalives go on (and its small receive buffer fills at
once). Optionally it then keeps asking KEY, whose replies it never reads.
Prints `stalled` when its reading stopped, `asked N` after each 50 gets,
and waits until it is killed.

usage: stalled_reader.py ENDPOINT MODE [USER PASSWORD_FILE] [--ask KEY]
"""

import json
import pathlib
import sys
import threading
import time

import zenoh


def main() -> None:
    args = sys.argv[1:]
    ask = None
    if "--ask" in args:
        i = args.index("--ask")
        ask = args[i + 1]
        del args[i : i + 2]
    endpoint, mode = args[0], args[1]
    conf = zenoh.Config()
    conf.insert_json5("mode", json.dumps(mode))
    conf.insert_json5("connect/endpoints", json.dumps([endpoint + "#so_rcvbuf=4096"]))
    conf.insert_json5("listen/endpoints", "[]")
    conf.insert_json5("scouting/multicast/enabled", "false")
    if len(args) >= 4:
        password = pathlib.Path(args[3]).read_text().splitlines()[0]
        conf.insert_json5("transport/auth/usrpwd", json.dumps({"user": args[2], "password": password}))
    session = zenoh.open(conf)
    stalled = threading.Event()

    def never_returns(_sample) -> None:
        if not stalled.is_set():
            stalled.set()
            print("stalled", flush=True)
        threading.Event().wait()

    _sub = session.declare_subscriber("laser/**", never_returns)
    stalled.wait()
    pending = []
    n = 0
    while True:
        if ask is None:
            time.sleep(3600)
            continue
        # Replies nobody reads: each waits in the router for this session.
        pending.append(session.get(ask, timeout=60.0))
        n += 1
        if n % 50 == 0:
            print(f"asked {n}", flush=True)
        time.sleep(0.05)


if __name__ == "__main__":
    main()
