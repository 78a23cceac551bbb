//! The three service processes: thin loops around the algorithm libraries.

use anyhow::{bail, Context, Result};
use slipstream_controller::{ControllerEvent, SlipController};
use slipstream_ipc::process::{self, TERMINATED_EXIT_CODE};
use slipstream_ipc::{self as ipc, Pub, Stack, Waiter, Wake};
use slipstream_plant::{Plant, PlantStatus};
use slipstream_run::{Mode, Overrun, RunSpec, Scheduling, TickWait};
use slipstream_schemas::{
    Command, Estimate, Log, LogLevel, Measurement, Role, Timing, Truth, TICK_NS,
};
use slipstream_sim::RunConfig;
use slipstream_vehicle::MeasurementFault;
use std::collections::VecDeque;
use std::time::{Duration, Instant};

/// Arguments of a service process: the run plus where its services live.
#[derive(Debug, Clone, clap::Parser)]
pub struct ServiceArgs {
    #[command(flatten)]
    pub spec: RunSpec,
    /// Namespace of the run's iceoryx2 services.
    #[arg(long)]
    pub namespace: String,
    #[arg(long, value_enum, default_value = "lockstep")]
    pub mode: Mode,
    /// What the realtime plant does after a stall.
    #[arg(long, value_enum, default_value = "skip")]
    pub overrun: Overrun,
    /// Processes that read every channel from the first tick, at their own pace (the
    /// launcher's observer, the recorder). Nothing wakes them: they drain every few
    /// milliseconds, so no process of the loop spends a system call a tick on them.
    #[arg(long, default_value_t = 1)]
    pub observers: usize,
    /// Of those, the ones that read the data channels too (measurement, truth, estimate,
    /// command); the others read timing and log alone. All of them when not given.
    #[arg(long)]
    pub data_observers: Option<usize>,
    #[command(flatten)]
    pub scheduling: Scheduling,
    /// The launcher's pid: the process ends with it.
    #[arg(long)]
    pub launcher_pid: Option<i32>,
}

impl ServiceArgs {
    pub fn config(&self) -> Result<RunConfig> {
        self.spec.run_config().context("building the run")
    }
}

/// How long to spin (yielding) on a wake-up before blocking. A blocking wake-up costs ~30 µs
/// a hop; in lockstep a whole tick takes less than 100 µs, so a peer spinning that long is
/// usually still awake when its next input comes. In realtime the three share one core at
/// SCHED_FIFO (see [`realtime_scheduling`]): a spin would only hold that core from the process
/// it waits for, so they block at once. `--spin-us` overrides both.
fn spin(args: &ServiceArgs) -> Duration {
    if let Some(us) = args.scheduling.spin_us {
        return Duration::from_micros(us);
    }
    match args.mode {
        Mode::Lockstep => Duration::from_micros(100),
        Mode::Realtime => Duration::ZERO,
    }
}

/// Block this long before checking for a termination request.
const IDLE: Duration = Duration::from_millis(50);
/// Peers must have connected within this.
const STARTUP: Duration = Duration::from_secs(20);
/// In lockstep, a chain that has not answered tick k in this long is stuck (an estimator
/// command that hangs, say): the plant ends the run with an error instead of waiting forever.
const LOCKSTEP_STALL: Duration = Duration::from_secs(10);
/// In realtime mode, command k must arrive this long after tick k started.
const DEADLINE: Duration = Duration::from_micros(900);
/// In realtime mode, the controller waits this long for estimate k before using what it has.
const ESTIMATE_BUDGET: Duration = Duration::from_micros(300);

/// Publishes a log line formatted straight into the sample (no allocation on the 1 kHz path).
fn log(logs: &Pub<Log>, tick: u64, level: LogLevel, role: Role, text: std::fmt::Arguments<'_>) {
    let _ = logs.send_copy(Log::format(tick, tick * TICK_NS, level, role, text));
}

