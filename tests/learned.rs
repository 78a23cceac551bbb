//! The shipped learned estimators: their card, and what they do on braking runs.

use slipstream_estimator::learned::{self, McDropout, ModelError, ModelSource, NetworkKind};
use slipstream_estimator::{BuildError, EstimatorConfig};
use slipstream_plant::Vehicle;
use slipstream_scenarios::builtin;
use slipstream_schemas::{Measurement, VariantCode};
use slipstream_sim::{run_with, RunConfig};
use slipstream_train::{evaluate, DatasetConfig};

fn card() -> serde_json::Value {
    let text =
        std::fs::read_to_string(concat!(env!("CARGO_MANIFEST_DIR"), "/models/card.json")).unwrap();
    serde_json::from_str(&text).unwrap()
}

/// A network's seed in the card (`mlp-d` may be trained apart from `mlp-s`, with its own) and
/// the dataset it made.
fn card_dataset(card: &serde_json::Value, name: &str) -> (u64, slipstream_train::Dataset) {
    // `mlp-d`'s fields carry a `_d`.
    let field = |base: &str| format!("{base}{}", if name == "mlp-s" { "" } else { "_d" });
    let seed = card[field("seed")].as_u64().unwrap();
    let dataset = DatasetConfig {
        seed,
        // Absent means the paper's live order; anything else must be a known value.
        shuffle_window: card["dataset"]
            .get("shuffle_window")
            .map(|v| serde_json::from_value(v.clone()).expect("card: dataset.shuffle_window"))
            .unwrap_or_default(),
        // Absent means the block split.
        split: card["dataset"]
            .get("split")
            .map(|v| serde_json::from_value(v.clone()).expect("card: dataset.split"))
            .unwrap_or_default(),
        ..DatasetConfig::default()
    }
    .generate();
    let recorded = &card[field("split")];
    assert_eq!(
        &serde_json::to_value(&dataset.split).unwrap(),
        recorded,
        "{name}: the card's split"
    );
    (seed, dataset)
}

#[test]
fn shipped_models_reproduce_the_card_on_a_regenerated_test_set() {
    let card = card();
    let (_, dataset_s) = card_dataset(&card, "mlp-s");
    let (_, dataset_d) = card_dataset(&card, "mlp-d");
    let mut standard = learned::load(NetworkKind::Standard, &ModelSource::Shipped).unwrap();
    let mut dropout = learned::load(NetworkKind::Dropout, &ModelSource::Shipped).unwrap();
    let passes = card["mc_passes"].as_u64().unwrap() as usize;
    let mut mc = McDropout::new(&dropout, passes, card["mc_seed"].as_u64().unwrap()).unwrap();
    let rows = [
        evaluate("mlp-s", &mut standard, None, &dataset_s),
        evaluate("mlp-d", &mut dropout, Some(&mut mc), &dataset_d),
    ];
    for (row, recorded) in rows.iter().zip(card["learning"].as_array().unwrap()) {
        assert_eq!(recorded["network"], row.network.as_str());
        for (set, value) in [
            ("test", row.test),
            ("dry", row.dry),
            ("wet", row.wet),
            ("snow", row.snow),
        ] {
            let expected = recorded[set].as_f64().unwrap();
            assert!(
                (value - expected).abs() < 1e-9,
                "{} {set}: {value} vs card {expected}",
                row.network
            );
        }
        // Far better than predicting the mean λ*.
        assert!(
            row.test < 0.5 * card["baseline_test_rmse"].as_f64().unwrap(),
            "{row:?}"
        );
    }
}

