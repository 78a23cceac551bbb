//! The three service processes: thin loops around the algorithm libraries.

use crate::ipc::{self, Stack, Wake};
use crate::spec::{Mode, ServiceArgs};
use anyhow::{bail, Context, Result};
use slipstream_controller::{ControllerEvent, SlipController};
use slipstream_plant::{Plant, PlantStatus, TICK_NS};
use slipstream_schemas::{Command, Estimate, Log, LogLevel, Measurement, Role, Timing, Truth};
use std::collections::VecDeque;
use std::time::{Duration, Instant};

/// How long to spin (yielding) on a wake-up before blocking. A blocking wake-up costs ~30 µs
/// a hop; in lockstep a whole tick takes less than 100 µs, so a peer spinning that long is
/// usually still awake when its next input comes. In realtime the processes run at SCHED_FIFO
/// and idle most of each millisecond, so they spin briefly and leave the cores to the others.
fn spin(mode: Mode) -> Duration {
    match mode {
        Mode::Lockstep => Duration::from_micros(100),
        Mode::Realtime => Duration::from_micros(20),
    }
}
/// Block this long before checking for a termination request.
const IDLE: Duration = Duration::from_millis(50);
/// Peers must have connected within this.
const STARTUP: Duration = Duration::from_secs(20);
/// In realtime mode, command k must arrive this long after tick k started.
const DEADLINE: Duration = Duration::from_micros(900);
/// In realtime mode, the controller waits this long for estimate k before using what it has.
const ESTIMATE_BUDGET: Duration = Duration::from_micros(300);

/// Makes the process end with its launcher, whatever kills it.
pub fn die_with_parent() {
    // SAFETY: prctl with PR_SET_PDEATHSIG only sets a flag of this process.
    unsafe {
        libc::prctl(libc::PR_SET_PDEATHSIG, libc::SIGTERM);
    }
}

fn log(
    stack_pub: &iceoryx2::port::publisher::Publisher<ipc::Ipc, Log, ()>,
    tick: u64,
    level: LogLevel,
    role: Role,
    text: &str,
) {
    let _ = stack_pub.send_copy(Log::new(tick, tick * TICK_NS, level, role, text));
}

/// In realtime mode: SCHED_FIFO and locked memory where the machine allows them, so that a
/// wake-up is not queued behind ordinary work and no page fault lands on the 1 kHz path.
/// Says on stderr when it cannot, and runs on without.
fn realtime_scheduling(role: &str) {
    // At SCHED_FIFO a yield only lets processes of the same priority in; spin plainly.
    ipc::yield_while_spinning(false);
    // SAFETY: plain system calls on this process with valid arguments.
    let (sched, lock) = unsafe {
        let param = libc::sched_param { sched_priority: 50 };
        (
            libc::sched_setscheduler(0, libc::SCHED_FIFO, &param),
            libc::mlockall(libc::MCL_CURRENT | libc::MCL_FUTURE),
        )
    };
    if sched != 0 || lock != 0 {
        eprintln!(
            "slipstream-{role}: running without {} ({}); expect more deadline misses",
            if sched != 0 {
                "real-time priority"
            } else {
                "locked memory"
            },
            std::io::Error::last_os_error()
        );
    }
}

/// The process's node; in realtime mode its publishers never wait for a stalled subscriber.
fn open_stack(args: &ServiceArgs, role: &str) -> Result<Stack> {
    let mut stack = Stack::supervised(&args.namespace, role)?;
    if args.mode == Mode::Realtime {
        stack.never_wait_for_subscribers();
    }
    Ok(stack)
}

/// Whether (publishers, subscribers) reach both minimums.
fn at_least(peers: (usize, usize), min: (usize, usize)) -> bool {
    peers.0 >= min.0 && peers.1 >= min.1
}

