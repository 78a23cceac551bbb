//! `slipstream train`: dataset, both networks, learning report, files.

use anyhow::{Context, Result};
use indicatif::{ProgressBar, ProgressStyle};
use slipstream_estimator::learned::{self, LearnedConfig, McDropout};
use slipstream_train::closed_loop::{self, Collect, Drivers};
use slipstream_train::{
    evaluate, Card, DatasetConfig, EpochReport, LearningRow, TrainConfig, Windows,
};
use std::path::{Path, PathBuf};

#[derive(clap::Args)]
pub struct TrainArgs {
    /// Epochs per network (default: the paper's 100; 20 per round with --closed-loop).
    #[arg(long)]
    epochs: Option<usize>,
    /// Seed of the dataset, the initial weights, the batch order and the dropout masks.
    #[arg(long, default_value_t = 1)]
    seed: u64,
    /// Folder for mlp-s.safetensors, mlp-d.safetensors and card.json (with --closed-loop:
    /// mlp-cl.safetensors and mlp-cl.card.json).
    #[arg(long, default_value = "models")]
    out: PathBuf,
    /// Train `mlp-cl` instead: on the windows of closed-loop runs over a sweep's runways,
    /// round after round with the network itself driving (DAgger).
    #[arg(long)]
    closed_loop: bool,
    /// With --closed-loop: the sweep spec whose runways the runs brake on.
    #[arg(long, default_value = "sweeps/training.toml", requires = "closed_loop")]
    spec: PathBuf,
    /// With --closed-loop: collection rounds (the first driven by rls-cd, gt and fixed, the
    /// others by the network of the round before).
    #[arg(long, default_value_t = 3, requires = "closed_loop")]
    rounds: usize,
    /// With --closed-loop: new runways per round.
    #[arg(long, default_value_t = 200, requires = "closed_loop")]
    runs: u64,
}

/// `prefix [=====>    ] COUNTER (elapsed, eta)`.
fn progress_bar(len: u64, counter: &str, prefix: &str) -> ProgressBar {
    let bar = ProgressBar::new(len).with_style(
        ProgressStyle::with_template(&format!(
            "{{prefix}} [{{bar:30}}] {counter} ({{elapsed}}, eta {{eta}})"
        ))
        .expect("valid template")
        .progress_chars("=> "),
    );
    bar.set_prefix(prefix.to_owned());
    bar
}

/// A progress bar over the epochs of one network, or a line every 10 epochs without a
/// terminal.
fn epoch_progress(name: &str, epochs: usize) -> (ProgressBar, impl FnMut(&EpochReport) + '_) {
    let bar = progress_bar(epochs as u64, "epoch {pos}/{len} {msg}", name);
    let handle = bar.clone();
    let report = move |r: &EpochReport| {
        handle.set_position(r.epoch as u64);
        handle.set_message(format!(
            "loss {:.2e} val RMSE {:.4}",
            r.loss, r.validation_rmse
        ));
        if handle.is_hidden() && (r.epoch % 10 == 0 || r.epoch == r.epochs) {
            eprintln!(
                "{name}: epoch {}/{} loss {:.3e} validation RMSE {:.4} ({:.0} s)",
                r.epoch, r.epochs, r.loss, r.validation_rmse, r.elapsed_s
            );
        }
    };
    (bar, report)
}

/// Writes `bytes` to `path` through a temporary file, so a failed run leaves the old file.
fn write_atomically(path: &Path, bytes: &[u8]) -> Result<()> {
    let tmp = path.with_extension("tmp");
    std::fs::write(&tmp, bytes).with_context(|| format!("cannot write {}", tmp.display()))?;
    std::fs::rename(&tmp, path)
        .with_context(|| format!("cannot move {} to {}", tmp.display(), path.display()))
}

pub fn train(args: TrainArgs) -> Result<()> {
    if args.closed_loop {
        return train_closed_loop(&args);
    }
    let epochs = args.epochs.unwrap_or(100);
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
            epochs,
            ..TrainConfig::paper(dropout, args.seed)
        };
        let (bar, report) = epoch_progress(name, config.epochs);
        let trained = slipstream_train::train(&dataset, &config, report)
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
        epochs,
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

/// One round of `mlp-cl`'s training, as its card records it.
#[derive(serde::Serialize)]
struct Round {
    round: usize,
    drivers: String,
    runs: [u64; 2],
    new_windows: usize,
    windows: usize,
    best_epoch: usize,
    validation_rmse: f64,
    collect_seconds: f64,
    train_seconds: f64,
}

