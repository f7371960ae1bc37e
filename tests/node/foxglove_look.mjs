// What a Foxglove client is offered by `laser foxglove`, without asking for
// anything:
//
//   node foxglove_look.mjs URL TOPIC...
//
// Waits for the server's info and until every TOPIC is advertised (or
// 20 s), then prints one JSON object: the capabilities, the services, and
// the topics advertised.

import foxglove from "@foxglove/ws-protocol";
import WebSocket from "ws";

const { FoxgloveClient } = foxglove;
const [url, ...wanted] = process.argv.slice(2);
const ws = new WebSocket(url, ["foxglove.sdk.v1", FoxgloveClient.SUPPORTED_SUBPROTOCOL]);
const c = new FoxgloveClient({ ws });
const out = { capabilities: null, services: [], topics: [] };
c.on("advertise", (list) => (out.topics = out.topics.concat(list.map((ch) => ch.topic))));
c.on("advertiseServices", (list) => (out.services = out.services.concat(list.map((s) => s.name))));
c.on("serverInfo", (info) => (out.capabilities = info.capabilities));
const start = Date.now();
while (Date.now() - start < 20000) {
  await new Promise((r) => setTimeout(r, 100));
  if (out.capabilities && wanted.every((t) => out.topics.includes(t))) break;
}
console.log(JSON.stringify(out));
c.close();
process.exit(0);