/// In realtime mode: SCHED_FIFO and locked memory where the machine allows them, and the three
/// processes on one core (the observers on the others). Says on stderr when the machine
/// refuses, and runs on without (and unpinned: at ordinary priority one shared core would
/// queue each wake-up behind the waker).
/// SCHED_FIFO priorities go along the chain (`Scheduling::fifo_priority`): each process a step
/// above the one that wakes it, so that on their shared core it runs the moment it is woken (the
/// plant is woken by its clock).
fn realtime_scheduling(role: Role, scheduling: &Scheduling) {
    // At SCHED_FIFO a yield only lets processes of the same priority in; spin plainly.
    ipc::yield_while_spinning(false);
    match ipc::process::realtime_scheduling(scheduling.fifo_priority(role)) {
        Ok(()) => ipc::process::place(ipc::process::Placement::Loop, scheduling.cores(role)),
        Err(refused) => eprintln!(
            "slipstream-{role}: running without {} ({}); expect more deadline misses",
            refused.what, refused.error
        ),
    }
}

/// The process's node; in realtime mode its publishers never wait for a stalled subscriber.
fn open_stack(args: &ServiceArgs, role: Role) -> Result<Stack> {
    let mut stack = Stack::supervised(&args.namespace, role.name())?;
    if args.mode == Mode::Realtime {
        stack.never_wait_for_subscribers();
    }
    Ok(stack)
}

/// Whether (publishers, subscribers) reach both minimums.
fn at_least(peers: (usize, usize), min: (usize, usize)) -> bool {
    peers.0 >= min.0 && peers.1 >= min.1
}

/// Waits until every peer of the plant listens: a sample nobody reads yet would be lost.
fn wait_for_peers(stack: &Stack, observers: usize, data_observers: Option<usize>) -> Result<()> {
    let (o, d) = (observers, data_observers.unwrap_or(observers));
    let started = Instant::now();
    loop {
        // Observers (the launcher, the recorder) read timing and log, and `d` of them the
        // data channels. The estimator subscribes to truth (when its variant reads it) before
        // measurements.
        let ready = stack.peers::<Measurement>()?.1 >= 2 + d
            && stack.peers::<Truth>()?.1 >= d
            && at_least(stack.peers::<Estimate>()?, (1, 1 + d))
            && at_least(stack.peers::<Command>()?, (1, 1 + d))
            && stack.peers::<Timing>()?.1 >= o
            && stack.peers::<Log>()?.1 >= o
            && stack.listeners(Wake::Estimator)? >= 1
            && stack.listeners(Wake::Controller)? >= 1;
        if ready {
            return Ok(());
        }
        if started.elapsed() > STARTUP || stack.termination_requested() {
            bail!("the estimator, controller and observers (launcher, recorder, live view) did not all connect within {STARTUP:?}");
        }
        std::thread::sleep(Duration::from_millis(1));
    }
}

/// The plant's ports.
struct PlantPorts {
    commands: ipc::Sub<Command>,
    truths: Pub<Truth>,
    measurements: Pub<Measurement>,
    timings: Pub<Timing>,
    logs: Pub<Log>,
    wake_estimator: ipc::Notify,
    wake_controller: ipc::Notify,
}

impl PlantPorts {
    fn open(stack: &Stack) -> Result<Self> {
        Ok(Self {
            commands: stack.subscriber::<Command>()?,
            truths: stack.publisher::<Truth>()?,
            measurements: stack.publisher::<Measurement>()?,
            timings: stack.publisher::<Timing>()?,
            logs: stack.publisher::<Log>()?,
            wake_estimator: stack.notifier(Wake::Estimator)?,
            wake_controller: stack.notifier(Wake::Controller)?,
        })
    }

    /// Truth k and measurement k out, and the chain woken.
    fn publish_tick(&self, tick: &slipstream_plant::Tick, realtime: bool) -> Result<()> {
        self.truths
            .send_copy(tick.truth)
            .context("publishing truth")?;
        self.measurements
            .send_copy(tick.measurement)
            .context("publishing the measurement")?;
        self.wake_estimator
            .notify()
            .context("waking the estimator")?;
        if realtime {
            self.wake_controller
                .notify()
                .context("waking the controller")?;
        }
        Ok(())
    }

