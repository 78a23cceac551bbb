//! IPC latency (`cargo bench --bench ipc`): raw iceoryx2 between two processes, beside the
//! stack's own tick latency and lockstep tick rate, in one run.
//!
//! Raw: ping-pong of a 16-byte sample between this process and a copy of it; one-way latency
//! is half the round trip. Three ways to wait for the sample: busy-polling the subscriber
//! (pub-sub alone), blocking on an event after each send (event wake-up), and spinning 20 µs on
//! the event before blocking.
//!
//! The ring: an 88-byte token (the size of the stack's command; its estimate is 96) passed round three
//! processes, A → B → C → A, each waiting as the stack's lockstep processes do (spin 100 µs on
//! the event, yielding the core between looks, then block): the physical floor of a lockstep tick, three hops on the same host,
//! against which the stack's tick is reported as a ratio.

use iceoryx2::prelude::*;
use std::time::{Duration, Instant};

const ROUND_TRIPS: usize = 20_000;

#[derive(Clone, Copy, PartialEq)]
enum Wait {
    Poll,
    Event,
    SpinThenBlock,
}

/// Words of the ring's token: 88 bytes, as the stack's `Command` (its `Estimate` is 96).
const TOKEN_WORDS: usize = 11;

struct End<const N: usize = 2> {
    _node: Node<ipc::Service>,
    publisher: iceoryx2::port::publisher::Publisher<ipc::Service, [u64; N], ()>,
    subscriber: iceoryx2::port::subscriber::Subscriber<ipc::Service, [u64; N], ()>,
    notifier: iceoryx2::port::notifier::Notifier<ipc::Service>,
    listener: iceoryx2::port::listener::Listener<ipc::Service>,
    /// How long to spin on the event before blocking, and whether to yield the core while
    /// spinning (the stack does in lockstep: on two cores the peer waited for may need it).
    spin: Duration,
    yield_while_spinning: bool,
}

fn end<const N: usize>(run: &str, me: &str, peer: &str) -> End<N> {
    set_log_level(LogLevel::Error);
    let node = NodeBuilder::new().create::<ipc::Service>().unwrap();
    let topic = |name: &str| {
        node.service_builder(&ServiceName::new(&format!("slipstream-bench/{run}/{name}")).unwrap())
            .publish_subscribe::<[u64; N]>()
            .open_or_create()
            .unwrap()
    };
    let event = |name: &str| {
        node.service_builder(
            &ServiceName::new(&format!("slipstream-bench/{run}/{name}/wake")).unwrap(),
        )
        .event()
        .open_or_create()
        .unwrap()
    };
    End {
        publisher: topic(peer).publisher_builder().create().unwrap(),
        subscriber: topic(me).subscriber_builder().create().unwrap(),
        notifier: event(peer).notifier_builder().create().unwrap(),
        listener: event(me).listener_builder().create().unwrap(),
        _node: node,
        spin: Duration::from_micros(20),
        yield_while_spinning: false,
    }
}

impl<const N: usize> End<N> {
    fn send(&self, value: [u64; N], wait: Wait) {
        self.publisher.send_copy(value).unwrap();
        if wait != Wait::Poll {
            self.notifier.notify().unwrap();
        }
    }

    /// Offers a zero sample until it comes back (the peers, once connected, pass it on), then
    /// lets the echoes settle and drops them.
    fn handshake(&self, wait: Wait) {
        'connected: loop {
            self.send([0; N], wait);
            let until = Instant::now() + Duration::from_millis(5);
            while Instant::now() < until {
                if self.subscriber.receive().unwrap().is_some() {
                    break 'connected;
                }
            }
        }
        std::thread::sleep(Duration::from_millis(20));
        while self.subscriber.receive().unwrap().is_some() {}
    }

    fn receive(&self, wait: Wait) -> [u64; N] {
        let start = Instant::now();
        loop {
            if let Some(s) = self.subscriber.receive().unwrap() {
                return *s.payload();
            }
            match wait {
                Wait::Poll => std::hint::spin_loop(),
                Wait::Event => {
                    self.listener.blocking_wait(|_| {}).unwrap();
                }
                Wait::SpinThenBlock => {
                    if start.elapsed() > self.spin {
                        self.listener
                            .timed_wait(|_| {}, Duration::from_millis(100))
                            .unwrap();
                    } else {
                        let _ = self.listener.try_wait(|_| {});
                        if self.yield_while_spinning {
                            std::thread::yield_now();
                        } else {
                            std::hint::spin_loop();
                        }
                    }
                }
            }
        }
    }
}

fn wait_mode(name: &str) -> Wait {
    match name {
        "poll" => Wait::Poll,
        "event" => Wait::Event,
        _ => Wait::SpinThenBlock,
    }
}

fn pong(run: &str, wait: Wait) {
    let end: End = end(run, "pong", "ping");
    loop {
        let v = end.receive(wait);
        end.send(v, wait);
        if v[0] == u64::MAX {
            return;
        }
    }
}

