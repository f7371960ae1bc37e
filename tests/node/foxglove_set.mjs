// One parameter set through `laser foxglove`, as Foxglove's parameter
// panel sends it:
//
//   node foxglove_set.mjs URL NAME VALUE
//
// Waits until the server knows NAME (it learns the gains from the twin),
// sets it to VALUE and prints one JSON object: the value before, the value
// the server answered with, and the statuses it sent meanwhile.

import foxglove from "@foxglove/ws-protocol";
import WebSocket from "ws";

const { FoxgloveClient } = foxglove;
const [url, name, valueArg] = process.argv.slice(2);
const out = { before: null, answered: null, statuses: [] };

const deadline = setTimeout(() => {
  out.error = "no answer within 60 s";
  console.log(JSON.stringify(out));
  process.exit(1);
}, 60000);

const ws = new WebSocket(url, ["foxglove.sdk.v1", FoxgloveClient.SUPPORTED_SUBPROTOCOL]);
const c = new FoxgloveClient({ ws });
c.on("status", (s) => out.statuses.push(s.message));
c.on("error", (e) => (out.error = String(e)));
await new Promise((r) => c.on("serverInfo", r));

let asked = 0;
const known = await new Promise((resolve) => {
  c.on("parameterValues", (m) => {
    const p = m.parameters.find((p) => p.name === name);
    if (m.id?.startsWith("get") && p) resolve(p.value);
  });
  const ask = () => {
    c.getParameters([name], `get${asked++}`);
    setTimeout(ask, 500);
  };
  ask();
});
out.before = known;
c.on("parameterValues", (m) => {
  if (m.id !== "set") return;
  out.answered = m.parameters.find((p) => p.name === name)?.value ?? null;
  clearTimeout(deadline);
  // The statuses sent with the answer arrive beside it.
  setTimeout(() => {
    ws.close();
    console.log(JSON.stringify(out));
    process.exit(0);
  }, 300);
});
c.setParameters([{ name, value: Number(valueArg) }], "set");
