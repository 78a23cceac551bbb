//! The live bridge: reads every channel of a running stack and serves it over the Foxglove
//! WebSocket protocol, with the schemas and encoding of the recordings, so the shipped Foxglove
//! layout works on a live run as on a file. It only observes, and only while someone watches:
//! it subscribes to the stack's channels when the first client connects and lets go of them
//! when the last one leaves, so with no client it costs the loop nothing. Like every observer
//! it drains at its own pace and nothing wakes it; a slow client loses messages in its own
//! outbox (the server drops the oldest) without the stack waiting. On SIGTERM it drains,
//! stops and prints its counts.

use anyhow::{Context as _, Result};
use clap::Parser;
use foxglove::websocket::{Capability, ServerListener};
use foxglove::{
    Context, PartialMetadata, RawChannel, Schema, WebSocketServer, WebSocketServerHandle,
};
use slipstream_ipc::{self as ipc, Stack, Sub};
use slipstream_live::{OutboxNotices, Pace};
use slipstream_recorder::{log_cdr, CHANNELS};
use slipstream_run::{LiveAddress, LiveReport, Mode};
use slipstream_schemas::{Log, Sample as _, Timing, TOPICS};
use std::collections::BTreeMap;
use std::sync::atomic::{AtomicU64, Ordering};
use std::sync::Arc;
use std::time::{Duration, Instant};

#[derive(Parser)]
struct Args {
    /// The launcher's pid: the process ends with it.
    #[arg(long)]
    launcher_pid: Option<i32>,
    /// Namespace of the run's iceoryx2 services.
    #[arg(long)]
    namespace: String,
    /// Where to listen, HOST:PORT.
    #[arg(long)]
    bind: LiveAddress,
    /// Samples forwarded per topic and second (logs are never held back).
    #[arg(long)]
    rate: f64,
    /// The run's start, Unix epoch ns (log time = start + simulated time, as in recordings).
    #[arg(long)]
    start_epoch_ns: u64,
    /// The run's pacing: in realtime the bridge keeps off the loop's core.
    #[arg(long, value_enum, default_value = "lockstep")]
    mode: Mode,
}

/// Pause between drains: 2 samples a topic in realtime, a few dozen in lockstep, far inside
/// the subscribers' queues.
const POLL: Duration = Duration::from_millis(2);
/// Pause between looks for a client while nobody watches (how long a new client may wait for
/// its first message, at most).
const IDLE: Duration = Duration::from_millis(50);

/// How long the server stays up after the last drain, for the clients to get what is queued.
const LINGER: Duration = Duration::from_millis(200);
/// How long the server gets to close its connections.
const SHUTDOWN: Duration = Duration::from_millis(500);

/// Counts the clients that come and go.
#[derive(Default)]
struct Clients {
    now: AtomicU64,
    peak: AtomicU64,
    connections: AtomicU64,
}

impl ServerListener for Clients {
    fn on_client_connect(&self) {
        self.connections.fetch_add(1, Ordering::Relaxed);
        let now = self.now.fetch_add(1, Ordering::Relaxed) + 1;
        self.peak.fetch_max(now, Ordering::Relaxed);
    }

    fn on_client_disconnect(&self) {
        self.now.fetch_sub(1, Ordering::Relaxed);
    }
}

/// One channel's way out: its Foxglove channel, its pace, and its counts.
struct Relay {
    channel: Arc<RawChannel>,
    pace: Pace,
    received: u64,
    forwarded: u64,
    /// The last tick received since the bridge subscribed.
    last_tick: Option<u64>,
    /// Ticks missing in what was received, of past subscriptions, that the timings received
    /// cover (see [`settle`]).
    gaps: u64,
    /// The gaps of the present subscription: (the tick after a gap, the ticks missing).
    gap_events: Vec<(u64, u64)>,
    /// The message being forwarded, kept between samples.
    message: Vec<u8>,
}

