//! The launcher's observer: reads every channel of a run and joins the samples of each tick
//! into a [`TickRecord`] for the summary (and the caller's [`TickSink`], e.g. `--trace`).

use crate::launcher::TickSink;
use anyhow::{anyhow, Result};
use slipstream_ipc::{self as ipc, AllChannels, Stack, Wake};
use slipstream_schemas::{Command, Estimate, Measurement, Timing, Truth};
use slipstream_sim::{SummaryBuilder, TickRecord};
use std::collections::VecDeque;
use std::sync::atomic::{AtomicBool, Ordering};
use std::sync::{mpsc, Arc};
use std::time::{Duration, Instant};

/// What the observer thread collected.
pub(crate) struct Observed {
    pub summary: SummaryBuilder,
    pub final_truth: Option<Truth>,
    pub latencies_ns: Vec<u64>,
    pub misses: u64,
    pub overruns: u64,
    pub skipped_ticks: u64,
    pub overrun_events: Vec<OverrunEvent>,
    /// When the first and the last complete tick arrived.
    pub span: Option<(Instant, Instant)>,
    /// Samples seen per topic, in `TOPICS` order: what was published.
    pub seen: [u64; 6],
}

/// One overrun of the realtime plant: a stall after which a tick started a period or more late.
#[derive(Debug, Clone, Copy, PartialEq, serde::Serialize)]
pub struct OverrunEvent {
    /// The first tick run after the stall.
    pub tick: u64,
    /// How late that tick started [ms].
    pub late_ms: f64,
    /// Ticks skipped (integrated with the command held) by the `skip` policy.
    pub skipped_ticks: u64,
    /// Deadline misses in the 10 ticks from `tick` on: those the stall caused.
    pub misses_after: u64,
}

/// Overruns listed in a summary at most.
const MAX_OVERRUN_EVENTS: usize = 1000;
/// Ticks after an overrun whose misses are put down to it.
const OVERRUN_SHADOW_TICKS: u64 = 10;

impl Observed {
    fn add_timing(&mut self, t: &Timing) {
        self.latencies_ns.push(t.loop_latency_ns);
        self.misses = self.misses.max(t.deadline_misses);
        self.overruns = self.overruns.max(t.overruns);
        self.skipped_ticks += t.skipped_ticks;
        if t.overrun_ns > 0 && self.overrun_events.len() < MAX_OVERRUN_EVENTS {
            self.overrun_events.push(OverrunEvent {
                tick: t.tick,
                late_ms: t.overrun_ns as f64 * 1e-6,
                skipped_ticks: t.skipped_ticks,
                misses_after: 0,
            });
        }
        if t.deadline_missed != 0 {
            if let Some(last) = self.overrun_events.last_mut() {
                if t.tick < last.tick + OVERRUN_SHADOW_TICKS {
                    last.misses_after += 1;
                }
            }
        }
    }
}

/// Samples of ticks whose command has not arrived yet.
#[derive(Default)]
struct Pending {
    measurements: VecDeque<Measurement>,
    truths: VecDeque<Truth>,
    estimates: VecDeque<Estimate>,
    commands: VecDeque<Command>,
}

impl Pending {
    /// Moves everything queued in shared memory into the pending queues.
    fn drain(&mut self, channels: &AllChannels, observed: &mut Observed) -> Result<()> {
        let (measurements, truths, estimates, commands, timings, logs) = channels;
        let seen = &mut observed.seen;
        while let Some(s) = measurements.receive()? {
            self.measurements.push_back(*s.payload());
            seen[0] += 1;
        }
        while let Some(s) = truths.receive()? {
            self.truths.push_back(*s.payload());
            seen[1] += 1;
        }
        while let Some(s) = estimates.receive()? {
            self.estimates.push_back(*s.payload());
            seen[2] += 1;
        }
        while let Some(s) = commands.receive()? {
            self.commands.push_back(*s.payload());
            seen[3] += 1;
        }
        while logs.receive()?.is_some() {
            seen[5] += 1;
        }
        while let Some(s) = timings.receive()? {
            observed.seen[4] += 1;
            observed.add_timing(s.payload());
        }
        Ok(())
    }

    /// The next complete tick: one is complete when its command is in, since the other
    /// samples of the tick were published before it.
    fn next_complete(&mut self) -> Option<TickRecord> {
        let command = *self.commands.front()?;
        let k = command.tick;
        drop_before(&mut self.measurements, k, |s| s.tick);
        drop_before(&mut self.truths, k, |s| s.tick);
        drop_before(&mut self.estimates, k, |s| s.tick);
        match (
            self.measurements.front(),
            self.truths.front(),
            self.estimates.front(),
        ) {
            (Some(m), Some(t), Some(e)) if m.tick == k && t.tick == k && e.tick == k => {
                let record = TickRecord {
                    measurement: *m,
                    truth: *t,
                    estimate: *e,
                    command,
                    event: None,
                };
                self.measurements.pop_front();
                self.truths.pop_front();
                self.estimates.pop_front();
                self.commands.pop_front();
                Some(record)
            }
            _ => None,
        }
    }
}

fn drop_before<T>(queue: &mut VecDeque<T>, tick: u64, tick_of: impl Fn(&T) -> u64) {
    while queue.front().is_some_and(|s| tick_of(s) < tick) {
        queue.pop_front();
    }
}

/// Subscribes to every channel (telling `ready` once it has) and joins the samples of each
/// tick until `done` is set.
pub(crate) fn observe(
    namespace: String,
    ready: mpsc::Sender<Result<()>>,
    done: Arc<AtomicBool>,
    mut sink: Option<Box<dyn TickSink>>,
) -> Result<Observed> {
    let setup = || -> Result<_> {
        let stack = Stack::new(&namespace, "observer")?;
        let listener = stack.listener(Wake::Observer)?;
        let channels = stack.subscribe_all()?;
        let waitset = ipc::wait_set()?;
        Ok((stack, listener, waitset, channels))
    };
    let (_stack, listener, waitset, channels) = match setup() {
        Ok(parts) => {
            let _ = ready.send(Ok(()));
            parts
        }
        Err(e) => {
            let _ = ready.send(Err(anyhow!("{e:#}")));
            return Err(e);
        }
    };
    let wake = ipc::Waiter::new(&listener, &waitset)?;
    let mut pending = Pending::default();
    let mut observed = Observed {
        summary: SummaryBuilder::default(),
        final_truth: None,
        latencies_ns: Vec::new(),
        misses: 0,
        overruns: 0,
        skipped_ticks: 0,
        overrun_events: Vec::new(),
        span: None,
        seen: [0; 6],
    };
    loop {
        let finishing = done.load(Ordering::Acquire);
        pending.drain(&channels, &mut observed)?;
        while let Some(record) = pending.next_complete() {
            observed.summary.add(&record);
            let now = Instant::now();
            observed.span = Some((observed.span.map_or(now, |(first, _)| first), now));
            if let Some(sink) = &mut sink {
                sink.tick(&record)?;
            }
        }
        if finishing {
            observed.final_truth = pending.truths.back().copied();
            if let Some(sink) = &mut sink {
                sink.finish()?;
            }
            return Ok(observed);
        }
        // Batch, as the recorder does: the observer is off the real-time path, and a wake-up
        // per tick would take the services' share of the two cores.
        std::thread::sleep(Duration::from_millis(2));
        wake.wait(Duration::ZERO, Duration::from_millis(20))?;
    }
}
