//! `slipstream eval`: the scenario suite through the real multi-process stack, in parallel
//! runs, with the paper's tables and figures as a report.

use crate::replay::variants;
use anyhow::{anyhow, bail, Context, Result};
use indicatif::{ProgressBar, ProgressStyle};
use serde::Serialize;
use slipstream_replay::plot;
use slipstream_schemas::{LoopMode, VariantCode};
use slipstream_services::{LaunchError, LaunchOptions, Mode, RunSpec};
use std::fmt::Write as _;
use std::path::{Path, PathBuf};
use std::sync::atomic::{AtomicBool, Ordering};

/// The learning card of the shipped models (Table 3).
const SHIPPED_CARD: &str = include_str!("../models/card.json");

#[derive(clap::Args)]
pub struct EvalArgs {
    /// Closed loop (Table 5: RMSE, distance, time) or open loop (Table 4: RMSE).
    #[arg(long = "loop", value_enum, default_value_t = LoopMode::Closed)]
    loop_mode: LoopMode,
    /// Scenarios, comma separated (default: the whole suite of `slipstream scenarios`).
    #[arg(long, value_delimiter = ',')]
    scenarios: Vec<String>,
    /// Variants, comma separated (default: gt,fixed,rls,rls-cd,mlp-s,mlp-d,kal,mlp-cl in
    /// closed loop, rls,rls-cd,mlp-s,mlp-d,kal,mlp-cl in open loop).
    #[arg(long, value_enum, value_delimiter = ',')]
    estimators: Vec<VariantCode>,
    /// Where the recordings, report.json, report.md and plots/ go.
    #[arg(long, value_name = "DIR")]
    out: Option<PathBuf>,
    /// Runs at a time (default: one per core).
    #[arg(long, default_value_t = 0)]
    jobs: usize,
    /// Folder with mlp-s.safetensors, mlp-d.safetensors (and card.json); the shipped models
    /// by default.
    #[arg(long, value_name = "DIR")]
    models: Option<PathBuf>,
    /// Feed the learned variants their window sorted by slip.
    #[arg(long)]
    sort_window: bool,
}

/// One run of the evaluation, as `report.json` lists it.
#[derive(Debug, Clone, Serialize)]
pub struct EvalRow {
    pub scenario: String,
    pub estimator: String,
    pub rmse: f64,
    pub stop_distance_m: f64,
    pub stop_time_s: f64,
    pub stopped: bool,
    pub wheel_locked: bool,
    pub ticks: u64,
    /// The run's recording, relative to the report.
    pub mcap: String,
}

#[derive(Debug, Serialize)]
struct RunError {
    scenario: String,
    estimator: String,
    error: String,
}

#[derive(Debug, Serialize)]
struct Report {
    #[serde(rename = "loop")]
    loop_mode: String,
    scenarios: Vec<String>,
    estimators: Vec<String>,
    rows: Vec<EvalRow>,
    errors: Vec<RunError>,
    /// The learning table of the models used (Table 3).
    learning: serde_json::Value,
    /// The paper's claims, checked on these rows.
    comparisons: Vec<Comparison>,
    wall_s: f64,
}

/// One of the paper's claims, counted over scenarios.
#[derive(Debug, Serialize)]
struct Comparison {
    claim: String,
    holds_in: usize,
    of: usize,
    target: usize,
    /// Scenarios where it does not hold.
    exceptions: Vec<String>,
}

fn default_variants(loop_mode: LoopMode) -> Vec<VariantCode> {
    use VariantCode::*;
    match loop_mode {
        LoopMode::Closed => vec![Gt, Fixed, Rls, RlsCd, MlpS, MlpD, Kal, MlpCl],
        LoopMode::Open => vec![Rls, RlsCd, MlpS, MlpD, Kal, MlpCl],
    }
}