    fn publish_timing(&self, timing: Timing) -> Result<()> {
        self.timings
            .send_copy(timing)
            .context("publishing timing")?;
        Ok(())
    }

    fn log_miss(&self, k: u64, torque_nm: f64) {
        let text =
            format_args!("tick {k}: command missed its deadline; holding {torque_nm:.1} N·m");
        log(&self.logs, k, LogLevel::Warn, Role::Plant, text);
    }

    /// The run ended inside a skip after tick k: no tick follows to carry it, so a timing of the
    /// final tick does, and the skipped ticks are still accounted for.
    fn publish_final_skip(
        &self,
        k: u64,
        (late, skipped): (Duration, u64),
        overruns: u64,
        misses: u64,
    ) -> Result<()> {
        self.publish_timing(Timing {
            tick: k + 1 + skipped,
            overruns,
            overrun_ns: late.as_nanos() as u64,
            skipped_ticks: skipped,
            realtime: 1,
            deadline_misses: misses,
            ..Timing::default()
        })
    }

    /// Command k, or `None` once its deadline has passed (realtime only).
    fn await_command(
        &self,
        k: u64,
        wake_me: &Waiter<'_>,
        stack: &Stack,
        (mode, spin): (Mode, Duration),
        deadline: Instant,
    ) -> Result<Option<Command>> {
        let waiting_since = Instant::now();
        loop {
            while let Some(sample) = self.commands.receive().context("receiving commands")? {
                if sample.tick == k {
                    return Ok(Some(*sample.payload()));
                }
            }
            if mode == Mode::Realtime {
                let now = Instant::now();
                if now >= deadline {
                    return Ok(None);
                }
                wake_me.wait(Duration::ZERO, deadline - now)?;
            } else {
                let command_waiting = || self.commands.has_samples().unwrap_or(true);
                if !wake_me.wait_for(spin, IDLE, command_waiting)? && stack.termination_requested()
                {
                    return Err(Terminated.into());
                }
                if waiting_since.elapsed() > LOCKSTEP_STALL {
                    bail!("no command for tick {k} within {LOCKSTEP_STALL:?}: the estimator or the controller stopped answering");
                }
            }
        }
    }

    /// The state after the last tick (for the stop distance and time) and how the run ended.
    fn publish_end(&self, plant: &mut Plant, status: PlantStatus) -> Result<()> {
        let last = plant.observe();
        self.truths
            .send_copy(last.truth)
            .context("publishing truth")?;
        let how = if status == PlantStatus::Stopped {
            "stopped"
        } else {
            "reached the time limit"
        };
        let k = last.truth.tick;
        log(
            &self.logs,
            k,
            LogLevel::Info,
            Role::Plant,
            format_args!("run {how} after {k} ticks"),
        );
        Ok(())
    }
}

