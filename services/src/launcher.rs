//! `slipstream run`: starts the service processes of a run in their own namespace, watches
//! them, assembles the summary from what they publish, and stops them all however it ends.

use crate::observe::{join_recording, observe, MissCauses, Observed, OverrunEvent, Reading};
use anyhow::{anyhow, bail, Context, Result};
use serde::Serialize;
use slipstream_ipc::process::{signal_name, terminate, TERMINATED_EXIT_CODE};
use slipstream_ipc::{self as ipc, Stack};
use slipstream_plant::PlantStatus;
use slipstream_run::{LiveAddress, LiveReport, Manifest, Mode, Overrun, RunSpec, Scheduling};
use slipstream_schemas::{Role, TOPICS};
use slipstream_sim::TickSink;
use slipstream_sim::{RunConfig, RunSummary};
use std::collections::BTreeMap;
use std::io::{BufRead, Write};
use std::os::unix::process::ExitStatusExt;
use std::path::PathBuf;
use std::process::{Child, Command as Process, Stdio};
use std::sync::atomic::{AtomicBool, Ordering};
use std::sync::{mpsc, Arc};
use std::time::{Duration, Instant};

/// How a run ended, when it did not end well.
#[derive(Debug, thiserror::Error)]
pub enum LaunchError {
    /// SIGINT or SIGTERM reached the launcher: the stack was stopped on request.
    #[error("interrupted: the stack was stopped")]
    Interrupted,
    /// A service ended before the plant finished the run. `process` names it: `slipstream-ROLE`,
    /// or the estimator command that ran in its place.
    #[error("{process} (pid {pid}) {how}; the stack was stopped")]
    ServiceDied {
        role: Role,
        process: String,
        pid: u32,
        how: String,
    },
}

/// How a run is launched.
#[derive(Default)]
pub struct LaunchOptions {
    pub mode: Mode,
    /// What the realtime plant does after a stall.
    pub overrun: Overrun,
    /// Gets every complete tick, in order.
    pub sink: Option<Box<dyn TickSink>>,
    /// Record every channel to this MCAP file.
    pub record: Option<PathBuf>,
    /// Serve every channel live over the Foxglove WebSocket protocol.
    pub live: Option<LiveOptions>,
    /// How the processes wait and where they run (passed to each, kept in the manifest).
    pub scheduling: Scheduling,
    /// A program to run in place of `slipstream-estimator` (`sh -c 'exec CMD'`), told the run
    /// through its environment (docs/python.md#the-estimator-process).
    pub estimator_cmd: Option<String>,
}

/// The live view of a run (`slipstream run --live`).
#[derive(Debug, Clone)]
pub struct LiveOptions {
    pub address: LiveAddress,
    /// Samples forwarded per topic and second of wall time (logs are never held back).
    pub rate_hz: f64,
}

/// What the live view did over a run.
#[derive(Debug, Clone, PartialEq, Serialize)]
pub struct LiveSummary {
    /// The URL clients connected to.
    pub url: String,
    pub rate_hz: f64,
    /// What the bridge reported when it ended (all zero and empty if it died). It takes samples
    /// only while a client is connected.
    #[serde(flatten)]
    pub report: LiveReport,
    /// The bridge's CPU time as a share of its life (1.0 = one core).
    pub cpu_share: f64,
    /// How the bridge died, if it did: the run went on without its live view.
    #[serde(skip_serializing_if = "Option::is_none")]
    pub died: Option<String>,
}

/// Percentiles of a duration [µs]: the loop's latency, the estimator's compute.
#[derive(Debug, Clone, Copy, PartialEq, Serialize)]
pub struct Latency {
    pub p50: f64,
    pub p99: f64,
    pub max: f64,
}

impl Latency {
    /// The percentiles of durations in nanoseconds (all 0 for none).
    fn of_ns(mut ns: Vec<u64>) -> Self {
        ns.sort_unstable();
        Self {
            p50: percentile(&ns, 0.5),
            p99: percentile(&ns, 0.99),
            max: percentile(&ns, 1.0),
        }
    }
}

