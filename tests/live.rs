//! The live view (`slipstream run --live`): it changes nothing about the run, loses nothing in
//! lockstep, its death leaves the run going, and bad input fails before any process starts.
//! What a Foxglove client sees is checked by `tests/interop/check_live.mjs`.

mod common;
use common::*;

use std::process::{Command, Stdio};
use std::time::{Duration, Instant};

fn slipstream(args: &[&str]) -> std::process::Output {
    Command::new(env!("CARGO_BIN_EXE_slipstream"))
        .args(args)
        .output()
        .unwrap()
}

/// A port nothing listens on now.
fn free_port() -> u16 {
    std::net::TcpListener::bind("127.0.0.1:0")
        .unwrap()
        .local_addr()
        .unwrap()
        .port()
}

/// What `sim` gives for the run both tests launch.
fn sim_dws_kal() -> serde_json::Value {
    json(&slipstream(&[
        "sim",
        "--scenario",
        "dws",
        "--estimator",
        "kal",
        "--json",
    ]))
}

/// Every field `sim --json` prints, equal in `run --json`.
fn assert_same_run(run: &serde_json::Value, sim: &serde_json::Value) {
    for (key, value) in sim.as_object().unwrap() {
        assert_eq!(&run[key], value, "{key} differs from sim");
    }
}

#[test]
fn lockstep_with_a_live_view_equals_sim_and_without_a_client_the_bridge_takes_nothing() {
    let address = format!("127.0.0.1:{}", free_port());
    let run = slipstream(&[
        "run",
        "--scenario",
        "dws",
        "--estimator",
        "kal",
        "--no-record",
        "--live",
        &address,
        "--json",
    ]);
    assert!(
        run.status.success(),
        "{}",
        String::from_utf8_lossy(&run.stderr)
    );
    let sim = sim_dws_kal();
    let run = json(&run);
    assert_same_run(&run, &sim);
    let live = &run["live"];
    assert_eq!(live["url"], format!("ws://{address}"));
    assert_eq!(live["rate_hz"], 100.0);
    // No client: the bridge subscribed to nothing, took nothing and forwarded nothing.
    assert_eq!(live["connections"], 0);
    for counts in ["received", "forwarded", "lost"] {
        let counts = live[counts].as_object().unwrap();
        assert!(
            !counts.is_empty() && counts.values().all(|n| n == 0),
            "{live}"
        );
    }
    assert!(live.get("died").is_none());
}

#[test]
fn a_killed_live_view_is_reported_and_the_run_goes_on_without_it() {
    let dir = std::env::temp_dir().join(format!("slipstream-live-kill-{}", std::process::id()));
    std::fs::create_dir_all(&dir).unwrap();
    let trace = dir.join("trace.csv");
    let address = format!("127.0.0.1:{}", free_port());
    let launcher = Command::new(env!("CARGO_BIN_EXE_slipstream"))
        .args([
            "run",
            "--scenario",
            "dws",
            "--estimator",
            "kal",
            "--no-record",
        ])
        .args(["--live", &address, "--json", "--trace"])
        .arg(&trace)
        .stdout(Stdio::piped())
        .stderr(Stdio::piped())
        .spawn()
        .unwrap();
    let guard = Guard(launcher.id());
    wait_for_ticks(&trace, 2000);
    let bridge = children_of(launcher.id())
        .into_iter()
        .find(|(_, name)| name == "slipstream-live")
        .expect("the launcher has a slipstream-live child");
    Command::new("kill")
        .args(["-9", &bridge.0.to_string()])
        .status()
        .unwrap();
    let (out, _) = wait_with_timeout(launcher, Duration::from_secs(60));
    let stderr = String::from_utf8_lossy(&out.stderr);
    assert!(out.status.success(), "{stderr}");
    assert!(
        stderr.contains("SIGKILL") && stderr.contains("goes on without its live view"),
        "{stderr}"
    );
    let run = json(&out);
    let died = run["live"]["died"].as_str().unwrap_or_default();
    assert!(
        died.contains("slipstream-live") && died.contains("SIGKILL"),
        "{run}"
    );
    // The bridge died well before the end, and the run still finished as `sim` does.
    assert!(run["ticks"].as_u64().unwrap() > 2000);
    let sim = sim_dws_kal();
    assert_same_run(&run, &sim);
    drop(guard);
    let until = Instant::now() + Duration::from_secs(5);
    while !service_processes().is_empty() && Instant::now() < until {
        std::thread::sleep(Duration::from_millis(20));
    }
    assert!(service_processes().is_empty(), "{:?}", service_processes());
    let _ = std::fs::remove_dir_all(&dir);
}

#[test]
fn a_busy_port_or_a_bad_address_fails_before_any_process_starts() {
    let busy = std::net::TcpListener::bind("127.0.0.1:0").unwrap();
    let port = busy.local_addr().unwrap().port();
    let address = format!("127.0.0.1:{port}");
    let out = slipstream(&["run", "--scenario", "d", "--no-record", "--live", &address]);
    let stderr = String::from_utf8_lossy(&out.stderr);
    assert!(!out.status.success());
    assert!(
        stderr.contains(&format!("cannot listen on {address}"))
            && stderr.contains("--live HOST:PORT"),
        "{stderr}"
    );
    // Refused up front: no service started, so none of them wrote a line.
    assert!(!stderr.contains("slipstream-controller"), "{stderr}");
    drop(busy);

    for (args, says) in [
        (
            vec!["--live", "8765"],
            "is not a HOST:PORT address (no port)",
        ),
        (vec!["--live", "localhost:99999"], "the port is a number"),
        (
            vec!["--live", "no-such-host.invalid:8765"],
            "cannot resolve host",
        ),
        (
            vec!["--live", "127.0.0.1:0", "--live-rate", "0"],
            "--live-rate must be a positive",
        ),
        (vec!["--live-rate", "50"], "--live"),
    ] {
        let mut all = vec!["run", "--scenario", "d", "--no-record"];
        all.extend(&args);
        let out = slipstream(&all);
        let stderr = String::from_utf8_lossy(&out.stderr);
        assert!(!out.status.success(), "{args:?}");
        assert!(stderr.contains(says), "{args:?}: {stderr}");
        assert!(
            !stderr.contains("slipstream-controller"),
            "{args:?}: {stderr}"
        );
    }
}