/// The plant: publishes measurement and truth, waits for the command, integrates.
pub fn plant(args: &ServiceArgs) -> Result<()> {
    let config = args.config()?;
    let stack = open_stack(args, Role::Plant)?;
    let (listener, waitset) = (stack.listener(Wake::Plant)?, ipc::wait_set()?);
    let wake_me = Waiter::new(&listener, &waitset)?;
    let ports = PlantPorts::open(&stack)?;
    let mut plant = Plant::new(config.scenario.plant_config(config.seed()))?;
    wait_for_peers(&stack, args.observers, args.data_observers)?;
    let realtime = args.mode == Mode::Realtime;
    if realtime {
        realtime_scheduling(Role::Plant, &args.scheduling);
    }
    let mut run_delay = process::RunDelay::of_this_thread();
    let mut clock = TickClock::new(Instant::now(), args.scheduling.tick_wait);
    let mut torque_nm = 0.0;
    let mut misses = 0u64;
    // The overrun this tick follows: how late it started, and the ticks skipped before it.
    let mut after_overrun = (Duration::ZERO, 0u64);
    loop {
        let tick = plant.observe();
        let k = tick.truth.tick;
        let tick_start = clock.start_of(k);
        // From before the sends: a peer that preempts the plant as it is woken (a higher
        // priority, the same core) would otherwise run before the clock starts.
        let sent = Instant::now();
        ports.publish_tick(&tick, realtime)?;
        let command = ports.await_command(
            k,
            &wake_me,
            &stack,
            (args.mode, spin(args)),
            tick_start + DEADLINE,
        )?;
        let latency = sent.elapsed();
        match command {
            Some(c) => torque_nm = c.torque_nm,
            None => {
                misses += 1;
                ports.log_miss(k, torque_nm);
            }
        }
        ports.publish_timing(Timing {
            tick: k,
            t_ns: k * TICK_NS,
            loop_latency_ns: latency.as_nanos() as u64,
            deadline_misses: misses,
            deadline_missed: u32::from(command.is_none()),
            realtime: u32::from(realtime),
            overruns: clock.overruns,
            overrun_ns: after_overrun.0.as_nanos() as u64,
            skipped_ticks: after_overrun.1,
            run_delay_ns: if realtime { run_delay.read() } else { 0 },
        })?;
        after_overrun = (Duration::ZERO, 0);

        let mut status = plant.advance(torque_nm);
        if realtime && status == PlantStatus::Running {
            let overran = catch_up(
                &mut clock,
                &mut plant,
                (k, torque_nm),
                args.overrun,
                &ports.logs,
            );
            if let Some((late, skipped, after)) = overran {
                after_overrun = (late, skipped);
                status = after;
            }
        }
        if status != PlantStatus::Running {
            if after_overrun.1 > 0 {
                ports.publish_final_skip(k, after_overrun, clock.overruns, misses)?;
            }
            return ports.publish_end(&mut plant, status);
        }
        if k % 256 == 0 && stack.termination_requested() {
            return Err(Terminated.into());
        }
    }
}

/// Realtime: waits for the start of tick k + 1. After an overrun the ticks whose time has
/// passed are integrated with `torque_nm` held (`skip`) or the clock restarts (`stretch`), and
/// it is logged; then (how late, ticks skipped, the plant's status after them).
fn catch_up(
    clock: &mut TickClock,
    plant: &mut Plant,
    (k, torque_nm): (u64, f64),
    overrun: Overrun,
    logs: &Pub<Log>,
) -> Option<(Duration, u64, PlantStatus)> {
    let late = clock.wait_for(k + 1)?;
    let passed = match overrun {
        Overrun::Skip => late.as_nanos() as u64 / TICK_NS,
        Overrun::Stretch => 0,
    };
    // The skipped ticks' time passed with the command held: integrate it (up to the end of
    // the run, if it comes first).
    let (mut skipped, mut status) = (0, PlantStatus::Running);
    while skipped < passed && status == PlantStatus::Running {
        status = plant.advance(torque_nm);
        skipped += 1;
    }
    clock.overran(k + 1 + skipped, overrun);
    let text = format_args!(
        "tick {}: started {:.1} ms late (overrun {}); {}",
        k + 1,
        late.as_secs_f64() * 1e3,
        clock.overruns,
        match overrun {
            Overrun::Skip => "skipped the ticks whose time had passed",
            Overrun::Stretch => "tick clock restarted",
        }
    );
    log(logs, k + 1, LogLevel::Warn, Role::Plant, text);
    Some((late, skipped, status))
}

/// The realtime plant's tick clock: tick k starts at `anchor + (k − anchor_tick) · 1 ms`.
struct TickClock {
    anchor: Instant,
    anchor_tick: u64,
    overruns: u64,
    /// Sleep on a timerfd instead of `nanosleep` (`--tick-wait timerfd`).
    timer: Option<process::TickTimer>,
}

