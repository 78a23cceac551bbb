// Reads a slipstream recording with the libraries Foxglove is built on — @mcap/core and
// @foxglove/rosmsg2-serialization — and decodes every message of every topic.
// usage: node check_mcap.mjs RECORDING.mcap SUMMARY.json
import { readFile, open } from "node:fs/promises";
import { McapIndexedReader } from "@mcap/core";
import { parse } from "@foxglove/rosmsg";
import { MessageReader } from "@foxglove/rosmsg2-serialization";
import { decompress } from "fzstd";

const [path, summaryPath] = process.argv.slice(2);
if (!path || !summaryPath) {
  console.error("usage: node check_mcap.mjs RECORDING.mcap SUMMARY.json");
  process.exit(2);
}
const summary = JSON.parse(await readFile(summaryPath, "utf8"));
const handle = await open(path, "r");
const readable = {
  size: async () => BigInt((await handle.stat()).size),
  read: async (offset, length) => {
    const buffer = new Uint8Array(Number(length));
    await handle.read(buffer, 0, Number(length), Number(offset));
    return buffer;
  },
};
const reader = await McapIndexedReader.Initialize({ readable, decompressHandlers: { zstd: (buffer) => decompress(buffer) } });
const readers = new Map();
for (const [id, channel] of reader.channelsById) {
  const schema = reader.schemasById.get(channel.schemaId);
  const definitions = parse(new TextDecoder().decode(schema.data), { ros2: true });
  readers.set(id, { topic: channel.topic, reader: new MessageReader(definitions) });
}
const counts = {};
let lastTruth;
let failed = 0;
let passed = 0;
const check = (name, ok, detail = "") => {
  console.log(`${ok ? "ok  " : "FAIL"} ${name}${ok ? "" : ": " + detail}`);
  ok ? passed++ : failed++;
};
for await (const message of reader.readMessages()) {
  const { topic, reader: decoder } = readers.get(message.channelId);
  const decoded = decoder.readMessage(message.data);
  counts[topic] = (counts[topic] ?? 0) + 1;
  if (topic === "/plant/truth") lastTruth = decoded;
}
for (const [topic, n] of Object.entries(summary.recorded)) {
  check(`${topic}: ${n} messages decoded`, counts[topic] === n, `decoded ${counts[topic]}`);
}
check("stop distance from /plant/truth", lastTruth.position_m === summary.stop_distance_m, `${lastTruth.position_m}`);
check("tick of the last truth", Number(lastTruth.tick) === summary.ticks, `${lastTruth.tick}`);
console.log(`${passed} passed, ${failed} failed`);
process.exit(failed ? 1 : 0);