/// What `slipstream run --json` prints: the fields of `sim --json` and the stack's timing.
#[derive(Debug, Clone, PartialEq, Serialize)]
pub struct StackSummary {
    #[serde(flatten)]
    pub run: RunSummary,
    pub mode: Mode,
    pub deadline_misses: u64,
    /// Ticks that started a period or more late (stalls), realtime only.
    pub overruns: u64,
    /// Ticks the `skip` policy ran unpublished after overruns (counted in `ticks`).
    pub skipped_ticks: u64,
    /// The overruns, in order (the first 1,000).
    pub overrun_events: Vec<OverrunEvent>,
    /// What each deadline miss is put down to.
    pub miss_causes: MissCauses,
    pub loop_latency_us: Latency,
    /// Each estimate's `compute_ns`, the wall time its estimator reports for it (in realtime
    /// including any preemption): ours, and an `--estimator-cmd` program's where it fills the
    /// field, as the Python package's `serve` does (0 where it does not).
    pub estimate_compute_us: Latency,
    /// Ticks per second of wall time, from the first tick to the last.
    pub ticks_per_s: f64,
    /// The MCAP file written, if any.
    #[serde(skip_serializing_if = "Option::is_none")]
    pub recording: Option<String>,
    /// Samples published per topic.
    pub published: BTreeMap<String, u64>,
    /// Messages recorded per topic.
    #[serde(skip_serializing_if = "Option::is_none")]
    pub recorded: Option<BTreeMap<String, u64>>,
    /// Where the summary's ticks were joined: `live` by the launcher's observer, or from the
    /// `recording` once it was finished (docs/recording.md#what-recording-costs-the-loop).
    pub ticks_from: &'static str,
    /// The live view, if the run had one.
    #[serde(skip_serializing_if = "Option::is_none")]
    pub live: Option<LiveSummary>,
    /// The program that ran in place of `slipstream-estimator`, if one did.
    #[serde(skip_serializing_if = "Option::is_none")]
    pub estimator_cmd: Option<String>,
}

const SERVICES: [Role; 3] = [Role::Plant, Role::Estimator, Role::Controller];
/// How often the launcher looks at its children: well inside the 100 ms to notice a death.
const WATCH: Duration = Duration::from_millis(5);
/// How long a service gets to stop after SIGTERM before it is killed.
const GRACE: Duration = Duration::from_millis(800);

/// Where the service binaries are: beside the running executable (or one folder up, for the
/// test and bench executables cargo keeps in `deps/`).
fn service_binary(role: Role) -> Result<PathBuf> {
    let exe = std::env::current_exe().context("cannot locate the running executable")?;
    let dir = exe
        .parent()
        .ok_or_else(|| anyhow!("executable {} has no folder", exe.display()))?;
    let name = format!("slipstream-{role}");
    let up = dir
        .parent()
        .filter(|_| dir.ends_with("deps"))
        .map(|d| d.join(&name));
    [Some(dir.join(&name)), up].into_iter().flatten().find(|p| p.is_file()).ok_or_else(|| {
        anyhow!("cannot find {name} beside {}: build the whole workspace with `cargo build --release`", exe.display())
    })
}

/// Checks everything about a live view that can fail before any process starts: the bridge is
/// built, the rate is a rate, and the address resolves and is free.
fn check_live(live: &LiveOptions) -> Result<PathBuf> {
    let binary = service_binary(Role::Live).map_err(|_| {
        anyhow!(
            "the live view needs slipstream-live, which the default build leaves out (it brings \
             Foxglove's SDK and tokio): build it with `cargo build --release -p slipstream-live`"
        )
    })?;
    if !(live.rate_hz.is_finite() && live.rate_hz > 0.0) {
        bail!(
            "--live-rate must be a positive number of samples per second, not {}",
            live.rate_hz
        );
    }
    let addresses = live
        .address
        .resolve()
        .with_context(|| format!("--live {}", live.address))?;
    std::net::TcpListener::bind(addresses.as_slice()).map_err(|e| {
        anyhow!(
            "cannot listen on {} for the live view: {e}; another program (another run with \
             --live, a Foxglove bridge) may hold it: pick another with --live HOST:PORT",
            live.address
        )
    })?;
    Ok(binary)
}

fn describe(status: std::process::ExitStatus) -> String {
    match (status.code(), status.signal()) {
        (Some(code), _) if code == i32::from(TERMINATED_EXIT_CODE) => {
            format!("was stopped by SIGTERM or SIGINT (exit code {code})")
        }
        (Some(code), _) => format!("exited with code {code}"),
        (None, Some(signal)) => format!("was killed by signal {signal} ({})", signal_name(signal)),
        _ => "ended".to_owned(),
    }
}

/// The `p`-quantile of sorted nanoseconds, in µs (0 for none).
fn percentile(sorted: &[u64], p: f64) -> f64 {
    if sorted.is_empty() {
        return 0.0;
    }
    slipstream_stats::quantile_u64(sorted, p) / 1000.0
}

