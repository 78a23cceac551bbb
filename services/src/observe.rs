//! The launcher's observer: reads every channel of a run and joins the samples of each tick
//! into a [`TickRecord`] for the summary (and the caller's [`TickSink`], e.g. `--trace`).

use anyhow::{anyhow, Result};
use slipstream_ipc::{self as ipc, AllChannels, Stack};
use slipstream_schemas::{Command, Estimate, Measurement, Timing, Truth};
use slipstream_sim::{SummaryBuilder, TickRecord, TickSink};
use std::collections::VecDeque;
use std::sync::atomic::{AtomicBool, Ordering};
use std::sync::{mpsc, Arc};
use std::time::{Duration, Instant};

/// What the observer thread collected.
#[derive(Default)]
pub(crate) struct Observed {
    pub summary: SummaryBuilder,
    pub final_truth: Option<Truth>,
    pub latencies_ns: Vec<u64>,
    pub misses: u64,
    pub overruns: u64,
    pub skipped_ticks: u64,
    pub overrun_events: Vec<OverrunEvent>,
    pub miss_causes: MissCauses,
    attribution: Attribution,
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

/// Why the deadline misses of a realtime run happened, each put down to the first cause that
/// applies, in this order.
#[derive(Debug, Clone, Copy, Default, PartialEq, serde::Serialize)]
pub struct MissCauses {
    /// In the 10 ticks after an overrun (a stall of the plant or of the whole host).
    pub after_overrun: u64,
    /// The estimator and the controller together computed longer than [`COMPUTE_BUDGET_NS`].
    pub compute: u64,
    /// The plant, the estimator or the controller waited more than [`WAIT_BUDGET_NS`] for a
    /// core during the tick while ready to run (preempted, or woken with every core busy).
    pub waited_for_core: u64,
    /// The host's steal time grew within [`STEAL_WINDOW`] of the miss: the hypervisor ran
    /// something else.
    pub steal: u64,
    /// None of the above.
    pub unexplained: u64,
}

impl MissCauses {
    pub fn total(&self) -> u64 {
        self.after_overrun + self.compute + self.waited_for_core + self.steal + self.unexplained
    }
}

/// Compute time of the estimator and the controller together beyond which a miss is theirs:
/// more than half the 900 µs deadline.
pub const COMPUTE_BUDGET_NS: u64 = 450_000;
/// Wait for a core, of any one process in a tick, beyond which a miss is the scheduler's.
pub const WAIT_BUDGET_NS: u64 = 100_000;
/// How far back from a miss the host's steal time is looked at (it counts in 10 ms steps).
pub const STEAL_WINDOW: Duration = Duration::from_millis(25);
/// Completed ticks kept for attribution.
const RECENT_TICKS: usize = 256;

/// What one completed tick cost the estimator and the controller.
#[derive(Clone, Copy)]
struct TickCost {
    tick: u64,
    compute_ns: u64,
    /// Run-queue waits of the estimator and of the controller so far [ns].
    waits: (u64, u64),
}

/// A miss waiting for its tick's costs.
#[derive(Clone, Copy)]
struct Miss {
    tick: u64,
    after_overrun: bool,
    plant_waited: bool,
    stolen: bool,
}

/// The observer's bookkeeping for [`MissCauses`].
#[derive(Default)]
struct Attribution {
    recent: VecDeque<TickCost>,
    misses: VecDeque<Miss>,
    plant_wait_ns: u64,
    /// Set by the first realtime timing: only realtime runs have misses to explain.
    realtime: bool,
    /// (when, steal ticks) of the last [`STEAL_WINDOW`] and a little more.
    steal: VecDeque<(Instant, u64)>,
}

impl Attribution {
    fn sample_steal(&mut self) {
        if !self.realtime {
            return;
        }
        if let Some(ticks) = ipc::process::steal_ticks() {
            let now = Instant::now();
            self.steal.push_back((now, ticks));
            while self
                .steal
                .front()
                .is_some_and(|(t, _)| now.duration_since(*t) > 2 * STEAL_WINDOW)
            {
                self.steal.pop_front();
            }
        }
    }

    fn stolen_lately(&self) -> bool {
        let now = Instant::now();
        let mut window = self
            .steal
            .iter()
            .filter(|(t, _)| now.duration_since(*t) <= STEAL_WINDOW)
            .map(|(_, s)| *s);
        let first = window.next();
        let last = window.next_back();
        matches!((first, last), (Some(a), Some(b)) if b > a)
    }

    fn completed(&mut self, record: &TickRecord) {
        self.recent.push_back(TickCost {
            tick: record.command.tick,
            compute_ns: record.estimate.compute_ns + record.command.compute_ns,
            waits: (record.estimate.run_delay_ns, record.command.run_delay_ns),
        });
        if self.recent.len() > RECENT_TICKS {
            self.recent.pop_front();
        }
    }

