//! The `slipstream` binary as a user calls it.

use std::process::{Command, Output};

fn slipstream(args: &[&str]) -> Output {
    Command::new(env!("CARGO_BIN_EXE_slipstream"))
        .args(args)
        .output()
        .expect("slipstream runs")
}

fn stderr(out: &Output) -> String {
    String::from_utf8_lossy(&out.stderr).into_owned()
}

#[test]
fn sim_json_has_the_summary_fields() {
    let out = slipstream(&[
        "sim",
        "--scenario",
        "w",
        "--estimator",
        "gt",
        "--seed",
        "7",
        "--json",
    ]);
    assert!(out.status.success(), "{}", stderr(&out));
    let text = String::from_utf8(out.stdout).unwrap();
    assert_eq!(text.lines().count(), 1, "one JSON object on stdout: {text}");
    let json: serde_json::Value = serde_json::from_str(&text).unwrap();
    assert_eq!(json["scenario"], "w");
    assert_eq!(json["estimator"], "gt");
    assert_eq!(json["loop"], "closed");
    assert_eq!(json["seed"], 7);
    assert_eq!(json["stopped"], true);
    assert_eq!(json["wheel_locked"], false);
    assert_eq!(json["rmse"], 0.0);
    let ticks = json["ticks"].as_u64().unwrap();
    let time = json["stop_time_s"].as_f64().unwrap();
    assert!((ticks as f64 * 1e-3 - time).abs() < 1e-9, "{json}");
    let distance = json["stop_distance_m"].as_f64().unwrap();
    assert!((390.0..410.0).contains(&distance), "{json}");
}

#[test]
fn open_loop_flag_and_readable_summary() {
    let out = slipstream(&[
        "sim",
        "--scenario",
        "dw",
        "--estimator",
        "rls",
        "--loop",
        "open",
    ]);
    assert!(out.status.success(), "{}", stderr(&out));
    let text = String::from_utf8(out.stdout).unwrap();
    assert!(text.contains("rls (open loop"), "{text}");
    assert!(text.contains("the wheel locked for "), "{text}");
    assert!(text.contains("λ* RMSE"), "{text}");
}

#[test]
fn unknown_names_list_the_valid_ones() {
    let out = slipstream(&["sim", "--scenario", "glacier", "--estimator", "rls"]);
    assert!(!out.status.success());
    assert!(
        stderr(&out).contains("unknown scenario `glacier`") && stderr(&out).contains("dws, ds, dw"),
        "{}",
        stderr(&out)
    );
    let out = slipstream(&["sim", "--scenario", "d", "--estimator", "lstm"]);
    assert!(!out.status.success());
    assert!(
        stderr(&out).contains("invalid value 'lstm' for '--estimator")
            && stderr(&out).contains(
                "[possible values: gt, fixed, rls, mlp-s, mlp-d, kal, rls-cd, mlp-cl, oracle, fuse, esc, mlp-r]"
            ),
        "{}",
        stderr(&out)
    );
    let out = slipstream(&["sim", "--scenario", "d", "--controller", "bang-bang"]);
    assert!(
        stderr(&out).contains("invalid value 'bang-bang' for '--controller")
            && stderr(&out).contains("[possible values: tuned, authors]"),
        "{}",
        stderr(&out)
    );
}

#[test]
fn scenarios_lists_the_suite() {
    let out = slipstream(&["scenarios"]);
    assert!(out.status.success());
    let text = String::from_utf8(out.stdout).unwrap();
    assert_eq!(text.lines().count(), 18, "{text}");
    assert!(text.lines().any(|l| l.starts_with("dws ")), "{text}");
}

#[test]
fn trace_writes_one_row_per_tick() {
    let path = std::env::temp_dir().join(format!("slipstream-trace-{}.csv", std::process::id()));
    let out = slipstream(&[
        "sim",
        "--scenario",
        "d",
        "--estimator",
        "fixed",
        "--json",
        "--trace",
        path.to_str().unwrap(),
    ]);
    assert!(out.status.success(), "{}", stderr(&out));
    let json: serde_json::Value = serde_json::from_slice(&out.stdout).unwrap();
    let csv = std::fs::read_to_string(&path).unwrap();
    std::fs::remove_file(&path).unwrap();
    assert_eq!(
        csv.lines().count() as u64,
        json["ticks"].as_u64().unwrap() + 1
    );
    assert!(csv.starts_with("t_s,position_m"));
}