/// `mlp-cl.card.json`.
#[derive(serde::Serialize)]
struct ClosedLoopCard {
    spec: String,
    spec_seed: u64,
    validation_runs: [u64; 2],
    validation_windows: usize,
    keep_every_sample: u64,
    training: TrainConfig,
    rounds: Vec<Round>,
}

/// Collects one round's windows with a progress bar.
fn collect_round(
    spec: &slipstream_sweep::Spec,
    runs: std::ops::Range<u64>,
    drivers: &Drivers,
    what: &str,
) -> Result<Windows> {
    let bar = progress_bar(runs.end - runs.start, "run {pos}/{len}", what);
    let tick = || bar.inc(1);
    let windows = closed_loop::collect(spec, runs, drivers, &Collect::default(), &tick)?;
    bar.finish_and_clear();
    Ok(windows)
}

/// `slipstream train --closed-loop`: DAgger rounds over a sweep's runways.
fn train_closed_loop(args: &TrainArgs) -> Result<()> {
    let spec = slipstream_sweep::Spec::load(&args.spec)?;
    if args.rounds == 0 || args.runs == 0 {
        anyhow::bail!("--rounds and --runs must be positive");
    }
    std::fs::create_dir_all(&args.out)
        .with_context(|| format!("cannot create {}", args.out.display()))?;
    // The networks of the rounds drive from here; removed at the end.
    let scratch = args.out.join(".mlp-cl-rounds");
    std::fs::create_dir_all(&scratch)
        .with_context(|| format!("cannot create {}", scratch.display()))?;
    let config = TrainConfig {
        epochs: args.epochs.unwrap_or(20),
        ..TrainConfig::paper(0.0, args.seed)
    };
    let seed_drivers = Drivers::Seed {
        fixed_slips: [0.03, 0.35],
    };
    // Validation runways lie beyond every round's: never trained on.
    let validation_runs = [1_000_000, 1_000_000 + (args.runs / 3).max(1)];
    let validation = collect_round(
        &spec,
        validation_runs[0]..validation_runs[1],
        &seed_drivers,
        "validation",
    )?;
    eprintln!(
        "validation: {} windows from runs {}..{} of `{}`",
        validation.len(),
        validation_runs[0],
        validation_runs[1],
        spec.name
    );
    let mut windows = Windows::default();
    let mut rounds = Vec::new();
    let mut best = Vec::new();
    for round in 0..args.rounds {
        let runs = round as u64 * args.runs..(round as u64 + 1) * args.runs;
        let (drivers, who) = if round == 0 {
            (seed_drivers.clone(), "rls-cd, gt, fixed")
        } else {
            (Drivers::Network(scratch.clone()), "mlp-cl")
        };
        let started = std::time::Instant::now();
        let new = collect_round(&spec, runs.clone(), &drivers, &format!("round {round}"))?;
        let collect_seconds = started.elapsed().as_secs_f64();
        let new_windows = new.len();
        windows.append(new);
        eprintln!(
            "round {round}: {new_windows} new windows driven by {who} ({collect_seconds:.0} s), {} in all",
            windows.len()
        );
        let (bar, report) = epoch_progress("mlp-cl", config.epochs);
        let trained = slipstream_train::train_on(&windows, &validation, &config, report)
            .with_context(|| format!("training mlp-cl, round {round}"))?;
        bar.finish();
        write_atomically(&scratch.join("mlp-cl.safetensors"), &trained.safetensors)?;
        rounds.push(Round {
            round,
            drivers: who.to_owned(),
            runs: [runs.start, runs.end],
            new_windows,
            windows: windows.len(),
            best_epoch: trained.best_epoch,
            validation_rmse: trained.best_validation_rmse,
            collect_seconds,
            train_seconds: trained.seconds,
        });
        best = trained.safetensors;
    }
    let path = args.out.join("mlp-cl.safetensors");
    write_atomically(&path, &best)?;
    std::fs::remove_dir_all(&scratch)
        .with_context(|| format!("cannot remove {}", scratch.display()))?;
    let card = ClosedLoopCard {
        spec: args.spec.display().to_string(),
        spec_seed: spec.seed,
        validation_runs,
        validation_windows: validation.len(),
        keep_every_sample: Collect::default().keep_every,
        training: config,
        rounds,
    };
    let card_path = args.out.join("mlp-cl.card.json");
    write_atomically(
        &card_path,
        (serde_json::to_string_pretty(&card)? + "\n").as_bytes(),
    )?;
    println!("round  windows  validation RMSE  best epoch");
    for r in &card.rounds {
        println!(
            "{:>5} {:>8} {:>16.4} {:>11}",
            r.round, r.windows, r.validation_rmse, r.best_epoch
        );
    }
    println!("→ {} (card: {})", path.display(), card_path.display());
    Ok(())
}