impl TickClock {
    fn new(start: Instant, wait: TickWait) -> Self {
        let timer = (wait == TickWait::Timerfd)
            .then(process::TickTimer::new)
            .flatten();
        Self {
            anchor: start,
            anchor_tick: 0,
            overruns: 0,
            timer,
        }
    }

    fn start_of(&self, k: u64) -> Instant {
        self.anchor + Duration::from_nanos(k.saturating_sub(self.anchor_tick) * TICK_NS)
    }

    /// Sleeps until tick k's start; returns how late it is instead when that is a whole period
    /// or more (an overrun, which the caller resolves with [`TickClock::overran`]).
    fn wait_for(&mut self, k: u64) -> Option<Duration> {
        let start = self.start_of(k);
        let now = Instant::now();
        if start > now {
            if self.timer.as_ref().is_some_and(|t| t.sleep_until(start)) {
                return None;
            }
            std::thread::sleep(start.saturating_duration_since(Instant::now()));
            return None;
        }
        let late = now - start;
        (late.as_nanos() as u64 >= TICK_NS).then_some(late)
    }

    /// After an overrun, tick `next` is the one to run now: with `skip` it already is on the
    /// clock (less than a period late); with `stretch` the clock restarts from it.
    fn overran(&mut self, next: u64, policy: Overrun) {
        self.overruns += 1;
        if policy == Overrun::Stretch {
            self.anchor = Instant::now();
            self.anchor_tick = next;
        }
    }
}

/// The estimator: measurement k in, estimate k out.
pub fn estimator(args: &ServiceArgs) -> Result<()> {
    let config = args.config()?;
    // Built before the ports: once connected, the estimator is ready for tick 0.
    let mut estimator = config.estimator.build(config.scenario.vehicle)?;
    let stack = open_stack(args, Role::Estimator)?;
    let listener = stack.listener(Wake::Estimator)?;
    let waitset = ipc::wait_set()?;
    let wake_me = Waiter::new(&listener, &waitset)?;
    // Truth before measurements: once the plant sees the measurement subscriber, the truth
    // one is there too. Only `gt` and `oracle` read it; for the others the plant's truth goes
    // to the observers alone.
    let truths = if estimator.reads_truth() {
        Some(stack.subscriber::<Truth>()?)
    } else {
        None
    };
    let measurements = stack.subscriber::<Measurement>()?;
    let estimates = stack.publisher::<Estimate>()?;
    let logs = stack.publisher::<Log>()?;
    let wake_controller = stack.notifier(Wake::Controller)?;
    let realtime = args.mode == Mode::Realtime;
    if realtime {
        realtime_scheduling(Role::Estimator, &args.scheduling);
    }
    let mut run_delay = process::RunDelay::of_this_thread();
    let mut truth = VecDeque::<Truth>::new();
    // The fault of the measurements being rejected now, and since when.
    let mut rejecting: Option<(MeasurementFault, u64)> = None;
    let mut loops: u32 = 0;
    loop {
        while let Some(m) = measurements.receive().context("receiving measurements")? {
            let m = *m.payload();
            // Truth k is published before measurement k.
            if let Some(truths) = &truths {
                while let Some(t) = truths.receive().context("receiving truth")? {
                    truth.push_back(*t.payload());
                }
            }
            while truth.front().is_some_and(|t| t.tick < m.tick) {
                truth.pop_front();
            }
            let optimal = truth
                .front()
                .filter(|t| t.tick == m.tick)
                .map_or(f64::NAN, |t| t.optimal_slip);
            let started = Instant::now();
            let mut estimate = estimator.step(&m, optimal);
            estimate.compute_ns = started.elapsed().as_nanos() as u64;
            if realtime {
                estimate.run_delay_ns = run_delay.read();
            }
            rejecting = report_rejections(&logs, m.tick, estimator.measurement_fault(), rejecting);
            estimates
                .send_copy(estimate)
                .context("publishing the estimate")?;
            wake_controller.notify().context("waking the controller")?;
        }
        let measurement_waiting = || measurements.has_samples().unwrap_or(true);
        let woke = wake_me.wait_for(spin(args), IDLE, measurement_waiting)?;
        // In lockstep a wake-up comes every tick: look at the flag now and then regardless.
        loops = loops.wrapping_add(1);
        if (!woke || loops.is_multiple_of(64)) && stack.termination_requested() {
            return Err(Terminated.into());
        }
    }
}

