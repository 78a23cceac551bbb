//! `slipstream sweep`: the sweep study's command line — whole, one shard at a time (for a
//! cluster), or the report from gathered rows (`slipstream_sweep` does the work).

use anyhow::{anyhow, bail, Context, Result};
use slipstream_sweep::{estimators, read_lines, run_all, write_lines, write_report, Runner, Spec};
use std::path::PathBuf;

#[derive(clap::Args)]
pub struct SweepArgs {
    /// The sweep spec (TOML), e.g. sweeps/generalisation.toml.
    spec: PathBuf,
    /// Runs (default: the spec's).
    #[arg(long)]
    runs: Option<u64>,
    /// Runs at a time (default: one per core).
    #[arg(long, default_value_t = 0)]
    jobs: usize,
    /// Where runs.jsonl, report.md, report.json and plots/ go (default: runs/sweep-NAME).
    #[arg(long, value_name = "DIR")]
    out: Option<PathBuf>,
    /// Run through the multi-process stack (lockstep) instead of in-process.
    #[arg(long)]
    stack: bool,
    /// With --stack: keep each run's MCAP recording under DIR/mcap/.
    #[arg(long, requires = "stack")]
    record: bool,
    /// Only the runs i with i mod N = K, as JSON lines on stdout and no report: one task of a
    /// cluster sweep (python/slipstream_dask).
    #[arg(long, value_name = "K/N", value_parser = parse_shard, conflicts_with_all = ["report_from", "draw"])]
    shard: Option<(u64, u64)>,
    /// Build the report from these JSON lines (a cluster sweep's, gathered) instead of running.
    #[arg(long, value_name = "RUNS.jsonl", conflicts_with = "draw")]
    report_from: Option<PathBuf>,
    /// Print run N's drawn scenario (TOML for `slipstream run --scenario`) and exit.
    #[arg(long, value_name = "N")]
    draw: Option<u64>,
}

fn parse_shard(s: &str) -> Result<(u64, u64), String> {
    let bad = || format!("`{s}`: a shard is K/N with 0 ≤ K < N, e.g. 0/8");
    let (k, n) = s.split_once('/').ok_or_else(bad)?;
    let (k, n): (u64, u64) = (k.parse().map_err(|_| bad())?, n.parse().map_err(|_| bad())?);
    if n == 0 || k >= n {
        return Err(bad());
    }
    Ok((k, n))
}

pub fn run(args: SweepArgs) -> Result<()> {
    let spec = Spec::load(&args.spec)?;
    let runs = args.runs.unwrap_or(spec.runs);
    if runs == 0 {
        bail!("--runs must be at least 1");
    }
    if let Some(run) = args.draw {
        return crate::emit(&spec.draw(run).text);
    }
    let out = args
        .out
        .clone()
        .unwrap_or_else(|| PathBuf::from(format!("runs/sweep-{}", spec.name)));
    let runner = Runner {
        stack: args.stack,
        record: args.record,
        out: out.clone(),
        jobs: args.jobs,
    };
    if let Some((k, n)) = args.shard {
        let indices: Vec<u64> = (0..runs).filter(|i| i % n == k).collect();
        let rows = run_all(&spec, &runner, &indices)?;
        return write_lines(&mut std::io::stdout().lock(), &rows);
    }
    std::fs::create_dir_all(&out).with_context(|| format!("cannot create {}", out.display()))?;
    let rows = match &args.report_from {
        Some(path) => read_lines(path)?,
        None => {
            let started = std::time::Instant::now();
            let indices: Vec<u64> = (0..runs).collect();
            let rows = run_all(&spec, &runner, &indices)?;
            let path = out.join("runs.jsonl");
            let mut file = std::io::BufWriter::new(
                std::fs::File::create(&path)
                    .with_context(|| format!("cannot create {}", path.display()))?,
            );
            write_lines(&mut file, &rows)?;
            eprintln!(
                "{runs} runs × {} estimators in {:.1} s; rows in {}",
                estimators(&spec).len(),
                started.elapsed().as_secs_f64(),
                path.display()
            );
            rows
        }
    };
    let (report, markdown) = write_report(&spec, &args.spec, &rows, &out)?;
    crate::emit(&markdown)?;
    eprintln!("report in {}", out.join("report.md").display());
    if !report.errors.is_empty() {
        return Err(anyhow!(
            "{} runs failed (listed in the report)",
            report.errors.len()
        ));
    }
    Ok(())
}