impl StackSummary {
    /// The summary as `slipstream run` prints it for a person: `sim`'s, then the stack's
    /// timing, misses and overruns (under the `overrun` policy), recording and live view.
    pub fn text(&self, config: &RunConfig, overrun: Overrun) -> String {
        let summary = self;
        let mut text = summary.run.text(config);
        if let Some(cmd) = &summary.estimator_cmd {
            text += &format!("estimates    from the estimator command `{cmd}`\n");
        }
        let l = summary.loop_latency_us;
        text += &format!(
            "stack        {} mode, loop latency p50 {:.1} µs, p99 {:.1} µs, max {:.1} µs, {} deadline misses\n",
            summary.mode.name(), l.p50, l.p99, l.max, summary.deadline_misses
        );
        let c = summary.estimate_compute_us;
        text += &format!(
            "compute      the estimator's, each estimate: p50 {:.1} µs, p99 {:.1} µs, max {:.1} µs\n",
            c.p50, c.p99, c.max
        );
        if summary.deadline_misses > 0 {
            let c = summary.miss_causes;
            text += &format!(
                "misses       {}: {} after overruns, {} compute (estimator + controller > {} µs), {} waited for a core (> {} µs), {} during host steal, {} unexplained\n",
                c.total(),
                c.after_overrun,
                c.compute,
                crate::COMPUTE_BUDGET_NS / 1000,
                c.waited_for_core,
                crate::WAIT_BUDGET_NS / 1000,
                c.steal,
                c.unexplained
            );
        }
        if summary.overruns > 0 {
            let longest = summary
                .overrun_events
                .iter()
                .map(|o| o.late_ms)
                .fold(0.0, f64::max);
            let caused: u64 = summary.overrun_events.iter().map(|o| o.misses_after).sum();
            text += &format!(
                "overruns     {} (policy {}), longest {longest:.1} ms, {caused} of the misses in the 10 ticks after one\n",
                summary.overruns,
                overrun.name()
            );
        }
        if let (Some(path), Some(recorded)) = (&summary.recording, &summary.recorded) {
            let total: u64 = recorded.values().sum();
            let complete = summary
                .published
                .iter()
                .all(|(t, n)| recorded.get(t) == Some(n));
            text += &format!(
                "recording    {path}: {total} messages, {}\n",
                if complete {
                    "every published sample recorded"
                } else {
                    "INCOMPLETE (see the warnings above)"
                }
            );
        }
        if let Some(live) = &summary.live {
            let sum = |m: &std::collections::BTreeMap<String, u64>| m.values().sum::<u64>();
            text += &format!(
                "live view    {}: {} client connection(s), at most {} at once; {} samples forwarded at ≤ {} Hz a topic, {} not received; bridge CPU {:.2} s ({:.1} % of a core){}\n",
                live.url,
                live.report.connections,
                live.report.peak_clients,
                sum(&live.report.forwarded),
                live.rate_hz,
                sum(&live.report.lost),
                live.report.cpu_s,
                100.0 * live.cpu_share,
                match (&live.died, live.report.outbox_overflows) {
                    (Some(d), _) => format!("; {d}, the run went on without it"),
                    (None, 0) => String::new(),
                    (None, _) => "; a client fell behind and the server dropped its oldest messages".to_owned(),
                },
            );
        }
        text
    }
}

/// Sends SIGTERM to every child still running, then SIGKILL to those that outlive `GRACE`.
fn stop_all(children: &mut [(Role, Child)]) {
    for (_, child) in children.iter_mut() {
        if child.try_wait().ok().flatten().is_none() {
            terminate(child.id());
        }
    }
    let until = Instant::now() + GRACE;
    for (_, child) in children.iter_mut() {
        while child.try_wait().ok().flatten().is_none() {
            if Instant::now() >= until {
                let _ = child.kill();
                let _ = child.wait();
                break;
            }
            std::thread::sleep(Duration::from_millis(2));
        }
    }
}

/// Removes every dead node, retrying while one is busy (a cleanup another thread or process
/// began); returns how many went.
fn remove_dead_nodes() -> u64 {
    let mut removed = 0;
    for _ in 0..50 {
        let pass = ipc::cleanup_dead_nodes();
        removed += pass.removed;
        if pass.busy == 0 {
            break;
        }
        std::thread::sleep(Duration::from_millis(10));
    }
    removed
}