#[test]
fn bad_model_files_name_the_file_and_the_tensor() {
    let dir = std::env::temp_dir().join(format!("slipstream-models-{}", std::process::id()));
    std::fs::create_dir_all(&dir).unwrap();
    let path = dir.join("mlp-s.safetensors");
    let source = ModelSource::Dir(dir.clone());

    let err = learned::load(NetworkKind::Standard, &source).unwrap_err();
    assert!(matches!(err, ModelError::Read { .. }), "{err}");
    assert!(err.to_string().contains("mlp-s.safetensors"), "{err}");

    std::fs::write(
        &path,
        &learned::SHIPPED_MLP_S[..learned::SHIPPED_MLP_S.len() / 2],
    )
    .unwrap();
    let err = learned::load(NetworkKind::Standard, &source).unwrap_err();
    assert!(
        matches!(err, ModelError::Format { .. }) && err.to_string().contains("truncated"),
        "{err}"
    );

    // A file whose fc2.weight has the wrong shape, and one without fc3.bias.
    let tensors = safetensors::SafeTensors::deserialize(learned::SHIPPED_MLP_S).unwrap();
    let rewrite = |skip: &str, reshape: Option<(&str, Vec<usize>)>| {
        let views: Vec<(String, safetensors::tensor::TensorView)> = tensors
            .tensors()
            .into_iter()
            .filter(|(name, _)| name != skip)
            .map(|(name, view)| {
                let shape = match &reshape {
                    Some((n, shape)) if *n == name => shape.clone(),
                    _ => view.shape().to_vec(),
                };
                let v =
                    safetensors::tensor::TensorView::new(view.dtype(), shape, view.data()).unwrap();
                (name, v)
            })
            .collect();
        safetensors::serialize(views, None).unwrap()
    };
    std::fs::write(&path, rewrite("", Some(("fc2.weight", vec![125, 500])))).unwrap();
    let err = learned::load(NetworkKind::Standard, &source)
        .unwrap_err()
        .to_string();
    assert!(
        err.contains("fc2.weight")
            && err.contains("[125, 500]")
            && err.contains(path.to_str().unwrap()),
        "{err}"
    );
    std::fs::write(&path, rewrite("fc3.bias", None)).unwrap();
    let err = learned::load(NetworkKind::Standard, &source)
        .unwrap_err()
        .to_string();
    assert!(err.contains("no tensor `fc3.bias`"), "{err}");

    // Through the estimator builder, as the CLI sees it.
    let mut config = EstimatorConfig::for_variant(VariantCode::MlpS);
    config.learned.models = source;
    assert!(matches!(
        config.build(Vehicle::REFERENCE),
        Err(BuildError::Model(_))
    ));
    std::fs::remove_dir_all(&dir).unwrap();
}

/// A recorded-style sequence: the measurements of a closed-loop run with the true λ* as set
/// point on D → W → S, fed afterwards to each estimator as replay would.
#[test]
fn kalman_smooths_the_mc_dropout_estimate() {
    let config = RunConfig::new(
        builtin("dws").unwrap(),
        EstimatorConfig::for_variant(VariantCode::Gt),
    );
    let mut stream: Vec<(Measurement, f64)> = Vec::new();
    run_with(&config, |r| {
        stream.push((r.measurement, r.truth.optimal_slip))
    })
    .unwrap();
    let rmse = |variant| {
        let mut estimator = EstimatorConfig::for_variant(variant)
            .build(Vehicle::REFERENCE)
            .unwrap();
        // Over the ticks with an estimate (both variants have the same warm-up).
        let errors: Vec<f64> = stream
            .iter()
            .map(|(m, _)| estimator.step(m, f64::NAN))
            .zip(&stream)
            .filter(|(e, _)| e.valid != 0)
            .map(|(e, (_, truth))| (e.optimal_slip - truth).powi(2))
            .collect();
        assert!(
            errors.len() + 250 > stream.len(),
            "{} of {}",
            errors.len(),
            stream.len()
        );
        (errors.iter().sum::<f64>() / errors.len() as f64).sqrt()
    };
    let (mlp_d, kal) = (rmse(VariantCode::MlpD), rmse(VariantCode::Kal));
    assert!(kal < mlp_d, "kal {kal} vs mlp-d {mlp_d}");
}

#[test]
fn learned_variants_run_closed_loop_deterministically() {
    for variant in [
        VariantCode::MlpS,
        VariantCode::MlpD,
        VariantCode::Kal,
        VariantCode::Fuse,
    ] {
        let config = RunConfig::new(
            builtin("wdw").unwrap(),
            EstimatorConfig::for_variant(variant),
        );
        // σ of the ticks with an estimate (none in the warm-up).
        let mut sigmas = Vec::new();
        let a = run_with(&config, |r| {
            if r.estimate.valid != 0 {
                sigmas.push(r.estimate.sigma)
            }
        })
        .unwrap();
        assert!(
            sigmas.len() > 5000,
            "{variant}: {} valid estimates",
            sigmas.len()
        );
        let b = slipstream_sim::run(&config).unwrap();
        assert_eq!(a, b);
        assert!(a.stopped, "{variant}: {a:?}");
        match variant {
            // Without dropout passes: the constant calibrated on the sweep.
            VariantCode::MlpS => assert!(
                sigmas
                    .iter()
                    .all(|s| *s == slipstream_estimator::learned::LearnedConfig::MLP_S_SIGMA),
                "{variant}"
            ),
            _ => assert!(
                sigmas.iter().all(|s| s.is_finite() && *s >= 0.0),
                "{variant}"
            ),
        }
    }
}

