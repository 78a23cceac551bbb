//! The launcher's observer: reads the channels of a run and joins the samples of each tick
//! into a [`TickRecord`] for the summary (and the caller's [`TickSink`], e.g. `--trace`) —
//! live, or from the run's recording once it is finished ([`Reading`]).

use anyhow::{anyhow, Context, Result};
use slipstream_ipc::{self as ipc, AllChannels, Stack};
use slipstream_schemas::{Command, Estimate, Log, Measurement, Sample, Timing, Truth};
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
    /// Each joined tick's estimate: how long the estimator computed it [ns].
    pub estimate_compute_ns: Vec<u64>,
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
    /// A tick joined from its samples: into the summary, with its estimate's compute time.
    fn joined(&mut self, record: &TickRecord) {
        self.summary.add(record);
        self.estimate_compute_ns.push(record.estimate.compute_ns);
    }

    /// A tick completed `now`: the run's span runs from the first to the last.
    fn mark_completed(&mut self, now: Instant) {
        self.span = Some((self.span.map_or(now, |(first, _)| first), now));
    }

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

/// What the observer reads live.
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
pub(crate) enum Reading {
    /// Every channel: the ticks are joined as the run goes.
    Everything,
    /// Timing and log alone, and the ticks joined from the recording once it is finished
    /// ([`join_recording`]). For a recorded lockstep run: its publishers wait for every
    /// subscriber, so the file holds every sample, and the loop's samples then have one
    /// reader besides the loop (the recorder) instead of two (docs/recording.md#what-recording-costs-the-loop).
    TimingAndLog,
}

/// The observer's subscriptions, as its [`Reading`] asks.
enum Channels {
    All(AllChannels),
    TimingAndLog(ipc::Sub<Timing>, ipc::Sub<Log>),
}

impl Channels {
    fn subscribe(stack: &Stack, reading: Reading) -> Result<Self> {
        Ok(match reading {
            Reading::Everything => Self::All(stack.subscribe_all()?),
            Reading::TimingAndLog => {
                Self::TimingAndLog(stack.observer_subscriber()?, stack.observer_subscriber()?)
            }
        })
    }
}

/// Counts the logs and takes in the timings queued in shared memory; with nothing joined
/// live, the first and the last timing mark the run's span.
fn drain_timing_and_log(
    timings: &ipc::Sub<Timing>,
    logs: &ipc::Sub<Log>,
    observed: &mut Observed,
    marks_span: bool,
) -> Result<()> {
    while logs.receive()?.is_some() {
        observed.seen[5] += 1;
    }
    while let Some(s) = timings.receive()? {
        observed.seen[4] += 1;
        observed.add_timing(s.payload());
        if marks_span {
            observed.mark_completed(Instant::now());
        }
    }
    Ok(())
}

impl Pending {
    /// Moves everything queued in shared memory into the pending queues.
    fn drain(&mut self, channels: &Channels, observed: &mut Observed) -> Result<()> {
        let (measurements, truths, estimates, commands, timings, logs) = match channels {
            Channels::All(all) => all,
            Channels::TimingAndLog(timings, logs) => {
                return drain_timing_and_log(timings, logs, observed, true)
            }
        };
        while let Some(s) = measurements.receive()? {
            self.push(*s.payload(), &mut observed.seen);
        }
        while let Some(s) = truths.receive()? {
            self.push(*s.payload(), &mut observed.seen);
        }
        while let Some(s) = estimates.receive()? {
            self.push(*s.payload(), &mut observed.seen);
        }
        while let Some(s) = commands.receive()? {
            self.push(*s.payload(), &mut observed.seen);
        }
        drain_timing_and_log(timings, logs, observed, false)
    }