/// A run's namespace: unique among this process's runs (eval launches several at once) and
/// across processes.
fn new_namespace(start_epoch_ns: u64) -> String {
    static RUNS: std::sync::atomic::AtomicU32 = std::sync::atomic::AtomicU32::new(0);
    format!(
        "run-{}-{}-{:x}",
        std::process::id(),
        RUNS.fetch_add(1, Ordering::Relaxed),
        start_epoch_ns & 0xffff_ffff_ffff
    )
}

/// A child process of the launcher, told who its launcher is (see `die_with_parent`).
fn child_process(binary: &std::path::Path) -> Process {
    let mut process = Process::new(binary);
    process.args([
        ipc::process::LAUNCHER_PID_ARG,
        &std::process::id().to_string(),
    ]);
    process
}

/// Starts the recorder, handing it the run's manifest on its stdin.
fn spawn_recorder(
    binary: &std::path::Path,
    out: &std::path::Path,
    namespace: &str,
    manifest: &Manifest,
) -> Result<Child> {
    if let Some(dir) = out.parent().filter(|d| !d.as_os_str().is_empty()) {
        std::fs::create_dir_all(dir).with_context(|| format!("cannot create {}", dir.display()))?;
    }
    let mut child = child_process(binary)
        .args(["--namespace", namespace])
        .args(["--start-epoch-ns", &manifest.start_epoch_ns.to_string()])
        .arg("--out")
        .arg(out)
        .stdin(Stdio::piped())
        .stdout(Stdio::piped())
        .spawn()
        .with_context(|| format!("cannot start {}", binary.display()))?;
    let mut stdin = child.stdin.take().context("the recorder's stdin")?;
    let written = serde_json::to_writer(&mut stdin, manifest)
        .map_err(anyhow::Error::from)
        .and_then(|()| Ok(stdin.flush()?));
    drop(stdin);
    if let Err(e) = written {
        let _ = child.kill();
        let _ = child.wait();
        return Err(e.context("handing the manifest to the recorder"));
    }
    Ok(child)
}

/// Starts the live bridge and waits until it listens and has subscribed to every channel.
fn spawn_live(
    binary: &std::path::Path,
    live: &LiveOptions,
    (namespace, mode): (&str, Mode),
    start_epoch_ns: u64,
) -> Result<(Child, std::io::BufReader<std::process::ChildStdout>)> {
    let mut child = child_process(binary)
        .args(["--namespace", namespace, "--mode", mode.name()])
        .args(["--bind", &live.address.to_string()])
        .args(["--rate", &live.rate_hz.to_string()])
        .args(["--start-epoch-ns", &start_epoch_ns.to_string()])
        .stdin(Stdio::null())
        .stdout(Stdio::piped())
        .spawn()
        .with_context(|| format!("cannot start {}", binary.display()))?;
    let mut out = std::io::BufReader::new(child.stdout.take().context("the bridge's stdout")?);
    let mut line = String::new();
    let read = out.read_line(&mut line);
    if read.is_err() || !line.starts_with("listening on ") {
        let _ = child.kill();
        let status = child.wait()?;
        bail!(
            "slipstream-live {} before it listened on {}",
            describe(status),
            live.address
        );
    }
    Ok((child, out))
}

/// Starts the plant, estimator and controller (or the estimator command in the estimator's
/// place); on a failure, stops those already started.
fn spawn_services(
    (spec, config): (&RunSpec, &RunConfig),
    options: &LaunchOptions,
    namespace: &str,
    (observers, data_observers): (usize, usize),
    binaries: &[PathBuf],
    children: &mut Vec<(Role, Child)>,
) -> Result<()> {
    for (role, binary) in SERVICES.into_iter().zip(binaries) {
        let spawned = match (&options.estimator_cmd, role) {
            (Some(cmd), Role::Estimator) => estimator_command(cmd, config, options, namespace)
                .spawn()
                .with_context(|| format!("cannot start the estimator command `{cmd}`")),
            _ => child_process(binary)
                .args(spec.to_args())
                .args(["--namespace", namespace, "--mode", options.mode.name()])
                .args(["--overrun", options.overrun.name()])
                .args(["--observers", &observers.to_string()])
                .args(["--data-observers", &data_observers.to_string()])
                .args(options.scheduling.to_args())
                .stdin(Stdio::null())
                .spawn()
                .with_context(|| format!("cannot start {}", binary.display())),
        };
        match spawned {
            Ok(child) => children.push((role, child)),
            Err(e) => {
                stop_all(children);
                return Err(e);
            }
        }
    }
    Ok(())
}

