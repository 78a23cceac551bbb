//! `slipstream replay`: recorded streams through any estimator variants, offline.

use crate::emit;
use anyhow::{bail, Context, Result};
use indicatif::ProgressBar;
use slipstream_replay::{replay_files, Progress, ReplayOptions};
use slipstream_report::ReplayFigures;
use slipstream_schemas::VariantCode;
use std::path::PathBuf;

#[derive(clap::Args)]
pub struct ReplayArgs {
    /// Recordings of `slipstream run` (MCAP).
    #[arg(required = true, value_name = "FILE.mcap")]
    files: Vec<PathBuf>,
    /// Variants to replay, comma separated.
    #[arg(
        long,
        value_enum,
        value_delimiter = ',',
        default_value = "rls,mlp-s,mlp-d,kal"
    )]
    estimators: Vec<VariantCode>,
    /// Print one JSON object instead of the table.
    #[arg(long)]
    json: bool,
    /// Write each input again with `/replay/<variant>/estimate` added, as DIR/<name>.replay.mcap.
    #[arg(long, value_name = "DIR")]
    out: Option<PathBuf>,
    /// Draw λ*, each λ̂* and σ over time, as DIR/<name>.svg.
    #[arg(long, value_name = "DIR")]
    plot: Option<PathBuf>,
    /// Also check that the variant each file was recorded with reproduces its recorded
    /// estimates bit for bit.
    #[arg(long)]
    verify: bool,
    /// Worker threads (default: one per core).
    #[arg(long, default_value_t = 0)]
    threads: usize,
}

/// A progress bar over the ticks to replay, shown on a terminal only.
struct Bar(ProgressBar);

impl Progress for Bar {
    fn add_work(&self, ticks: u64) {
        self.0.inc_length(ticks);
    }
    fn advance(&self, ticks: u64) {
        self.0.inc(ticks);
    }
    fn file_done(&self, file: &str) {
        self.0.set_message(file.to_owned());
    }
}

pub fn run(args: ReplayArgs) -> Result<()> {
    let variants = VariantCode::each_once(&args.estimators);
    if variants.is_empty() {
        bail!("no estimator given");
    }
    for dir in [&args.out, &args.plot].into_iter().flatten() {
        std::fs::create_dir_all(dir).with_context(|| format!("cannot create {}", dir.display()))?;
    }
    let bar = slipstream_report::progress_bar(0, "{human_pos}/{human_len} ticks, {per_sec} {msg}");
    let options = ReplayOptions {
        out: args.out.clone(),
        plot: args.plot.clone(),
        verify: args.verify,
        threads: args.threads,
    };
    let started = std::time::Instant::now();
    let report = replay_files(
        &args.files,
        &variants,
        &options,
        &Bar(bar.clone()),
        &ReplayFigures,
    );
    bar.finish_and_clear();
    let elapsed = started.elapsed().as_secs_f64();

    if args.json {
        emit(&(serde_json::to_string(&report)? + "\n"))?;
    } else {
        let text = report.text(args.files.len(), elapsed);
        emit(&text)?;
    }
    for e in &report.errors {
        eprintln!("error: {}", e.error);
    }
    match report.failure(args.files.len()) {
        Some(why) => Err(anyhow::anyhow!(why)),
        None => Ok(()),
    }
}
