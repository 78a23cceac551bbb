//! `slipstream train`: the training study's command line (`slipstream_train::study` does the
//! work); prints the learning report.

use anyhow::Result;
use slipstream_train::study::{self, ClosedLoopOptions, PaperOptions};
use slipstream_train::{Keep, SplitRule, WindowShuffle};
use std::path::PathBuf;

#[derive(clap::Args)]
pub struct TrainArgs {
    /// Epochs per network (default: the paper's 100; 20 per round with --closed-loop, 40 with
    /// --closed-loop --reduced).
    #[arg(long)]
    epochs: Option<usize>,
    /// Seed of the dataset, the initial weights, the batch order and the dropout masks.
    #[arg(long, default_value_t = 1)]
    seed: u64,
    /// `mlp-d`'s seed, when it should differ from `mlp-s`'s (--seed): `mlp-d` then learns
    /// from the dataset of its own seed (split and noise), with its own initial weights,
    /// batch order and masks. The shipped pair: `--seed 4 --seed-d 3`.
    #[arg(long, value_name = "S", conflicts_with = "closed_loop")]
    seed_d: Option<u64>,
    /// Folder for mlp-s.safetensors, mlp-d.safetensors and card.json (with --closed-loop:
    /// mlp-cl.safetensors and mlp-cl.card.json, or mlp-r.* with --reduced).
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
    /// Minibatch size (default: 64; the authors' code uses 2048).
    #[arg(long, conflicts_with = "closed_loop")]
    batch_size: Option<usize>,
    /// L2 weight decay (default: the paper's 1e-4; the authors' code uses 1e-7).
    #[arg(long, conflicts_with = "closed_loop")]
    weight_decay: Option<f64>,
    /// Shuffle the pairs inside the training windows: `all` (the authors' `--shuffleWindow`;
    /// the default when the flag has no value), `copy` (every window once in the live order
    /// and once shuffled) or `half` (every other window shuffled).
    #[arg(long, value_enum, value_name = "HOW", num_args = 0..=1, default_missing_value = "all")]
    shuffle_window: Option<WindowShuffle>,
    /// How the diagonal's curves are split: `blocks` (the default: a validation and a test
    /// curve drawn from each block, both end curves trained) or `spaced` (the authors' dataset:
    /// every third curve from the first held out, so the snow-like end curve is a test curve).
    #[arg(long, value_enum, value_name = "RULE", conflicts_with = "closed_loop")]
    split: Option<SplitRule>,
    /// Which epoch's weights to keep: `best` (the default: the lowest validation RMSE) or
    /// `last` (the authors' code keeps a fixed checkpoint, epoch 90 counted from 0: `--epochs
    /// 91 --keep last`).
    #[arg(long, value_enum, value_name = "EPOCH", conflicts_with = "closed_loop")]
    keep: Option<Keep>,
    /// With --closed-loop: new runways per round.
    #[arg(long, default_value_t = 200, requires = "closed_loop")]
    runs: u64,
    /// With --closed-loop: train `mlp-r` (mlp-r.safetensors and mlp-r.card.json), the same
    /// recipe at reduced complexity, 32 units a layer instead of 250.
    #[arg(long, requires = "closed_loop")]
    reduced: bool,
}

pub fn train(args: TrainArgs) -> Result<()> {
    if args.closed_loop {
        let (card, path, card_path) = study::train_closed_loop(&ClosedLoopOptions {
            spec: args.spec,
            rounds: args.rounds,
            runs: args.runs,
            epochs: args.epochs.unwrap_or(if args.reduced { 40 } else { 20 }),
            seed: args.seed,
            out: args.out,
            shuffle_window: args.shuffle_window.unwrap_or_default(),
            reduced: args.reduced,
        })?;
        print!("{}", card.text());
        println!("→ {} (card: {})", path.display(), card_path.display());
        return Ok(());
    }
    let (card, card_path) = study::train_paper(&PaperOptions {
        epochs: args.epochs.unwrap_or(100),
        seed: args.seed,
        seed_d: args.seed_d,
        out: args.out,
        batch_size: args.batch_size,
        weight_decay: args.weight_decay,
        shuffle_window: args.shuffle_window.unwrap_or_default(),
        split: args.split.unwrap_or_default(),
        keep: args.keep.unwrap_or_default(),
    })?;
    print!("{}", card.text(&card_path));
    Ok(())
}
