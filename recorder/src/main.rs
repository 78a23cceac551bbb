//! The recorder process: subscribes to every channel of a run and writes them to MCAP.
//! On SIGTERM it drains what is queued, finishes the file and prints the counts as JSON.

use anyhow::{Context, Result};
use clap::Parser;
use slipstream_ipc::{self as ipc, Stack};
use slipstream_recorder::{Compress, Recorder, TOPICS};
use slipstream_run::Manifest;
use std::collections::BTreeMap;
use std::path::PathBuf;
use std::time::{Duration, SystemTime, UNIX_EPOCH};

#[derive(Parser)]
struct Args {
    /// The launcher's pid: the process ends with it.
    #[arg(long)]
    launcher_pid: Option<i32>,
    /// Namespace of the run's iceoryx2 services.
    #[arg(long)]
    namespace: String,
    /// The MCAP file to write.
    #[arg(long)]
    out: PathBuf,
    /// The run's start, Unix epoch ns (log_time = start + simulated time).
    #[arg(long)]
    start_epoch_ns: u64,
}

/// Pause between drains.
const BATCH: Duration = Duration::from_millis(2);

fn now_ns() -> u64 {
    SystemTime::now()
        .duration_since(UNIX_EPOCH)
        .map_or(0, |d| d.as_nanos() as u64)
}

fn run(args: &Args) -> Result<[u64; 6]> {
    // The launcher writes the manifest to our stdin and closes it.
    let manifest: Manifest = serde_json::from_reader(std::io::stdin().lock())
        .context("reading the run manifest (JSON) on stdin")?;
    // In lockstep the loop keeps both cores busy: compress once the run is over. In realtime
    // keep off the loop's core.
    let cores = manifest.scheduling.observer_cores();
    let compress = if manifest.mode == "lockstep" {
        if let Some(cores) = cores {
            ipc::process::pin(cores);
        }
        Compress::AtFinish
    } else {
        ipc::process::place(ipc::process::Placement::Observer, cores);
        Compress::Inline
    };
    let recorder = Recorder::create_with(
        &args.out,
        &manifest.to_metadata(),
        args.start_epoch_ns,
        compress,
    );
    let mut recorder = recorder?;
    let stack = Stack::supervised(&args.namespace, "recorder")?;
    let (m, t, e, c, ti, l) = stack.subscribe_all()?;
    loop {
        // A termination request is honoured only after a full drain, so nothing queued is lost.
        let finishing = stack.termination_requested();
        loop {
            // publish_time: when this pass over the queues began (one clock read a pass, not
            // one a message: the clock cost as much as the write).
            let now = now_ns();
            let mut any = false;
            while let Some(s) = m.receive()? {
                recorder.record(s.payload(), s.t_ns, now)?;
                any = true;
            }
            while let Some(s) = t.receive()? {
                recorder.record(s.payload(), s.t_ns, now)?;
                any = true;
            }
            while let Some(s) = e.receive()? {
                recorder.record(s.payload(), s.t_ns, now)?;
                any = true;
            }
            while let Some(s) = c.receive()? {
                recorder.record(s.payload(), s.t_ns, now)?;
                any = true;
            }
            while let Some(s) = ti.receive()? {
                recorder.record(s.payload(), s.t_ns, now)?;
                any = true;
            }
            while let Some(s) = l.receive()? {
                recorder.record_log(s.payload(), now)?;
                any = true;
            }
            if !any {
                break;
            }
        }
        if finishing {
            return Ok(recorder.finish()?);
        }
        // Batch: the recorder is not on the real-time path, and nothing wakes it: a wake-up a
        // tick would cost the loop a system call in two of its processes and take a core's
        // share from them. 2 ms is ~50 ticks at full lockstep speed, well inside the
        // 256-sample queues.
        std::thread::sleep(BATCH);
    }
}

fn main() -> std::process::ExitCode {
    use std::io::Write as _;
    let args = Args::parse();
    ipc::process::die_with_parent(args.launcher_pid);
    ipc::quiet();
    match run(&args) {
        Ok(counts) => {
            let counts: BTreeMap<&str, u64> = TOPICS.iter().copied().zip(counts).collect();
            // The counts are for the launcher; one that died (SIGKILL) has closed the pipe, and
            // the finished recording is what matters: no panic on the lost reader.
            let line = serde_json::to_string(&counts).unwrap_or_default();
            let _ = writeln!(std::io::stdout(), "{line}");
            std::process::ExitCode::SUCCESS
        }
        Err(e) => {
            eprintln!("slipstream-recorder: error: {e:#}");
            std::process::ExitCode::FAILURE
        }
    }
}