#[cfg(feature = "train")]
#[test]
fn train_refuses_an_unknown_recipe_choice_and_names_the_valid_ones() {
    for (flag, bad, valid) in [
        (
            "--shuffle-window",
            "sorted",
            "[possible values: off, all, copy, half]",
        ),
        ("--split", "random", "[possible values: blocks, spaced]"),
        ("--keep", "final", "[possible values: best, last]"),
    ] {
        let out = slipstream(&["train", flag, bad]);
        let err = stderr(&out);
        assert!(
            !out.status.success() && err.contains(&format!("'{bad}'")) && err.contains(valid),
            "{flag} {bad}: {err}"
        );
    }
}

#[cfg(feature = "train")]
#[test]
fn train_writes_models_and_card_that_sim_can_use() {
    let dir = std::env::temp_dir().join(format!("slipstream-train-{}", std::process::id()));
    let started = std::time::Instant::now();
    let out = slipstream(&[
        "train",
        "--epochs",
        "1",
        "--seed",
        "5",
        "--out",
        dir.to_str().unwrap(),
    ]);
    assert!(out.status.success(), "{}", stderr(&out));
    let report = String::from_utf8(out.stdout.clone()).unwrap();
    assert!(
        report.contains("mlp-s") && report.contains("mlp-d") && report.contains("validation"),
        "{report}"
    );
    let card: serde_json::Value =
        serde_json::from_str(&std::fs::read_to_string(dir.join("card.json")).unwrap()).unwrap();
    assert_eq!(card["seed"], 5);
    assert_eq!(card["epochs"], 1);
    assert_eq!(card["learning"].as_array().unwrap().len(), 2);
    // The card's training time is the networks' own, inside the command's wall time.
    let training = card["training_seconds"].as_f64().unwrap();
    assert!(
        training > 0.0 && training <= started.elapsed().as_secs_f64(),
        "training_seconds {training}"
    );
    assert!(
        stderr(&out).contains("epoch 1/1"),
        "progress is shown: {}",
        stderr(&out)
    );
    let out = slipstream(&[
        "sim",
        "--scenario",
        "s",
        "--estimator",
        "kal",
        "--models",
        dir.to_str().unwrap(),
        "--json",
    ]);
    assert!(out.status.success(), "{}", stderr(&out));
    // Each network from a seed of its own: `mlp-d` trained apart with seed 5 is the `mlp-d`
    // of a training from seed 5, and its card says so; `mlp-s` is another.
    let apart = dir.join("apart");
    let out = slipstream(&[
        "train",
        "--epochs",
        "1",
        "--seed",
        "6",
        "--seed-d",
        "5",
        "--out",
        apart.to_str().unwrap(),
    ]);
    assert!(out.status.success(), "{}", stderr(&out));
    let read = |d: &std::path::Path, f: &str| std::fs::read(d.join(f)).unwrap();
    assert!(read(&apart, "mlp-d.safetensors") == read(&dir, "mlp-d.safetensors"));
    assert!(read(&apart, "mlp-s.safetensors") != read(&dir, "mlp-s.safetensors"));
    let apart_card: serde_json::Value = serde_json::from_slice(&read(&apart, "card.json")).unwrap();
    assert_eq!(
        (&apart_card["seed"], &apart_card["seed_d"]),
        (&6.into(), &5.into())
    );
    assert_eq!(card["seed_d"], 5);
    assert_eq!(apart_card["split_d"], card["split"]);
    assert_ne!(apart_card["split"], card["split"]);
    assert_eq!(apart_card["learning"][1], card["learning"][1]);
    assert_eq!(apart_card["training"][1]["seed"], 5);

    std::fs::remove_file(dir.join("mlp-d.safetensors")).unwrap();
    let out = slipstream(&[
        "sim",
        "--scenario",
        "s",
        "--estimator",
        "kal",
        "--models",
        dir.to_str().unwrap(),
    ]);
    assert!(!out.status.success());
    assert!(
        stderr(&out).contains("mlp-d.safetensors"),
        "{}",
        stderr(&out)
    );
    std::fs::remove_dir_all(&dir).unwrap();
}

#[test]
fn the_python_sample_layouts_are_generated_from_the_schemas() {
    let out = slipstream(&["schemas", "--python"]);
    assert!(out.status.success(), "{}", stderr(&out));
    let committed = std::fs::read_to_string(concat!(
        env!("CARGO_MANIFEST_DIR"),
        "/python/slipstream_tools/samples.py"
    ))
    .unwrap();
    assert!(
        String::from_utf8_lossy(&out.stdout) == committed,
        "python/slipstream_tools/samples.py is not what the schemas give: run \
         `slipstream schemas --python > python/slipstream_tools/samples.py`"
    );
}
