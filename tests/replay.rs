//! Replay and eval: recorded streams through the estimators again, and the suite's report.

mod common;
use common::json;

use slipstream_estimator::{Bank, EstimatorConfig};
use slipstream_schemas::{Estimate, Measurement, VariantCode};
use std::collections::BTreeMap;
use std::path::{Path, PathBuf};
use std::process::{Command, Output};

fn dir(name: &str) -> PathBuf {
    let dir = std::env::temp_dir().join(format!("slipstream-replay-{}-{name}", std::process::id()));
    std::fs::create_dir_all(&dir).unwrap();
    dir
}

fn slipstream(cwd: &Path, args: &[&str]) -> Output {
    Command::new(env!("CARGO_BIN_EXE_slipstream"))
        .current_dir(cwd)
        .args(args)
        .output()
        .unwrap()
}

/// Records `scenario` with `estimator` (and extra run arguments); returns the run's summary.
fn record(cwd: &Path, file: &str, args: &[&str]) -> serde_json::Value {
    let mut all = vec!["run", "--json", "--out", file];
    all.extend_from_slice(args);
    json(&slipstream(cwd, &all))
}

#[test]
fn replaying_the_recorded_variant_reproduces_its_estimates_and_rmse() {
    let cwd = dir("fidelity");
    for (file, args) in [
        ("d-kal.mcap", vec!["--scenario", "d", "--estimator", "kal"]),
        (
            "w-mlp-s-sorted.mcap",
            vec!["--scenario", "w", "--estimator", "mlp-s", "--sort-window"],
        ),
        (
            "ds-rls.mcap",
            vec!["--scenario", "ds", "--estimator", "rls"],
        ),
        (
            "dws-fuse.mcap",
            vec!["--scenario", "dws", "--estimator", "fuse"],
        ),
        (
            "wsw-esc.mcap",
            vec!["--scenario", "wsw", "--estimator", "esc"],
        ),
        (
            "sds-mlp-r.mcap",
            vec!["--scenario", "sds", "--estimator", "mlp-r"],
        ),
    ] {
        let live = record(&cwd, file, &args);
        let estimator = live["estimator"].as_str().unwrap().to_owned();
        let replayed = json(&slipstream(
            &cwd,
            &[
                "replay",
                file,
                "--estimators",
                &format!("{estimator},gt"),
                "--verify",
                "--json",
                "--out",
                "out",
            ],
        ));
        let rows = replayed["rows"].as_array().unwrap();
        assert_eq!(rows.len(), 2);
        assert_eq!(rows[0]["estimator"], estimator.as_str());
        assert_eq!(rows[0]["scenario"], live["scenario"]);
        // Bit for bit: the JSON numbers print the shortest exact form of each f64.
        assert_eq!(rows[0]["rmse"], live["rmse"], "{file}");
        assert_eq!(rows[0]["ticks"], live["ticks"], "{file}");
        assert_eq!(rows[1]["rmse"], 0.0, "gt replays the truth");
        let verified = &replayed["verified"][0];
        assert_eq!(verified["identical"], true, "{file}: {verified}");
        assert_eq!(verified["compared"], live["ticks"]);
        assert!(replayed["errors"].as_array().unwrap().is_empty());

        // The written file has every original channel and one per replayed variant.
        let stem = file.trim_end_matches(".mcap");
        let out = cwd.join("out").join(format!("{stem}.replay.mcap"));
        let inspection = slipstream_recorder::inspect(&out).unwrap();
        let counts: BTreeMap<&str, u64> = inspection
            .topics
            .iter()
            .map(|(t, _, n)| (t.as_str(), *n))
            .collect();
        let ticks = live["ticks"].as_u64().unwrap();
        for topic in [
            "/plant/measurement",
            "/estimator/estimate",
            "/controller/command",
            "/stack/timing",
        ] {
            assert_eq!(counts[topic], ticks, "{topic}");
        }
        assert_eq!(
            counts[format!("/replay/{estimator}/estimate").as_str()],
            ticks
        );
        assert_eq!(counts["/replay/gt/estimate"], ticks);
        assert!(inspection.manifest.unwrap().contains_key("scenario_text"));
        // ...and reads back as a recording, whose replayed channel equals the recorded one.
        let original = slipstream_replay::read(&cwd.join(file)).unwrap();
        let bytes = std::fs::read(&out).unwrap();
        let mut replayed_estimates = Vec::new();
        for m in mcap::MessageStream::new(&bytes).unwrap() {
            let m = m.unwrap();
            if m.channel.topic == format!("/replay/{estimator}/estimate") {
                replayed_estimates
                    .push(<Estimate as slipstream_schemas::Sample>::from_cdr(&m.data).unwrap());
            }
        }
        assert_eq!(replayed_estimates.len(), original.estimates.len());
        for (a, b) in replayed_estimates.iter().zip(&original.estimates) {
            assert_eq!(
                (a.optimal_slip.to_bits(), a.sigma.to_bits(), a.tick),
                (b.optimal_slip.to_bits(), b.sigma.to_bits(), b.tick)
            );
        }
    }
}

