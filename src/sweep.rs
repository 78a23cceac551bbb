//! `slipstream sweep`: Monte-Carlo runs over scenarios drawn from a spec, in-process or through
//! the stack, whole or one shard at a time (for a cluster), and the report.

use anyhow::{anyhow, bail, Context, Result};
use indicatif::{ProgressBar, ProgressStyle};
use slipstream_estimator::EstimatorConfig;
use slipstream_schemas::VariantCode;
use slipstream_services::{LaunchOptions, Mode, RunSpec};
use slipstream_sim::RunConfig;
use slipstream_sweep::{Report, Row, Spec};
use std::io::{BufRead, Write};
use std::path::{Path, PathBuf};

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

/// The estimators a run goes through: the spec's, with `gt` (the ratios' reference) first if
/// the spec leaves it out.
fn estimators(spec: &Spec) -> Vec<VariantCode> {
    let mut list = spec.estimators.clone();
    if !list.contains(&VariantCode::Gt) {
        list.insert(0, VariantCode::Gt);
    }
    list
}

/// How a run is carried out.
struct Runner {
    stack: bool,
    record: bool,
    out: PathBuf,
}

/// A drawn scenario made ready once for all the estimators of its run.
enum Prepared {
    /// Parsed, for the in-process loop.
    Scenario(Box<slipstream_scenarios::Scenario>),
    /// Written to a file, for the services of the stack to load.
    File(PathBuf),
}

impl Runner {
    /// Run `run`'s scenario text, parsed or written where the stack's processes read it.
    fn prepare(&self, run: u64, text: &str) -> Result<Prepared> {
        let file = format!("run-{run}.toml");
        if !self.stack {
            return Ok(Prepared::Scenario(Box::new(slipstream_scenarios::parse(
                &file, text,
            )?)));
        }
        let dir = self.out.join("scenarios");
        std::fs::create_dir_all(&dir)
            .with_context(|| format!("cannot create {}", dir.display()))?;
        let path = dir.join(&file);
        std::fs::write(&path, text).with_context(|| format!("cannot write {}", path.display()))?;
        Ok(Prepared::File(path))
    }

    /// One estimator on one prepared scenario: the `sim --json` summary.
    fn one(
        &self,
        run: u64,
        prepared: &Prepared,
        variant: VariantCode,
    ) -> Result<serde_json::Value> {
        let path = match prepared {
            Prepared::Scenario(scenario) => {
                let config =
                    RunConfig::new((**scenario).clone(), EstimatorConfig::for_variant(variant));
                return Ok(serde_json::to_value(slipstream_sim::run(&config)?)?);
            }
            Prepared::File(path) => path,
        };
        let spec = RunSpec::new(&path.display().to_string(), variant);
        let record = self.record.then(|| {
            self.out
                .join("mcap")
                .join(format!("run-{run}-{variant}.mcap"))
        });
        let options = LaunchOptions {
            mode: Mode::Lockstep,
            record,
            ..LaunchOptions::default()
        };
        let summary = slipstream_services::launch(&spec, options)?;
        Ok(serde_json::to_value(summary.run)?)
    }

    /// Every estimator on run `run`'s scenario, with the ratios to `gt` filled in. A failure is
    /// a row with its error, never a lost row.
    fn run(&self, spec: &Spec, run: u64, variants: &[VariantCode]) -> Vec<Row> {
        let drawn = spec.draw(run);
        let prepared = self.prepare(run, &drawn.text);
        let mut rows: Vec<Row> = variants
            .iter()
            .map(|v| {
                let result = match &prepared {
                    Ok(p) => self.one(run, p, *v),
                    Err(e) => Err(anyhow!("{e:#}")),
                };
                let (summary, error) = match result {
                    Ok(s) => (Some(s), None),
                    Err(e) => (None, Some(format!("{e:#}"))),
                };
                Row {
                    run,
                    estimator: v.name().to_owned(),
                    tags: drawn.tags.clone(),
                    scenario: drawn.text.clone(),
                    summary,
                    ratio_to_gt: None,
                    error,
                }
            })
            .collect();
        Row::set_ratios(&mut rows);
        rows
    }
}