/// What an estimator command is told of its run (docs/python.md#the-estimator-process).
#[derive(Serialize)]
struct ExternalRun<'a> {
    scenario: &'a str,
    seed: u64,
    vehicle: &'a slipstream_vehicle::Vehicle,
    /// The configuration of the variant `--estimator` names: the inverse model's settings, the
    /// fixed set point, the RLS settings, for a program that wants to do as that variant does.
    estimator_config: &'a slipstream_estimator::EstimatorConfig,
    /// That variant's code, for each estimate's `variant` field.
    variant_code: u32,
}

/// The estimator command as a child: `sh -c 'exec CMD'` (so its pid is the program's), the run
/// in its environment, ended by SIGTERM when the launcher dies, as the services are. In realtime
/// it runs on the loop's core, as `slipstream-estimator` does, but at ordinary priority: the plant
/// and the controller (SCHED_FIFO there) preempt it the moment they wake, so an estimator that
/// spins or hangs costs deadline misses, never the plant's clock.
fn estimator_command(
    cmd: &str,
    config: &RunConfig,
    options: &LaunchOptions,
    namespace: &str,
) -> Process {
    let mode = options.mode;
    let run = ExternalRun {
        scenario: &config.scenario.name,
        seed: config.seed(),
        vehicle: &config.scenario.vehicle,
        estimator_config: &config.estimator,
        variant_code: config.estimator.variant.code(),
    };
    let mut process = Process::new("sh");
    process
        .args(["-c", &format!("exec {cmd}")])
        .env("SLIPSTREAM_NAMESPACE", namespace)
        .env("SLIPSTREAM_MODE", mode.name())
        .env("SLIPSTREAM_LAUNCHER_PID", std::process::id().to_string())
        .env(
            "SLIPSTREAM_RUN",
            serde_json::to_string(&run).unwrap_or_default(),
        )
        .stdin(Stdio::null())
        // What it prints goes to the launcher's stderr: its stdout is the run's summary.
        .stdout(std::io::stderr());
    let pin = (mode == Mode::Realtime)
        .then(|| {
            ipc::process::placement_set(
                ipc::process::Placement::Loop,
                options.scheduling.cores(Role::Estimator),
            )
        })
        .flatten();
    ipc::process::end_with_this_process(&mut process, pin);
    process
}

/// Watches the children until the plant finishes the run, one of them dies, or the launcher
/// is asked to stop. The live bridge is the exception: the run goes on without its live view,
/// and `live_died` says how it ended.
fn supervise(
    supervisor: &Stack,
    children: &mut Vec<(Role, Child)>,
    live_died: &mut Option<String>,
    estimator_cmd: Option<&str>,
) -> Result<(), LaunchError> {
    loop {
        std::thread::sleep(WATCH);
        if supervisor.termination_requested() {
            return Err(LaunchError::Interrupted);
        }
        let mut lost_live = None;
        for (i, (role, child)) in children.iter_mut().enumerate() {
            // A child whose status cannot be read is taken as still running; the next look
            // or its death will tell.
            if let Ok(Some(status)) = child.try_wait() {
                if *role == Role::Plant && status.success() {
                    return Ok(());
                }
                if *role == Role::Live {
                    lost_live = Some((
                        i,
                        format!("slipstream-live (pid {}) {}", child.id(), describe(status)),
                    ));
                    break;
                }
                let external = estimator_cmd.filter(|_| *role == Role::Estimator);
                let mut how = describe(status);
                if external.is_some() && status.code() == Some(127) {
                    how += " (no such program)"; // the shell's code for a command not found
                }
                return Err(LaunchError::ServiceDied {
                    role: *role,
                    process: external.map_or_else(
                        || format!("slipstream-{role}"),
                        |cmd| format!("the estimator command `{cmd}`"),
                    ),
                    pid: child.id(),
                    how,
                });
            }
        }
        if let Some((i, how)) = lost_live {
            children.remove(i);
            // Its subscribers go with its node, so no publisher waits on its full queues.
            remove_dead_nodes();
            eprintln!("WARNING: {how}; the run goes on without its live view");
            *live_died = Some(how);
        }
    }
}

