//! The multi-process stack: equal to the in-process loop, isolated, and clean under faults.
//!
//! The tests share the machine's iceoryx2 directories and count processes, so they run one at
//! a time.

use std::path::PathBuf;
use std::process::{Child, Command, Stdio};
use std::sync::Mutex;
use std::time::{Duration, Instant};

mod common;
use common::*;

static SERIAL: Mutex<()> = Mutex::new(());

/// The command, run in a scratch folder so that its recordings (`runs/`) land there.
fn slipstream() -> Command {
    let dir = scratch("");
    std::fs::create_dir_all(&dir).unwrap();
    let mut command = Command::new(env!("CARGO_BIN_EXE_slipstream"));
    command.current_dir(dir);
    command
}

/// A file in the folder [`slipstream`] runs in (where its relative paths land).
fn scratch(name: &str) -> PathBuf {
    std::env::temp_dir()
        .join(format!("slipstream-stack-{}", std::process::id()))
        .join(name)
}

fn temp(name: &str) -> PathBuf {
    std::env::temp_dir().join(format!("slipstream-stack-{}-{name}", std::process::id()))
}

/// How a lockstep run is held against sim.
#[derive(Clone, Copy, PartialEq)]
enum Joined {
    /// With `--trace`: the launcher's observer joins the ticks live, and the trace must equal
    /// sim's byte for byte.
    Live,
    /// Recorded, with no trace: the ticks are joined from the file once the run is over
    /// (docs/recording.md#what-recording-costs-the-loop).
    FromRecording,
}

#[test]
fn lockstep_run_equals_sim_bit_for_bit() {
    let _serial = SERIAL.lock().unwrap_or_else(|e| e.into_inner());
    use Joined::{FromRecording, Live};
    for (scenario, estimator, joined) in [
        ("dws", "rls", Live),
        ("wdw", "rls", FromRecording),
        ("dws", "kal", FromRecording),
        ("sws", "kal", Live),
        ("sds", "fuse", FromRecording),
        ("dsw", "esc", Live),
        ("wds", "mlp-r", FromRecording),
        // The two that read the plant's truth, which only their estimator process subscribes to.
        ("dws", "gt", Live),
        ("sds", "oracle", FromRecording),
    ] {
        let (run_trace, sim_trace) = (
            temp(&format!("run-{scenario}-{estimator}.csv")),
            temp(&format!("sim-{scenario}-{estimator}.csv")),
        );
        let args = ["--scenario", scenario, "--estimator", estimator, "--json"];
        let mut run = slipstream();
        run.arg("run").args(args);
        if joined == Live {
            run.arg("--trace").arg(&run_trace);
        }
        let run = json(&run.output().unwrap());
        let sim = json(
            &slipstream()
                .arg("sim")
                .args(args)
                .arg("--trace")
                .arg(&sim_trace)
                .output()
                .unwrap(),
        );
        assert_eq!(run["mode"], "lockstep");
        assert!(
            run["recording"].is_string(),
            "{scenario}/{estimator}: recorded"
        );
        let from = if joined == Live { "live" } else { "recording" };
        assert_eq!(run["ticks_from"], from, "{scenario}/{estimator}");
        for field in [
            "ticks",
            "stopped",
            "wheel_locked",
            "locked_ticks",
            "longest_lock_ticks",
            "releases",
            "sigma_ticks",
            "within_2_sigma_ticks",
            "stop_distance_m",
            "stop_time_s",
            "rmse",
            "fallback_ticks",
            "seed",
        ] {
            assert_eq!(run[field], sim[field], "{scenario}/{estimator}: {field}");
        }
        assert_eq!(run["published"], run["recorded"], "{scenario}/{estimator}");
        // The estimator's compute time in the summary is that of every recorded estimate.
        let recording = PathBuf::from(run["recording"].as_str().unwrap());
        let mut compute: Vec<u64> = slipstream_replay::read(&scratch("").join(recording))
            .unwrap()
            .estimates
            .iter()
            .map(|e| e.compute_ns)
            .collect();
        compute.sort_unstable();
        let us = |q: f64| slipstream_stats::quantile_u64(&compute, q) / 1000.0;
        let summary = &run["estimate_compute_us"];
        for (field, q) in [("p50", 0.5), ("p99", 0.99), ("max", 1.0)] {
            assert_eq!(
                summary[field],
                us(q),
                "{scenario}/{estimator}: compute {field}"
            );
        }
        assert!(us(1.0) > 0.0, "{scenario}/{estimator}: no compute recorded");
        let sim_trace_bytes = std::fs::read(&sim_trace).unwrap();
        assert!(sim_trace_bytes.len() > 100_000);
        if joined == Live {
            assert!(
                std::fs::read(&run_trace).unwrap() == sim_trace_bytes,
                "{scenario}/{estimator}: the truth and command streams differ"
            );
            std::fs::remove_file(run_trace).unwrap();
        }
        std::fs::remove_file(sim_trace).unwrap();
    }
}