/// Logs when measurements start being rejected, why, and when they are valid again; returns
/// the fault being rejected now and since when.
fn report_rejections(
    logs: &Pub<Log>,
    k: u64,
    fault: Option<MeasurementFault>,
    rejecting: Option<(MeasurementFault, u64)>,
) -> Option<(MeasurementFault, u64)> {
    let role = Role::Estimator;
    match (fault, rejecting) {
        (Some(fault), None) => {
            let text = format_args!("measurement rejected: {fault}; holding the last estimate");
            log(logs, k, LogLevel::Warn, role, text);
            Some((fault, k))
        }
        (Some(fault), Some((was, since))) if fault != was => {
            let text = format_args!("measurement rejected: {fault} (since tick {since}: {was})");
            log(logs, k, LogLevel::Warn, role, text);
            Some((fault, since))
        }
        (None, Some((_, since))) => {
            let text = format_args!("measurements valid again after {} rejected", k - since);
            log(logs, k, LogLevel::Info, role, text);
            None
        }
        (_, same) => same,
    }
}

/// Logs a fallback the controller entered or left (rare: off the per-tick path).
fn report_event(logs: &Pub<Log>, k: u64, event: ControllerEvent) {
    let level = match event {
        ControllerEvent::FallbackLeft | ControllerEvent::Resumed { .. } => LogLevel::Info,
        ControllerEvent::FallbackEntered(_) | ControllerEvent::Released { .. } => LogLevel::Warn,
    };
    let role = Role::Controller;
    match event {
        ControllerEvent::FallbackEntered(reason) => {
            let text =
                format_args!("tick {k}: falling back to the conservative set point ({reason:?})");
            log(logs, k, level, role, text);
            eprintln!("slipstream-controller: {text}");
        }
        ControllerEvent::FallbackLeft => {
            let text = format_args!("tick {k}: tracking the estimate again");
            log(logs, k, level, role, text);
            eprintln!("slipstream-controller: {text}");
        }
        // Releases can come every few seconds: on /stack/log, not on the terminal.
        ControllerEvent::Released { cause, slip } => {
            let text = format_args!("tick {k}: anti-lock release ({cause:?}, slip {slip:.3})");
            log(logs, k, level, role, text);
        }
        ControllerEvent::Resumed { ticks } => {
            let text = format_args!("tick {k}: anti-lock resumed tracking after {ticks} ticks");
            log(logs, k, level, role, text);
        }
    }
}