/// A fresh training of the shipped configuration (the card's) gives the shipped file byte for
/// byte. Ignored by default: with each training window also fed shuffled (the card's
/// `shuffle_window: copy`), each network takes 4–8 minutes on 2 cores.
fn fresh_training_equals_the_shipped(name: &str, dropout: f64, shipped: &[u8]) {
    let card = card();
    let (seed, dataset) = card_dataset(&card, name);
    let config = slipstream_train::TrainConfig {
        epochs: card["epochs"].as_u64().unwrap() as usize,
        ..slipstream_train::TrainConfig::paper(dropout, seed)
    };
    let fresh = slipstream_train::train(&dataset, &config, |_| {}).unwrap();
    assert_eq!(
        fresh.best_epoch,
        card_best_epoch(&card, name),
        "{name}: best epoch"
    );
    // Compared as a flag, not printed: the files are 350 kB.
    assert!(
        fresh.safetensors == shipped,
        "{name}: a fresh training differs from models/{name}.safetensors"
    );
}

fn card_best_epoch(card: &serde_json::Value, name: &str) -> usize {
    let i = usize::from(name != "mlp-s");
    card["best_epochs"][i].as_u64().unwrap() as usize
}

/// What every test run checks of the training instead: the card's recipe, one epoch, twice
/// from the card's seed, gives the same file byte for byte, and another seed does not.
#[test]
fn training_the_shipped_recipe_is_reproducible_from_its_seed() {
    let card = card();
    let (seed, dataset) = card_dataset(&card, "mlp-s");
    let one_epoch = |seed| {
        let config = slipstream_train::TrainConfig {
            epochs: 1,
            ..slipstream_train::TrainConfig::paper(0.0, seed)
        };
        slipstream_train::train(&dataset, &config, |_| {})
            .unwrap()
            .safetensors
    };
    let (a, b) = (one_epoch(seed), one_epoch(seed));
    assert!(a == b, "two trainings from seed {seed} differ");
    assert!(
        one_epoch(seed + 1) != a,
        "seed {} trained the same",
        seed + 1
    );
}

/// What every test run checks of the closed-loop networks' training instead of training them
/// again: the windows their first round and their validation collect today, driven by
/// `rls-cd`, `gt` and `fixed`, are those the shipped cards record, byte for byte. A change to
/// any of those drivers, the plant or the runways (a new bound on the estimate, the guard)
/// alters them, and then the shipped `mlp-cl` and `mlp-r` are no longer what `slipstream
/// train --closed-loop` makes: retrain them and ship the new files and cards.
#[test]
fn the_closed_loop_networks_first_windows_are_those_their_cards_record() {
    use slipstream_train::closed_loop::{collect, Collect, Drivers};
    let root = std::path::Path::new(env!("CARGO_MANIFEST_DIR"));
    let read = |name: &str| -> serde_json::Value {
        serde_json::from_str(
            &std::fs::read_to_string(root.join(format!("models/{name}.card.json"))).unwrap(),
        )
        .unwrap()
    };
    let range = |v: &serde_json::Value| v[0].as_u64().unwrap()..v[1].as_u64().unwrap();
    let cards = [read("mlp-cl"), read("mlp-r")];
    for field in ["spec", "validation_runs"] {
        assert_eq!(cards[0][field], cards[1][field], "{field}");
    }
    assert_eq!(cards[0]["rounds"][0]["runs"], cards[1]["rounds"][0]["runs"]);
    let spec =
        slipstream_sweep::Spec::load(&root.join(cards[0]["spec"].as_str().unwrap())).unwrap();
    let windows = |runs| {
        collect(&spec, runs, &Drivers::SEED, &Collect::default(), &|| {})
            .unwrap()
            .sha256()
    };
    let validation = windows(range(&cards[0]["validation_runs"]));
    let first = windows(range(&cards[0]["rounds"][0]["runs"]));
    for (name, card) in ["mlp-cl", "mlp-r"].iter().zip(&cards) {
        assert_eq!(
            card["validation_sha256"],
            validation.as_str(),
            "{name}: validation windows"
        );
        assert_eq!(
            card["rounds"][0]["new_windows_sha256"],
            first.as_str(),
            "{name}: round 0's windows"
        );
    }
}