#[test]
fn simultaneous_runs_do_not_see_each_other() {
    let _serial = SERIAL.lock().unwrap_or_else(|e| e.into_inner());
    let args = |s: &'static str| ["run", "--scenario", s, "--estimator", "rls", "--json"];
    let alone: Vec<_> = ["d", "sds"]
        .iter()
        .map(|s| json(&slipstream().args(args(s)).output().unwrap()))
        .collect();
    let together: Vec<Child> = ["d", "sds"]
        .iter()
        .map(|s| {
            slipstream()
                .args(args(s))
                .stdout(Stdio::piped())
                .stderr(Stdio::piped())
                .spawn()
                .unwrap()
        })
        .collect();
    for (child, alone) in together.into_iter().zip(&alone) {
        let (out, _) = wait_with_timeout(child, Duration::from_secs(60));
        let both = json(&out);
        for field in ["scenario", "ticks", "stop_distance_m", "rmse"] {
            assert_eq!(both[field], alone[field], "{field}");
        }
    }
}

#[test]
fn killing_a_service_stops_the_stack_and_the_next_run_is_clean() {
    let _serial = SERIAL.lock().unwrap_or_else(|e| e.into_inner());
    let before = iceoryx_files();
    for victim in [
        "slipstream-plant",
        "slipstream-estimator",
        "slipstream-controller",
        "slipstream-recorder",
    ] {
        let stack = Launched::start(
            &scratch(""),
            &[
                "--scenario",
                "s",
                "--estimator",
                "rls",
                "--mode",
                "realtime",
            ],
            "killed.csv",
        );
        let names: Vec<_> = stack.services.iter().map(|(_, n)| n.as_str()).collect();
        for expected in [
            "slipstream-plant",
            "slipstream-estimator",
            "slipstream-controller",
            "slipstream-recorder",
        ] {
            assert!(
                names.contains(&expected),
                "{names:?}: each service shows under its role's name"
            );
        }
        stack.wait_for_ticks(300);
        let pid = stack.pid(victim);
        let killed = Instant::now();
        stack.signal(victim, "-9");
        let (out, _) = stack.wait(Duration::from_secs(5));
        let stopped_after = killed.elapsed();
        println!("{victim} killed: the stack stopped after {stopped_after:?}");
        let stderr = String::from_utf8_lossy(&out.stderr);
        assert!(!out.status.success(), "{victim}: {stderr}");
        assert!(
            stderr.contains(&format!(
                "{victim} (pid {pid}) was killed by signal 9 (SIGKILL)"
            )),
            "{victim}: {stderr}"
        );
        assert!(
            // A promise to users (a death stops the run at once), bounded far above the
            // typical time on a loaded 2-core machine (BENCHMARKS.md, "Reaction times").
            stopped_after < Duration::from_secs(2),
            "{victim}: the stack took {stopped_after:?} to stop"
        );
        assert_cleaned_up(victim, before);
    }
    let next = json(
        &slipstream()
            .args(["run", "--scenario", "d", "--estimator", "gt", "--json"])
            .output()
            .unwrap(),
    );
    assert_eq!(next["stopped"], true);
}

#[test]
fn a_killed_launcher_takes_its_services_and_the_recorder_still_finishes_its_file() {
    let _serial = SERIAL.lock().unwrap_or_else(|e| e.into_inner());
    let stack = Launched::start(
        &scratch(""),
        &[
            "--scenario",
            "s",
            "--estimator",
            "rls",
            "--out",
            "orphaned.mcap",
        ],
        "orphaned.csv",
    );
    stack.wait_for_ticks(1200);
    common::signal(stack.launcher_pid(), "-KILL");
    // Its stderr stays open until the last child that shares it has gone.
    let (out, _) = stack.wait(Duration::from_secs(30));
    let stderr = String::from_utf8_lossy(&out.stderr);
    // Nobody panics: the recorder's counts were for the launcher, whose pipe is gone.
    assert!(!stderr.contains("panicked"), "{stderr}");
    assert!(service_processes().is_empty(), "{:?}", service_processes());
    let inspect = slipstream()
        .args(["inspect", "orphaned.mcap"])
        .output()
        .unwrap();
    assert!(
        inspect.status.success(),
        "{}",
        String::from_utf8_lossy(&inspect.stderr)
    );
}