    /// Puts down the misses whose tick has completed (or is too old to) to their causes.
    fn attribute(&mut self, causes: &mut MissCauses, finishing: bool) {
        let newest = self.recent.back().map_or(0, |c| c.tick);
        while let Some(miss) = self.misses.front().copied() {
            let at = self.recent.iter().position(|c| c.tick == miss.tick);
            if at.is_none() && !finishing && miss.tick + RECENT_TICKS as u64 / 2 > newest {
                break; // its command is still to come
            }
            self.misses.pop_front();
            let cost = at.map(|i| self.recent[i]);
            let before = at.and_then(|i| i.checked_sub(1)).map(|i| self.recent[i]);
            let waited = miss.plant_waited
                || matches!((cost, before), (Some(c), Some(b))
                    if c.waits.0.saturating_sub(b.waits.0) > WAIT_BUDGET_NS
                        || c.waits.1.saturating_sub(b.waits.1) > WAIT_BUDGET_NS);
            let field = if miss.after_overrun {
                &mut causes.after_overrun
            } else if cost.is_some_and(|c| c.compute_ns > COMPUTE_BUDGET_NS) {
                &mut causes.compute
            } else if waited {
                &mut causes.waited_for_core
            } else if miss.stolen {
                &mut causes.steal
            } else {
                &mut causes.unexplained
            };
            *field += 1;
        }
    }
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
        let plant_waited = t
            .run_delay_ns
            .saturating_sub(self.attribution.plant_wait_ns)
            > WAIT_BUDGET_NS;
        self.attribution.plant_wait_ns = t.run_delay_ns;
        self.attribution.realtime |= t.realtime != 0;
        if t.deadline_missed != 0 {
            let mut after_overrun = false;
            if let Some(last) = self.overrun_events.last_mut() {
                if t.tick < last.tick + OVERRUN_SHADOW_TICKS {
                    last.misses_after += 1;
                    after_overrun = true;
                }
            }
            let stolen = self.attribution.stolen_lately();
            self.attribution.misses.push_back(Miss {
                tick: t.tick,
                after_overrun,
                plant_waited,
                stolen,
            });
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

/// Keeps an observer thread off the loop's core in realtime; in lockstep only `--affinity`
/// places it.
fn place_observer((mode, cores): (slipstream_run::Mode, Option<Vec<usize>>)) {
    match mode {
        slipstream_run::Mode::Realtime => {
            ipc::process::place(ipc::process::Placement::Observer, cores.as_deref())
        }
        slipstream_run::Mode::Lockstep => {
            if let Some(cores) = &cores {
                ipc::process::pin(cores);
            }
        }
    }
}

/// Subscribes to every channel (telling `ready` once it has) and joins the samples of each
/// tick until `done` is set.
pub(crate) fn observe(
    namespace: String,
    ready: mpsc::Sender<Result<()>>,
    done: Arc<AtomicBool>,
    mut sink: Option<Box<dyn TickSink>>,
    placement: (slipstream_run::Mode, Option<Vec<usize>>),
) -> Result<Observed> {
    place_observer(placement);
    let setup = || -> Result<_> {
        let stack = Stack::new(&namespace, "observer")?;
        let channels = stack.subscribe_all()?;
        Ok((stack, channels))
    };
    let (_stack, channels) = match setup() {
        Ok(parts) => {
            let _ = ready.send(Ok(()));
            parts
        }
        Err(e) => {
            let _ = ready.send(Err(anyhow!("{e:#}")));
            return Err(e);
        }
    };
    let mut pending = Pending::default();
    let mut observed = Observed::default();
    loop {
        let finishing = done.load(Ordering::Acquire);
        observed.attribution.sample_steal();
        pending.drain(&channels, &mut observed)?;
        while let Some(record) = pending.next_complete() {
            observed.summary.add(&record);
            observed.attribution.completed(&record);
            let now = Instant::now();
            observed.span = Some((observed.span.map_or(now, |(first, _)| first), now));
            if let Some(sink) = &mut sink {
                sink.tick(&record)?;
            }
        }
        observed
            .attribution
            .attribute(&mut observed.miss_causes, finishing);
        if finishing {
            observed.final_truth = pending.truths.back().copied();
            if let Some(sink) = &mut sink {
                sink.finish()?;
            }
            return Ok(observed);
        }
        // Batch, as the recorder does: the observer is off the real-time path, and nothing
        // wakes it (a wake-up a tick would cost the loop's processes a system call each).
        std::thread::sleep(Duration::from_millis(2));
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    fn record(tick: u64, compute_ns: u64, estimator_wait_ns: u64) -> TickRecord {
        TickRecord {
            measurement: Measurement::default(),
            truth: Truth::default(),
            estimate: Estimate {
                tick,
                compute_ns,
                run_delay_ns: estimator_wait_ns,
                ..Estimate::default()
            },
            command: Command {
                tick,
                ..Command::default()
            },
            event: None,
        }
    }

    fn timing(tick: u64, missed: bool, plant_wait_ns: u64, overrun_ns: u64) -> Timing {
        Timing {
            tick,
            deadline_missed: u32::from(missed),
            run_delay_ns: plant_wait_ns,
            overrun_ns,
            ..Timing::default()
        }
    }

    #[test]
    fn each_miss_is_put_down_to_the_first_cause_that_applies() {
        let mut observed = Observed::default();
        // Tick 10: the estimator computed 600 µs. Tick 20: it waited 300 µs for a core.
        // Tick 30: the plant waited. Tick 40: nothing to blame. Tick 101 follows an overrun
        // at tick 100.
        let mut estimator_wait = 0;
        for k in 0..120 {
            if k == 20 {
                estimator_wait += 300_000;
            }
            let compute = if k == 10 { 600_000 } else { 20_000 };
            observed
                .attribution
                .completed(&record(k, compute, estimator_wait));
            let plant_wait = if k >= 30 { 250_000 } else { 0 };
            let missed = [10, 20, 30, 40, 101].contains(&k);
            let overrun = if k == 100 { 3_000_000 } else { 0 };
            observed.add_timing(&timing(k, missed, plant_wait, overrun));
        }
        let mut causes = MissCauses::default();
        observed.attribution.attribute(&mut causes, true);
        assert_eq!(
            causes,
            MissCauses {
                after_overrun: 1,
                compute: 1,
                waited_for_core: 2,
                steal: 0,
                unexplained: 1,
            }
        );
        assert_eq!(observed.overrun_events[0].misses_after, 1);
    }
}