impl Relay {
    /// Takes a sample published at simulated time `t_ns`; forwards it (encoded by `encode`) if
    /// its pace allows and a client listens. Returns whether it went out.
    fn offer(&mut self, now: Instant, log_time: u64, encode: impl FnOnce(&mut Vec<u8>)) -> bool {
        self.received += 1;
        if !self.pace.admit(now) || !self.channel.has_sinks() {
            return false;
        }
        self.message.clear();
        encode(&mut self.message);
        self.channel
            .log_with_meta(&self.message, PartialMetadata::with_log_time(log_time));
        self.forwarded += 1;
        true
    }
}

/// Takes everything queued on `sub` and offers it to `relay`; `seen` gets each sample, and
/// `on_forward` the simulated time of each one forwarded. Returns whether there was any.
fn drain<T: ipc::Topic>(
    sub: &Sub<T>,
    relay: &mut Relay,
    start_epoch_ns: u64,
    (mut seen, mut on_forward): (impl FnMut(&T), impl FnMut(u64)),
) -> Result<bool> {
    let mut any = false;
    let now = Instant::now();
    while let Some(s) = sub.receive()? {
        any = true;
        seen(s.payload());
        let tick = s.payload().tick();
        if let Some(last) = relay.last_tick {
            let missing = tick.saturating_sub(last + 1);
            if missing > 0 {
                relay.gap_events.push((tick, missing));
            }
        }
        relay.last_tick = Some(tick);
        let t_ns = s.payload().t_ns();
        if relay.offer(now, start_epoch_ns + t_ns, |out| s.payload().write_cdr(out)) {
            on_forward(t_ns);
        }
    }
    Ok(any)
}

fn run(args: &Args) -> Result<LiveReport> {
    anyhow::ensure!(
        args.rate.is_finite() && args.rate > 0.0,
        "--rate must be a positive number of samples per second, not {}",
        args.rate
    );
    let born = Instant::now();
    if args.mode == Mode::Realtime {
        // Before the server's threads start, so that they inherit it.
        ipc::process::place(ipc::process::Placement::Observer, None);
    }
    let overflows = Arc::new(AtomicU64::new(0));
    // Refused only if one is set already, which nothing here does.
    let _ = tracing::subscriber::set_global_default(OutboxNotices(overflows.clone()));
    let context = Context::new();
    let mut relays = relays(&context, args.rate)?;
    let clients = Arc::new(Clients::default());
    let server = WebSocketServer::new()
        .context(&context)
        .name("slipstream")
        .bind(args.bind.host.clone(), args.bind.port)
        .capabilities([Capability::Time])
        .listener(clients.clone())
        .start_blocking()
        .with_context(|| format!("cannot listen on {}", args.bind))?;

    let stack = Stack::supervised(&args.namespace, "live")?;
    // Ready: the launcher starts the services once it reads this line.
    println!("listening on {}", args.bind.url());
    let skipped = relay_until_stopped(&stack, &server, &clients, &mut relays, args.start_epoch_ns)?;
    stop(server);
    Ok(LiveReport {
        received: counts(&relays, |r| r.received),
        forwarded: counts(&relays, |r| r.forwarded),
        lost: lost(&relays, skipped),
        connections: clients.connections.load(Ordering::Relaxed),
        peak_clients: clients.peak.load(Ordering::Relaxed),
        outbox_overflows: overflows.load(Ordering::Relaxed),
        cpu_s: ipc::process::cpu_time().as_secs_f64(),
        wall_s: born.elapsed().as_secs_f64(),
    })
}

