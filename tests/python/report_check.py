"""The numbers `laser report` gives of a recording, computed again from
the file with Python's mcap and numpy, independently of the tool.

    report_check.py FILE.mcap                  prints one JSON object per unit
    report_check.py FILE.mcap --keep SUFFIX,.. --until-s S -o OUT.mcap
        writes a copy with only the topics ending in SUFFIX.., and only
        what came in the first S seconds
    report_check.py FILE.mcap --twin-unit NAME -o OUT.mcap
        writes a copy with every laser/<unit>/.. message also under
        laser/NAME/..: a fleet of two units

Per unit: the RMS and the largest pixel error of each axis over the
twin's running states (`twin/state`, `error_px`), the camera's frames,
the frames with the dot found, and the frames its counter skipped.
"""

import argparse
import json
import sys

import numpy as np
from mcap.reader import make_reader
from mcap.writer import Writer


def check(path: str) -> None:
    units = {}
    with open(path, "rb") as f:
        for _schema, channel, message in make_reader(f).iter_messages():
            parts = channel.topic.split("/", 2)
            if len(parts) < 3 or parts[0] != "laser":
                continue
            unit, rest = parts[1], parts[2]
            u = units.setdefault(unit, {"err": {"yaw": [], "pitch": []}, "frames": []})
            if rest == "twin/state":
                s = json.loads(message.data)
                if s["mode"] != "running":
                    continue
                for axis in ("yaw", "pitch"):
                    e = s[axis].get("error_px")
                    if e is not None:
                        u["err"][axis].append(e)
            elif rest == "hw/camera":
                c = json.loads(message.data)
                u["frames"].append((c["frame"], c["found"]))
    out = {}
    for unit, u in units.items():
        counters = sorted({n for n, _ in u["frames"]})
        lost = sum(b - a - 1 for a, b in zip(counters, counters[1:]))
        out[unit] = {
            "pixel_error": {
                axis: {
                    "samples": len(v),
                    "rms_px": float(np.sqrt(np.mean(np.square(v)))) if v else None,
                    "max_abs_px": float(np.max(np.abs(v))) if v else None,
                }
                for axis, v in u["err"].items()
            },
            "frames": len(u["frames"]),
            "found": sum(1 for _, found in u["frames"] if found),
            "lost": lost,
        }
    print(json.dumps(out))


def cut(path: str, keep: list, until_s: float, out: str, twin_unit=None) -> None:
    with open(path, "rb") as f, open(out, "wb") as o:
        w = Writer(o)
        w.start(profile="", library="report_check.py")
        ids = {}
        first = None
        for schema, channel, message in make_reader(f).iter_messages():
            first = message.log_time if first is None else first
            if message.log_time - first > until_s * 1e9:
                break
            if not any(channel.topic.endswith(k) for k in keep):
                continue
            topics = [channel.topic]
            parts = channel.topic.split("/", 2)
            if twin_unit and len(parts) == 3 and parts[0] == "laser":
                topics.append(f"laser/{twin_unit}/{parts[2]}")
            for topic in topics:
                if topic not in ids:
                    sid = w.register_schema(name=schema.name, encoding=schema.encoding, data=schema.data) if schema else 0
                    ids[topic] = w.register_channel(
                        topic=topic, message_encoding=channel.message_encoding, schema_id=sid
                    )
                w.add_message(
                    channel_id=ids[topic],
                    log_time=message.log_time,
                    publish_time=message.publish_time,
                    data=message.data,
                )
        w.finish()


def main() -> int:
    ap = argparse.ArgumentParser()
    ap.add_argument("file")
    ap.add_argument("--keep", default="")
    ap.add_argument("--twin-unit")
    ap.add_argument("--until-s", type=float, default=float("inf"))
    ap.add_argument("-o")
    a = ap.parse_args()
    if a.o:
        cut(a.file, a.keep.split(","), a.until_s, a.o, a.twin_unit)
    else:
        check(a.file)
    return 0


if __name__ == "__main__":
    sys.exit(main())
