"""Writes telemetry as another lab's tool would: an MCAP file made with
Python's `mcap` writer, its own topic names (`/rig/hw/amp/yaw`,
`/rig/hw/camera`), JSON messages in the documented payloads, no schemas.

usage: write_foreign_mcap.py TELEMETRY.jsonl OUT.mcap
Each input line is {"topic": "hw/amp/yaw" | "hw/camera", "t_s": .., ...payload}.
"""

import json
import sys

from mcap.writer import Writer


def main() -> None:
    src, out = sys.argv[1], sys.argv[2]
    with open(out, "wb") as f:
        w = Writer(f)
        w.start(profile="", library="a lab's own recorder")
        channels = {}
        for line in open(src):
            m = json.loads(line)
            topic = "/rig/" + m.pop("topic")
            if topic not in channels:
                channels[topic] = w.register_channel(topic=topic, message_encoding="json", schema_id=0)
            ns = int(round(m["t_s"] * 1e9))
            w.add_message(channel_id=channels[topic], log_time=ns, publish_time=ns, data=json.dumps(m).encode())
        w.finish()


if __name__ == "__main__":
    main()