/// The summary of a finished run from what the observer saw (and, for a recorded lockstep run,
/// the ticks in its file) and what the recorder counted.
fn summarise(
    config: &RunConfig,
    (options, reading): (&LaunchOptions, Reading),
    mut observed: Observed,
    recorded: Option<BTreeMap<String, u64>>,
) -> Result<StackSummary> {
    let (mode, record) = (options.mode, options.record.as_deref());
    if let (Reading::TimingAndLog, Some(path)) = (reading, record) {
        // No tick sink: a run with one joins its ticks live (see `reading`).
        join_recording(path, &mut observed, None)?;
    }
    let final_truth = observed
        .final_truth
        .ok_or_else(|| anyhow!("the plant published no truth"))?;
    let status = if final_truth.speed_mps <= config.scenario.stop_speed_mps {
        PlantStatus::Stopped
    } else {
        PlantStatus::TimeLimit
    };
    let mut run = observed.summary.finish(config, &final_truth, status);
    // Ticks skipped after an overrun ran in the plant (the command held) but were not
    // published: they count as executed.
    if run.ticks + observed.skipped_ticks != final_truth.tick {
        bail!(
            "recorded {} complete ticks (and {} skipped) of the {} the plant ran",
            run.ticks,
            observed.skipped_ticks,
            final_truth.tick
        );
    }
    run.ticks = final_truth.tick;
    let ticks_per_s = match observed.span {
        Some((first, last)) if last > first => {
            (run.ticks.saturating_sub(1)) as f64 / (last - first).as_secs_f64()
        }
        _ => 0.0,
    };
    let published: BTreeMap<String, u64> = TOPICS
        .iter()
        .map(|t| t.to_string())
        .zip(observed.seen)
        .collect();
    if let Some(recorded) = &recorded {
        for (topic, n) in &published {
            let got = recorded.get(topic).copied().unwrap_or(0);
            if got != *n {
                eprintln!(
                    "WARNING: the recording is incomplete: {topic} published {n}, recorded {got}"
                );
            }
        }
    }
    Ok(StackSummary {
        run,
        mode,
        deadline_misses: observed.misses,
        overruns: observed.overruns,
        skipped_ticks: observed.skipped_ticks,
        overrun_events: observed.overrun_events,
        miss_causes: observed.miss_causes,
        loop_latency_us: Latency::of_ns(observed.latencies_ns),
        estimate_compute_us: Latency::of_ns(observed.estimate_compute_ns),
        ticks_per_s,
        recording: record.map(|p| p.display().to_string()),
        published,
        recorded,
        ticks_from: match reading {
            Reading::Everything => "live",
            Reading::TimingAndLog => "recording",
        },
        live: None,
        estimator_cmd: None,
    })
}

/// The live view's summary: what the bridge reported (nothing, if it died).
fn live_summary(
    live: &LiveOptions,
    report: Option<LiveReport>,
    died: Option<String>,
) -> LiveSummary {
    let report = report.unwrap_or_default();
    let cpu_share = if report.wall_s > 0.0 {
        report.cpu_s / report.wall_s
    } else {
        0.0
    };
    LiveSummary {
        url: live.address.url(),
        rate_hz: live.rate_hz,
        report,
        cpu_share,
        died,
    }
}

/// Launches the run and returns its summary once the plant has stopped. A run that was
/// interrupted or lost a service fails with a [`LaunchError`] (in the error's chain).
pub fn launch(spec: &RunSpec, mut options: LaunchOptions) -> Result<StackSummary> {
    ipc::quiet();
    let config = spec.run_config()?;
    // Surface a broken configuration here rather than as a dying service.
    config.estimator.build(config.scenario.vehicle)?;
    if let Some(cmd) = options
        .estimator_cmd
        .as_ref()
        .filter(|c| c.trim().is_empty())
    {
        bail!("--estimator-cmd is empty (`{cmd}`): give the program to run as the estimator, say `python3 python/examples/fixed.py`");
    }
    let binaries = Binaries::find(&options)?;
    ipc::cleanup_dead_nodes();

    let start_epoch_ns = std::time::SystemTime::now()
        .duration_since(std::time::UNIX_EPOCH)
        .unwrap_or_default()
        .as_nanos() as u64;
    let namespace = new_namespace(start_epoch_ns);
    let supervisor = Stack::new(&namespace, "launcher")?;
    let done = Arc::new(AtomicBool::new(false));
    let reading = reading(&options);
    let observer = start_observer(&namespace, &done, &mut options, reading)?;

    let mut children: Vec<(Role, Child)> = Vec::new();
    let live_out = start_observing_processes(
        (spec, &config),
        &options,
        &binaries,
        (&namespace, start_epoch_ns),
        &mut children,
    )?;
    // The launcher's observer and the recorder (the live view subscribes only while a client
    // watches, so the plant does not wait for it); the observer reads the data channels only
    // when it joins the ticks live.
    let observers = 1 + usize::from(options.record.is_some());
    let data_observers = match reading {
        Reading::Everything => observers,
        Reading::TimingAndLog => observers - 1,
    };
    spawn_services(
        (spec, &config),
        &options,
        &namespace,
        (observers, data_observers),
        &binaries.services,
        &mut children,
    )?;

    let mut live_died = None;
    let outcome = supervise(
        &supervisor,
        &mut children,
        &mut live_died,
        options.estimator_cmd.as_deref(),
    );
    // A dead service's shared memory goes while the others still hold their ends of it.
    let mut cleaned = if outcome.is_err() {
        ipc::cleanup_dead_nodes().removed
    } else {
        0
    };
    let (recorded, live_report, observed) = finish_all(children, live_out, &done, observer)?;
    cleaned += remove_dead_nodes();
    if let Err(e) = outcome {
        return Err(failure(e, cleaned, options.estimator_cmd.as_deref()));
    }
    let mut summary = summarise(
        &config,
        (&options, reading),
        observed?,
        recorded.transpose()?,
    )?;
    if let Some(live) = &options.live {
        summary.live = Some(ended_live(live, live_report, live_died));
    }
    summary.estimator_cmd = options.estimator_cmd;
    Ok(summary)
}