/// The suite's scenarios, or the ones named (each checked to load).
fn scenarios(args: &EvalArgs) -> Result<Vec<String>> {
    let scenarios: Vec<String> = if args.scenarios.is_empty() {
        slipstream_scenarios::SUITE
            .iter()
            .map(|s| s.to_string())
            .collect()
    } else {
        args.scenarios.iter().map(|s| s.trim().to_owned()).collect()
    };
    for s in &scenarios {
        slipstream_scenarios::load(s).with_context(|| format!("scenario `{s}`"))?;
    }
    Ok(scenarios)
}

/// The report's folder and its `mcap/` and `plots/`, created.
fn output_dirs(args: &EvalArgs) -> Result<(PathBuf, PathBuf, PathBuf)> {
    let out = args
        .out
        .clone()
        .unwrap_or_else(|| PathBuf::from(format!("runs/eval-{}", args.loop_mode.name())));
    let recordings = out.join("mcap");
    let plots = out.join("plots");
    for dir in [&out, &recordings, &plots] {
        std::fs::create_dir_all(dir).with_context(|| format!("cannot create {}", dir.display()))?;
    }
    Ok((out, recordings, plots))
}

pub fn run(args: EvalArgs) -> Result<()> {
    let loop_mode = args.loop_mode;
    let scenarios = scenarios(&args)?;
    let variants = if args.estimators.is_empty() {
        default_variants(loop_mode)
    } else {
        variants(&args.estimators)?
    };
    let (out, recordings, plots) = output_dirs(&args)?;
    let learning = learning_card(args.models.as_deref())?;

    let jobs: Vec<(String, VariantCode)> = scenarios
        .iter()
        .flat_map(|s| variants.iter().map(move |v| (s.clone(), *v)))
        .collect();
    let threads = if args.jobs == 0 {
        std::thread::available_parallelism().map_or(1, |n| n.get())
    } else {
        args.jobs
    }
    .min(jobs.len());
    let bar = ProgressBar::new(jobs.len() as u64);
    bar.set_style(
        ProgressStyle::with_template("{elapsed_precise} [{bar:32}] {pos}/{len} runs {msg}")
            .unwrap_or_else(|_| ProgressStyle::default_bar())
            .progress_chars("=> "),
    );
    let started = std::time::Instant::now();
    let stop = AtomicBool::new(false);
    let pool = rayon::ThreadPoolBuilder::new()
        .num_threads(threads)
        .build()
        .context("starting the evaluation's threads")?;
    // In job order; each run on whichever thread is free. After an interruption the runs not
    // yet started are skipped.
    let results: Vec<Option<Result<EvalRow, String>>> = pool.install(|| {
        use rayon::prelude::*;
        jobs.par_iter()
            .map(|(scenario, variant)| {
                if stop.load(Ordering::Relaxed) {
                    return None;
                }
                let result = one_run(scenario, *variant, loop_mode, &args, &recordings, &out);
                if let Err(e) = &result {
                    bar.println(format!("error: {scenario}/{}: {e:#}", variant.name()));
                    if e.downcast_ref::<LaunchError>()
                        .is_some_and(|e| matches!(e, LaunchError::Interrupted))
                    {
                        stop.store(true, Ordering::Relaxed);
                    }
                }
                bar.set_message(format!("{scenario}/{}", variant.name()));
                bar.inc(1);
                Some(result.map_err(|e| format!("{e:#}")))
            })
            .collect()
    });
    bar.finish_and_clear();
    let (mut rows, mut errors) = (Vec::new(), Vec::new());
    for (i, result) in results.into_iter().enumerate() {
        match result {
            None => {}
            Some(Ok(row)) => rows.push(row),
            Some(Err(error)) => errors.push(RunError {
                scenario: jobs[i].0.clone(),
                estimator: jobs[i].1.name().to_owned(),
                error,
            }),
        }
    }
    if stop.load(Ordering::Relaxed) {
        bail!("interrupted after {} of {} runs", rows.len(), jobs.len());
    }

    let report = Report {
        loop_mode: loop_mode.name().to_owned(),
        comparisons: comparisons(&rows, &scenarios, loop_mode),
        scenarios,
        estimators: variants.iter().map(|v| v.name().to_owned()).collect(),
        rows,
        errors,
        learning,
        wall_s: started.elapsed().as_secs_f64(),
    };
    write_report(&report, &out, &plots)?;
    eprintln!(
        "{} runs in {:.1} s; report in {}",
        report.rows.len(),
        report.wall_s,
        out.join("report.md").display()
    );
    if !report.errors.is_empty() {
        bail!("{} of {} runs failed", report.errors.len(), jobs.len());
    }
    Ok(())
}

