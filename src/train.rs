//! `slipstream train`: dataset, both networks, learning report, files.

use anyhow::{Context, Result};
use indicatif::{ProgressBar, ProgressStyle};
use slipstream_estimator::learned::{self, LearnedConfig, McDropout};
use slipstream_train::{evaluate, Card, DatasetConfig, LearningRow, TrainConfig};
use std::path::{Path, PathBuf};

#[derive(clap::Args)]
pub struct TrainArgs {
    /// Epochs per network (the paper: 100).
    #[arg(long, default_value_t = 100)]
    epochs: usize,
    /// Seed of the dataset, the initial weights, the batch order and the dropout masks.
    #[arg(long, default_value_t = 1)]
    seed: u64,
    /// Folder for mlp-s.safetensors, mlp-d.safetensors and card.json.
    #[arg(long, default_value = "models")]
    out: PathBuf,
}

/// Writes `bytes` to `path` through a temporary file, so a failed run leaves the old file.
fn write_atomically(path: &Path, bytes: &[u8]) -> Result<()> {
    let tmp = path.with_extension("tmp");
    std::fs::write(&tmp, bytes).with_context(|| format!("cannot write {}", tmp.display()))?;
    std::fs::rename(&tmp, path)
        .with_context(|| format!("cannot move {} to {}", tmp.display(), path.display()))
}

pub fn train(args: TrainArgs) -> Result<()> {
    std::fs::create_dir_all(&args.out)
        .with_context(|| format!("cannot create {}", args.out.display()))?;
    let dataset_config = DatasetConfig {
        seed: args.seed,
        ..DatasetConfig::default()
    };
    let dataset = dataset_config.generate();
    eprintln!(
        "dataset: {} curves × {} windows → train {} / validation {} / test {}; D, W, S {} each",
        dataset_config.curves,
        dataset_config.windows_per_curve(),
        dataset.train.len(),
        dataset.validation.len(),
        dataset.test.len(),
        dataset.dry.len()
    );

    let mut configs = Vec::new();
    let mut best_epochs = Vec::new();
    let mut seconds = 0.0;
    let mut files = Vec::new();
    for (name, dropout) in [("mlp-s", 0.0), ("mlp-d", 0.075)] {
        let config = TrainConfig {
            epochs: args.epochs,
            ..TrainConfig::paper(dropout, args.seed)
        };
        let bar = ProgressBar::new(config.epochs as u64).with_style(
            ProgressStyle::with_template(
                "{prefix} [{bar:30}] epoch {pos}/{len} {msg} ({elapsed}, eta {eta})",
            )
            .expect("valid template")
            .progress_chars("=> "),
        );
        bar.set_prefix(name);
        let trained = slipstream_train::train(&dataset, &config, |r| {
            bar.set_position(r.epoch as u64);
            bar.set_message(format!(
                "loss {:.2e} val RMSE {:.4}",
                r.loss, r.validation_rmse
            ));
            if !bar.is_hidden() {
                return;
            }
            // Without a terminal, one line every 10 epochs.
            if r.epoch % 10 == 0 || r.epoch == r.epochs {
                eprintln!(
                    "{name}: epoch {}/{} loss {:.3e} validation RMSE {:.4} ({:.0} s)",
                    r.epoch, r.epochs, r.loss, r.validation_rmse, r.elapsed_s
                );
            }
        })
        .with_context(|| format!("training {name}"))?;
        bar.finish();
        let path = args.out.join(format!("{name}.safetensors"));
        write_atomically(&path, &trained.safetensors)?;
        eprintln!(
            "{name}: kept epoch {} (validation RMSE {:.4}), {:.0} s → {}",
            trained.best_epoch,
            trained.best_validation_rmse,
            trained.seconds,
            path.display()
        );
        seconds += trained.seconds;
        best_epochs.push(trained.best_epoch);
        configs.push(config);
        files.push(path);
    }

    // Score what was written, with the kernel the estimator runs.
    let mc = LearnedConfig::default();
    let mut rows: Vec<LearningRow> = Vec::new();
    let mut standard = learned::load_file(&files[0])?;
    rows.push(evaluate("mlp-s", &mut standard, None, &dataset));
    let mut dropout = learned::load_file(&files[1])?;
    let mut kernel = McDropout::new(&dropout, mc.passes, mc.seed)?;
    rows.push(evaluate("mlp-d", &mut dropout, Some(&mut kernel), &dataset));

    let mean = dataset.train.mean_target();
    let card = Card {
        dataset: dataset_config,
        split: dataset.split.clone(),
        training: configs,
        seed: args.seed,
        epochs: args.epochs,
        best_epochs,
        training_seconds: seconds,
        mc_passes: mc.passes,
        mc_seed: mc.seed,
        learning: rows.clone(),
        baseline_test_rmse: dataset.test.rmse_of_mean(mean),
    };
    let card_path = args.out.join("card.json");
    write_atomically(
        &card_path,
        (serde_json::to_string_pretty(&card)? + "\n").as_bytes(),
    )?;

    println!(
        "learning report (RMSE of λ̂* per window; mlp-d: mean of {} MC passes)",
        mc.passes
    );
    println!(
        "{:<7} {:>8} {:>10} {:>8} {:>8} {:>8} {:>8}",
        "network", "train", "validation", "test", "D", "W", "S"
    );
    for r in &rows {
        println!(
            "{:<7} {:>8.4} {:>10.4} {:>8.4} {:>8.4} {:>8.4} {:>8.4}",
            r.network, r.train, r.validation, r.test, r.dry, r.wet, r.snow
        );
    }
    println!(
        "(predicting the mean λ* gives test RMSE {:.4}; training took {:.0} s; card: {})",
        card.baseline_test_rmse,
        seconds,
        card_path.display()
    );
    Ok(())
}