/// The live view's summary from how the bridge ended: its report, or a warning and why not.
fn ended_live(
    live: &LiveOptions,
    report: Option<Result<LiveReport>>,
    mut died: Option<String>,
) -> LiveSummary {
    let report = match report {
        Some(Ok(report)) => Some(report),
        Some(Err(e)) => {
            eprintln!("WARNING: the live view did not end cleanly: {e:#}");
            died.get_or_insert_with(|| format!("{e:#}"));
            None
        }
        None => None,
    };
    live_summary(live, report, died)
}

/// The error of a run that did not end well, with what the launcher knows beside it: the
/// estimator command whose estimates the plant was waiting for, the shared memory it removed.
fn failure(e: LaunchError, cleaned: u64, estimator_cmd: Option<&str>) -> anyhow::Error {
    let plant_died = matches!(
        &e,
        LaunchError::ServiceDied {
            role: Role::Plant,
            ..
        }
    );
    let mut e = anyhow::Error::from(e);
    if let (true, Some(cmd)) = (plant_died, estimator_cmd) {
        // The plant's own message (on stderr) says whether the chain stopped answering.
        e = e.context(format!(
            "the estimates came from the estimator command `{cmd}`"
        ));
    }
    if cleaned > 0 {
        e = e.context(format!(
            "removed the shared memory of {cleaned} dead node(s)"
        ));
    }
    e
}

/// The binaries a run starts, found before anything starts.
struct Binaries {
    services: Vec<PathBuf>,
    recorder: Option<PathBuf>,
    live: Option<PathBuf>,
}

impl Binaries {
    fn find(options: &LaunchOptions) -> Result<Self> {
        Ok(Self {
            services: SERVICES
                .into_iter()
                .map(service_binary)
                .collect::<Result<_>>()?,
            recorder: options
                .record
                .as_ref()
                .map(|_| service_binary(Role::Recorder))
                .transpose()?,
            live: options.live.as_ref().map(check_live).transpose()?,
        })
    }
}

/// What the launcher's observer reads live: a recorded lockstep run's ticks are joined from
/// its file afterwards, where the recorder has put every sample — unless a tick sink (a
/// `--trace` file) is to grow as the run goes, and to hold the ticks up to a failure.
fn reading(options: &LaunchOptions) -> Reading {
    match (options.mode, &options.record, &options.sink) {
        (Mode::Lockstep, Some(_), None) => Reading::TimingAndLog,
        _ => Reading::Everything,
    }
}

/// The launcher's observer thread, subscribed before anything is published (it takes the
/// options' tick sink when it joins the ticks live).
fn start_observer(
    namespace: &str,
    done: &Arc<AtomicBool>,
    options: &mut LaunchOptions,
    reading: Reading,
) -> Result<std::thread::JoinHandle<Result<Observed>>> {
    let (ready_tx, ready_rx) = mpsc::channel();
    let sink = match reading {
        Reading::Everything => options.sink.take(),
        Reading::TimingAndLog => None,
    };
    let (namespace, done) = (namespace.to_owned(), done.clone());
    let placement = (
        options.mode,
        options.scheduling.observer_cores().map(<[usize]>::to_vec),
    );
    let observer = std::thread::Builder::new()
        .name("observer".into())
        .spawn(move || observe(namespace, ready_tx, done, (reading, sink), placement))?;
    ready_rx.recv().context("observer thread")??;
    Ok(observer)
}