/// `report.json`, the figures and `report.md`, which also goes to stdout.
fn write_report(report: &Report, out: &Path, plots: &Path) -> Result<()> {
    std::fs::write(
        out.join("report.json"),
        serde_json::to_string_pretty(report)? + "\n",
    )
    .context("writing report.json")?;
    let figures = figures(report, out, plots);
    let markdown = markdown(report, &figures);
    std::fs::write(out.join("report.md"), &markdown).context("writing report.md")?;
    crate::emit(&markdown)
}

fn one_run(
    scenario: &str,
    variant: VariantCode,
    loop_mode: LoopMode,
    args: &EvalArgs,
    recordings: &Path,
    out: &Path,
) -> Result<EvalRow> {
    let mut spec = RunSpec::new(scenario, variant);
    spec.loop_mode = Some(loop_mode);
    spec.models = args.models.clone();
    spec.sort_window = args.sort_window;
    let stem = Path::new(scenario)
        .file_stem()
        .map_or_else(|| scenario.to_owned(), |s| s.to_string_lossy().into_owned());
    let mcap = recordings.join(format!("{stem}-{}.mcap", variant.name()));
    let options = LaunchOptions {
        mode: Mode::Lockstep,
        record: Some(mcap.clone()),
        ..LaunchOptions::default()
    };
    let summary = slipstream_services::launch(&spec, options)?;
    let run = summary.run;
    Ok(EvalRow {
        scenario: run.scenario,
        estimator: run.estimator.name().to_owned(),
        rmse: run.rmse,
        stop_distance_m: run.stop_distance_m,
        stop_time_s: run.stop_time_s,
        stopped: run.stopped,
        wheel_locked: run.wheel_locked,
        ticks: run.ticks,
        mcap: mcap
            .strip_prefix(out)
            .unwrap_or(&mcap)
            .display()
            .to_string(),
    })
}

/// The learning table of `card.json`: the models folder's, else the shipped one.
fn learning_card(models: Option<&Path>) -> Result<serde_json::Value> {
    let text = match models.map(|d| d.join("card.json")).filter(|p| p.is_file()) {
        Some(path) => std::fs::read_to_string(&path)
            .with_context(|| format!("cannot read {}", path.display()))?,
        None => SHIPPED_CARD.to_owned(),
    };
    let card: serde_json::Value = serde_json::from_str(&text).context("reading card.json")?;
    card.get("learning")
        .cloned()
        .ok_or_else(|| anyhow!("card.json has no `learning` table"))
}

fn row<'a>(rows: &'a [EvalRow], scenario: &str, estimator: &str) -> Option<&'a EvalRow> {
    rows.iter()
        .find(|r| r.scenario == scenario && r.estimator == estimator)
}

impl Report {
    /// The run of `estimator` on `scenario`, if it succeeded.
    fn run(&self, scenario: &str, estimator: &str) -> Option<&EvalRow> {
        row(&self.rows, scenario, estimator)
    }
}