#[test]
#[ignore = "4–8 minutes on 2 cores; `cargo test --release --features slipstream/train --test learned -- --ignored`"]
fn a_fresh_training_reproduces_the_shipped_mlp_s() {
    fresh_training_equals_the_shipped("mlp-s", 0.0, learned::SHIPPED_MLP_S);
}

#[test]
#[ignore = "4–8 minutes on 2 cores; `cargo test --release --features slipstream/train --test learned -- --ignored`"]
fn a_fresh_training_reproduces_the_shipped_mlp_d() {
    fresh_training_equals_the_shipped("mlp-d", 0.075, learned::SHIPPED_MLP_D);
}

#[test]
#[ignore = "about 25 minutes on 2 cores; `cargo test --release --features slipstream/train --test learned -- --ignored`"]
fn a_fresh_closed_loop_training_reproduces_the_shipped_mlp_cl() {
    fresh_closed_loop_training_equals_the_shipped(&[], "mlp-cl", learned::SHIPPED_MLP_CL);
}

#[test]
#[ignore = "about 9 minutes on 2 cores; `cargo test --release --features slipstream/train --test learned -- --ignored`"]
fn a_fresh_closed_loop_training_reproduces_the_shipped_mlp_r() {
    fresh_closed_loop_training_equals_the_shipped(
        &["--reduced", "--shuffle-window", "copy"],
        "mlp-r",
        learned::SHIPPED_MLP_R,
    );
}

fn fresh_closed_loop_training_equals_the_shipped(flags: &[&str], name: &str, shipped: &[u8]) {
    let out = std::env::temp_dir().join(format!("slipstream-{name}-{}", std::process::id()));
    let status = std::process::Command::new(env!("CARGO_BIN_EXE_slipstream"))
        .current_dir(env!("CARGO_MANIFEST_DIR"))
        .args(["train", "--closed-loop"])
        .args(flags)
        .arg("--out")
        .arg(&out)
        .status()
        .unwrap();
    assert!(status.success());
    let fresh = std::fs::read(out.join(format!("{name}.safetensors"))).unwrap();
    assert!(
        fresh == shipped,
        "a fresh `slipstream train --closed-loop {}` differs from models/{name}.safetensors",
        flags.join(" ")
    );
    std::fs::remove_dir_all(&out).unwrap();
}

/// In a process that shares its MC-dropout masks, a kernel reseeded to another seed reads the
/// stream of that seed at the network's own drop rate: it answers as a fresh kernel of that
/// seed does, to the bit. (Every kernel of this test binary shares its masks from here on,
/// which by design changes no answer.)
#[test]
fn a_kernel_reseeded_to_another_seed_reads_that_seeds_masks() {
    learned::share_masks_across_runs();
    let net = learned::load(NetworkKind::Dropout, &ModelSource::Shipped).unwrap();
    let window: Vec<f32> = (0..learned::INPUT / 2)
        .flat_map(|i| {
            let slip = 0.02 + 0.003 * i as f32;
            [slip, 0.9 * (1.0 - (-25.0 * slip).exp()) - 0.4 * slip]
        })
        .collect();
    for (passes, seed) in [(100, 2), (7, 9), (2, 11)] {
        let mut mc = McDropout::new(&net, passes, 1).unwrap();
        mc.run(&net, &window);
        mc.reseed(seed);
        let bits = |e: learned::McEstimate| (e.mean.to_bits(), e.variance.to_bits());
        for k in 0..3 {
            let fresh = {
                let mut m = McDropout::new(&net, passes, seed).unwrap();
                (0..k).for_each(|_| {
                    m.run(&net, &window);
                });
                m.run(&net, &window)
            };
            let reseeded = mc.run(&net, &window);
            assert_eq!(
                bits(reseeded),
                bits(fresh),
                "{passes} passes, seed {seed}, estimate {k}"
            );
        }
        assert_eq!(
            bits(
                McDropout::new(&net, passes, seed)
                    .unwrap()
                    .run(&net, &window)
            ),
            bits(learned::passes_reference(&net, &window, passes, seed)),
        );
    }
}
