//! `slipstream run`: starts the service processes of a run in their own namespace, watches
//! them, assembles the summary from what they publish, and stops them all however it ends.

use crate::ipc::{self, Stack, Wake};
use crate::spec::{Mode, RunSpec};
use anyhow::{anyhow, bail, Context, Result};
use serde::Serialize;
use slipstream_plant::PlantStatus;
use slipstream_schemas::TOPICS;
use slipstream_schemas::{Role, Truth};
use slipstream_sim::{write_trace_row, RunSummary, SummaryBuilder, TickRecord, TRACE_HEADER};
use std::collections::{BTreeMap, VecDeque};
use std::io::Write;
use std::os::unix::process::ExitStatusExt;
use std::path::PathBuf;
use std::process::{Child, Command as Process, Stdio};
use std::sync::atomic::{AtomicBool, Ordering};
use std::sync::{mpsc, Arc};
use std::time::{Duration, Instant};

/// How a run is launched.
#[derive(Debug, Clone)]
pub struct LaunchOptions {
    pub mode: Mode,
    /// Write every tick to this CSV file, as `sim --trace` does.
    pub trace: Option<PathBuf>,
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
    pub mode: String,
    pub deadline_misses: u64,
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
        (Some(code), _) if code == i32::from(crate::roles::TERMINATED_EXIT_CODE) => {
            format!("was stopped by SIGTERM or SIGINT (exit code {code})")
        }
        (Some(code), _) => format!("exited with code {code}"),
        (None, Some(signal)) => format!("was killed by signal {signal} ({})", signal_name(signal)),
        _ => "ended".to_owned(),
    }
}

fn signal_name(signal: i32) -> &'static str {
    match signal {
        libc::SIGKILL => "SIGKILL",
        libc::SIGTERM => "SIGTERM",
        libc::SIGINT => "SIGINT",
        libc::SIGSEGV => "SIGSEGV",
        libc::SIGABRT => "SIGABRT",
        libc::SIGBUS => "SIGBUS",
        _ => "signal",
    }
}

/// What the observer thread collected.
struct Observed {
    summary: SummaryBuilder,
    final_truth: Option<Truth>,
    latencies_ns: Vec<u64>,
    misses: u64,
    /// When the first and the last complete tick arrived.
    span: Option<(Instant, Instant)>,
    /// Samples seen per topic, in `TOPICS` order: what was published.
    seen: [u64; 6],
}