#[test]
fn verify_catches_a_recording_that_another_estimator_made() {
    let cwd = dir("verify-differs");
    record(&cwd, "d.mcap", &["--scenario", "d", "--estimator", "rls"]);
    // A manifest that claims a different variant: the recorded estimates are not its own.
    let original = std::fs::read(cwd.join("d.mcap")).unwrap();
    let recording = slipstream_replay::parse(Path::new("d.mcap"), original).unwrap();
    let mut forged = recording.clone();
    forged.manifest.insert("estimator".into(), "fixed".into());
    let v = slipstream_replay::verify(&forged).unwrap();
    let d = v.difference.expect("fixed does not reproduce rls");
    assert_eq!(d.field, "variant");
    assert_eq!((d.recorded.as_str(), d.replayed.as_str()), ("3", "2"));
    assert_eq!(
        slipstream_replay::verify(&recording).unwrap().difference,
        None
    );

    // Two inputs of the same name do not overwrite each other's output.
    std::fs::create_dir_all(cwd.join("again")).unwrap();
    std::fs::copy(cwd.join("d.mcap"), cwd.join("again/d.mcap")).unwrap();
    let out = slipstream(
        &cwd,
        &[
            "replay",
            "d.mcap",
            "again/d.mcap",
            "--estimators",
            "rls",
            "--out",
            "out",
            "--plot",
            "out",
        ],
    );
    assert!(
        out.status.success(),
        "{}",
        String::from_utf8_lossy(&out.stderr)
    );
    for name in ["d-1.replay.mcap", "d-2.replay.mcap", "d-1.svg", "d-2.svg"] {
        assert!(cwd.join("out").join(name).is_file(), "{name}");
    }
}

/// Every field a replay must reproduce, floats as bits.
fn bits(e: &Estimate) -> [u64; 8] {
    [
        e.optimal_slip.to_bits(),
        e.raw_optimal_slip.to_bits(),
        e.target_slip.to_bits(),
        e.sigma.to_bits(),
        e.slip.to_bits(),
        e.friction.to_bits(),
        e.valid.into(),
        e.variant.into(),
    ]
}

#[test]
fn a_bank_gives_exactly_what_each_estimator_gives_alone() {
    // A closed-loop stream with surface changes, as a recording holds it.
    let scenario = slipstream_scenarios::builtin("dws").unwrap();
    let config = slipstream_sim::RunConfig::new(
        scenario.clone(),
        EstimatorConfig::for_variant(VariantCode::Rls),
    );
    let mut stream: Vec<(Measurement, f64)> = Vec::new();
    slipstream_sim::run_with(&config, |r| {
        stream.push((r.measurement, r.truth.optimal_slip))
    })
    .unwrap();
    let variants = [
        VariantCode::Kal,
        VariantCode::Rls,
        VariantCode::MlpD,
        VariantCode::Gt,
        VariantCode::MlpS,
        VariantCode::Fixed,
    ];
    let configs: Vec<_> = variants
        .iter()
        .map(|v| EstimatorConfig::for_variant(*v))
        .collect();
    let mut bank = Bank::new(scenario.vehicle, &configs).unwrap();
    let mut alone: Vec<_> = configs
        .iter()
        .map(|c| c.build(scenario.vehicle).unwrap())
        .collect();
    let mut out = vec![Estimate::default(); variants.len()];
    let mut learned_seen = 0;
    for (m, truth) in &stream {
        bank.step(m, *truth, &mut out);
        for (e, estimator) in out.iter().zip(&mut alone) {
            let expected = estimator.step(m, *truth);
            assert_eq!(
                bits(e),
                bits(&expected),
                "tick {}, {:?}",
                m.tick,
                VariantCode::from_code(e.variant)
            );
        }
        learned_seen += usize::from(out[2].sigma.is_finite() && out[2].sigma > 0.0);
    }
    assert!(learned_seen > 1000, "mlp-d ran: {learned_seen}");
}

