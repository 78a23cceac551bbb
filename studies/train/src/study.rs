//! The training studies end to end: the paper's `mlp-s` and `mlp-d` on its dataset, and
//! `mlp-cl`'s DAgger rounds over a sweep's runways, each written with its card, with progress
//! shown as they go.

use crate::closed_loop::{self, Collect, Drivers};
use crate::{
    evaluate, Card, Dataset, DatasetConfig, EpochReport, Keep, LearningRow, SplitRule, TrainConfig,
    WindowShuffle, Windows,
};
use anyhow::{Context, Result};
use indicatif::ProgressBar;
use slipstream_estimator::learned::{self, LearnedConfig, McDropout};
use slipstream_schemas::VariantCode;
use slipstream_sweep::Spec;
use std::path::{Path, PathBuf};

/// The project's bar, then `prefix COUNTER (eta)`.
fn progress_bar(len: u64, counter: &str, prefix: &str) -> ProgressBar {
    let bar = slipstream_report::progress_bar(len, &format!("{{prefix}} {counter} (eta {{eta}})"));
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
        if handle.is_hidden() && (r.epoch.is_multiple_of(10) || r.epoch == r.epochs) {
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

/// What the paper's training writes, and how.
#[derive(Debug, Clone)]
pub struct PaperOptions {
    /// Epochs per network.
    pub epochs: usize,
    /// Seed of the dataset, the initial weights, the batch order and the dropout masks.
    pub seed: u64,
    /// `mlp-d`'s seed where it differs from `mlp-s`'s: the two networks are trained apart,
    /// each on the dataset of its own seed (its split and noise).
    pub seed_d: Option<u64>,
    /// Folder for mlp-s.safetensors, mlp-d.safetensors and card.json.
    pub out: PathBuf,
    /// Departures from the paper's recipe (docs/learning.md#training-recipe), each `None` or
    /// `false` for the paper's.
    pub batch_size: Option<usize>,
    pub weight_decay: Option<f64>,
    pub shuffle_window: WindowShuffle,
    pub split: SplitRule,
    pub keep: Keep,
}

impl PaperOptions {
    fn check(&self) -> Result<()> {
        if self.batch_size == Some(0) {
            anyhow::bail!("--batch-size must be at least 1");
        }
        if let Some(decay) = self.weight_decay.filter(|d| !(d.is_finite() && *d >= 0.0)) {
            anyhow::bail!("--weight-decay {decay} must be finite and ≥ 0");
        }
        Ok(())
    }
}

/// The dataset's size in a line.
fn describe(dataset: &Dataset) -> String {
    let config = &dataset.config;
    format!(
        "dataset: {} curves × {} windows → train {} / validation {} / test {}; D, W, S {} each{}{}",
        config.curves,
        config.windows_per_curve(),
        dataset.train.len(),
        dataset.validation.len(),
        dataset.test.len(),
        dataset.dry.len(),
        match config.shuffle_window {
            WindowShuffle::Off => "",
            WindowShuffle::All => "; training windows shuffled",
            WindowShuffle::Copy => "; training windows in order and once more shuffled",
            WindowShuffle::Half => "; every other training window shuffled",
        },
        match config.split {
            SplitRule::Blocks => "",
            SplitRule::Spaced =>
                "; held-out curves evenly spaced from curve 0 (the authors' split)",
        }
    )
}

/// One of the paper's networks trained on `dataset` from `seed` with `args`' departures, and
/// written to `args.out`: its configuration, the training and where it went.
fn train_one(
    args: &PaperOptions,
    name: &str,
    dropout: f64,
    seed: u64,
    dataset: &Dataset,
) -> Result<(TrainConfig, crate::Trained, PathBuf)> {
    let paper = TrainConfig::paper(dropout, seed);
    let config = TrainConfig {
        epochs: args.epochs,
        batch_size: args.batch_size.unwrap_or(paper.batch_size),
        weight_decay: args.weight_decay.unwrap_or(paper.weight_decay),
        keep: args.keep,
        ..paper
    };
    let (bar, report) = epoch_progress(name, config.epochs);
    let trained =
        crate::train(dataset, &config, report).with_context(|| format!("training {name}"))?;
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
    Ok((config, trained, path))
}

/// `mlp-s` and `mlp-d` trained on the paper's dataset, written to `out` with their card; the
/// card (its learning rows are the report) and where it went.
pub fn train_paper(args: &PaperOptions) -> Result<(Card, PathBuf)> {
    let epochs = args.epochs;
    args.check()?;
    std::fs::create_dir_all(&args.out)
        .with_context(|| format!("cannot create {}", args.out.display()))?;
    let seeds = [args.seed, args.seed_d.unwrap_or(args.seed)];
    let dataset_config = |seed| DatasetConfig {
        seed,
        shuffle_window: args.shuffle_window,
        split: args.split,
        ..DatasetConfig::default()
    };
    let dataset = dataset_config(seeds[0]).generate();
    eprintln!("{}", describe(&dataset));
    // With one seed both networks learn from one dataset; else `mlp-d` from its own.
    let dataset_d = (seeds[1] != seeds[0]).then(|| {
        let d = dataset_config(seeds[1]).generate();
        eprintln!("mlp-d (seed {}): {}", seeds[1], describe(&d));
        d
    });
    let datasets = [&dataset, dataset_d.as_ref().unwrap_or(&dataset)];

    let mut configs = Vec::new();
    let mut best_epochs = Vec::new();
    let mut seconds = 0.0;
    let mut files = Vec::new();
    for (i, (name, dropout)) in [("mlp-s", 0.0), ("mlp-d", 0.075)].into_iter().enumerate() {
        let (config, trained, path) = train_one(args, name, dropout, seeds[i], datasets[i])?;
        seconds += trained.seconds;
        best_epochs.push(trained.best_epoch);
        configs.push(config);
        files.push(path);
    }

    // Score what was written, with the kernel the estimator runs, each on its own dataset.
    let mc = LearnedConfig::default();
    let mut rows: Vec<LearningRow> = Vec::new();
    let mut standard = learned::load_file(&files[0], learned::HIDDEN)?;
    rows.push(evaluate("mlp-s", &mut standard, None, datasets[0]));
    let mut dropout = learned::load_file(&files[1], learned::HIDDEN)?;
    let mut kernel = McDropout::new(&dropout, mc.passes, mc.seed)?;
    rows.push(evaluate(
        "mlp-d",
        &mut dropout,
        Some(&mut kernel),
        datasets[1],
    ));

    let mean = dataset.train.mean_target();
    let card = Card {
        dataset: dataset.config.clone(),
        split: dataset.split.clone(),
        training: configs,
        seed: seeds[0],
        seed_d: seeds[1],
        split_d: datasets[1].split.clone(),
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

    Ok((card, card_path))
}

/// One round of `mlp-cl`'s training, as its card records it.
#[derive(Debug, serde::Serialize)]
pub struct Round {
    pub round: usize,
    pub drivers: String,
    pub runs: [u64; 2],
    pub new_windows: usize,
    /// [`Windows::sha256`] of the round's new windows.
    pub new_windows_sha256: String,
    pub windows: usize,
    pub best_epoch: usize,
    pub validation_rmse: f64,
    pub collect_seconds: f64,
    pub train_seconds: f64,
}

/// `mlp-cl.card.json`.
#[derive(Debug, serde::Serialize)]
pub struct ClosedLoopCard {
    pub spec: String,
    pub spec_seed: u64,
    pub validation_runs: [u64; 2],
    pub validation_windows: usize,
    /// [`Windows::sha256`] of the validation windows.
    pub validation_sha256: String,
    pub keep_every_sample: u64,
    pub training: TrainConfig,
    /// Whether the pairs inside the training windows were shuffled (validation keeps the live
    /// order).
    #[serde(skip_serializing_if = "WindowShuffle::is_off")]
    pub shuffle_window: WindowShuffle,
    pub rounds: Vec<Round>,
}

impl ClosedLoopCard {
    /// The rounds as a table for a person: windows, validation RMSE and best epoch of each.
    pub fn text(&self) -> String {
        let mut out = "round  windows  validation RMSE  best epoch\n".to_owned();
        for r in &self.rounds {
            out += &format!(
                "{:>5} {:>8} {:>16.4} {:>11}\n",
                r.round, r.windows, r.validation_rmse, r.best_epoch
            );
        }
        out
    }
}

/// What `mlp-cl`'s DAgger training runs on, and where it writes.
#[derive(Debug, Clone)]
pub struct ClosedLoopOptions {
    /// The sweep spec whose runways the runs brake on.
    pub spec: PathBuf,
    /// Collection rounds (the first driven by rls-cd, gt and fixed, the others by the network
    /// of the round before).
    pub rounds: usize,
    /// New runways per round.
    pub runs: u64,
    /// Epochs per round.
    pub epochs: usize,
    /// Seed of the initial weights and the batch order.
    pub seed: u64,
    /// Folder for mlp-cl.safetensors and mlp-cl.card.json (mlp-r.* when `reduced`).
    pub out: PathBuf,
    /// Shuffle the pairs inside the training windows, every round anew.
    pub shuffle_window: WindowShuffle,
    /// Train `mlp-r`, the same recipe at [`learned::REDUCED_HIDDEN`] units a layer.
    pub reduced: bool,
}

impl ClosedLoopOptions {
    /// The variant trained: `mlp-cl`, or `mlp-r` when reduced.
    pub fn variant(&self) -> VariantCode {
        if self.reduced {
            VariantCode::MlpR
        } else {
            VariantCode::MlpCl
        }
    }
}

/// Collects one round's windows with a progress bar.
fn collect_round(
    spec: &Spec,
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

/// The validation windows of `mlp-cl`, driven as round 0 is, on runways beyond every round's
/// (never trained on): the runs and the windows.
fn validation_windows(
    spec: &Spec,
    runs_a_round: u64,
    drivers: &Drivers,
) -> Result<([u64; 2], Windows)> {
    let runs = [1_000_000, 1_000_000 + (runs_a_round / 3).max(1)];
    let windows = collect_round(spec, runs[0]..runs[1], drivers, "validation")?;
    eprintln!(
        "validation: {} windows from runs {}..{} of `{}`",
        windows.len(),
        runs[0],
        runs[1],
        spec.name
    );
    Ok((runs, windows))
}

/// The windows a round trains on: all so far, ordered as `--shuffle-window` says (shuffled
/// anew each round).
fn shuffled_for_round<'a>(
    windows: &'a Windows,
    args: &ClosedLoopOptions,
    round: usize,
) -> std::borrow::Cow<'a, Windows> {
    if args.shuffle_window.is_off() {
        return std::borrow::Cow::Borrowed(windows);
    }
    let mut copy = windows.clone();
    args.shuffle_window.apply(
        &mut copy,
        &mut rand::SeedableRng::seed_from_u64(args.seed ^ (round as u64) << 32),
    );
    std::borrow::Cow::Owned(copy)
}

/// Who drives round `round` (and their names): the seed drivers first, then the network of
/// the round before, read from `scratch`.
fn round_drivers(
    round: usize,
    seed: &Drivers,
    variant: VariantCode,
    scratch: &Path,
) -> (Drivers, &'static str) {
    if round == 0 {
        (seed.clone(), "rls-cd, gt, fixed")
    } else {
        let dir = scratch.to_path_buf();
        (Drivers::Network { variant, dir }, variant.name())
    }
}

/// `mlp-cl` (or `mlp-r`): DAgger rounds over a sweep's runways, each collecting closed-loop windows (the
/// network of the round before driving) and training on all windows so far; the weights and
/// card written to `out`. The card, the weights' path and the card's.
pub fn train_closed_loop(args: &ClosedLoopOptions) -> Result<(ClosedLoopCard, PathBuf, PathBuf)> {
    let spec = Spec::load(&args.spec)?;
    if args.rounds == 0 || args.runs == 0 {
        anyhow::bail!("--rounds and --runs must be positive");
    }
    std::fs::create_dir_all(&args.out)
        .with_context(|| format!("cannot create {}", args.out.display()))?;
    let variant = args.variant();
    let name = variant.name();
    let kind = learned::NetworkKind::of(variant).expect("a learned variant");
    // The networks of the rounds drive from here; removed at the end.
    let scratch = args.out.join(format!(".{name}-rounds"));
    std::fs::create_dir_all(&scratch)
        .with_context(|| format!("cannot create {}", scratch.display()))?;
    let config = TrainConfig {
        epochs: args.epochs,
        hidden: kind.hidden(),
        ..TrainConfig::paper(0.0, args.seed)
    };
    let seed_drivers = Drivers::SEED;
    let (validation_runs, validation) = validation_windows(&spec, args.runs, &seed_drivers)?;
    let mut windows = Windows::default();
    let mut rounds = Vec::new();
    let mut best = Vec::new();
    for round in 0..args.rounds {
        let runs = round as u64 * args.runs..(round as u64 + 1) * args.runs;
        let (drivers, who) = round_drivers(round, &seed_drivers, variant, &scratch);
        let started = std::time::Instant::now();
        let new = collect_round(&spec, runs.clone(), &drivers, &format!("round {round}"))?;
        let collect_seconds = started.elapsed().as_secs_f64();
        let new_windows = new.len();
        let new_windows_sha256 = new.sha256();
        windows.append(new);
        eprintln!(
            "round {round}: {new_windows} new windows driven by {who} ({collect_seconds:.0} s), {} in all",
            windows.len()
        );
        let (bar, report) = epoch_progress(name, config.epochs);
        let training = shuffled_for_round(&windows, args, round);
        let trained = crate::train_on(&training, &validation, &config, report)
            .with_context(|| format!("training {name}, round {round}"))?;
        bar.finish();
        write_atomically(&scratch.join(kind.file_name()), &trained.safetensors)?;
        rounds.push(Round {
            round,
            drivers: who.to_owned(),
            runs: [runs.start, runs.end],
            new_windows,
            new_windows_sha256,
            windows: windows.len(),
            best_epoch: trained.best_epoch,
            validation_rmse: trained.best_validation_rmse,
            collect_seconds,
            train_seconds: trained.seconds,
        });
        best = trained.safetensors;
    }
    let path = args.out.join(kind.file_name());
    write_atomically(&path, &best)?;
    std::fs::remove_dir_all(&scratch)
        .with_context(|| format!("cannot remove {}", scratch.display()))?;
    let card = ClosedLoopCard {
        spec: args.spec.display().to_string(),
        spec_seed: spec.seed,
        validation_runs,
        validation_windows: validation.len(),
        validation_sha256: validation.sha256(),
        keep_every_sample: Collect::default().keep_every,
        training: config,
        shuffle_window: args.shuffle_window,
        rounds,
    };
    let card_path = args.out.join(format!("{name}.card.json"));
    write_atomically(
        &card_path,
        (serde_json::to_string_pretty(&card)? + "\n").as_bytes(),
    )?;
    Ok((card, path, card_path))
}
