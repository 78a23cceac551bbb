//! `slipstream run`: starts the service processes of a run in their own namespace, watches
//! them, assembles the summary from what they publish, and stops them all however it ends.

use crate::observe::{observe, MissCauses, Observed, OverrunEvent};
use anyhow::{anyhow, bail, Context, Result};
use serde::Serialize;
use slipstream_ipc::process::{signal_name, terminate, TERMINATED_EXIT_CODE};
use slipstream_ipc::{self as ipc, Stack};
use slipstream_plant::PlantStatus;
use slipstream_run::{Manifest, Mode, Overrun, RunSpec};
use slipstream_schemas::{Role, TOPICS};
use slipstream_sim::{RunConfig, RunSummary, TickRecord};
use std::collections::BTreeMap;
use std::io::Write;
use std::os::unix::process::ExitStatusExt;
use std::path::PathBuf;
use std::process::{Child, Command as Process, Stdio};
use std::sync::atomic::{AtomicBool, Ordering};
use std::sync::{mpsc, Arc};
use std::time::{Duration, Instant};

/// Where the observer hands each complete tick (the CLI's `--trace` writer, say).
pub trait TickSink: Send {
    fn tick(&mut self, record: &TickRecord) -> std::io::Result<()>;
    /// After the last tick.
    fn finish(&mut self) -> std::io::Result<()>;
}

/// How a run ended, when it did not end well.
#[derive(Debug, thiserror::Error)]
pub enum LaunchError {
    /// SIGINT or SIGTERM reached the launcher: the stack was stopped on request.
    #[error("interrupted: the stack was stopped")]
    Interrupted,
    /// A service ended before the plant finished the run.
    #[error("slipstream-{role} (pid {pid}) {how}; the stack was stopped")]
    ServiceDied { role: Role, pid: u32, how: String },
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
}