/// The recorder (handed the manifest) and the live bridge, where the options ask for them;
/// the bridge's stdout, for its report at the end.
fn start_observing_processes(
    (spec, config): (&RunSpec, &RunConfig),
    options: &LaunchOptions,
    binaries: &Binaries,
    (namespace, start_epoch_ns): (&str, u64),
    children: &mut Vec<(Role, Child)>,
) -> Result<Option<std::io::BufReader<std::process::ChildStdout>>> {
    if let (Some(out), Some(binary)) = (&options.record, &binaries.recorder) {
        let mut manifest = Manifest::new(
            spec,
            config,
            options.mode,
            &options.scheduling,
            start_epoch_ns,
        );
        if let Some(cmd) = &options.estimator_cmd {
            manifest = manifest.with_estimator_cmd(cmd);
        }
        children.push((
            Role::Recorder,
            spawn_recorder(binary, out, namespace, &manifest)?,
        ));
    }
    let (Some(live), Some(binary)) = (&options.live, &binaries.live) else {
        return Ok(None);
    };
    match spawn_live(binary, live, (namespace, options.mode), start_epoch_ns) {
        Ok((child, out)) => {
            let url = live.address.url();
            eprintln!(
                "live view on {url}: in Foxglove, Open connection → Foxglove WebSocket → {url}"
            );
            children.push((Role::Live, child));
            Ok(Some(out))
        }
        Err(e) => {
            stop_all(children);
            Err(e)
        }
    }
}

/// What the recorder, the live bridge and the observer report at the end.
type Finished = (
    Option<Result<BTreeMap<String, u64>>>,
    Option<Result<LiveReport>>,
    Result<Observed>,
);

/// Stops the services first, then the observers, which drain what they published and finish.
fn finish_all(
    mut children: Vec<(Role, Child)>,
    live_out: Option<std::io::BufReader<std::process::ChildStdout>>,
    done: &AtomicBool,
    observer: std::thread::JoinHandle<Result<Observed>>,
) -> Result<Finished> {
    let mut take = |role| {
        children
            .iter()
            .position(|(r, _)| *r == role)
            .map(|i| children.remove(i))
    };
    let (recorder, bridge) = (take(Role::Recorder), take(Role::Live));
    stop_all(&mut children);
    let recorded = recorder.map(finish_recording);
    let live_report = bridge.zip(live_out).map(finish_live);
    done.store(true, Ordering::Release);
    let observed = observer
        .join()
        .map_err(|_| anyhow!("the observer thread panicked"))?;
    Ok((recorded, live_report, observed))
}

/// Asks an observer process to finish (SIGTERM), waiting up to 20 s for it to drain.
fn finish_observer(child: &mut Child) -> Result<std::process::ExitStatus> {
    if child.try_wait()?.is_none() {
        terminate(child.id());
    }
    let until = Instant::now() + Duration::from_secs(20);
    while child.try_wait()?.is_none() {
        if Instant::now() >= until {
            let _ = child.kill();
            break;
        }
        std::thread::sleep(Duration::from_millis(5));
    }
    Ok(child.wait()?)
}

/// Asks the recorder to finish and reads the counts it prints.
fn finish_recording((_, mut child): (Role, Child)) -> Result<BTreeMap<String, u64>> {
    let mut stdout = child.stdout.take().context("the recorder's stdout")?;
    let status = finish_observer(&mut child)?;
    if !status.success() {
        bail!(
            "slipstream-recorder {}; the recording may be cut short",
            describe(status)
        );
    }
    let mut out = Vec::new();
    std::io::Read::read_to_end(&mut stdout, &mut out)?;
    serde_json::from_slice(&out).context("reading the recorder's counts")
}

/// Asks the live bridge to finish and reads the report it prints after its ready line.
fn finish_live(
    ((_, mut child), mut stdout): ((Role, Child), std::io::BufReader<std::process::ChildStdout>),
) -> Result<LiveReport> {
    let status = finish_observer(&mut child)?;
    if !status.success() {
        bail!("slipstream-live {}", describe(status));
    }
    let mut line = String::new();
    stdout.read_line(&mut line)?;
    serde_json::from_str(&line).context("reading the live bridge's report")
}
