"""Reads a recording with Python's mcap, as a user would: the schemas,
the JSON payloads, the protobuf ones (the 3D scene of `laser record
--scene`, with mcap's protobuf decoder and the schema in the file), the
metadata. A file cut short is read with the
non-seeking reader up to its break. Prints one JSON object.

usage: mcap_check.py FILE
"""

import json
import sys

from mcap.reader import NonSeekingReader, make_reader
from mcap_protobuf.decoder import DecoderFactory

MAGIC = b"\x89MCAP0\r\n"


def main() -> None:
    path = sys.argv[1]
    out = {"topics": {}, "decoded": 0, "decoded_protobuf": 0, "complete": True,
           "metadata": [], "error": None}
    protobuf = DecoderFactory()
    with open(path, "rb") as f:
        f.seek(-8, 2)
        finished = f.read(8) == MAGIC
        f.seek(0)
        if finished:
            reader = make_reader(f)
            messages = reader.iter_messages()
            metadata = reader.iter_metadata()
        else:  # cut short: no footer, read linearly up to the break
            out["complete"] = False
            reader = NonSeekingReader(f)
            # In file order: sorting by log time would need the whole file.
            messages = reader.iter_messages(log_time_order=False)
            metadata = []
        try:
            for schema, channel, message in messages:
                t = out["topics"].setdefault(channel.topic, {
                    "schema": schema.name if schema else None,
                    "schema_encoding": schema.encoding if schema else None,
                    "schema_has_properties": bool(
                        schema and schema.encoding == "jsonschema"
                        and "properties" in json.loads(schema.data)),
                    "encoding": channel.message_encoding,
                    "count": 0,
                    "first_seq": None,
                })
                t["count"] += 1
                if channel.message_encoding == "json":
                    payload = json.loads(message.data)
                    out["decoded"] += 1
                    if t["first_seq"] is None and "seq" in payload:
                        t["first_seq"] = payload["seq"]
                elif channel.message_encoding == "protobuf":
                    decoded = protobuf.decoder_for("protobuf", schema)(message.data)
                    out["decoded_protobuf"] += 1
                    t.setdefault("first", type(decoded).__name__)
                    if hasattr(decoded, "entities") and "first_entity" not in t:
                        t["first_entity"] = decoded.entities[0].id
        except Exception as e:  # the break of a truncated file
            out["complete"] = False
            out["error"] = f"{type(e).__name__}: {e}"
        for m in metadata:
            out["metadata"].append(m.name)
    print(json.dumps(out))


if __name__ == "__main__":
    main()