/// Subscribes to every channel and joins the samples of each tick into a [`TickRecord`].
fn observe(
    namespace: String,
    ready: mpsc::Sender<Result<()>>,
    done: Arc<AtomicBool>,
    trace: Option<PathBuf>,
) -> Result<Observed> {
    let setup = || -> Result<_> {
        let stack = Stack::new(&namespace, "observer")?;
        let listener = stack.listener(Wake::Observer)?;
        let subs = stack.subscribe_all()?;
        let waitset = ipc::wait_set()?;
        Ok((stack, listener, waitset, subs))
    };
    let (_stack, listener, waitset, (measurements, truths, estimates, commands, timings, logs)) =
        match setup() {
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
    let mut trace = match trace {
        Some(path) => {
            let file = std::fs::File::create(&path)
                .with_context(|| format!("cannot create trace file {}", path.display()))?;
            let mut out = std::io::BufWriter::new(file);
            writeln!(out, "{TRACE_HEADER}")?;
            Some(out)
        }
        None => None,
    };
    let (mut m, mut t, mut e, mut c) = (
        VecDeque::new(),
        VecDeque::new(),
        VecDeque::new(),
        VecDeque::new(),
    );
    let mut observed = Observed {
        summary: SummaryBuilder::default(),
        final_truth: None,
        latencies_ns: Vec::new(),
        misses: 0,
        span: None,
        seen: [0; 6],
    };
    loop {
        let finishing = done.load(Ordering::Acquire);
        let seen = &mut observed.seen;
        while let Some(s) = measurements.receive()? {
            m.push_back(*s.payload());
            seen[0] += 1;
        }
        while let Some(s) = truths.receive()? {
            t.push_back(*s.payload());
            seen[1] += 1;
        }
        while let Some(s) = estimates.receive()? {
            e.push_back(*s.payload());
            seen[2] += 1;
        }
        while let Some(s) = commands.receive()? {
            c.push_back(*s.payload());
            seen[3] += 1;
        }
        while logs.receive()?.is_some() {
            seen[5] += 1;
        }
        while let Some(s) = timings.receive()? {
            seen[4] += 1;
            observed.latencies_ns.push(s.loop_latency_ns);
            observed.misses = observed.misses.max(s.deadline_misses);
        }
        // A tick is complete when its command is in; the others were published before it.
        while let Some(command) = c.front().copied() {
            let k = command.tick;
            drop_before(&mut m, k, |s| s.tick);
            drop_before(&mut t, k, |s| s.tick);
            drop_before(&mut e, k, |s| s.tick);
            match (m.front(), t.front(), e.front()) {
                (Some(mm), Some(tt), Some(ee)) if mm.tick == k && tt.tick == k && ee.tick == k => {
                    let record = TickRecord {
                        measurement: *mm,
                        truth: *tt,
                        estimate: *ee,
                        command,
                        event: None,
                    };
                    observed.summary.add(&record);
                    let now = Instant::now();
                    observed.span = Some((observed.span.map_or(now, |(first, _)| first), now));
                    if let Some(out) = &mut trace {
                        write_trace_row(out, &record)?;
                    }
                    m.pop_front();
                    t.pop_front();
                    e.pop_front();
                    c.pop_front();
                }
                _ => break,
            }
        }
        if finishing {
            observed.final_truth = t.back().copied();
            if let Some(out) = &mut trace {
                out.flush()?;
            }
            return Ok(observed);
        }
        // Batch, as the recorder does: the observer is off the real-time path, and a wake-up
        // per tick would take the services' share of the two cores.
        std::thread::sleep(Duration::from_millis(2));
        wake.wait(Duration::ZERO, Duration::from_millis(20))?;
    }
}

fn drop_before<T>(queue: &mut VecDeque<T>, tick: u64, tick_of: impl Fn(&T) -> u64) {
    while queue.front().is_some_and(|s| tick_of(s) < tick) {
        queue.pop_front();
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
            // SAFETY: kill(2) on the pid of a child we have not reaped yet.
            unsafe {
                libc::kill(child.id() as i32, libc::SIGTERM);
            }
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

/// Launches the run and returns its summary once the plant has stopped.
pub fn launch(spec: &RunSpec, options: &LaunchOptions) -> Result<StackSummary> {
    ipc::quiet();
    let config = spec.run_config()?;
    // Surface a broken configuration here rather than as a dying service.
    config.estimator.build(config.scenario.vehicle)?;
    let binaries: Vec<PathBuf> = SERVICES
        .iter()
        .map(|r| service_binary(*r))
        .collect::<Result<_>>()?;
    let recorder_binary = options
        .record
        .as_ref()
        .map(|_| service_binary(Role::Recorder))
        .transpose()?;
    ipc::cleanup_dead_nodes();

    let start = std::time::SystemTime::now()
        .duration_since(std::time::UNIX_EPOCH)
        .unwrap_or_default();
    let start_epoch_ns = start.as_nanos() as u64;
    // Unique among this process's runs (eval launches several at once) and across processes.
    static RUNS: std::sync::atomic::AtomicU32 = std::sync::atomic::AtomicU32::new(0);
    let namespace = format!(
        "run-{}-{}-{:x}",
        std::process::id(),
        RUNS.fetch_add(1, Ordering::Relaxed),
        start_epoch_ns & 0xffff_ffff_ffff
    );
    let supervisor = Stack::new(&namespace, "launcher")?;

    let done = Arc::new(AtomicBool::new(false));
    let (ready_tx, ready_rx) = mpsc::channel();
    let observer = {
        let (namespace, done, trace) = (namespace.clone(), done.clone(), options.trace.clone());
        std::thread::Builder::new()
            .name("observer".into())
            .spawn(move || observe(namespace, ready_tx, done, trace))?
    };
    ready_rx.recv().context("observer thread")??;

    let observers = if options.record.is_some() { 2 } else { 1 };
    let mut children: Vec<(Role, Child)> = Vec::new();
    let mut manifest_file = None;
    if let (Some(out), Some(binary)) = (&options.record, &recorder_binary) {
        if let Some(dir) = out.parent().filter(|d| !d.as_os_str().is_empty()) {
            std::fs::create_dir_all(dir)
                .with_context(|| format!("cannot create {}", dir.display()))?;
        }
        let path = std::env::temp_dir().join(format!("slipstream-{namespace}.manifest.json"));
        let manifest = crate::manifest::manifest(spec, &config, options.mode, start_epoch_ns);
        std::fs::write(&path, serde_json::to_string(&manifest)?)
            .with_context(|| format!("cannot write {}", path.display()))?;
        let child = Process::new(binary)
            .args([
                "--namespace",
                &namespace,
                "--start-epoch-ns",
                &start_epoch_ns.to_string(),
            ])
            .arg("--out")
            .arg(out)
            .arg("--manifest")
            .arg(&path)
            .stdin(Stdio::null())
            .stdout(Stdio::piped())
            .spawn()
            .with_context(|| format!("cannot start {}", binary.display()))?;
        children.push((Role::Recorder, child));
        manifest_file = Some(path);
    }
    for (role, binary) in SERVICES.iter().zip(&binaries) {
        let spawned = Process::new(binary)
            .args(spec.to_args())
            .args([
                "--namespace",
                &namespace,
                "--mode",
                options.mode.name(),
                "--observers",
                &observers.to_string(),
            ])
            .stdin(Stdio::null())
            .spawn()
            .with_context(|| format!("cannot start {}", binary.display()));
        match spawned {
            Ok(child) => children.push((*role, child)),
            Err(e) => {
                stop_all(&mut children);
                return Err(e);
            }
        }
    }

    let outcome: Result<()> = loop {
        std::thread::sleep(WATCH);
        if supervisor.termination_requested() {
            break Err(anyhow!("interrupted: the stack was stopped"));
        }
        let mut ended = None;
        for (role, child) in children.iter_mut() {
            if let Some(status) = child.try_wait()? {
                ended = Some((*role, child.id(), status));
                break;
            }
        }
        match ended {
            None => continue,
            Some((Role::Plant, _, status)) if status.success() => break Ok(()),
            Some((role, pid, status)) => {
                break Err(anyhow!(
                    "slipstream-{role} (pid {pid}) {}; the stack was stopped",
                    describe(status)
                ));
            }
        }
    };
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
    if let Some(path) = manifest_file {
        let _ = std::fs::remove_file(path);
    }
    done.store(true, Ordering::Release);
    let observed = observer
        .join()
        .map_err(|_| anyhow!("the observer thread panicked"))?;
    cleaned += remove_dead_nodes();
    outcome.map_err(|e| {
        if cleaned > 0 {
            e.context(format!(
                "removed the shared memory of {cleaned} dead node(s)"
            ))
        } else {
            e
        }
    })?;
    let observed = observed?;
    let recorded = recorded.transpose()?;

    let final_truth = observed
        .final_truth
        .ok_or_else(|| anyhow!("the plant published no truth"))?;
    let status = if final_truth.speed_mps <= config.scenario.stop_speed_mps {
        PlantStatus::Stopped
    } else {
        PlantStatus::TimeLimit
    };
    let run = observed.summary.finish(&config, &final_truth, status);
    if run.ticks != final_truth.tick {
        bail!(
            "recorded {} complete ticks of the {} the plant ran",
            run.ticks,
            final_truth.tick
        );
    }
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
        mode: options.mode.name().to_owned(),
        deadline_misses: observed.misses,
        loop_latency_us: Latency {
            p50: percentile(&latencies, 0.5),
            p99: percentile(&latencies, 0.99),
            max: percentile(&latencies, 1.0),
        },
        ticks_per_s,
        recording: options.record.as_ref().map(|p| p.display().to_string()),
        published,
        recorded,
    })
}

/// Asks the recorder to finish (SIGTERM) and reads the counts it prints.
fn finish_recording((_, mut child): (Role, Child)) -> Result<BTreeMap<String, u64>> {
    if child.try_wait()?.is_none() {
        // SAFETY: kill(2) on the pid of a child we have not reaped yet.
        unsafe {
            libc::kill(child.id() as i32, libc::SIGTERM);
        }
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