fn ping(mode: &str) -> (u64, u64) {
    let run = format!("{}-{mode}", std::process::id());
    let wait = wait_mode(mode);
    let exe = std::env::current_exe().unwrap();
    let mut child = std::process::Command::new(exe)
        .env("SLIPSTREAM_BENCH_PONG", format!("{run} {mode}"))
        .spawn()
        .unwrap();
    let end: End = end(&run, "ping", "pong");
    end.handshake(wait);
    let mut one_way = Vec::with_capacity(ROUND_TRIPS);
    for i in 0..ROUND_TRIPS as u64 {
        let t = Instant::now();
        end.send([i + 1, 0], wait);
        while end.receive(wait)[0] != i + 1 {}
        one_way.push(t.elapsed().as_nanos() as u64 / 2);
    }
    end.send([u64::MAX, 0], wait);
    child.wait().unwrap();
    one_way.sort_unstable();
    (
        one_way[one_way.len() / 2],
        one_way[one_way.len() * 99 / 100],
    )
}

/// The stack's lockstep wait: spin 100 µs on the event, then block.
fn ring_end(run: &str, me: &str, peer: &str) -> End<TOKEN_WORDS> {
    let mut end = end::<TOKEN_WORDS>(run, me, peer);
    end.spin = Duration::from_micros(100);
    end.yield_while_spinning = true;
    end
}

/// B or C of the ring: passes every token on to its peer.
fn relay(run: &str, me: &str, peer: &str) {
    let end = ring_end(run, me, peer);
    loop {
        let v = end.receive(Wait::SpinThenBlock);
        end.send(v, Wait::SpinThenBlock);
        if v[0] == u64::MAX {
            return;
        }
    }
}

/// A of the ring: the time of each round, A → B → C → A (three hops), p50 and p99 [ns].
fn ring() -> (u64, u64) {
    let run = format!("{}-ring", std::process::id());
    let exe = std::env::current_exe().unwrap();
    let children: Vec<_> = [("b", "c"), ("c", "a")]
        .iter()
        .map(|(me, peer)| {
            std::process::Command::new(&exe)
                .env("SLIPSTREAM_BENCH_RING", format!("{run} {me} {peer}"))
                .spawn()
                .unwrap()
        })
        .collect();
    let end = ring_end(&run, "a", "b");
    let wait = Wait::SpinThenBlock;
    end.handshake(wait);
    let mut rounds = Vec::with_capacity(ROUND_TRIPS);
    for i in 0..ROUND_TRIPS as u64 {
        let mut token = [0; TOKEN_WORDS];
        token[0] = i + 1;
        let t = Instant::now();
        end.send(token, wait);
        while end.receive(wait)[0] != i + 1 {}
        rounds.push(t.elapsed().as_nanos() as u64);
    }
    let mut stop = [0; TOKEN_WORDS];
    stop[0] = u64::MAX;
    end.send(stop, wait);
    for mut child in children {
        child.wait().unwrap();
    }
    rounds.sort_unstable();
    (rounds[rounds.len() / 2], rounds[rounds.len() * 99 / 100])
}

fn main() {
    if let Ok(role) = std::env::var("SLIPSTREAM_BENCH_PONG") {
        let (run, mode) = role.split_once(' ').unwrap();
        pong(run, wait_mode(mode));
        return;
    }
    if let Ok(role) = std::env::var("SLIPSTREAM_BENCH_RING") {
        let parts: Vec<&str> = role.split(' ').collect();
        relay(parts[0], parts[1], parts[2]);
        return;
    }
    if !std::env::args().any(|a| a == "--bench") {
        return;
    }
    println!(
        "raw iceoryx2, two processes, 16-byte sample, {ROUND_TRIPS} round trips: one-way latency"
    );
    println!("{:<44} {:>10} {:>10}", "", "p50 µs", "p99 µs");
    for (mode, label) in [
        ("poll", "pub-sub, busy-polling subscriber"),
        ("event", "pub-sub + event, blocking wait"),
        ("spin", "pub-sub + event, spin 20 µs then block"),
    ] {
        let (p50, p99) = ping(mode);
        println!(
            "{:<44} {:>10.2} {:>10.2}",
            label,
            p50 as f64 / 1000.0,
            p99 as f64 / 1000.0
        );
    }

    let (ring_p50, ring_p99) = ring();
    println!(
        "\nthe ring: 88-byte token round three processes (A → B → C → A), spin 100 µs (yielding) then block, \
         {ROUND_TRIPS} rounds"
    );
    println!(
        "{:<44} {:>10.2} {:>10.2}",
        "one round (three hops): the lockstep floor",
        ring_p50 as f64 / 1000.0,
        ring_p99 as f64 / 1000.0
    );

    println!("\nthe stack, lockstep, scenario s (35 s simulated):");
    println!(
        "{:<8} {:>8} {:>10} {:>12} {:>12} {:>14} {:>14}",
        "variant", "ticks", "ticks/s", "tick p50 µs", "tick p99 µs", "hop p50 ≈ µs", "tick / ring"
    );
    for estimator in [
        slipstream_schemas::VariantCode::Rls,
        slipstream_schemas::VariantCode::Kal,
    ] {
        let spec = slipstream_run::RunSpec::new("s", estimator);
        let s = slipstream_services::launch(&spec, slipstream_services::LaunchOptions::default())
            .unwrap();
        println!(
            "{:<8} {:>8} {:>10.0} {:>12.1} {:>12.1} {:>14.1} {:>14.2}",
            estimator,
            s.run.ticks,
            s.ticks_per_s,
            s.loop_latency_us.p50,
            s.loop_latency_us.p99,
            s.loop_latency_us.p50 / 3.0,
            s.loop_latency_us.p50 * 1000.0 / ring_p50 as f64
        );
    }
}