#[test]
fn sigint_shuts_everything_down_within_a_second() {
    let _serial = SERIAL.lock().unwrap_or_else(|e| e.into_inner());
    let before = iceoryx_files();
    for signal in ["-INT", "-TERM"] {
        let stack = Launched::start(
            &scratch(""),
            &[
                "--scenario",
                "s",
                "--estimator",
                "kal",
                "--mode",
                "realtime",
                "--out",
                "interrupted.mcap",
            ],
            "interrupted.csv",
        );
        // Past the first second, which the recording must then hold.
        stack.wait_for_ticks(1200);
        let sent = Instant::now();
        common::signal(stack.launcher_pid(), signal);
        let (out, _) = stack.wait(Duration::from_secs(5));
        println!("{signal}: the stack stopped after {:?}", sent.elapsed());
        // The README's promise (within a second of Ctrl-C or SIGTERM); typical times are
        // in BENCHMARKS.md, "Reaction times".
        assert!(
            sent.elapsed() < Duration::from_secs(1),
            "{signal}: took {:?}",
            sent.elapsed()
        );
        assert!(!out.status.success());
        assert!(
            String::from_utf8_lossy(&out.stderr).contains("interrupted"),
            "{}",
            String::from_utf8_lossy(&out.stderr)
        );
        assert_cleaned_up(signal, before);
        // The recorder finished its file: it has its summary and the first second of the run.
        let inspect = slipstream()
            .args(["inspect", "interrupted.mcap"])
            .output()
            .unwrap();
        let text = String::from_utf8_lossy(&inspect.stdout);
        assert!(
            inspect.status.success(),
            "{signal}: {}",
            String::from_utf8_lossy(&inspect.stderr)
        );
        let truths: u64 = text
            .lines()
            .find(|l| l.trim_start().starts_with("/plant/truth"))
            .and_then(|l| l.split_whitespace().nth(1))
            .and_then(|n| n.parse().ok())
            .unwrap_or(0);
        assert!(truths > 500, "{signal}: {text}");
    }
}

#[test]
fn realtime_run_keeps_simulated_time() {
    let _serial = SERIAL.lock().unwrap_or_else(|e| e.into_inner());
    // Snow takes 35 s to stop; the time limit ends it at 10 s of simulated time.
    let scenario =
        std::fs::read_to_string(concat!(env!("CARGO_MANIFEST_DIR"), "/scenarios/s.toml"))
            .unwrap()
            .replace("time_limit_s = 120.0", "time_limit_s = 10.0");
    let path = temp("ten-seconds.toml");
    std::fs::write(&path, scenario).unwrap();
    let started = Instant::now();
    let out = slipstream()
        .args([
            "run",
            "--estimator",
            "kal",
            "--mode",
            "realtime",
            "--json",
            "--scenario",
        ])
        .arg(&path)
        .output()
        .unwrap();
    let wall = started.elapsed();
    let summary = json(&out);
    std::fs::remove_file(&path).unwrap();
    assert_eq!(summary["ticks"], 10_000);
    assert_eq!(summary["stop_time_s"], 10.0);
    assert_eq!(summary["stopped"], false);
    assert_eq!(summary["mode"], "realtime");
    assert!(
        wall >= Duration::from_secs(10),
        "realtime ran faster than the wall clock: {wall:?}"
    );
    let latency = |p: &str| summary["loop_latency_us"][p].as_f64().unwrap();
    // Ordered percentiles, and most commands well inside the 900 µs deadline.
    assert!(
        latency("p50") <= latency("p99") && latency("p99") <= latency("max"),
        "{summary}"
    );
    assert!(latency("p50") < 900.0, "{summary}");
    // kal's estimates: most ticks only fill the window, every 5th runs the network (tens of µs).
    let compute = |p: &str| summary["estimate_compute_us"][p].as_f64().unwrap();
    assert!(
        compute("p50") <= compute("p99") && compute("p99") <= compute("max"),
        "{summary}"
    );
    assert!(
        compute("p99") > compute("p50") && compute("p99") > 1.0,
        "{summary}"
    );
}

#[test]
fn realtime_controller_falls_back_when_the_estimator_stalls() {
    let _serial = SERIAL.lock().unwrap_or_else(|e| e.into_inner());
    let stack = Launched::start(
        &scratch(""),
        &[
            "--scenario",
            "w",
            "--estimator",
            "rls",
            "--mode",
            "realtime",
            "--json",
        ],
        "stalled-estimator.csv",
    );
    stack.wait_for_ticks(1000);
    stack.pause("slipstream-estimator", Duration::from_millis(200));
    let (out, _) = stack.wait(Duration::from_secs(30));
    let stderr = String::from_utf8_lossy(&out.stderr).into_owned();
    let summary = json(&out);
    // About 200 ticks without estimates: the controller tracked its fallback set point…
    let fallback = summary["fallback_ticks"].as_u64().unwrap();
    assert!(
        (150..400).contains(&fallback),
        "{fallback} fallback ticks\n{stderr}"
    );
    assert!(
        stderr.contains("falling back to the conservative set point (Stale"),
        "{stderr}"
    );
    assert!(stderr.contains("tracking the estimate again"), "{stderr}");
    // …and the run went on to a normal stop.
    assert_eq!(summary["stopped"], true);
    assert_eq!(summary["wheel_locked"], false, "{summary}");
}