#[test]
fn bad_files_are_named_with_what_is_wrong_and_the_others_still_replay() {
    let cwd = dir("bad");
    record(
        &cwd,
        "good.mcap",
        &["--scenario", "d", "--estimator", "rls"],
    );
    let good = std::fs::read(cwd.join("good.mcap")).unwrap();
    std::fs::write(
        cwd.join("text.mcap"),
        b"scenario = \"d\"\nthis is not an MCAP file\n",
    )
    .unwrap();
    std::fs::write(cwd.join("empty.mcap"), b"").unwrap();
    std::fs::write(cwd.join("truncated.mcap"), &good[..good.len() * 2 / 3]).unwrap();
    let mut corrupt = good.clone();
    // Flip bytes inside the first chunk's compressed records: its CRC no longer matches.
    let start = good.len() / 4;
    for b in &mut corrupt[start..start + 64] {
        *b ^= 0x5a;
    }
    std::fs::write(cwd.join("corrupt.mcap"), &corrupt).unwrap();
    // A recording without /plant/truth, and one without a manifest.
    {
        let manifest: BTreeMap<String, String> = slipstream_replay::read(&cwd.join("good.mcap"))
            .unwrap()
            .manifest;
        let mut recorder =
            slipstream_recorder::Recorder::create(&cwd.join("no-truth.mcap"), &manifest, 0)
                .unwrap();
        for tick in 0..100u64 {
            let m = Measurement {
                tick,
                t_ns: tick * 1_000_000,
                speed_mps: 80.0,
                wheel_speed_radps: 260.0,
                torque_nm: 0.0,
            };
            recorder.record(&m, m.t_ns, 0).unwrap();
        }
        recorder.finish().unwrap();
        let mut writer = mcap::Writer::new(std::io::BufWriter::new(
            std::fs::File::create(cwd.join("no-manifest.mcap")).unwrap(),
        ))
        .unwrap();
        writer.finish().unwrap();
    }
    let cases = [
        ("text.mcap", "not an MCAP file"),
        ("empty.mcap", "not an MCAP file"),
        ("truncated.mcap", "truncated"),
        ("corrupt.mcap", "corrupt MCAP"),
        ("no-truth.mcap", "/plant/truth"),
        ("no-manifest.mcap", "slipstream.run"),
        ("missing.mcap", "cannot read"),
    ];
    let mut args = vec!["replay", "good.mcap"];
    args.extend(cases.iter().map(|(f, _)| *f));
    args.extend(["--estimators", "rls,kal", "--json"]);
    let out = slipstream(&cwd, &args);
    let stderr = String::from_utf8_lossy(&out.stderr);
    assert!(!out.status.success(), "a failed file fails the command");
    assert!(!stderr.contains("panicked"), "{stderr}");
    let report: serde_json::Value = serde_json::from_slice(&out.stdout).unwrap();
    let rows = report["rows"].as_array().unwrap();
    assert_eq!(rows.len(), 2, "the good file is still replayed: {report}");
    assert!(rows.iter().all(|r| r["file"] == "good.mcap"));
    let errors = report["errors"].as_array().unwrap();
    assert_eq!(errors.len(), cases.len(), "{report}");
    for ((file, expected), error) in cases.iter().zip(errors) {
        assert_eq!(error["file"], *file);
        let text = error["error"].as_str().unwrap();
        assert!(
            text.contains(file) && text.contains(expected),
            "{file}: `{text}` should name the file and say `{expected}`"
        );
        assert!(stderr.contains(text), "errors are on stderr too: {stderr}");
    }
    // The readable table says the same.
    let out = slipstream(
        &cwd,
        &[
            "replay",
            "good.mcap",
            "truncated.mcap",
            "--estimators",
            "rls",
        ],
    );
    assert!(!out.status.success());
    assert!(String::from_utf8_lossy(&out.stdout).contains("good.mcap"));
    assert!(String::from_utf8_lossy(&out.stderr).contains("slipstream recover"));
    // An unknown variant is refused before any work.
    let out = slipstream(&cwd, &["replay", "good.mcap", "--estimators", "rls,nope"]);
    let stderr = String::from_utf8_lossy(&out.stderr);
    assert!(
        !out.status.success()
            && stderr.contains("invalid value 'nope' for '--estimators")
            && stderr.contains("possible values: gt, fixed, rls"),
        "{stderr}"
    );
}

