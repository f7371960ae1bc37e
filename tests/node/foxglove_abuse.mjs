// Bad input to `laser foxglove`, as a careless or hostile client sends it:
//
//   node foxglove_abuse.mjs URL UNIT
//
// Text that is not JSON, binary junk, unknown operations, a subscription
// to a channel that does not exist, parameters of the wrong shape, a
// service call to no service; then 200 connections opened and dropped at
// once. Last, a well-behaved client must still get the server's info and
// a state. Prints one JSON object: the statuses the server answered with,
// how many reconnects were made, whether the last client got a state.

import foxglove from "@foxglove/ws-protocol";
import WebSocket from "ws";

const { FoxgloveClient } = foxglove;
const [url, unit] = process.argv.slice(2);
const out = { statuses: [], reconnects: 0, alive: false, closed_by_server: 0 };
const PROTOCOLS = ["foxglove.sdk.v1", FoxgloveClient.SUPPORTED_SUBPROTOCOL];

const deadline = setTimeout(() => {
  out.error = "the whole exchange took over 90 s";
  console.log(JSON.stringify(out));
  process.exit(1);
}, 90000);

function open() {
  return new Promise((resolve, reject) => {
    const ws = new WebSocket(url, PROTOCOLS);
    ws.on("open", () => resolve(ws));
    ws.on("error", reject);
  });
}

// 1. Junk on one connection; what the server says back is kept.
const junk = await open();
junk.on("message", (data, binary) => {
  if (binary) return;
  try {
    const m = JSON.parse(data.toString());
    if (m.op === "status") out.statuses.push(m.message);
  } catch {}
});
junk.on("close", () => (out.closed_by_server += 1));
const sends = [
  "not json at all",
  "{\"op\": \"nothing-like-this\"}",
  "{\"op\": \"subscribe\", \"subscriptions\": [{\"id\": 1, \"channelId\": 999999}]}",
  "{\"op\": \"subscribe\", \"subscriptions\": \"all of them\"}",
  "{\"op\": \"setParameters\", \"parameters\": [{\"name\": \"laser/" + unit + "/yaw/kp\", \"value\": [1, 2]}], \"id\": \"x\"}",
  "{\"op\": \"getParameters\", \"parameterNames\": [\"laser/nobody/yaw/kp\"], \"id\": \"y\"}",
  "{\"op\": \"unsubscribe\", \"subscriptionIds\": [424242]}",
];
for (const s of sends) junk.send(s);
junk.send(Buffer.from([0x02, 0xff, 0xff, 0xff, 0xff, 0x00]));
junk.send(Buffer.from([0x77]));
await new Promise((r) => setTimeout(r, 1000));
try {
  junk.close();
} catch {}

// 2. Two hundred connections, opened and dropped at once.
const many = [];
for (let i = 0; i < 200; i++) {
  many.push(
    open()
      .then((ws) => {
        out.reconnects += 1;
        ws.terminate();
      })
      .catch(() => {}),
  );
}
await Promise.all(many);

// 3. A well-behaved client still gets the info and a state.
const ws = new WebSocket(url, PROTOCOLS);
const c = new FoxgloveClient({ ws });
const topic = `/laser/${unit}/twin/state`;
await new Promise((resolve) => {
  c.on("advertise", (list) => {
    const ch = list.find((x) => x.topic === topic);
    if (!ch) return;
    const sub = c.subscribe(ch.id);
    c.on("message", (m) => {
      if (m.subscriptionId !== sub) return;
      JSON.parse(new TextDecoder().decode(m.data));
      out.alive = true;
      resolve();
    });
  });
});
clearTimeout(deadline);
console.log(JSON.stringify(out));
c.close();
process.exit(0);