/// Loop-latency percentiles [µs].
#[derive(Debug, Clone, Copy, PartialEq, Serialize)]
pub struct Latency {
    pub p50: f64,
    pub p99: f64,
    pub max: f64,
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

fn percentile(sorted: &[u64], p: f64) -> f64 {
    if sorted.is_empty() {
        return 0.0;
    }
    sorted[((sorted.len() - 1) as f64 * p).round() as usize] as f64 / 1000.0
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
    process.env(ipc::process::PARENT_PID_VAR, std::process::id().to_string());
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

/// Starts the plant, estimator and controller; on a failure, stops those already started.
fn spawn_services(
    spec: &RunSpec,
    (mode, overrun): (Mode, Overrun),
    namespace: &str,
    observers: usize,
    binaries: &[PathBuf],
    children: &mut Vec<(Role, Child)>,
) -> Result<()> {
    for (role, binary) in SERVICES.into_iter().zip(binaries) {
        let spawned = child_process(binary)
            .args(spec.to_args())
            .args(["--namespace", namespace, "--mode", mode.name()])
            .args(["--overrun", overrun.name()])
            .args(["--observers", &observers.to_string()])
            .stdin(Stdio::null())
            .spawn()
            .with_context(|| format!("cannot start {}", binary.display()));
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

/// Watches the children until the plant finishes the run, one of them dies, or the launcher
/// is asked to stop.
fn supervise(supervisor: &Stack, children: &mut [(Role, Child)]) -> Result<(), LaunchError> {
    loop {
        std::thread::sleep(WATCH);
        if supervisor.termination_requested() {
            return Err(LaunchError::Interrupted);
        }
        for (role, child) in children.iter_mut() {
            // A child whose status cannot be read is taken as still running; the next look
            // or its death will tell.
            if let Ok(Some(status)) = child.try_wait() {
                if *role == Role::Plant && status.success() {
                    return Ok(());
                }
                return Err(LaunchError::ServiceDied {
                    role: *role,
                    pid: child.id(),
                    how: describe(status),
                });
            }
        }
    }
}

/// The summary of a finished run from what the observer saw and the recorder counted.
fn summarise(
    config: &RunConfig,
    mode: Mode,
    record: Option<&std::path::Path>,
    observed: Observed,
    recorded: Option<BTreeMap<String, u64>>,
) -> Result<StackSummary> {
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
    let mut latencies = observed.latencies_ns;
    latencies.sort_unstable();
    Ok(StackSummary {
        run,
        mode,
        deadline_misses: observed.misses,
        overruns: observed.overruns,
        skipped_ticks: observed.skipped_ticks,
        overrun_events: observed.overrun_events,
        miss_causes: observed.miss_causes,
        loop_latency_us: Latency {
            p50: percentile(&latencies, 0.5),
            p99: percentile(&latencies, 0.99),
            max: percentile(&latencies, 1.0),
        },
        ticks_per_s,
        recording: record.map(|p| p.display().to_string()),
        published,
        recorded,
    })
}

/// Launches the run and returns its summary once the plant has stopped. A run that was
/// interrupted or lost a service fails with a [`LaunchError`] (in the error's chain).
pub fn launch(spec: &RunSpec, options: LaunchOptions) -> Result<StackSummary> {
    ipc::quiet();
    let config = spec.run_config()?;
    // Surface a broken configuration here rather than as a dying service.
    config.estimator.build(config.scenario.vehicle)?;
    let binaries: Vec<PathBuf> = SERVICES
        .into_iter()
        .map(service_binary)
        .collect::<Result<_>>()?;
    let recorder_binary = options
        .record
        .as_ref()
        .map(|_| service_binary(Role::Recorder))
        .transpose()?;
    ipc::cleanup_dead_nodes();

    let start_epoch_ns = std::time::SystemTime::now()
        .duration_since(std::time::UNIX_EPOCH)
        .unwrap_or_default()
        .as_nanos() as u64;
    let namespace = new_namespace(start_epoch_ns);
    let supervisor = Stack::new(&namespace, "launcher")?;

    let done = Arc::new(AtomicBool::new(false));
    let (ready_tx, ready_rx) = mpsc::channel();
    let observer = {
        let (namespace, done, sink) = (namespace.clone(), done.clone(), options.sink);
        std::thread::Builder::new()
            .name("observer".into())
            .spawn(move || observe(namespace, ready_tx, done, sink))?
    };
    ready_rx.recv().context("observer thread")??;

    let observers = if options.record.is_some() { 2 } else { 1 };
    let mut children: Vec<(Role, Child)> = Vec::new();
    if let (Some(out), Some(binary)) = (&options.record, &recorder_binary) {
        let manifest = Manifest::new(spec, &config, options.mode, start_epoch_ns);
        children.push((
            Role::Recorder,
            spawn_recorder(binary, out, &namespace, &manifest)?,
        ));
    }
    spawn_services(
        spec,
        (options.mode, options.overrun),
        &namespace,
        observers,
        &binaries,
        &mut children,
    )?;

    let outcome = supervise(&supervisor, &mut children);
    // A dead service's shared memory goes while the others still hold their ends of it.
    let mut cleaned = if outcome.is_err() {
        ipc::cleanup_dead_nodes().removed
    } else {
        0
    };
    // The services first, then the recorder, which drains what they published and finishes.
    let recorder = children
        .iter()
        .position(|(r, _)| *r == Role::Recorder)
        .map(|i| children.remove(i));
    stop_all(&mut children);
    let recorded = recorder.map(finish_recording);
    done.store(true, Ordering::Release);
    let observed = observer
        .join()
        .map_err(|_| anyhow!("the observer thread panicked"))?;
    cleaned += remove_dead_nodes();
    if let Err(e) = outcome {
        let e = anyhow::Error::from(e);
        return Err(if cleaned > 0 {
            e.context(format!(
                "removed the shared memory of {cleaned} dead node(s)"
            ))
        } else {
            e
        });
    }
    summarise(
        &config,
        options.mode,
        options.record.as_deref(),
        observed?,
        recorded.transpose()?,
    )
}

/// Asks the recorder to finish (SIGTERM) and reads the counts it prints.
fn finish_recording((_, mut child): (Role, Child)) -> Result<BTreeMap<String, u64>> {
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
    let out = child.wait_with_output()?;
    if !out.status.success() {
        bail!(
            "slipstream-recorder {}; the recording may be cut short",
            describe(out.status)
        );
    }
    serde_json::from_slice(&out.stdout).context("reading the recorder's counts")
}
