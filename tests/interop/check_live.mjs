// Watches a live realtime run with Foxglove's own WebSocket client (@foxglove/ws-protocol over
// `ws`) and decodes what arrives with @foxglove/rosmsg2-serialization, as Foxglove does.
// Three clients: one from the start, one that connects late, and one that subscribes to
// everything and then never reads. The run must end on time with the result `sim` gives.
// usage: node check_live.mjs SLIPSTREAM SCENARIO PORT [RATE]
import { spawn, execFileSync } from "node:child_process";
import wsProtocol from "@foxglove/ws-protocol";
import { parse } from "@foxglove/rosmsg";
import { MessageReader } from "@foxglove/rosmsg2-serialization";
import WebSocket from "ws";

const { FoxgloveClient } = wsProtocol;
// Foxglove's SDK servers name the protocol `foxglove.sdk.v1`: the same messages as the
// `foxglove.websocket.v1` this client library was written for, under a new name. The client
// speaks whatever subprotocol its WebSocket negotiated (since ws-protocol 0.7.5).
const SUBPROTOCOL = "foxglove.sdk.v1";

const [slipstream, scenario, port, rateArg] = process.argv.slice(2);
if (!slipstream || !scenario || !port) {
  console.error("usage: node check_live.mjs SLIPSTREAM SCENARIO PORT [RATE]");
  process.exit(2);
}
// Samples a second forwarded per topic: at most one a tick (1 kHz) in realtime.
const rate = Number(rateArg ?? 100);
const perSecond = Math.min(rate, 1000);
const url = `ws://127.0.0.1:${port}`;
const EXPECTED = {
  "/plant/measurement": "slipstream/msg/Measurement",
  "/plant/truth": "slipstream/msg/Truth",
  "/estimator/estimate": "slipstream/msg/Estimate",
  "/controller/command": "slipstream/msg/Command",
  "/stack/timing": "slipstream/msg/Timing",
  "/stack/log": "rcl_interfaces/msg/Log",
};

let failed = 0;
let passed = 0;
const check = (name, ok, detail = "") => {
  console.log(`${ok ? "ok  " : "FAIL"} ${name}${ok ? "" : ": " + detail}`);
  ok ? passed++ : failed++;
};
const sleep = (ms) => new Promise((r) => setTimeout(r, ms));

const sim = JSON.parse(
  execFileSync(slipstream, ["sim", "--scenario", scenario, "--estimator", "kal", "--json"], { encoding: "utf8" }),
);

const started = Date.now();
const run = spawn(
  slipstream,
  ["run", "--scenario", scenario, "--estimator", "kal", "--mode", "realtime", "--no-record", "--live", `127.0.0.1:${port}`, "--live-rate", String(rate), "--json"],
  { stdio: ["ignore", "pipe", "inherit"] },
);
let stdout = "";
run.stdout.on("data", (d) => (stdout += d));
const ended = new Promise((resolve) => run.on("exit", (code) => resolve({ code, wall_s: (Date.now() - started) / 1000 })));

// A client that subscribes to every channel it is advertised and decodes what comes.
function watch(name) {
  const state = { name, channels: new Map(), counts: {}, lastTick: {}, disorder: [], nonFinite: [], times: 0, logs: [] };
  const ws = new WebSocket(url, [SUBPROTOCOL]);
  const client = new FoxgloveClient({ ws });
  state.opened = new Promise((resolve, reject) => {
    client.on("open", resolve);
    client.on("error", reject);
  });
  client.on("advertise", (channels) => {
    for (const channel of channels) {
      const reader = new MessageReader(parse(channel.schema, { ros2: true }));
      const subscription = client.subscribe(channel.id);
      state.channels.set(subscription, { channel, reader });
    }
  });
  client.on("time", () => state.times++);
  client.on("message", ({ subscriptionId, data }) => {
    const { channel, reader } = state.channels.get(subscriptionId);
    const topic = channel.topic;
    const message = reader.readMessage(new Uint8Array(data.buffer, data.byteOffset, data.byteLength));
    state.counts[topic] = (state.counts[topic] ?? 0) + 1;
    if (topic === "/stack/log") {
      state.logs.push(message.msg);
      return;
    }
    const tick = Number(message.tick);
    if (state.lastTick[topic] !== undefined && tick <= state.lastTick[topic]) {
      state.disorder.push(`${topic} tick ${tick} after ${state.lastTick[topic]}`);
    }
    state.lastTick[topic] = tick;
    // An estimate that is not valid (the learned warm-up) carries NaN by design.
    const mayBeNaN = topic === "/estimator/estimate" && message.valid === 0;
    for (const [field, value] of Object.entries(message)) {
      if (typeof value === "number" && !Number.isFinite(value) && !mayBeNaN) {
        state.nonFinite.push(`${topic}.${field} = ${value} at tick ${tick}`);
      }
    }
  });
  state.client = client;
  state.ws = ws;
  return state;
}

async function connect(name) {
  for (let attempt = 0; attempt < 100; attempt++) {
    const state = watch(name);
    try {
      await state.opened;
      return state;
    } catch {
      await sleep(100);
    }
  }
  throw new Error(`${name}: could not connect to ${url}`);
}

const first = await connect("first client");
await sleep(2000);
const late = await connect("late client");
// Subscribes to everything, then stops reading: its socket is paused, so the server's outbox
// for it fills up.
const stalled = await connect("stalled client");
await sleep(500);
stalled.ws._socket.pause();
await sleep(2000);
const lateCounts = { ...late.counts };