/// The paper's claims (issue targets) where the variants they speak of were run.
fn comparisons(rows: &[EvalRow], scenarios: &[String], loop_mode: LoopMode) -> Vec<Comparison> {
    use VariantCode::*;
    let mut out = Vec::new();
    let mut claim = |text: &str, target: usize, holds: &dyn Fn(&str) -> Option<bool>| {
        let judged: Vec<(&String, bool)> = scenarios
            .iter()
            .filter_map(|s| holds(s).map(|h| (s, h)))
            .collect();
        if judged.is_empty() {
            return;
        }
        out.push(Comparison {
            claim: text.to_owned(),
            holds_in: judged.iter().filter(|(_, h)| *h).count(),
            of: judged.len(),
            target: target.min(judged.len()),
            exceptions: judged
                .iter()
                .filter(|(_, h)| !*h)
                .map(|(s, _)| (*s).clone())
                .collect(),
        });
    };
    let n = scenarios.len();
    let scaled = |of_17: usize| (of_17 * n).div_ceil(17);
    claim(
        "kal has a lower RMSE than mlp-s and mlp-d",
        scaled(12),
        &|s| {
            let (k, a, b) = (
                row(rows, s, Kal.name())?,
                row(rows, s, MlpS.name())?,
                row(rows, s, MlpD.name())?,
            );
            Some(k.rmse < a.rmse && k.rmse < b.rmse)
        },
    );
    if loop_mode == LoopMode::Closed {
        for v in [MlpS, MlpD, Kal] {
            claim(
                &format!("{} stops shorter than rls", v.name()),
                scaled(14),
                &|s| {
                    Some(
                        row(rows, s, v.name())?.stop_distance_m
                            < row(rows, s, Rls.name())?.stop_distance_m,
                    )
                },
            );
        }
        claim("kal stops within 5 % of gt", n, &|s| {
            let (k, g) = (row(rows, s, Kal.name())?, row(rows, s, Gt.name())?);
            Some(k.stop_distance_m <= 1.05 * g.stop_distance_m)
        });
        // The paper's conclusion, for the learned variant beyond the paper.
        claim("mlp-cl stops shorter than rls and fixed", n, &|s| {
            let d = row(rows, s, MlpCl.name())?.stop_distance_m;
            Some(
                d < row(rows, s, Rls.name())?.stop_distance_m
                    && d < row(rows, s, Fixed.name())?.stop_distance_m,
            )
        });
        claim("mlp-cl stops within 5 % of gt", n, &|s| {
            let (m, g) = (row(rows, s, MlpCl.name())?, row(rows, s, Gt.name())?);
            Some(m.stop_distance_m <= 1.05 * g.stop_distance_m)
        });
        claim("rls-cd (recommended) stops within 2 % of gt", n, &|s| {
            let (r, g) = (row(rows, s, RlsCd.name())?, row(rows, s, Gt.name())?);
            Some(r.stop_distance_m <= 1.02 * g.stop_distance_m)
        });
    }
    out
}