/// Runs `indices` on a pool of `jobs` threads with a progress bar; rows in run order.
fn run_all(spec: &Spec, runner: &Runner, indices: &[u64], jobs: usize) -> Result<Vec<Row>> {
    let variants = estimators(spec);
    let bar = ProgressBar::new(indices.len() as u64);
    bar.set_style(
        ProgressStyle::with_template("{elapsed_precise} [{bar:32}] {pos}/{len} runs ({eta} left)")
            .unwrap_or_else(|_| ProgressStyle::default_bar())
            .progress_chars("=> "),
    );
    let threads = if jobs == 0 {
        std::thread::available_parallelism().map_or(1, |n| n.get())
    } else {
        jobs
    };
    let pool = rayon::ThreadPoolBuilder::new()
        .num_threads(threads)
        .build()
        .context("starting the sweep's threads")?;
    // Without a terminal (a log file, a cluster task) the bar is hidden: a line per tenth.
    let done = std::sync::atomic::AtomicUsize::new(0);
    let tenth = indices.len().div_ceil(10).max(1);
    let per_run: Vec<Vec<Row>> = pool.install(|| {
        use rayon::prelude::*;
        indices
            .par_iter()
            .map(|&run| {
                let rows = runner.run(spec, run, &variants);
                bar.inc(1);
                let n = done.fetch_add(1, std::sync::atomic::Ordering::Relaxed) + 1;
                if bar.is_hidden() && (n % tenth == 0 || n == indices.len()) {
                    eprintln!("sweep {}: {n}/{} runs", spec.name, indices.len());
                }
                rows
            })
            .collect()
    });
    bar.finish_and_clear();
    Ok(per_run.into_iter().flatten().collect())
}

fn write_lines(out: &mut impl Write, rows: &[Row]) -> Result<()> {
    for row in rows {
        serde_json::to_writer(&mut *out, row)?;
        out.write_all(b"\n")?;
    }
    out.flush()?;
    Ok(())
}

/// Rows from a JSON-lines file; a bad line is named by its number.
fn read_lines(path: &Path) -> Result<Vec<Row>> {
    let file =
        std::fs::File::open(path).with_context(|| format!("cannot read {}", path.display()))?;
    let mut rows = Vec::new();
    for (i, line) in std::io::BufReader::new(file).lines().enumerate() {
        let line = line.with_context(|| format!("reading {}", path.display()))?;
        if line.trim().is_empty() {
            continue;
        }
        let row: Row = serde_json::from_str(&line)
            .with_context(|| format!("{}:{}: not a sweep row", path.display(), i + 1))?;
        rows.push(row);
    }
    Ok(rows)
}

/// report.json, report.md and plots/ratio.svg in `out`; the markdown to stdout.
fn write_report(spec: &Spec, spec_path: &Path, rows: &[Row], out: &Path) -> Result<Report> {
    let order: Vec<String> = estimators(spec)
        .iter()
        .map(|v| v.name().to_owned())
        .collect();
    let report = Report::new(&spec.name, &order, rows);
    let plots = out.join("plots");
    std::fs::create_dir_all(&plots)
        .with_context(|| format!("cannot create {}", plots.display()))?;
    std::fs::write(
        out.join("report.json"),
        serde_json::to_string_pretty(&report)? + "\n",
    )
    .context("writing report.json")?;
    let series: Vec<(&str, Vec<f64>)> = order
        .iter()
        .filter(|e| *e != "gt")
        .map(|e| {
            let ratios = rows
                .iter()
                .filter(|r| &r.estimator == e)
                .filter_map(|r| r.ratio_to_gt)
                .collect();
            (e.as_str(), ratios)
        })
        .collect();
    let figure = slipstream_replay::plot::cumulative(
        &plots.join("ratio.svg"),
        &format!("sweep {}: stopping distance / gt's", spec.name),
        "stop-distance ratio to gt",
        &series,
    )
    .map(|()| "plots/ratio.svg")
    .map_err(|e| eprintln!("warning: no figure: {e:#}"))
    .ok();
    let markdown = report.markdown(&spec_path.display().to_string(), figure);
    std::fs::write(out.join("report.md"), &markdown).context("writing report.md")?;
    crate::emit(&markdown)?;
    Ok(report)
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
    };
    if let Some((k, n)) = args.shard {
        let indices: Vec<u64> = (0..runs).filter(|i| i % n == k).collect();
        let rows = run_all(&spec, &runner, &indices, args.jobs)?;
        return write_lines(&mut std::io::stdout().lock(), &rows);
    }
    std::fs::create_dir_all(&out).with_context(|| format!("cannot create {}", out.display()))?;
    let rows = match &args.report_from {
        Some(path) => read_lines(path)?,
        None => {
            let started = std::time::Instant::now();
            let indices: Vec<u64> = (0..runs).collect();
            let rows = run_all(&spec, &runner, &indices, args.jobs)?;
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
    let report = write_report(&spec, &args.spec, &rows, &out)?;
    eprintln!("report in {}", out.join("report.md").display());
    if !report.errors.is_empty() {
        return Err(anyhow!(
            "{} runs failed (listed in the report)",
            report.errors.len()
        ));
    }
    Ok(())
}
