//! `slipstream sweep`: runs as JSON lines, shards that add up to the whole, a report rebuilt
//! from the lines, drawn scenarios that `sim` re-runs, failures kept as rows.

use std::path::{Path, PathBuf};
use std::process::{Command, Output};

fn slipstream(args: &[&str]) -> Output {
    Command::new(env!("CARGO_BIN_EXE_slipstream"))
        .current_dir(env!("CARGO_MANIFEST_DIR"))
        .args(args)
        .output()
        .unwrap()
}

fn dir(name: &str) -> PathBuf {
    let d = std::env::temp_dir().join(format!("slipstream-sweep-{}-{name}", std::process::id()));
    let _ = std::fs::remove_dir_all(&d);
    d
}

fn lines(path: &Path) -> Vec<String> {
    std::fs::read_to_string(path)
        .unwrap()
        .lines()
        .map(str::to_owned)
        .collect()
}

fn ok(out: &Output) -> String {
    assert!(
        out.status.success(),
        "{}",
        String::from_utf8_lossy(&out.stderr)
    );
    String::from_utf8(out.stdout.clone()).unwrap()
}

#[test]
fn a_sweep_its_shards_and_its_report_agree() {
    let whole = dir("whole");
    let report = ok(&slipstream(&[
        "sweep",
        "sweeps/generalisation.toml",
        "--runs",
        "6",
        "--out",
        whole.to_str().unwrap(),
    ]));
    assert!(report.contains("| kal | 6 |"), "{report}");
    let rows = lines(&whole.join("runs.jsonl"));
    assert_eq!(rows.len(), 6 * 12);
    for row in &rows {
        let v: serde_json::Value = serde_json::from_str(row).unwrap();
        let ratio = v["ratio_to_gt"].as_f64().unwrap();
        assert!(ratio > 0.5 && ratio < 3.0, "{row}");
        if v["estimator"] == "gt" {
            assert_eq!(ratio, 1.0);
        }
    }
    // Two shards give the same lines as the whole, once each.
    let mut sharded: Vec<String> = ["0/2", "1/2"]
        .iter()
        .flat_map(|s| {
            ok(&slipstream(&[
                "sweep",
                "sweeps/generalisation.toml",
                "--runs",
                "6",
                "--shard",
                s,
            ]))
            .lines()
            .map(str::to_owned)
            .collect::<Vec<_>>()
        })
        .collect();
    sharded.sort_by_key(|l| serde_json::from_str::<serde_json::Value>(l).unwrap()["run"].as_u64());
    assert_eq!(sharded, rows);
    // The report rebuilt from the lines is the same report.
    let again = dir("again");
    ok(&slipstream(&[
        "sweep",
        "sweeps/generalisation.toml",
        "--report-from",
        whole.join("runs.jsonl").to_str().unwrap(),
        "--out",
        again.to_str().unwrap(),
    ]));
    assert_eq!(
        std::fs::read_to_string(whole.join("report.json")).unwrap(),
        std::fs::read_to_string(again.join("report.json")).unwrap()
    );
    assert!(whole.join("plots/ratio.svg").is_file());
}

#[test]
fn a_drawn_scenario_reruns_with_sim_to_the_same_summary() {
    let out = dir("draw");
    ok(&slipstream(&[
        "sweep",
        "sweeps/generalisation.toml",
        "--runs",
        "4",
        "--out",
        out.to_str().unwrap(),
    ]));
    let row: serde_json::Value = lines(&out.join("runs.jsonl"))
        .iter()
        .map(|l| serde_json::from_str::<serde_json::Value>(l).unwrap())
        .find(|r| r["run"] == 3 && r["estimator"] == "rls")
        .unwrap();
    let text = ok(&slipstream(&[
        "sweep",
        "sweeps/generalisation.toml",
        "--draw",
        "3",
    ]));
    assert_eq!(text, row["scenario"].as_str().unwrap());
    let file = out.join("run-3.toml");
    std::fs::write(&file, &text).unwrap();
    let sim: serde_json::Value = serde_json::from_str(&ok(&slipstream(&[
        "sim",
        "--scenario",
        file.to_str().unwrap(),
        "--estimator",
        "rls",
        "--json",
    ])))
    .unwrap();
    assert_eq!(sim["stop_distance_m"], row["summary"]["stop_distance_m"]);
    assert_eq!(sim["ticks"], row["summary"]["ticks"]);
}

#[test]
fn failed_runs_are_rows_with_their_error_and_bad_specs_are_located() {
    let out = dir("fail");
    std::fs::create_dir_all(&out).unwrap();
    // Where the stack's scenario files go is a file: every run fails, none is lost.
    std::fs::write(out.join("scenarios"), "in the way").unwrap();
    let run = slipstream(&[
        "sweep",
        "sweeps/paper.toml",
        "--runs",
        "2",
        "--stack",
        "--out",
        out.to_str().unwrap(),
    ]);
    assert!(!run.status.success());
    let rows = lines(&out.join("runs.jsonl"));
    assert_eq!(rows.len(), 2 * 12);
    for row in rows {
        let v: serde_json::Value = serde_json::from_str(&row).unwrap();
        assert!(v["error"].as_str().unwrap().contains("scenarios"), "{row}");
    }
    assert!(String::from_utf8_lossy(&run.stderr).contains("24 runs failed"));

    let spec = out.join("bad.toml");
    std::fs::write(
        &spec,
        "name = \"b\"\nestimators = [\"kal\"]\nruns = 2\n[draw]\nsegments = [0, 9]\n",
    )
    .unwrap();
    let bad = slipstream(&["sweep", spec.to_str().unwrap()]);
    let stderr = String::from_utf8_lossy(&bad.stderr);
    assert!(
        !bad.status.success() && stderr.contains("bad.toml:"),
        "{stderr}"
    );
    let shard = slipstream(&["sweep", "sweeps/paper.toml", "--shard", "3/2"]);
    assert!(String::from_utf8_lossy(&shard.stderr).contains("0 ≤ K < N"));
}