/// One relay per channel, in [`CHANNELS`] order, each with its Foxglove channel in `context`.
fn relays(context: &Arc<Context>, rate: f64) -> Result<Vec<Relay>> {
    let mut relays = Vec::with_capacity(CHANNELS.len());
    for def in &CHANNELS {
        let channel = context
            .channel_builder(def.topic)
            .message_encoding("cdr")
            .schema(Schema::new(
                def.schema_name,
                "ros2msg",
                def.schema.as_bytes(),
            ))
            .build_raw()
            .with_context(|| format!("cannot create the live channel {}", def.topic))?;
        // Logs are rare and each one matters: never held back.
        let pace = if def.topic == Log::TOPIC {
            Pace::unlimited()
        } else {
            Pace::per_second(rate)
        };
        relays.push(Relay {
            channel,
            pace,
            received: 0,
            forwarded: 0,
            last_tick: None,
            gaps: 0,
            gap_events: Vec::new(),
            message: Vec::with_capacity(512),
        });
    }
    Ok(relays)
}

/// Relays the stack's channels while a client watches, until the stack is told to stop (and
/// what was queued then is drained). Returns the ticks the plant skipped after overruns (not
/// lost), from the timings received.
fn relay_until_stopped(
    stack: &Stack,
    server: &WebSocketServerHandle,
    clients: &Clients,
    relays: &mut [Relay],
    start: u64,
) -> Result<u64> {
    let [rm, rt, re, rc, rti, rl] = relays else {
        unreachable!("one relay per channel");
    };
    // Subscribed only while a client is connected.
    let mut channels: Option<ipc::AllChannels> = None;
    let mut skips = Skips::default();
    loop {
        let finishing = stack.termination_requested();
        let watched = clients.now.load(Ordering::Relaxed) > 0;
        if watched && channels.is_none() {
            channels = Some(stack.subscribe_all()?);
            for relay in [&mut *rm, &mut *rt, &mut *re, &mut *rc, &mut *rti] {
                relay.last_tick = None;
            }
            skips.timing_from = None;
        }
        while let Some(subs) = &channels {
            let relays = [&mut *rm, &mut *rt, &mut *re, &mut *rc, &mut *rti, &mut *rl];
            if !drain_all(subs, relays, server, start, &mut skips)? {
                break;
            }
        }
        if finishing || (!watched && channels.is_some()) {
            settle(
                [&mut *rm, &mut *rt, &mut *re, &mut *rc, &mut *rti],
                skips.timing_from,
            );
        }
        if finishing {
            break;
        }
        if !watched && channels.is_some() {
            // Drained above: let go until the next client.
            channels = None;
        }
        // Unwatched, look for a client now and then only: a wake-up every 2 ms would take the
        // loop's core from it for nothing.
        std::thread::sleep(if channels.is_some() { POLL } else { IDLE });
    }
    Ok(skips.skipped)
}

/// What the timings received say about skipped ticks.
#[derive(Debug, Default)]
struct Skips {
    /// The ticks the plant skipped after overruns, as the timings received report them.
    skipped: u64,
    /// The tick of the first timing received since the bridge last subscribed.
    timing_from: Option<u64>,
}

/// Moves the gaps of a subscription that the timings received cover into each relay's count:
/// those at ticks from the first timing received (a timing reports the ticks skipped just
/// before its own). The six subscribers are made one after another, the timing's last, so a
/// skip while they are being made shows as a gap on the first channels with no timing to say
/// so; such a gap is no sample lost by the bridge, and is left out.
fn settle<'a>(relays: impl IntoIterator<Item = &'a mut Relay>, timing_from: Option<u64>) {
    for relay in relays {
        relay.gaps += covered_gaps(&relay.gap_events, timing_from);
        relay.gap_events.clear();
    }
}

/// The ticks missing in `gap_events` (the tick after each gap, its length) at ticks from
/// `timing_from`; none without a timing.
fn covered_gaps(gap_events: &[(u64, u64)], timing_from: Option<u64>) -> u64 {
    let Some(from) = timing_from else {
        return 0;
    };
    gap_events
        .iter()
        .filter(|(tick, _)| *tick >= from)
        .map(|(_, missing)| missing)
        .sum()
}