#[test]
fn the_eval_report_holds_the_numbers_of_the_individual_runs() {
    let cwd = dir("eval");
    let out = slipstream(
        &cwd,
        &[
            "eval",
            "--loop",
            "closed",
            "--scenarios",
            "d,ds",
            "--estimators",
            "gt,rls,mlp-s",
            "--out",
            "report",
        ],
    );
    assert!(
        out.status.success(),
        "{}",
        String::from_utf8_lossy(&out.stderr)
    );
    let report: serde_json::Value =
        serde_json::from_slice(&std::fs::read(cwd.join("report/report.json")).unwrap()).unwrap();
    assert_eq!(report["loop"], "closed");
    let rows = report["rows"].as_array().unwrap();
    assert_eq!(rows.len(), 6);
    for row in rows {
        let (scenario, estimator) = (
            row["scenario"].as_str().unwrap(),
            row["estimator"].as_str().unwrap(),
        );
        let alone = json(&slipstream(
            &cwd,
            &[
                "run",
                "--scenario",
                scenario,
                "--estimator",
                estimator,
                "--loop",
                "closed",
                "--no-record",
                "--json",
            ],
        ));
        for field in ["rmse", "stop_distance_m", "stop_time_s"] {
            assert_eq!(row[field], alone[field], "{scenario}/{estimator}: {field}");
        }
        let mcap = cwd.join("report").join(row["mcap"].as_str().unwrap());
        let recording = slipstream_replay::read(&mcap).unwrap();
        assert_eq!(recording.manifest["estimator"], estimator);
    }
    let md = std::fs::read_to_string(cwd.join("report/report.md")).unwrap();
    for text in [
        "Table 3",
        "Table 5",
        "| d |",
        "| ds |",
        "mlp-s stops shorter than rls",
        "plots/stop-distance.svg",
        "plots/ds.svg",
    ] {
        assert!(md.contains(text), "report.md lacks `{text}`:\n{md}");
    }
    // Table 3 holds the card's figures.
    let card: serde_json::Value =
        serde_json::from_str(include_str!("../models/card.json")).unwrap();
    let test_rmse = card["learning"][0]["test"].as_f64().unwrap();
    assert!(md.contains(&format!("{test_rmse:.4}")), "{md}");
    for (plot, mark, at_least) in [
        ("stop-distance.svg", "<rect", 6),
        ("rmse.svg", "<rect", 6),
        ("d.svg", "<polyline", 3),
        ("ds.svg", "<polyline", 3),
    ] {
        let svg = std::fs::read_to_string(cwd.join("report/plots").join(plot)).unwrap();
        assert!(svg.starts_with("<svg"), "{plot}");
        assert!(
            svg.matches(mark).count() >= at_least,
            "{plot}: bars or lines drawn"
        );
    }
}

#[test]
fn eval_sets_another_folders_networks_beside_ours() {
    let cwd = dir("eval-compare");
    // Someone else's mlp-s: here the shipped mlp-d network, so that the two differ.
    let other = cwd.join("other");
    std::fs::create_dir_all(&other).unwrap();
    let models = concat!(env!("CARGO_MANIFEST_DIR"), "/models");
    std::fs::copy(
        format!("{models}/mlp-d.safetensors"),
        other.join("mlp-s.safetensors"),
    )
    .unwrap();
    let args = |compare: &str| {
        vec![
            "eval".to_owned(),
            "--scenarios".to_owned(),
            "d".to_owned(),
            "--estimators".to_owned(),
            "gt,mlp-s".to_owned(),
            "--compare-models".to_owned(),
            compare.to_owned(),
            "--out".to_owned(),
            "report".to_owned(),
        ]
    };
    let run = |a: Vec<String>| slipstream(&cwd, &a.iter().map(String::as_str).collect::<Vec<_>>());
    let out = run(args("other"));
    assert!(
        out.status.success(),
        "{}",
        String::from_utf8_lossy(&out.stderr)
    );
    let report: serde_json::Value =
        serde_json::from_slice(&std::fs::read(cwd.join("report/report.json")).unwrap()).unwrap();
    assert_eq!(
        report["estimators"],
        serde_json::json!(["gt", "mlp-s", "mlp-s@other"])
    );
    let row = |estimator: &str| {
        report["rows"]
            .as_array()
            .unwrap()
            .iter()
            .find(|r| r["estimator"] == estimator)
            .unwrap()
    };
    let theirs = row("mlp-s@other");
    let alone = json(&slipstream(
        &cwd,
        &[
            "sim",
            "--scenario",
            "d",
            "--estimator",
            "mlp-s",
            "--models",
            "other",
            "--json",
        ],
    ));
    assert_eq!(theirs["stop_distance_m"], alone["stop_distance_m"]);
    let md = std::fs::read_to_string(cwd.join("report/report.md")).unwrap();
    assert!(md.contains("| scenario | mlp-s | mlp-s@other |"), "{md}");
    assert!(
        md.contains("mlp-s better than mlp-s@other by more than 0.5 % in"),
        "{md}"
    );
    // How far ours is behind theirs, from the two distances.
    let ours = row("mlp-s");
    let lag = ours["stop_distance_m"].as_f64().unwrap()
        / theirs["stop_distance_m"].as_f64().unwrap()
        - 1.0;
    let said = if lag >= 5e-5 {
        format!("mlp-s at most {:+.2} % behind, on d.", 100.0 * lag)
    } else {
        "mlp-s behind on none (to 0.01 %).".to_owned()
    };
    assert!(md.contains(&said), "{said} not in {md}");
    // A folder without the networks is refused before any run, naming the file.
    std::fs::create_dir_all(cwd.join("empty")).unwrap();
    let out = run(args("empty"));
    let stderr = String::from_utf8_lossy(&out.stderr);
    assert!(
        !out.status.success() && stderr.contains("mlp-s.safetensors"),
        "{stderr}"
    );
}
