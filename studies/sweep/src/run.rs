//! Running a sweep: each drawn run through every estimator, in-process or through the stack,
//! on all cores, into [`Row`]s; the rows as JSON lines; the report written from them.

use crate::{Report, Row, Spec};
use anyhow::{anyhow, Context, Result};
use slipstream_estimator::EstimatorConfig;
use slipstream_run::Mode;
use slipstream_run::RunSpec;
use slipstream_schemas::VariantCode;
use slipstream_services::LaunchOptions;
use slipstream_sim::RunConfig;
use std::io::{BufRead, Write};
use std::path::{Path, PathBuf};

/// The estimators a run goes through: the spec's, with `gt` (the ratios' reference) first if
/// the spec leaves it out.
pub fn estimators(spec: &Spec) -> Vec<VariantCode> {
    let mut list = spec.estimators.clone();
    if !list.contains(&VariantCode::Gt) {
        list.insert(0, VariantCode::Gt);
    }
    list
}

/// How the runs of a sweep are carried out.
#[derive(Debug, Clone)]
pub struct Runner {
    /// Through the multi-process stack (lockstep) instead of the in-process loop.
    pub stack: bool,
    /// With `stack`: keep each run's recording under `out/mcap/`.
    pub record: bool,
    /// The sweep's folder (the stack's scenario files and recordings go under it).
    pub out: PathBuf,
    /// Runs at a time (0: one per core).
    pub jobs: usize,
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

/// Runs `indices` of `spec` with a progress bar; rows in run order.
pub fn run_all(spec: &Spec, runner: &Runner, indices: &[u64]) -> Result<Vec<Row>> {
    let variants = estimators(spec);
    let bar =
        slipstream_report::progress_bar(indices.len() as u64, "{pos}/{len} runs ({eta} left)");
    let pool = rayon::ThreadPoolBuilder::new()
        .num_threads(runner.jobs)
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
                if bar.is_hidden() && (n.is_multiple_of(tenth) || n == indices.len()) {
                    eprintln!("sweep {}: {n}/{} runs", spec.name, indices.len());
                }
                rows
            })
            .collect()
    });
    bar.finish_and_clear();
    Ok(per_run.into_iter().flatten().collect())
}

/// Rows as JSON lines.
pub fn write_lines(out: &mut impl Write, rows: &[Row]) -> Result<()> {
    for row in rows {
        serde_json::to_writer(&mut *out, row)?;
        out.write_all(b"\n")?;
    }
    out.flush()?;
    Ok(())
}

/// Rows from a JSON-lines file; a bad line is named by its number.
pub fn read_lines(path: &Path) -> Result<Vec<Row>> {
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

/// The ratio to `gt` up to which plots/ratio.svg draws a second, zoomed panel: a tenth beyond
/// `gt`, where the variants worth comparing differ.
const RATIO_ZOOM: f64 = 1.1;

/// plots/ratio.svg: each estimator's stop-distance ratios to `gt`, cumulative; its caption
/// and path for the report, or `None` (with a warning) where it could not be drawn.
fn ratio_figure(
    plots: &Path,
    name: &str,
    order: &[String],
    rows: &[Row],
) -> Option<(&'static str, &'static str)> {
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
    slipstream_report::plot::cumulative(
        &plots.join("ratio.svg"),
        &format!("sweep {name}: stopping distance / gt's"),
        "stop-distance ratio to gt",
        &series,
        Some(RATIO_ZOOM),
    )
    .map(|()| ("ratio to gt, cumulative", "plots/ratio.svg"))
    .map_err(|e| eprintln!("warning: no figure: {e:#}"))
    .ok()
}

/// plots/locks.svg: per estimator, the runs whose wheel locked at all, over 100 ms, over 1 s.
fn lock_figure(plots: &Path, name: &str, report: &Report) -> Option<(&'static str, &'static str)> {
    let groups: Vec<String> = report
        .estimators
        .iter()
        .map(|s| s.estimator.clone())
        .collect();
    let count = |f: fn(&crate::report::EstimatorStats) -> usize| -> Vec<f64> {
        report.estimators.iter().map(|s| f(s) as f64).collect()
    };
    let locks = [
        ("runs locked at all", count(|s| s.wheel_locks)),
        ("locked > 100 ms", count(|s| s.runs_locked_over_100ms)),
        ("locked > 1 s", count(|s| s.runs_locked_over_1s)),
    ];
    slipstream_report::plot::grouped_bars(
        &plots.join("locks.svg"),
        &format!("sweep {name}: runs whose wheel locked"),
        "runs",
        &groups,
        &locks,
    )
    .map(|()| ("runs whose wheel locked", "plots/locks.svg"))
    .map_err(|e| eprintln!("warning: no figure: {e:#}"))
    .ok()
}

/// report.json, report.md and plots/ (ratio.svg, locks.svg) in `out`; the report and its
/// Markdown.
pub fn write_report(
    spec: &Spec,
    spec_path: &Path,
    rows: &[Row],
    out: &Path,
) -> Result<(Report, String)> {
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
    let figure = ratio_figure(&plots, &spec.name, &order, rows);
    let lock_figure = lock_figure(&plots, &spec.name, &report);
    let figures: Vec<(&str, &str)> = [figure, lock_figure].into_iter().flatten().collect();
    let markdown = report.markdown(&spec_path.display().to_string(), &figures);
    std::fs::write(out.join("report.md"), &markdown).context("writing report.md")?;
    Ok((report, markdown))
}