/// Draws the report's figures; returns (caption, file relative to the report) per figure.
fn figures(report: &Report, out: &Path, plots: &Path) -> Vec<(String, String)> {
    let mut figures = Vec::new();
    let mut add = |caption: String, path: PathBuf, result: Result<()>| match result {
        Ok(()) => figures.push((
            caption,
            path.strip_prefix(out)
                .unwrap_or(&path)
                .display()
                .to_string(),
        )),
        Err(e) => eprintln!("warning: {}: {e:#}", path.display()),
    };
    let groups = report.scenarios.clone();
    let series = |value: fn(&EvalRow) -> f64| -> Vec<(&str, Vec<f64>)> {
        report
            .estimators
            .iter()
            .map(|v| {
                let values = groups
                    .iter()
                    .map(|s| report.run(s, v).map_or(f64::NAN, value))
                    .collect();
                (v.as_str(), values)
            })
            .collect()
    };
    if report.loop_mode == "closed" {
        let path = plots.join("stop-distance.svg");
        let result = plot::grouped_bars(
            &path,
            "Stopping distance per scenario and estimator",
            "distance [m]",
            &groups,
            &series(|r| r.stop_distance_m),
        );
        add("Stopping distance".to_owned(), path, result);
        // The same as excess over gt: snow's 1,700 m no longer hides 10 % on dry.
        let excess: Vec<(&str, Vec<f64>)> = report
            .estimators
            .iter()
            .filter(|v| v.as_str() != "gt")
            .map(|v| {
                let values = groups
                    .iter()
                    .map(|s| match (report.run(s, v), report.run(s, "gt")) {
                        (Some(r), Some(gt)) => {
                            100.0 * (r.stop_distance_m / gt.stop_distance_m - 1.0)
                        }
                        _ => f64::NAN,
                    })
                    .collect();
                (v.as_str(), values)
            })
            .collect();
        let path = plots.join("stop-distance-vs-gt.svg");
        let result = plot::grouped_bars(
            &path,
            "Stopping distance beyond gt's, per scenario and estimator",
            "distance / gt − 1 [%]",
            &groups,
            &excess,
        );
        add("Stopping distance against gt".to_owned(), path, result);
    }
    let path = plots.join("rmse.svg");
    let result = plot::grouped_bars(
        &path,
        "RMSE of λ̂* per scenario and estimator",
        "RMSE of λ̂*",
        &groups,
        &series(|r| r.rmse),
    );
    add("RMSE of λ̂*".to_owned(), path, result);

    // Time responses (paper Fig. 5 and 7): each scenario's λ* and every variant's λ̂* and σ,
    // from the recordings.
    for scenario in &report.scenarios {
        let runs: Vec<&EvalRow> = report
            .rows
            .iter()
            .filter(|r| &r.scenario == scenario)
            .collect();
        let mut recordings = Vec::new();
        for r in &runs {
            match slipstream_replay::read(&out.join(&r.mcap)) {
                Ok(rec) => recordings.push((r.estimator.as_str(), rec)),
                Err(e) => eprintln!("warning: {e}"),
            }
        }
        // λ* of the longest run, which covers the others' time: where the surfaces change by
        // position, the change comes at a different time in each run.
        let Some((_, longest)) = recordings
            .iter()
            .max_by_key(|(_, rec)| rec.measurements.len())
        else {
            continue;
        };
        let lines: Vec<plot::Line<'_>> = recordings
            .iter()
            .map(|(name, rec)| plot::Line::of_estimates(name, &rec.estimates))
            .collect();
        let stem = Path::new(scenario)
            .file_stem()
            .map_or_else(|| scenario.clone(), |s| s.to_string_lossy().into_owned());
        let path = plots.join(format!("{stem}.svg"));
        let result = plot::time_response(
            &path,
            &format!("{scenario} ({} loop): λ*, λ̂* and σ", report.loop_mode),
            &longest.times_s(),
            &longest.optimal_slip,
            &lines,
        );
        add(format!("Time response, {scenario}"), path, result);

        // The pairs each variant was fed (the learned ones' delay line takes one every 5 ms),
        // over the scenario's true curves: why a variant found the peak or did not.
        let pairs: Vec<plot::Pairs<'_>> = recordings
            .iter()
            .map(|(name, rec)| plot::Pairs::of_estimates(name, &rec.estimates, 5))
            .collect();
        let path = plots.join(format!("{stem}-windows.svg"));
        let result = plot::windows(
            &path,
            &format!("{scenario} ({} loop): the (λ̂, μ̂) pairs each estimator was fed, over the true curves", report.loop_mode),
            &true_curves(scenario),
            &pairs,
        );
        add(format!("Pairs fed, {scenario}"), path, result);
    }
    figures
}

/// The friction curves of a scenario's surfaces on λ ∈ [0, 0.6], labelled, each once.
fn true_curves(scenario: &str) -> Vec<(String, Vec<(f64, f64)>)> {
    let Ok(scenario) = slipstream_scenarios::load(scenario) else {
        return Vec::new();
    };
    let mut curves: Vec<(String, Vec<(f64, f64)>)> = Vec::new();
    let mut seen = Vec::new();
    for segment in scenario.runway.segments() {
        if seen.contains(&segment.friction) {
            continue;
        }
        seen.push(segment.friction);
        let points = (0..=120)
            .map(|i| {
                let slip = i as f64 * 0.005;
                (slip, segment.friction.mu(slip))
            })
            .collect();
        curves.push((segment.surface.name().to_owned(), points));
    }
    curves
}

