//! The fault-injection matrix: each process × SIGKILL, SIGTERM, SIGSTOP for 50 ms × lockstep
//! and realtime, at a random moment of the run. Checked each time: the launcher's report and
//! exit code, the recording (readable or recoverable, no gap in any topic before the fault),
//! no orphan process, no shared memory left behind; and a clean run after the matrix.
//!
//! `SLIPSTREAM_FAULT_ROUNDS=N` repeats the matrix N times with new moments (`scripts/faults`).

mod common;
use common::*;

use std::collections::BTreeMap;
use std::path::Path;
use std::process::Command;
use std::time::{Duration, Instant};

const PROCESSES: [&str; 4] = [
    "slipstream-plant",
    "slipstream-estimator",
    "slipstream-controller",
    "slipstream-recorder",
];

#[derive(Debug, Clone, Copy, PartialEq)]
enum Fault {
    Kill,
    Term,
    Stop50ms,
}

/// Ticks missing from the recording: in every fixed-layout topic the ticks (the first field
/// of each sample, after the CDR header) must run on by one from the first recorded to the
/// last, except across the ticks a realtime plant skipped after an overrun (the `skip`
/// policy), which `/stack/timing` records with the tick after them. Returns (messages, ticks
/// missing).
fn gaps(path: &Path) -> Result<(u64, u64), String> {
    let bytes = std::fs::read(path).map_err(|e| e.to_string())?;
    let tick_of = |data: &[u8], at: usize| u64::from_le_bytes(data[at..at + 8].try_into().unwrap());
    // Timing: tick at 4, then t_ns, latency, misses, overruns, overrun_ns, skipped_ticks.
    let mut skipped: BTreeMap<u64, u64> = BTreeMap::new();
    for message in mcap::MessageStream::new(&bytes).map_err(|e| e.to_string())? {
        let message = message.map_err(|e| e.to_string())?;
        if message.channel.topic == "/stack/timing" {
            let n = tick_of(&message.data, 52);
            if n > 0 {
                skipped.insert(tick_of(&message.data, 4), n);
            }
        }
    }
    let mut last: BTreeMap<String, u64> = BTreeMap::new();
    let mut lost = 0u64;
    let mut messages = 0u64;
    for message in mcap::MessageStream::new(&bytes).map_err(|e| e.to_string())? {
        let message = message.map_err(|e| e.to_string())?;
        messages += 1;
        if message.channel.topic == "/stack/log" {
            continue;
        }
        let tick = tick_of(&message.data, 4);
        let expected = skipped.get(&tick).copied().unwrap_or(0);
        match last.insert(message.channel.topic.clone(), tick) {
            Some(previous) => lost += tick.saturating_sub(previous + 1 + expected),
            // Every topic starts at tick 0.
            None => lost += tick,
        }
    }
    Ok((messages, lost))
}

struct Outcome {
    lost: u64,
    messages: u64,
}

