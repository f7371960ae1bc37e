// Talks to `laser foxglove` with Foxglove's own client library for its
// WebSocket protocol (@foxglove/ws-protocol), as Foxglove would:
//
//   node foxglove_client.mjs URL UNIT
//
// Two clients: A subscribes to the unit's state and reads its gains, sets
// yaw's Kp to 0.04 (applied), then to 50 (which the guard refuses); B
// subscribes to the same parameter and sees A's change. Prints one JSON
// object with what each saw, then exits.

import foxglove from "@foxglove/ws-protocol";
import WebSocket from "ws";

const { FoxgloveClient } = foxglove;

const [url, unit] = process.argv.slice(2);
const kp = `laser/${unit}/yaw/kp`;
const STATES = 40;
const out = { protocol: null, capabilities: null, channels: [], states: 0, bad_json: 0, t_s: [], log_ns: [] };

function client() {
  // The SDK's server speaks `foxglove.sdk.v1`; the library's default name
  // is the older `foxglove.websocket.v1`: offer both.
  const ws = new WebSocket(url, ["foxglove.sdk.v1", FoxgloveClient.SUPPORTED_SUBPROTOCOL]);
  const c = new FoxgloveClient({ ws });
  return { ws, c };
}

function waitFor(emitter, event, pred, ms, what) {
  return new Promise((resolve, reject) => {
    const t = setTimeout(() => reject(new Error(`timed out waiting for ${what}`)), ms);
    const on = (m) => {
      if (pred(m)) {
        clearTimeout(t);
        emitter.off(event, on);
        resolve(m);
      }
    };
    emitter.on(event, on);
  });
}

const deadline = setTimeout(() => {
  out.error = "the whole exchange took over 60 s";
  console.log(JSON.stringify(out));
  process.exit(1);
}, 60000);

const a = client();
const b = client();
const statuses = [];
a.c.on("status", (s) => statuses.push(s));
a.c.on("error", (e) => (out.error_a = String(e)));
b.c.on("error", (e) => (out.error_b = String(e)));

// Listen for the channels before anything else: the server advertises
// those it has right after its info.
const stateTopic = `/laser/${unit}/twin/state`;
let channels = [];
const seenState = new Promise((resolve) => {
  a.c.on("advertise", (list) => {
    channels = channels.concat(list);
    if (channels.some((ch) => ch.topic === stateTopic)) resolve();
  });
});
let services = [];
a.c.on("advertiseServices", (list) => (services = services.concat(list)));
const info = await waitFor(a.c, "serverInfo", () => true, 20000, "serverInfo");
out.protocol = a.ws.protocol;
out.capabilities = info.capabilities;
await Promise.race([seenState, new Promise((_, j) => setTimeout(() => j(new Error("no state channel")), 20000))]);
const state = channels.find((ch) => ch.topic === stateTopic);
out.channels = channels.map((ch) => ch.topic);
out.state_channel = { encoding: state.encoding, schemaName: state.schemaName, schemaEncoding: state.schemaEncoding, schemaHasProperties: JSON.parse(state.schema).properties !== undefined };
const sub = a.c.subscribe(state.id);
await new Promise((resolve) => {
  a.c.on("message", (m) => {
    if (m.subscriptionId !== sub) return;
    try {
      const s = JSON.parse(new TextDecoder().decode(m.data));
      out.states += 1;
      out.t_s.push(s.t_s);
      out.log_ns.push(m.timestamp.toString());
    } catch {
      out.bad_json += 1;
    }
    if (out.states >= STATES) resolve();
  });
});
a.c.unsubscribe(sub);

// The unit in 3D: its frames and its scene, as Foxglove's own schemas.
const tf = channels.find((ch) => ch.topic === `/laser/${unit}/scene/tf`);
const scene = channels.find((ch) => ch.topic === `/laser/${unit}/scene`);
out.scene_channels = [tf, scene].filter(Boolean).map((ch) => ({ topic: ch.topic, encoding: ch.encoding, schemaName: ch.schemaName }));
if (tf) {
  const tfSub = a.c.subscribe(tf.id);
  const m = await waitFor(a.c, "message", (m) => m.subscriptionId === tfSub, 15000, "a frame transform");
  out.tf_bytes = m.data.byteLength;
  a.c.unsubscribe(tfSub);
}

// The gains, as parameters.
a.c.getParameters([], "all");
const all = await waitFor(a.c, "parameterValues", (m) => m.id === "all", 10000, "the parameters");
out.parameters = Object.fromEntries(all.parameters.map((p) => [p.name, p.value]));

// B watches Kp; A sets it.
b.c.subscribeParameterUpdates([kp]);
const bSaw = waitFor(b.c, "parameterValues", (m) => m.parameters.some((p) => p.name === kp && p.value === 0.04), 15000, "B to see the change");
a.c.setParameters([{ name: kp, value: 0.04 }], "set");
const set = await waitFor(a.c, "parameterValues", (m) => m.id === "set", 15000, "the set's answer");
out.set = set.parameters;
try {
  await bSaw;
  out.b_saw_change = true;
} catch {
  out.b_saw_change = false;
}

// An unsafe Kp: refused by the guard, the value unchanged, a warning.
a.c.setParameters([{ name: kp, value: 50 }], "unsafe");
const unsafe = await waitFor(a.c, "parameterValues", (m) => m.id === "unsafe", 15000, "the refusal");
out.unsafe = unsafe.parameters;
// The aim point is a parameter too.
a.c.setParameters([{ name: `laser/${unit}/aim/x_cm`, value: 16 }], "aim");
const aim = await waitFor(a.c, "parameterValues", (m) => m.id === "aim", 15000, "the aim's answer");
out.aim = aim.parameters;
// A name that is no parameter, and a value of the wrong type.
a.c.setParameters([{ name: `laser/${unit}/yaw/kq`, value: 1 }, { name: kp, value: "fast" }], "bad");
const bad = await waitFor(a.c, "parameterValues", (m) => m.id === "bad", 15000, "the bad set's answer");
out.bad = bad.parameters;
// The step service: the bus's own request, the twin's reply; then a
// request that is not JSON.
out.services = services.map((sv) => sv.name);
const step = services.find((sv) => sv.name === `laser/${unit}/cmd/step`);
if (step) {
  const enc = new TextEncoder();
  a.c.sendServiceCallRequest({ serviceId: step.id, callId: 1, encoding: "json", data: enc.encode(JSON.stringify({ axis: "yaw", step_cm: 0.5 })) });
  const r = await waitFor(a.c, "serviceCallResponse", (m) => m.callId === 1, 15000, "the step's reply");
  out.step_reply = JSON.parse(new TextDecoder().decode(r.data));
  a.c.sendServiceCallRequest({ serviceId: step.id, callId: 2, encoding: "json", data: enc.encode("{nope") });
  const f = await waitFor(a.c, "serviceCallFailure", (m) => m.callId === 2, 15000, "the bad call's failure");
  out.step_bad = f.message;
}
await new Promise((r) => setTimeout(r, 300));
out.statuses = statuses.map((s) => ({ level: s.level, message: s.message }));
clearTimeout(deadline);
console.log(JSON.stringify(out));
a.c.close();
b.c.close();
process.exit(0);