fn markdown(report: &Report, figures: &[(String, String)]) -> String {
    let mut md = String::new();
    let _ = writeln!(
        md,
        "# slipstream evaluation — {} loop\n\n{} scenarios × {} estimators through the \
         multi-process stack (lockstep), {} runs in {:.1} s.\n",
        report.loop_mode,
        report.scenarios.len(),
        report.estimators.len(),
        report.rows.len(),
        report.wall_s
    );
    // Table 3: learning.
    let _ = writeln!(md, "## Learning (Table 3): RMSE of λ* on the windows\n");
    let _ = writeln!(
        md,
        "| network | train | validation | test | dry | wet | snow |"
    );
    let _ = writeln!(md, "|---|---|---|---|---|---|---|");
    for n in report.learning.as_array().into_iter().flatten() {
        let f = |k: &str| {
            n.get(k)
                .and_then(|v| v.as_f64())
                .map_or("–".to_owned(), |v| format!("{v:.4}"))
        };
        let _ = writeln!(
            md,
            "| {} | {} | {} | {} | {} | {} | {} |",
            n.get("network").and_then(|v| v.as_str()).unwrap_or("?"),
            f("train"),
            f("validation"),
            f("test"),
            f("dry"),
            f("wet"),
            f("snow")
        );
    }
    let mut table = |title: &str, value: fn(&EvalRow) -> f64, digits: usize| {
        let _ = writeln!(md, "\n## {title}\n");
        let _ = writeln!(md, "| scenario | {} |", report.estimators.join(" | "));
        let _ = writeln!(md, "|---|{}", "---|".repeat(report.estimators.len()));
        for s in &report.scenarios {
            let values: Vec<Option<f64>> = report
                .estimators
                .iter()
                .map(|v| report.run(s, v).map(value))
                .collect();
            // The lowest of the learned and baseline variants in bold (gt is the reference,
            // not a rival).
            let best = values
                .iter()
                .zip(&report.estimators)
                .filter(|(_, v)| *v != "gt")
                .filter_map(|(x, _)| *x)
                .reduce(f64::min);
            let cells: Vec<String> = values
                .iter()
                .zip(&report.estimators)
                .map(|(x, v)| match x {
                    None => "–".to_owned(),
                    Some(x) if v != "gt" && Some(*x) == best => format!("**{x:.digits$}**"),
                    Some(x) => format!("{x:.digits$}"),
                })
                .collect();
            let _ = writeln!(md, "| {s} | {} |", cells.join(" | "));
        }
    };
    let number = if report.loop_mode == "closed" { 5 } else { 4 };
    table(
        &format!("RMSE of λ̂* against λ* (Table {number})"),
        |r| r.rmse,
        4,
    );
    if report.loop_mode == "closed" {
        table("Stopping distance [m] (Table 5)", |r| r.stop_distance_m, 1);
        table("Stopping time [s] (Table 5)", |r| r.stop_time_s, 2);
    }
    if !report.comparisons.is_empty() {
        let _ = writeln!(md, "\n## Against the paper's claims\n");
        let _ = writeln!(md, "| claim | holds in | target | exceptions |");
        let _ = writeln!(md, "|---|---|---|---|");
        for c in &report.comparisons {
            let _ = writeln!(
                md,
                "| {} | {} of {} {} | ≥ {} | {} |",
                c.claim,
                c.holds_in,
                c.of,
                if c.holds_in >= c.target { "✔" } else { "✘" },
                c.target,
                c.exceptions.join(", ")
            );
        }
    }
    if !report.errors.is_empty() {
        let _ = writeln!(md, "\n## Failed runs\n");
        for e in &report.errors {
            let _ = writeln!(md, "- {}/{}: {}", e.scenario, e.estimator, e.error);
        }
    }
    if !figures.is_empty() {
        let _ = writeln!(md, "\n## Figures\n");
        for (caption, path) in figures {
            let _ = writeln!(md, "![{caption}]({path})\n");
        }
    }
    md
}