/// One fault; panics with what went wrong.
fn inject(dir: &Path, mode: &str, victim: &str, fault: Fault, at_tick: usize) -> Outcome {
    let what = format!("{mode}/{victim}/{fault:?} at tick {at_tick}");
    // Lockstep on snow (long enough in a debug build); realtime on dry (5.7 s of wall time).
    let scenario = if mode == "lockstep" { "s" } else { "d" };
    let file = dir.join(format!("{mode}-{victim}-{fault:?}.mcap"));
    let trace = dir.join(format!("{mode}-{victim}-{fault:?}.csv"));
    let before = iceoryx_files();
    let stack = Launched::start(
        dir,
        &[
            "--scenario",
            scenario,
            "--estimator",
            "rls",
            "--mode",
            mode,
            "--json",
            "--out",
            file.to_str().unwrap(),
        ],
        trace.file_name().unwrap().to_str().unwrap(),
    );
    stack.wait_for_ticks(at_tick);
    let pid = stack.pid(victim);
    let injected = Instant::now();
    match fault {
        Fault::Kill => signal(pid, "-KILL"),
        Fault::Term => signal(pid, "-TERM"),
        Fault::Stop50ms => {
            pause(pid, Duration::from_millis(50));
        }
    }
    let (out, _) = stack.wait(Duration::from_secs(90));
    let stopped_after = injected.elapsed();
    println!("{what}: ended {stopped_after:?} after the fault");
    let stderr = String::from_utf8_lossy(&out.stderr);
    assert!(!stderr.contains("panicked"), "{what}: {stderr}");

    match fault {
        Fault::Kill | Fault::Term => {
            assert!(
                !out.status.success(),
                "{what}: a lost process fails the run"
            );
            assert!(
                stderr.contains(&format!("{victim} (pid {pid})")),
                "{what}: the report names the process: {stderr}"
            );
            let how = match (fault, victim) {
                (Fault::Kill, _) => "killed by signal 9 (SIGKILL)",
                // The recorder finishes its file on SIGTERM and exits cleanly; the run still
                // lost its recorder.
                (Fault::Term, "slipstream-recorder") => "exited with code 0",
                _ => "stopped by SIGTERM or SIGINT",
            };
            assert!(stderr.contains(how), "{what}: {stderr}");
            assert!(
                // A death stops the run promptly: bounded far above the typical time on a
                // loaded 2-core machine (BENCHMARKS.md, "Reaction times").
                stopped_after < Duration::from_secs(3),
                "{what}: the stack took {stopped_after:?} to stop"
            );
        }
        Fault::Stop50ms => {
            assert!(
                out.status.success(),
                "{what}: a 50 ms pause is survived: {stderr}"
            );
            let summary: serde_json::Value = serde_json::from_slice(&out.stdout).unwrap();
            assert_eq!(summary["stopped"], true, "{what}");
            assert_eq!(
                summary["recorded"], summary["published"],
                "{what}: every published sample recorded"
            );
            if mode == "lockstep" {
                // Lockstep does not care how long a step takes: the run is the undisturbed one.
                let sim = Command::new(env!("CARGO_BIN_EXE_slipstream"))
                    .args([
                        "sim",
                        "--scenario",
                        scenario,
                        "--estimator",
                        "rls",
                        "--json",
                    ])
                    .output()
                    .unwrap();
                let sim: serde_json::Value = serde_json::from_slice(&sim.stdout).unwrap();
                for field in ["ticks", "stop_distance_m", "rmse"] {
                    assert_eq!(summary[field], sim[field], "{what}: {field}");
                }
            }
        }
    }

    // The recording: complete, or recoverable after a killed recorder.
    let readable = if fault == Fault::Kill && victim == "slipstream-recorder" {
        let recovered = dir.join(format!("{mode}-recovered.mcap"));
        let out = Command::new(env!("CARGO_BIN_EXE_slipstream"))
            .arg("recover")
            .arg(&file)
            .arg("-o")
            .arg(&recovered)
            .output()
            .unwrap();
        assert!(
            out.status.success(),
            "{what}: {}",
            String::from_utf8_lossy(&out.stderr)
        );
        recovered
    } else {
        file.clone()
    };
    let (messages, lost) = gaps(&readable).unwrap_or_else(|e| panic!("{what}: {e}"));
    // A killed recorder loses the chunk it had not closed (a quarter of a second at most);
    // everything else is in the file.
    let recorder_killed = fault == Fault::Kill && victim == "slipstream-recorder";
    assert!(
        recorder_killed || messages > 100,
        "{what}: {messages} messages recorded"
    );
    assert_eq!(lost, 0, "{what}: messages missing before the fault");

    assert_cleaned_up(&what, before);
    Outcome { lost, messages }
}

#[test]
fn every_process_survives_or_is_reported_under_every_signal_in_both_modes() {
    let dir = std::env::temp_dir().join(format!("slipstream-faults-{}", std::process::id()));
    std::fs::create_dir_all(&dir).unwrap();
    let rounds: u64 = std::env::var("SLIPSTREAM_FAULT_ROUNDS")
        .ok()
        .and_then(|r| r.parse().ok())
        .unwrap_or(1);
    // Moments from a seed printed on failure, so a failing case can be replayed.
    let mut seed: u64 = std::env::var("SLIPSTREAM_FAULT_SEED")
        .ok()
        .and_then(|s| s.parse().ok())
        .unwrap_or(0x5eed_f00d);
    println!("fault seed {seed}");
    let (mut injected, mut messages, mut lost) = (0, 0, 0);
    for _ in 0..rounds {
        for mode in ["lockstep", "realtime"] {
            for victim in PROCESSES {
                for fault in [Fault::Kill, Fault::Term, Fault::Stop50ms] {
                    seed ^= seed << 13;
                    seed ^= seed >> 7;
                    seed ^= seed << 17;
                    // A random moment of the run: 0.15–0.75 s into realtime, the same share
                    // of ticks into lockstep's faster run.
                    let ms = 150 + (seed % 600) as usize;
                    let at_tick = if mode == "lockstep" { ms * 20 } else { ms };
                    let outcome = inject(&dir, mode, victim, fault, at_tick);
                    injected += 1;
                    messages += outcome.messages;
                    lost += outcome.lost;
                }
            }
        }
    }
    // Any fault not survived as specified has failed the test above.
    println!(
        "faults injected and survived as specified: {injected}, messages recorded: {messages}, \
         ticks missing: {lost}"
    );
    // And the next run is clean.
    let out = Command::new(env!("CARGO_BIN_EXE_slipstream"))
        .current_dir(&dir)
        .args([
            "run",
            "--scenario",
            "d",
            "--estimator",
            "gt",
            "--json",
            "--no-record",
        ])
        .output()
        .unwrap();
    assert!(
        out.status.success(),
        "{}",
        String::from_utf8_lossy(&out.stderr)
    );
    let _ = std::fs::remove_dir_all(&dir);
}