/// The plant: publishes measurement and truth, waits for the command, integrates.
pub fn plant(args: &ServiceArgs) -> Result<()> {
    let config = args.config()?;
    let stack = open_stack(args, "plant")?;
    let listener = stack.listener(Wake::Plant)?;
    let waitset = ipc::wait_set()?;
    let wake_me = ipc::Waiter::new(&listener, &waitset)?;
    let commands = stack.subscriber::<Command>()?;
    let truths = stack.publisher::<Truth>()?;
    let measurements = stack.publisher::<Measurement>()?;
    let timings = stack.publisher::<Timing>()?;
    let logs = stack.publisher::<Log>()?;
    let wake_estimator = stack.notifier(Wake::Estimator)?;
    let wake_controller = stack.notifier(Wake::Controller)?;
    let wake_observer = stack.notifier(Wake::Observer)?;
    let mut plant = Plant::new(config.scenario.plant_config(config.seed()))?;

    // Start only when every peer listens: a sample nobody reads yet would be lost.
    let started = Instant::now();
    loop {
        // Observers (the launcher, the recorder) read every channel.
        let o = args.observers;
        let ready = stack.peers::<Measurement>()?.1 >= 2 + o
            && stack.peers::<Truth>()?.1 >= 1 + o
            && at_least(stack.peers::<Estimate>()?, (1, 1 + o))
            && at_least(stack.peers::<Command>()?, (1, 1 + o))
            && stack.peers::<Timing>()?.1 >= o
            && stack.peers::<Log>()?.1 >= o
            && stack.listeners(Wake::Estimator)? >= 1
            && stack.listeners(Wake::Controller)? >= 1
            && stack.listeners(Wake::Observer)? >= o;
        if ready {
            break;
        }
        if started.elapsed() > STARTUP || stack.termination_requested() {
            bail!("the estimator, controller, observer and recorder did not all connect within {STARTUP:?}");
        }
        std::thread::sleep(Duration::from_millis(1));
    }

    let realtime = args.mode == Mode::Realtime;
    if realtime {
        realtime_scheduling("plant");
    }
    let epoch = Instant::now();
    let mut torque_nm = 0.0;
    let mut misses = 0u64;
    loop {
        let tick = plant.observe();
        let k = tick.truth.tick;
        let tick_start = epoch + Duration::from_nanos(k * TICK_NS);
        truths.send_copy(tick.truth).context("publishing truth")?;
        measurements
            .send_copy(tick.measurement)
            .context("publishing the measurement")?;
        let sent = Instant::now();
        wake_estimator.notify().context("waking the estimator")?;
        if realtime {
            wake_controller.notify().context("waking the controller")?;
        }

        let mut command = None;
        'wait: loop {
            while let Some(sample) = commands.receive().context("receiving commands")? {
                if sample.tick == k {
                    command = Some(*sample.payload());
                    break 'wait;
                }
            }
            if realtime {
                let now = Instant::now();
                let deadline = tick_start + DEADLINE;
                if now >= deadline {
                    break;
                }
                wake_me.wait(Duration::ZERO, deadline - now)?;
            } else if !wake_me.wait(spin(args.mode), IDLE)? && stack.termination_requested() {
                return Err(Terminated.into());
            }
        }
        let latency = sent.elapsed();
        let missed = command.is_none();
        match command {
            Some(c) => torque_nm = c.torque_nm,
            None => {
                misses += 1;
                log(
                    &logs,
                    k,
                    LogLevel::Warn,
                    Role::Plant,
                    &format!("tick {k}: command missed its deadline; holding {torque_nm:.1} N·m"),
                );
            }
        }
        let timing = Timing {
            tick: k,
            t_ns: k * TICK_NS,
            loop_latency_ns: latency.as_nanos() as u64,
            deadline_misses: misses,
            deadline_missed: u32::from(missed),
            realtime: u32::from(realtime),
        };
        timings.send_copy(timing).context("publishing timing")?;
        wake_observer.notify().context("waking the observer")?;

        let status = plant.advance(torque_nm);
        if status != PlantStatus::Running {
            // The state after the last tick, for the stop distance and time.
            let last = plant.observe();
            truths.send_copy(last.truth).context("publishing truth")?;
            wake_observer.notify().context("waking the observer")?;
            let how = if status == PlantStatus::Stopped {
                "stopped"
            } else {
                "reached the time limit"
            };
            log(
                &logs,
                last.truth.tick,
                LogLevel::Info,
                Role::Plant,
                &format!("run {how} after {} ticks", last.truth.tick),
            );
            return Ok(());
        }
        if realtime {
            let next = epoch + Duration::from_nanos((k + 1) * TICK_NS);
            let now = Instant::now();
            if next > now {
                std::thread::sleep(next - now);
            }
        }
        if k % 256 == 0 && stack.termination_requested() {
            return Err(Terminated.into());
        }
    }
}

