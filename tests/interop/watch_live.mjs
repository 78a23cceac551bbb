// A Foxglove WebSocket client that subscribes to every channel of a live run and counts what
// arrives until the server goes away, then prints the counts as JSON. For the live-view
// benchmark (scripts/bench-live): the stack's cost with a client connected.
// usage: node watch_live.mjs URL
import wsProtocol from "@foxglove/ws-protocol";
import WebSocket from "ws";

const { FoxgloveClient } = wsProtocol;
const [url] = process.argv.slice(2);
if (!url) {
  console.error("usage: node watch_live.mjs URL");
  process.exit(2);
}
const sleep = (ms) => new Promise((r) => setTimeout(r, ms));
const counts = {};
for (let attempt = 0; attempt < 600; attempt++) {
  // Foxglove's SDK servers name the protocol foxglove.sdk.v1 (see check_live.mjs).
  const ws = new WebSocket(url, ["foxglove.sdk.v1"]);
  const client = new FoxgloveClient({ ws });
  const topics = new Map();
  client.on("advertise", (channels) => {
    for (const channel of channels) topics.set(client.subscribe(channel.id), channel.topic);
  });
  client.on("message", ({ subscriptionId }) => {
    const topic = topics.get(subscriptionId);
    counts[topic] = (counts[topic] ?? 0) + 1;
  });
  const outcome = await new Promise((resolve) => {
    client.on("open", () => resolve("open"));
    client.on("error", () => resolve("error"));
  });
  if (outcome === "open") {
    await new Promise((resolve) => client.on("close", resolve));
    console.log(JSON.stringify(counts));
    process.exit(0);
  }
  await sleep(50);
}
console.error(`could not connect to ${url}`);
process.exit(1);