/// Takes everything queued on the six channels once, each into its relay (in
/// [`CHANNELS`] order); notes in `skips` what the timings say was skipped. Returns whether
/// there was any.
fn drain_all(
    (m, t, e, c, ti, l): &ipc::AllChannels,
    [rm, rt, re, rc, rti, rl]: [&mut Relay; 6],
    server: &WebSocketServerHandle,
    start: u64,
    skips: &mut Skips,
) -> Result<bool> {
    let mut any = drain(m, rm, start, (|_: &_| (), |_| ()))?;
    // The run's simulated time goes out with the truth.
    let time = |t_ns| server.broadcast_time(start + t_ns);
    any |= drain(t, rt, start, (|_: &_| (), time))?;
    any |= drain(e, re, start, (|_: &_| (), |_| ()))?;
    any |= drain(c, rc, start, (|_: &_| (), |_| ()))?;
    let note = |timing: &Timing| {
        skips.skipped += timing.skipped_ticks;
        skips.timing_from.get_or_insert(timing.tick);
    };
    any |= drain(ti, rti, start, (note, |_| ()))?;
    let now = Instant::now();
    while let Some(s) = l.receive()? {
        any = true;
        let log = *s.payload();
        rl.offer(now, start + log.t_ns, |out| log_cdr(&log, start, out));
    }
    Ok(any)
}

/// Stops the server once the clients had time for what is queued.
fn stop(server: WebSocketServerHandle) {
    // The last samples (the run's end, its last log line) are still in the clients' outboxes.
    std::thread::sleep(LINGER);
    // A client that reads nothing never completes a graceful close: wait a little, then go
    // (the process's exit ends what is left).
    let stopping = server.stop();
    let (stopped_tx, stopped) = std::sync::mpsc::channel();
    std::thread::spawn(move || {
        stopping.wait_blocking();
        let _ = stopped_tx.send(());
    });
    let _ = stopped.recv_timeout(SHUTDOWN);
}

/// One count of every relay, by topic.
fn counts(relays: &[Relay], count: fn(&Relay) -> u64) -> BTreeMap<String, u64> {
    TOPICS
        .iter()
        .map(|t| t.to_string())
        .zip(relays.iter().map(count))
        .collect()
}

/// The ticks missing on each channel but the log (which has no ticks), less those the plant
/// skipped: those were never published.
fn lost(relays: &[Relay], skipped: u64) -> BTreeMap<String, u64> {
    TOPICS
        .iter()
        .zip(relays)
        .filter(|(topic, _)| **topic != Log::TOPIC)
        .map(|(topic, r)| (topic.to_string(), r.gaps.saturating_sub(skipped)))
        .collect()
}

fn main() -> std::process::ExitCode {
    let args = Args::parse();
    ipc::process::die_with_parent(args.launcher_pid);
    ipc::quiet();
    match run(&args) {
        Ok(report) => {
            println!("{}", serde_json::to_string(&report).unwrap_or_default());
            std::process::ExitCode::SUCCESS
        }
        Err(e) => {
            eprintln!("slipstream-live: error: {e:#}");
            std::process::ExitCode::FAILURE
        }
    }
}

#[cfg(test)]
mod tests {
    use super::covered_gaps;

    #[test]
    fn a_gap_counts_only_from_the_first_timing_received() {
        // A skip of one tick reported by the timing of tick 101, seen as a gap at 101 on a
        // channel subscribed before the timing; later, a two-tick skip at 500.
        let events = [(101, 1), (500, 2)];
        // The timing subscribed in time for both: both count against the skips it reports.
        assert_eq!(covered_gaps(&events, Some(90)), 3);
        // The timing subscribed after the first (its first sample tick 102): only the second.
        assert_eq!(covered_gaps(&events, Some(102)), 2);
        // The gap at the first timing's own tick is one that timing reports.
        assert_eq!(covered_gaps(&events, Some(101)), 3);
        // No timing received: nothing to say which gaps were skips, so none counts.
        assert_eq!(covered_gaps(&events, None), 0);
        assert_eq!(covered_gaps(&[], Some(0)), 0);
    }
}
