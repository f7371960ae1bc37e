// The camera as Foxglove's Image panel takes it from `laser foxglove`:
//
//   node foxglove_camera.mjs URL UNIT
//
// Subscribes to the unit's camera image and its annotations, waits for one
// message of each, and prints one JSON object: each channel's encoding and
// schema name and the first message's bytes (hex), for the test to decode
// with the SDK's own types. Unsubscribes before it leaves.

import foxglove from "@foxglove/ws-protocol";
import WebSocket from "ws";

const { FoxgloveClient } = foxglove;
const [url, unit] = process.argv.slice(2);
const PROTOCOLS = ["foxglove.sdk.v1", FoxgloveClient.SUPPORTED_SUBPROTOCOL];
const wanted = [`/laser/${unit}/camera/image`, `/laser/${unit}/camera/annotations`];
const out = { channels: {}, messages: {} };

const deadline = setTimeout(() => {
  out.error = "no image and annotations within 60 s";
  console.log(JSON.stringify(out));
  process.exit(1);
}, 60000);

const ws = new WebSocket(url, PROTOCOLS);
const c = new FoxgloveClient({ ws });
const subs = new Map();
c.on("advertise", (channels) => {
  for (const ch of channels) {
    if (!wanted.includes(ch.topic) || out.channels[ch.topic]) continue;
    out.channels[ch.topic] = { encoding: ch.encoding, schemaName: ch.schemaName };
    subs.set(c.subscribe(ch.id), ch.topic);
  }
});
c.on("message", (m) => {
  const topic = subs.get(m.subscriptionId);
  if (!topic || out.messages[topic]) return;
  out.messages[topic] = Buffer.from(m.data.buffer, m.data.byteOffset, m.data.byteLength).toString("hex");
  if (wanted.every((t) => out.messages[t])) {
    for (const id of subs.keys()) c.unsubscribe(id);
    clearTimeout(deadline);
    setTimeout(() => {
      ws.close();
      console.log(JSON.stringify(out));
      process.exit(0);
    }, 500);
  }
});