/// Stops the plant for 5 ms about a second into a realtime run, under each overrun policy.
/// Counted, not timed: the stall is one overrun, followed by at most two deadline misses, not a
/// cascade. The host may stall on its own too (a VM can miss a wake by several ms), so the
/// stall the test made is told apart by where it falls — the first overrun of 4 ms or more
/// after the tick the trace had reached when the plant was stopped — not by being the only one.
#[test]
fn a_5_ms_plant_stall_is_one_overrun_and_not_a_cascade_of_misses() {
    let _serial = SERIAL.lock().unwrap_or_else(|e| e.into_inner());
    for policy in ["skip", "stretch"] {
        let stack = Launched::start(
            &scratch(""),
            &[
                "--scenario",
                "d",
                "--estimator",
                "rls",
                "--mode",
                "realtime",
                "--overrun",
                policy,
                "--json",
            ],
            &format!("stalled-plant-{policy}.csv"),
        );
        stack.wait_for_ticks(1000);
        let stopped_at = stack.traced_ticks() as u64;
        stack.pause("slipstream-plant", Duration::from_millis(5));
        let (out, _) = stack.wait(Duration::from_secs(30));
        let stderr = String::from_utf8_lossy(&out.stderr).into_owned();
        assert!(out.status.success(), "{policy}: {stderr}");
        let summary = json(&out);
        let events = summary["overrun_events"].as_array().unwrap();
        // The stall came after the tick traced when the plant was stopped, and before the
        // writer's buffer (well under 500 rows) and the signal's latency could carry it further.
        let stall = events
            .iter()
            .find(|e| {
                e["tick"].as_u64().unwrap() >= stopped_at && e["late_ms"].as_f64().unwrap() >= 4.0
            })
            .unwrap_or_else(|| panic!("{policy}: no stall after tick {stopped_at}: {events:?}"));
        assert!(
            stall["tick"].as_u64().unwrap() < stopped_at + 500,
            "{policy}: the first stall after tick {stopped_at} is not the one made: {events:?}"
        );
        assert!(
            stall["misses_after"].as_u64().unwrap() <= 2,
            "{policy}: a cascade: {stall}"
        );
        let skipped = stall["skipped_ticks"].as_u64().unwrap();
        let late = stall["late_ms"].as_f64().unwrap();
        match policy {
            // The ticks of the stall's time were skipped: as many as whole periods passed.
            "skip" => assert_eq!(skipped, late.floor() as u64, "{stall}"),
            _ => assert_eq!(skipped, 0, "{stall}"),
        }
        assert!(summary["overruns"].as_u64().unwrap() >= 1);
        assert_eq!(summary["stopped"], true, "{policy}: {summary}");
        assert_eq!(summary["wheel_locked"], false, "{policy}: {summary}");
    }
}

#[test]
fn a_recorder_that_falls_behind_in_realtime_is_reported_loudly() {
    let _serial = SERIAL.lock().unwrap_or_else(|e| e.into_inner());
    let stack = Launched::start(
        &scratch(""),
        &[
            "--scenario",
            "w",
            "--estimator",
            "rls",
            "--mode",
            "realtime",
            "--json",
            "--out",
            "behind.mcap",
        ],
        "behind.csv",
    );
    stack.wait_for_ticks(1000);
    // Stopped for longer than its 2,048-sample queues last at 1 kHz.
    stack.pause("slipstream-recorder", Duration::from_millis(2600));
    let (out, _) = stack.wait(Duration::from_secs(30));
    let stderr = String::from_utf8_lossy(&out.stderr).into_owned();
    let summary = json(&out);
    // The plant did not wait for the recorder…
    assert_eq!(summary["stopped"], true);
    // …the recording lost samples, and the run says which and how many.
    let (published, recorded) = (
        &summary["published"]["/plant/truth"],
        &summary["recorded"]["/plant/truth"],
    );
    assert!(
        recorded.as_u64().unwrap() < published.as_u64().unwrap(),
        "{summary}"
    );
    assert!(
        stderr.contains("WARNING: the recording is incomplete: /plant/truth published"),
        "{stderr}"
    );
}