const { code, wall_s } = await ended;
for (const c of [first, late, stalled]) c.client.close();
check("the run exits 0", code === 0, `exit code ${code}`);
const summary = JSON.parse(stdout);
const run_s = summary.stop_time_s;
check(`the run ends on time (${wall_s.toFixed(1)} s of wall time for ${run_s.toFixed(1)} s simulated)`, wall_s < run_s + 8, `${wall_s} s`);
// A miss holds the last command, and an overrun (a host stall) skips ticks with it held: only
// a run with neither must equal sim exactly.
if (summary.deadline_misses === 0 && summary.overruns === 0) {
  check("with no deadline miss and no overrun, the stop distance equals sim's", summary.stop_distance_m === sim.stop_distance_m, `${summary.stop_distance_m} vs ${sim.stop_distance_m} (fallback ticks ${summary.fallback_ticks} vs ${sim.fallback_ticks})`);
} else {
  const off = Math.abs(summary.stop_distance_m - sim.stop_distance_m) / sim.stop_distance_m;
  check(`with ${summary.deadline_misses} deadline misses and ${summary.overruns} overruns, the stop distance is within 0.5 % of sim's`, off < 0.005, `${summary.stop_distance_m} vs ${sim.stop_distance_m}`);
}
check("the summary counts the three clients", summary.live.connections >= 3 && summary.live.peak_clients >= 3, JSON.stringify(summary.live));

const advertised = new Map([...first.channels.values()].map(({ channel }) => [channel.topic, channel]));
for (const [topic, schemaName] of Object.entries(EXPECTED)) {
  const channel = advertised.get(topic);
  check(`${topic} advertised as ${schemaName}, ros2msg/cdr`, channel?.schemaName === schemaName && channel?.schemaEncoding === "ros2msg" && channel?.encoding === "cdr", JSON.stringify(channel && { ...channel, schema: undefined }));
}
check("no other channel advertised", advertised.size === Object.keys(EXPECTED).length, [...advertised.keys()].join(", "));
for (const topic of Object.keys(EXPECTED).filter((t) => t !== "/stack/log")) {
  const n = first.counts[topic] ?? 0;
  // About `perSecond` a second over a run of run_s seconds.
  check(`${topic}: ${n} messages decoded by the first client`, n >= 0.5 * perSecond * run_s && n <= 1.01 * perSecond * run_s + 10, `${n}`);
  check(`${topic}: late client received (${lateCounts[topic] ?? 0} in its first 2.5 s)`, (lateCounts[topic] ?? 0) >= perSecond, `${lateCounts[topic]}`);
}
check("the last truth the first client saw is near the run's end", first.lastTick["/plant/truth"] >= summary.ticks - 100, `${first.lastTick["/plant/truth"]} of ${summary.ticks}`);
for (const c of [first, late]) {
  check(`${c.name}: ticks increase on every topic`, c.disorder.length === 0, c.disorder.slice(0, 3).join("; "));
  check(`${c.name}: every value finite`, c.nonFinite.length === 0, c.nonFinite.slice(0, 3).join("; "));
}
check("the first client got the run's simulated time", first.times >= 0.5 * perSecond * run_s, `${first.times}`);
// At 1 kHz a topic the stalled client's share (~10 MB over the run) is more than the kernel's
// socket buffers hold, so its outbox overflows and the server drops its oldest messages; at
// 100 Hz the buffers absorb it all.
if (rate >= 1000) {
  check("the stalled client's outbox overflowed, and the summary says so", summary.live.outbox_overflows >= 1, JSON.stringify(summary.live));
}
const lost = Object.values(summary.live.lost).reduce((a, b) => a + b, 0);
check(`the bridge received every sample published (${lost} not received)`, lost === 0, JSON.stringify(summary.live.lost));
check("the first client got /stack/log in the Log schema", first.logs.some((m) => m.includes("run stopped")), JSON.stringify(first.logs));
// Lockstep with a client watching: the run equals sim bit for bit. A minute of simulated time
// (a few seconds in lockstep), so that the client is there for most of it.
{
  const long = "benches/realtime-60s.toml";
  const longSim = JSON.parse(
    execFileSync(slipstream, ["sim", "--scenario", long, "--estimator", "kal", "--json"], { encoding: "utf8" }),
  );
  const lockstep = spawn(
    slipstream,
    ["run", "--scenario", long, "--estimator", "kal", "--no-record", "--live", `127.0.0.1:${port}`, "--live-rate", String(rate), "--json"],
    { stdio: ["ignore", "pipe", "inherit"] },
  );
  let out = "";
  lockstep.stdout.on("data", (d) => (out += d));
  const exited = new Promise((resolve) => lockstep.on("exit", resolve));
  const watcher = await connect("lockstep client");
  const code = await exited;
  const run = JSON.parse(out);
  const differing = Object.keys(longSim).filter((key) => JSON.stringify(run[key]) !== JSON.stringify(longSim[key]));
  check("lockstep with a client watching: the run equals sim in every field", code === 0 && differing.length === 0, differing.join(", "));
  check(`the lockstep client received (${run.live.connections} connection(s), ${Object.values(run.live.forwarded).reduce((a, b) => a + b, 0)} forwarded)`, run.live.connections >= 1 && Object.values(watcher.counts).reduce((a, b) => a + b, 0) > 0, JSON.stringify(run.live));
  watcher.client.close();
}
console.log(`${passed} checks passed, ${failed} failed`);
process.exit(failed === 0 ? 0 : 1);
