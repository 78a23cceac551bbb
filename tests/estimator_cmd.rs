//! `run --estimator-cmd`: a program in place of slipstream-estimator gets the run in its
//! environment, and one that ends early stops the run with an error naming it. (A Python
//! estimator that brakes, raises, hangs or is killed: tests/interop/check_python_estimator.py.)

mod common;
use common::*;

use std::process::Command;
use std::time::Duration;

fn run(cmd: &str, extra: &[&str]) -> (std::process::Output, String) {
    let mut command = Command::new(env!("CARGO_BIN_EXE_slipstream"));
    command.args([
        "run",
        "--scenario",
        "d",
        "--estimator",
        "fixed",
        "--no-record",
    ]);
    command.args(["--estimator-cmd", cmd]).args(extra);
    let child = command
        .stdout(std::process::Stdio::piped())
        .stderr(std::process::Stdio::piped())
        .spawn()
        .unwrap();
    let (out, _) = wait_with_timeout(child, Duration::from_secs(60));
    let stderr = String::from_utf8_lossy(&out.stderr).into_owned();
    (out, stderr)
}

#[test]
fn the_command_gets_the_run_in_its_environment() {
    let dir = std::env::temp_dir().join(format!("slipstream-cmd-{}", std::process::id()));
    std::fs::create_dir_all(&dir).unwrap();
    let env_file = dir.join("env.txt");
    // It writes its environment and ends at once: the run stops, naming it.
    let cmd = format!("env > {}", env_file.display());
    let (out, stderr) = run(&cmd, &[]);
    assert!(!out.status.success());
    assert!(
        stderr.contains(&format!("the estimator command `{cmd}` (pid "))
            && stderr.contains("exited with code 0; the stack was stopped"),
        "{stderr}"
    );
    let env = std::fs::read_to_string(&env_file).unwrap();
    let var = |name: &str| {
        env.lines()
            .find_map(|l| l.strip_prefix(&format!("{name}=")))
            .unwrap_or_else(|| panic!("{name} not set: {env}"))
            .to_owned()
    };
    assert!(var("SLIPSTREAM_NAMESPACE").starts_with("run-"));
    assert_eq!(var("SLIPSTREAM_MODE"), "lockstep");
    assert!(var("SLIPSTREAM_LAUNCHER_PID").parse::<u32>().is_ok());
    let run: serde_json::Value = serde_json::from_str(&var("SLIPSTREAM_RUN")).unwrap();
    assert_eq!(run["scenario"], "d");
    assert_eq!(run["vehicle"]["wheel_radius_m"], 0.3);
    assert_eq!(run["estimator_config"]["fixed_slip"], 0.1);
    assert_eq!(
        run["estimator_config"]["inverse_model"]["differentiator_tau_s"],
        0.01
    );
    assert_eq!(run["variant_code"], 2, "fixed's code: {run}");
    let _ = std::fs::remove_dir_all(&dir);
}

#[test]
fn a_command_that_fails_or_is_missing_stops_the_run_with_its_name() {
    let (out, stderr) = run("sh -c 'echo not an estimate; exit 3'", &["--json"]);
    assert!(!out.status.success());
    assert!(stderr.contains("exited with code 3"), "{stderr}");
    // What it printed went to stderr: stdout stays for the summary.
    assert!(stderr.contains("not an estimate"), "{stderr}");
    assert!(
        out.stdout.is_empty(),
        "{}",
        String::from_utf8_lossy(&out.stdout)
    );

    let (out, stderr) = run("no-such-estimator-program --fast", &[]);
    assert!(!out.status.success());
    assert!(
        stderr.contains("`no-such-estimator-program --fast`")
            && stderr.contains("exited with code 127 (no such program)"),
        "{stderr}"
    );
}

#[test]
fn an_empty_command_is_refused_before_anything_starts() {
    let (out, stderr) = run(" ", &[]);
    assert!(!out.status.success());
    assert!(stderr.contains("--estimator-cmd is empty"), "{stderr}");
}