/// The controller: measurement k and estimate k in, command k out.
pub fn controller(args: &ServiceArgs) -> Result<()> {
    let config = args.config()?;
    let mut controller = SlipController::new(config.controller_config())?;
    let stack = open_stack(args, Role::Controller)?;
    let listener = stack.listener(Wake::Controller)?;
    let waitset = ipc::wait_set()?;
    let wake_me = Waiter::new(&listener, &waitset)?;
    let measurements = stack.subscriber::<Measurement>()?;
    let estimates = stack.subscriber::<Estimate>()?;
    let commands = stack.publisher::<Command>()?;
    let logs = stack.publisher::<Log>()?;
    let wake_plant = stack.notifier(Wake::Plant)?;
    let realtime = args.mode == Mode::Realtime;
    let mut loops: u32 = 0;
    if realtime {
        realtime_scheduling(Role::Controller, &args.scheduling);
    }
    let mut run_delay = process::RunDelay::of_this_thread();
    let mut latest: Option<Estimate> = None;
    let mut pending: VecDeque<(Measurement, Instant)> = VecDeque::new();
    let mut previous_tick = 0u64;
    loop {
        while let Some(e) = estimates.receive().context("receiving estimates")? {
            latest = Some(*e.payload());
        }
        while let Some(m) = measurements.receive().context("receiving measurements")? {
            pending.push_back((*m.payload(), Instant::now()));
        }
        let mut wait_until = None;
        while let Some(&(m, arrived)) = pending.front() {
            let fresh = latest.is_some_and(|e| e.tick >= m.tick);
            if !fresh {
                if !realtime {
                    break; // lockstep: estimate k will come
                }
                // Wait for estimate k only while the estimator keeps up: once it has missed a
                // tick, waiting again would only push the command towards the plant's deadline.
                // (The plant may skip ticks after an overrun: compare with the measurement
                // before this one, not with k − 1.)
                let keeping_up = latest.is_none_or(|e| e.tick >= previous_tick);
                let give_up = arrived + ESTIMATE_BUDGET;
                if keeping_up && Instant::now() < give_up {
                    wait_until = Some(give_up);
                    break;
                }
            }
            pending.pop_front();
            previous_tick = m.tick;
            let started = Instant::now();
            let mut output = controller.step(&m, latest.as_ref());
            if realtime {
                output.command.compute_ns = started.elapsed().as_nanos() as u64;
                output.command.run_delay_ns = run_delay.read();
            }
            commands
                .send_copy(output.command)
                .context("publishing the command")?;
            wake_plant.notify().context("waking the plant")?;
            if let Some(event) = output.event {
                report_event(&logs, m.tick, event);
            }
        }
        let woke = await_input(
            &wake_me,
            (&estimates, &measurements),
            spin(args),
            wait_until,
        )?;
        loops = loops.wrapping_add(1);
        let idle = !woke && wait_until.is_none();
        if (idle || loops.is_multiple_of(64)) && stack.termination_requested() {
            return Err(Terminated.into());
        }
    }
}

/// The controller's wait for its next estimate or measurement: spinning first unless it waits
/// for an estimate only `until` a measurement's budget runs out; whether a wake-up came.
fn await_input(
    wake_me: &Waiter<'_>,
    (estimates, measurements): (&ipc::Sub<Estimate>, &ipc::Sub<Measurement>),
    spin: Duration,
    until: Option<Instant>,
) -> Result<bool> {
    let timeout = until.map_or(IDLE, |t| t.saturating_duration_since(Instant::now()));
    // Both inputs: in realtime the plant wakes the controller with each measurement, and the
    // waiter's `ready` must cover every wake-up it gets.
    let input_waiting =
        || estimates.has_samples().unwrap_or(true) || measurements.has_samples().unwrap_or(true);
    let spin = if until.is_some() {
        Duration::ZERO
    } else {
        spin
    };
    wake_me.wait_for(spin, timeout, input_waiting)
}

/// A service stopped by SIGTERM or SIGINT before its work was done.
#[derive(Debug, thiserror::Error)]
#[error("stopped by a signal")]
pub struct Terminated;

/// Entry point of a service binary.
pub fn main(role: Role) -> std::process::ExitCode {
    use clap::Parser;
    let args = ServiceArgs::parse();
    ipc::process::die_with_parent(args.launcher_pid);
    ipc::quiet();
    if args.mode == Mode::Lockstep {
        // Only where `--affinity` says: a lockstep run is left to the scheduler (BENCHMARKS.md).
        if let Some(cores) = args.scheduling.cores(role) {
            ipc::process::pin(cores);
        }
    }
    let result = match role {
        Role::Plant => plant(&args),
        Role::Estimator => estimator(&args),
        Role::Controller => controller(&args),
        other => Err(anyhow::anyhow!("`{other}` is not a service of the stack")),
    };
    match result {
        Ok(()) => std::process::ExitCode::SUCCESS,
        Err(e) if e.is::<Terminated>() => std::process::ExitCode::from(TERMINATED_EXIT_CODE),
        Err(e) => {
            eprintln!("slipstream-{role}: error: {e:#}");
            std::process::ExitCode::FAILURE
        }
    }
}