/// The estimator: measurement k in, estimate k out.
pub fn estimator(args: &ServiceArgs) -> Result<()> {
    let config = args.config()?;
    // Built before the ports: once connected, the estimator is ready for tick 0.
    let mut estimator = config.estimator.build(config.scenario.vehicle)?;
    let stack = open_stack(args, "estimator")?;
    let listener = stack.listener(Wake::Estimator)?;
    let waitset = ipc::wait_set()?;
    let wake_me = ipc::Waiter::new(&listener, &waitset)?;
    let truths = stack.subscriber::<Truth>()?;
    let measurements = stack.subscriber::<Measurement>()?;
    let estimates = stack.publisher::<Estimate>()?;
    let logs = stack.publisher::<Log>()?;
    let wake_controller = stack.notifier(Wake::Controller)?;
    if args.mode == Mode::Realtime {
        realtime_scheduling("estimator");
    }
    let mut truth = VecDeque::<Truth>::new();
    // The fault of the measurements being rejected now, and since when.
    let mut rejecting: Option<(slipstream_plant::MeasurementFault, u64)> = None;
    let mut loops: u32 = 0;
    loop {
        while let Some(m) = measurements.receive().context("receiving measurements")? {
            let m = *m.payload();
            // Truth k is published before measurement k; only `gt` uses it.
            while let Some(t) = truths.receive().context("receiving truth")? {
                truth.push_back(*t.payload());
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
            match (estimator.measurement_fault(), rejecting) {
                (Some(fault), None) => {
                    let text = format!("measurement rejected: {fault}; holding the last estimate");
                    log(&logs, m.tick, LogLevel::Warn, Role::Estimator, &text);
                    rejecting = Some((fault, m.tick));
                }
                (Some(fault), Some((was, since))) if fault != was => {
                    let text = format!("measurement rejected: {fault} (since tick {since}: {was})");
                    log(&logs, m.tick, LogLevel::Warn, Role::Estimator, &text);
                    rejecting = Some((fault, since));
                }
                (None, Some((_, since))) => {
                    let text =
                        format!("measurements valid again after {} rejected", m.tick - since);
                    log(&logs, m.tick, LogLevel::Info, Role::Estimator, &text);
                    rejecting = None;
                }
                _ => {}
            }
            estimates
                .send_copy(estimate)
                .context("publishing the estimate")?;
            wake_controller.notify().context("waking the controller")?;
        }
        let woke = wake_me.wait(spin(args.mode), IDLE)?;
        // In lockstep a wake-up comes every tick: look at the flag now and then regardless.
        loops = loops.wrapping_add(1);
        if (!woke || loops % 64 == 0) && stack.termination_requested() {
            return Err(Terminated.into());
        }
    }
}

/// The controller: measurement k and estimate k in, command k out.
pub fn controller(args: &ServiceArgs) -> Result<()> {
    let config = args.config()?;
    let mut controller = SlipController::new(config.controller_config())?;
    let stack = open_stack(args, "controller")?;
    let listener = stack.listener(Wake::Controller)?;
    let waitset = ipc::wait_set()?;
    let wake_me = ipc::Waiter::new(&listener, &waitset)?;
    let measurements = stack.subscriber::<Measurement>()?;
    let estimates = stack.subscriber::<Estimate>()?;
    let commands = stack.publisher::<Command>()?;
    let logs = stack.publisher::<Log>()?;
    let wake_plant = stack.notifier(Wake::Plant)?;
    let wake_observer = stack.notifier(Wake::Observer)?;
    let realtime = args.mode == Mode::Realtime;
    let mut loops: u32 = 0;
    if realtime {
        realtime_scheduling("controller");
    }
    let mut latest: Option<Estimate> = None;
    let mut pending: VecDeque<(Measurement, Instant)> = VecDeque::new();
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
                let keeping_up = latest.is_none_or(|e| e.tick + 1 >= m.tick);
                let give_up = arrived + ESTIMATE_BUDGET;
                if keeping_up && Instant::now() < give_up {
                    wait_until = Some(give_up);
                    break;
                }
            }
            pending.pop_front();
            let output = controller.step(&m, latest.as_ref());
            commands
                .send_copy(output.command)
                .context("publishing the command")?;
            wake_plant.notify().context("waking the plant")?;
            wake_observer.notify().context("waking the observer")?;
            if let Some(event) = output.event {
                let text = match event {
                    ControllerEvent::FallbackEntered(reason) => format!(
                        "tick {}: falling back to the conservative set point ({reason:?})",
                        m.tick
                    ),
                    ControllerEvent::FallbackLeft => {
                        format!("tick {}: tracking the estimate again", m.tick)
                    }
                };
                let level = if matches!(event, ControllerEvent::FallbackLeft) {
                    LogLevel::Info
                } else {
                    LogLevel::Warn
                };
                log(&logs, m.tick, level, Role::Controller, &text);
                eprintln!("slipstream-controller: {text}");
            }
        }
        let timeout = wait_until.map_or(IDLE, |t| t.saturating_duration_since(Instant::now()));
        let woke = wake_me.wait(
            if wait_until.is_some() {
                Duration::ZERO
            } else {
                spin(args.mode)
            },
            timeout,
        )?;
        loops = loops.wrapping_add(1);
        if ((!woke && wait_until.is_none()) || loops % 64 == 0) && stack.termination_requested() {
            return Err(Terminated.into());
        }
    }
}

/// A service stopped by SIGTERM or SIGINT before its work was done.
#[derive(Debug, thiserror::Error)]
#[error("stopped by a signal")]
pub struct Terminated;

/// Exit code of a service stopped by a signal (128 + SIGTERM, as a shell reports it).
pub const TERMINATED_EXIT_CODE: u8 = 143;

/// Entry point of a service binary.
pub fn main(role: Role) -> std::process::ExitCode {
    use clap::Parser;
    die_with_parent();
    ipc::quiet();
    let args = crate::spec::ServiceArgs::parse();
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
