// A client that stops reading, beside two that read, on `laser foxglove`:
//
//   node foxglove_stall.mjs URL UNIT STALL_S
//
// All three subscribe to every channel. The stalled one then stops reading its
// socket for STALL_S seconds (the server's queue for it fills) and reads
// again: what it gets then must end with the server's word that it was
// dropped, and the close. The other one counts the states it got during
// the stall, on the twin's own clock, and the server's time messages.
// Prints one JSON object.

import foxglove from "@foxglove/ws-protocol";
import WebSocket from "ws";

const { FoxgloveClient } = foxglove;
const [url, unit, stallArg] = process.argv.slice(2);
const stallMs = Number(stallArg) * 1000;
const PROTOCOLS = ["foxglove.sdk.v1", FoxgloveClient.SUPPORTED_SUBPROTOCOL];
const stateTopic = `/laser/${unit}/twin/state`;
const out = {
  stalled: { messages_after: 0, statuses: [], closed: false },
  reader: { states: 0, t_s: [], times: 0, time_went_back: 0 },
  second: { states: 0 },
};

const deadline = setTimeout(() => {
  out.error = `no end within ${stallMs / 1000 + 60} s`;
  console.log(JSON.stringify(out));
  process.exit(1);
}, stallMs + 60000);

function client(name, onMessage) {
  const ws = new WebSocket(url, PROTOCOLS);
  const c = new FoxgloveClient({ ws });
  const ids = new Map();
  c.on("advertise", (channels) => {
    // The stalled one sends nothing once it stalled (a subscription the
    // server no longer reads would have its close reset the connection).
    if (name === "stalled" && stallStart !== null) return;
    for (const ch of channels) {
      ids.set(c.subscribe(ch.id), ch.topic);
    }
  });
  c.on("message", (m) => onMessage(ids.get(m.subscriptionId), m));
  c.on("error", (e) => {
    out[name].error = String(e?.message ?? e);
  });
  return { ws, c };
}

const decoder = new TextDecoder();
let stalling = false;
let stallStart = null;
let stallEnd = null;

// The reader: every state's time on the twin's clock while the other
// stalls.
const reader = client("reader", (topic, m) => {
  if (topic !== stateTopic || !stalling) return;
  try {
    const s = JSON.parse(decoder.decode(m.data));
    out.reader.states += 1;
    out.reader.t_s.push(s.t_s);
  } catch {
    out.reader.bad_json = (out.reader.bad_json ?? 0) + 1;
  }
});
// A second reader, counting the states during the stall.
const second = client("second", (topic) => {
  if (topic === stateTopic && stalling) out.second.states += 1;
});
let lastTime = 0n;
reader.c.on("time", (t) => {
  if (!stalling) return;
  out.reader.times += 1;
  if (t.timestamp < lastTime) out.reader.time_went_back += 1;
  lastTime = t.timestamp;
});

// The stalled one: once it has a state, it stops reading.
let first = true;
const stalled = client("stalled", (topic) => {
  if (stallEnd !== null) {
    out.stalled.messages_after += 1;
    return;
  }
  if (topic === stateTopic && first) {
    first = false;
    stalled.ws._socket.pause();
    stalling = true;
    stallStart = Date.now();
    setTimeout(() => {
      stalling = false;
      stallEnd = Date.now();
      out.stall_s = (stallEnd - stallStart) / 1000;
      stalled.ws._socket.resume();
    }, stallMs);
  }
});
stalled.c.on("status", (s) => {
  if (stallEnd !== null) out.stalled.statuses.push(s.message);
});
stalled.ws.on("message", (data, binary) => {
  if (stallEnd === null || binary) return;
  try {
    out.stalled.last_text_op = JSON.parse(data.toString()).op;
  } catch {}
});
stalled.ws.on("close", (code) => {
  out.stalled.closed = true;
  out.stalled.close_code = code;
  // Whether the reader is still served after the other was dropped.
  const before = out.reader.states;
  stalling = true;
  setTimeout(() => {
    stalling = false;
    out.reader.states_after_drop = out.reader.states - before;
    clearTimeout(deadline);
    reader.ws.close();
    second.ws.close();
    // The states' times are summarised: the count and the span.
    const t = out.reader.t_s;
    out.reader.t_span_s = t.length > 1 ? t[t.length - 1] - t[0] : 0;
    let gaps = 0;
    for (let i = 1; i < t.length; i++) if (t[i] - t[i - 1] > 0.5) gaps += 1;
    out.reader.gaps_over_half_s = gaps;
    delete out.reader.t_s;
    console.log(JSON.stringify(out));
    process.exit(0);
  }, 2000);
});