    /// Queues one sample of a data channel, counting it.
    fn push<T: Joined>(&mut self, sample: T, seen: &mut [u64; 6]) {
        T::queue(self).push_back(sample);
        seen[T::INDEX] += 1;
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

/// A data channel's sample type, which [`Pending`] queues until its tick is complete.
trait Joined: Sample + Copy {
    /// Its place in `TOPICS` (and in [`Observed::seen`]).
    const INDEX: usize;
    fn queue(pending: &mut Pending) -> &mut VecDeque<Self>;
}

macro_rules! joined {
    ($($t:ty => $index:literal, $field:ident;)*) => {$(
        impl Joined for $t {
            const INDEX: usize = $index;
            fn queue(pending: &mut Pending) -> &mut VecDeque<Self> {
                &mut pending.$field
            }
        }
    )*};
}

joined! {
    Measurement => 0, measurements;
    Truth => 1, truths;
    Estimate => 2, estimates;
    Command => 3, commands;
}

/// Decodes one recorded message of a data channel into the pending queues.
fn push_recorded<T: Joined>(pending: &mut Pending, data: &[u8], seen: &mut [u64; 6]) -> Result<()> {
    let sample = T::from_cdr(data).map_err(|e| anyhow!("a {} message: {e}", T::TOPIC))?;
    pending.push(sample, seen);
    Ok(())
}

/// Joins the ticks of a finished recording into `observed`'s summary and `sink`, as the live
/// observer does with what it reads ([`Reading::TimingAndLog`]); the data channels' counts
/// are the file's.
pub(crate) fn join_recording(
    path: &std::path::Path,
    observed: &mut Observed,
    mut sink: Option<Box<dyn TickSink>>,
) -> Result<()> {
    let context = || format!("reading the run's recording {}", path.display());
    let bytes = std::fs::read(path).with_context(context)?;
    let mut pending = Pending::default();
    let mut failed = None;
    let mut each = |message: &mcap::Message<'_>| -> Result<()> {
        let (data, seen) = (&message.data[..], &mut observed.seen);
        match message.channel.topic.as_str() {
            Measurement::TOPIC => push_recorded::<Measurement>(&mut pending, data, seen)?,
            Truth::TOPIC => push_recorded::<Truth>(&mut pending, data, seen)?,
            Estimate::TOPIC => push_recorded::<Estimate>(&mut pending, data, seen)?,
            Command::TOPIC => push_recorded::<Command>(&mut pending, data, seen)?,
            _ => return Ok(()), // timing and log: read live
        }
        while let Some(record) = pending.next_complete() {
            observed.joined(&record);
            if let Some(sink) = &mut sink {
                sink.tick(&record)?;
            }
        }
        Ok(())
    };
    slipstream_recorder::for_each_checked_message(&bytes, |message| {
        if failed.is_none() {
            failed = each(message).err();
        }
    })
    .map_err(|e| anyhow!("{e}"))
    .with_context(context)?;
    if let Some(e) = failed {
        return Err(e.context(context()));
    }
    observed.final_truth = pending.truths.back().copied();
    if let Some(sink) = &mut sink {
        sink.finish()?;
    }
    Ok(())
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

/// Subscribes to the channels `reading` names (telling `ready` once it has) and joins the
/// samples of each tick until `done` is set.
pub(crate) fn observe(
    namespace: String,
    ready: mpsc::Sender<Result<()>>,
    done: Arc<AtomicBool>,
    (reading, mut sink): (Reading, Option<Box<dyn TickSink>>),
    placement: (slipstream_run::Mode, Option<Vec<usize>>),
) -> Result<Observed> {
    place_observer(placement);
    let setup = || -> Result<_> {
        let stack = Stack::new(&namespace, "observer")?;
        let channels = Channels::subscribe(&stack, reading)?;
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
            observed.joined(&record);
            observed.attribution.completed(&record);
            observed.mark_completed(Instant::now());
            if let Some(sink) = &mut sink {
                sink.tick(&record)?;
            }
        }
        observed
            .attribution
            .attribute(&mut observed.miss_causes, finishing);
        if finishing {
            if reading == Reading::Everything {
                observed.final_truth = pending.truths.back().copied();
            }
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

    /// The ticks a sink was given, shared with the test.
    struct Ticks(std::sync::Arc<std::sync::Mutex<Vec<u64>>>);

    impl TickSink for Ticks {
        fn tick(&mut self, record: &TickRecord) -> std::io::Result<()> {
            let k = record.command.tick;
            let same = [
                record.measurement.tick,
                record.truth.tick,
                record.estimate.tick,
            ];
            assert_eq!(same, [k; 3], "one tick's samples joined");
            self.0.lock().unwrap().push(k);
            Ok(())
        }
        fn finish(&mut self) -> std::io::Result<()> {
            Ok(())
        }
    }

    /// A recording of `ticks` ticks written in the recorder's order: each 2 ms pass drains the
    /// measurements first and the commands last, so a pass holds commands of fewer ticks.
    fn recording(path: &std::path::Path, ticks: u64) {
        use slipstream_recorder::{Compress, Recorder};
        let mut recorder =
            Recorder::create_with(path, &Default::default(), 0, Compress::AtFinish).unwrap();
        macro_rules! put {
            ($sample:ident, $k:expr) => {
                let sample = $sample {
                    tick: $k,
                    ..Default::default()
                };
                recorder.record(&sample, $k, 0).unwrap()
            };
        }
        let mut commanded = 0;
        for pass in (0..ticks).step_by(3) {
            for k in pass..(pass + 3).min(ticks) {
                put!(Measurement, k);
                put!(Truth, k);
            }
            let upto = (pass + 2).min(ticks);
            for k in commanded..upto {
                put!(Estimate, k);
                put!(Command, k);
            }
            commanded = commanded.max(upto);
        }
        for k in commanded..ticks {
            put!(Estimate, k);
            put!(Command, k);
        }
        put!(Truth, ticks); // the plant's state after the last command
        recorder.finish().unwrap();
    }

    #[test]
    fn each_data_channel_counts_in_its_topics_place() {
        use slipstream_schemas::TOPICS;
        assert_eq!(TOPICS[Measurement::INDEX], Measurement::TOPIC);
        assert_eq!(TOPICS[Truth::INDEX], Truth::TOPIC);
        assert_eq!(TOPICS[Estimate::INDEX], Estimate::TOPIC);
        assert_eq!(TOPICS[Command::INDEX], Command::TOPIC);
    }

    #[test]
    fn a_recordings_ticks_join_as_the_live_observer_joins_them() {
        let dir = std::env::temp_dir().join(format!("slipstream-join-{}", std::process::id()));
        std::fs::create_dir_all(&dir).unwrap();
        let path = dir.join("run.mcap");
        recording(&path, 10);
        let (mut observed, seen) = (Observed::default(), std::sync::Arc::default());
        join_recording(
            &path,
            &mut observed,
            Some(Box::new(Ticks(std::sync::Arc::clone(&seen)))),
        )
        .unwrap();
        assert_eq!(*seen.lock().unwrap(), (0..10).collect::<Vec<_>>());
        assert_eq!(&observed.seen[..4], &[10, 11, 10, 10]);
        assert_eq!(observed.final_truth.map(|t| t.tick), Some(10));

        // A file cut short is refused by its name, not joined in part.
        let bytes = std::fs::read(&path).unwrap();
        std::fs::write(&path, &bytes[..bytes.len() / 2]).unwrap();
        let e = join_recording(&path, &mut Observed::default(), None).unwrap_err();
        assert!(format!("{e:#}").contains("run.mcap"), "{e:#}");
        std::fs::remove_dir_all(dir).unwrap();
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
