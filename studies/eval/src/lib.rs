//! The evaluation study: the scenario suite through the real multi-process stack, in parallel
//! runs, with the paper's tables (Tables 3–5), its claims checked, and figures, as a report
//! (`report.json`, `report.md`, `plots/`). `slipstream eval` is its command line.

mod figures;
mod markdown;

use anyhow::{anyhow, bail, Context, Result};
use serde::Serialize;
use slipstream_run::Mode;
use slipstream_run::RunSpec;
use slipstream_schemas::{LoopMode, VariantCode};
use slipstream_services::{LaunchError, LaunchOptions};
use std::path::{Path, PathBuf};
use std::sync::atomic::{AtomicBool, Ordering};

/// The learning card of the shipped models (Table 3).
const SHIPPED_CARD: &str = include_str!("../../../models/card.json");

/// What to evaluate, and where the report goes.
#[derive(Debug, Clone)]
pub struct EvalOptions {
    /// Closed loop (Table 5: RMSE, distance, time) or open loop (Table 4: RMSE).
    pub loop_mode: LoopMode,
    /// Scenario names or files; the whole suite when empty.
    pub scenarios: Vec<String>,
    /// Variants (repeats dropped); [`default_variants`] when empty.
    pub estimators: Vec<VariantCode>,
    /// Where the recordings, report.json, report.md and plots/ go (default `runs/eval-LOOP`).
    pub out: Option<PathBuf>,
    /// Runs at a time (0: one per core).
    pub jobs: usize,
    /// Folder of the learned variants' weights (and card.json); the shipped models when unset.
    pub models: Option<PathBuf>,
    /// Feed the learned variants their window sorted by slip.
    pub sort_window: bool,
    /// Another folder of networks (someone else's, say the paper's authors'): every learned
    /// variant also runs on its weights, as `VARIANT@NAME` (NAME the folder's name).
    pub compare_models: Option<PathBuf>,
}

/// One run to make: a scenario, a variant, and the weights it runs on.
#[derive(Debug, Clone)]
struct Job {
    scenario: String,
    variant: VariantCode,
    /// `--models` of the run.
    models: Option<PathBuf>,
    /// The estimator's name in the report: the variant's, or `VARIANT@NAME` on compared weights.
    label: String,
}

/// A finished evaluation: the report (as written to `report.json`), its Markdown (as written
/// to `report.md`) and its folder.
#[derive(Debug)]
pub struct Evaluation {
    pub report: Report,
    pub markdown: String,
    pub out: PathBuf,
    /// Runs asked for; `report.errors` holds those that failed.
    pub runs: usize,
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
    /// Ticks (ms) the wheel was locked, and the longest lock.
    pub locked_ticks: u64,
    pub longest_lock_ticks: u64,
    /// Releases of the anti-lock guard.
    pub releases: u64,
    pub ticks: u64,
    /// The run's recording, relative to the report.
    pub mcap: String,
}

/// A run that failed, and why.
#[derive(Debug, Serialize)]
pub struct RunError {
    pub scenario: String,
    pub estimator: String,
    pub error: String,
}

/// `report.json`.
#[derive(Debug, Serialize)]
pub struct Report {
    #[serde(rename = "loop")]
    pub loop_mode: String,
    pub scenarios: Vec<String>,
    pub estimators: Vec<String>,
    pub rows: Vec<EvalRow>,
    pub errors: Vec<RunError>,
    /// The learning table of the models used (Table 3).
    pub learning: serde_json::Value,
    /// The paper's claims, checked on these rows.
    pub comparisons: Vec<Comparison>,
    pub wall_s: f64,
}

/// One of the paper's claims, counted over scenarios.
#[derive(Debug, Serialize)]
pub struct Comparison {
    pub claim: String,
    pub holds_in: usize,
    pub of: usize,
    pub target: usize,
    /// Scenarios where it does not hold.
    pub exceptions: Vec<String>,
}

/// The variants evaluated when none are named.
pub fn default_variants(loop_mode: LoopMode) -> Vec<VariantCode> {
    use VariantCode::*;
    match loop_mode {
        LoopMode::Closed => vec![
            Gt, Oracle, Fixed, Rls, RlsCd, MlpS, MlpD, Kal, MlpCl, Fuse, Esc, MlpR,
        ],
        LoopMode::Open => vec![Rls, RlsCd, MlpS, MlpD, Kal, MlpCl, Fuse, MlpR],
    }
}

/// The suite's scenarios, or the ones named (each checked to load).
fn scenarios(args: &EvalOptions) -> Result<Vec<String>> {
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
fn output_dirs(args: &EvalOptions) -> Result<(PathBuf, PathBuf, PathBuf)> {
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

/// The estimators asked for, each once in the order given, or the loop's defaults.
fn variants(args: &EvalOptions) -> Vec<VariantCode> {
    let mut variants = VariantCode::each_once(&args.estimators);
    if variants.is_empty() {
        variants = default_variants(args.loop_mode);
    }
    variants
}

/// Every scenario × variant, then every scenario × learned variant on the compared weights
/// (checked first: a folder that cannot run is refused with its problems); and the estimators'
/// names in the report's order.
fn jobs(
    args: &EvalOptions,
    scenarios: &[String],
    variants: &[VariantCode],
) -> Result<(Vec<Job>, Vec<String>)> {
    let mut sets: Vec<(VariantCode, Option<PathBuf>, String)> = variants
        .iter()
        .map(|v| (*v, args.models.clone(), v.name().to_owned()))
        .collect();
    if let Some(dir) = &args.compare_models {
        use slipstream_estimator::learned::check::{check_dir, kinds_of};
        use slipstream_estimator::learned::NetworkKind;
        let name = dir.file_name().map_or_else(
            || "compared".to_owned(),
            |n| n.to_string_lossy().into_owned(),
        );
        let learned: Vec<VariantCode> = variants
            .iter()
            .copied()
            .filter(|v| NetworkKind::of(*v).is_some())
            .collect();
        let problems: Vec<String> = check_dir(dir, &kinds_of(&learned))
            .into_iter()
            .flat_map(|c| {
                c.problems
                    .into_iter()
                    .map(move |p| format!("{}: {p}", c.file.display()))
            })
            .collect();
        if !problems.is_empty() {
            bail!(
                "--compare-models {}: {} (see `slipstream models check`, or name fewer --estimators)",
                dir.display(),
                problems.join("; ")
            );
        }
        for v in learned {
            sets.push((v, Some(dir.clone()), format!("{}@{name}", v.name())));
        }
    }
    let jobs = scenarios
        .iter()
        .flat_map(|s| {
            sets.iter().map(move |(variant, models, label)| Job {
                scenario: s.clone(),
                variant: *variant,
                models: models.clone(),
                label: label.clone(),
            })
        })
        .collect();
    Ok((jobs, sets.into_iter().map(|(_, _, label)| label).collect()))
}

/// Runs the evaluation with a progress bar and writes its report; a run that fails is listed
/// in the report's errors, an interruption (Ctrl-C) ends it with an error.
pub fn run(args: &EvalOptions) -> Result<Evaluation> {
    let loop_mode = args.loop_mode;
    let scenarios = scenarios(args)?;
    let variants = variants(args);
    let (out, recordings, plots) = output_dirs(args)?;
    let learning = learning_card(args.models.as_deref())?;

    let (jobs, labels) = jobs(args, &scenarios, &variants)?;
    let bar = slipstream_report::progress_bar(jobs.len() as u64, "{pos}/{len} runs {msg}");
    let started = std::time::Instant::now();
    let stop = AtomicBool::new(false);
    let pool = rayon::ThreadPoolBuilder::new()
        .num_threads(args.jobs)
        .build()
        .context("starting the evaluation's threads")?;
    // In job order; each run on whichever thread is free. After an interruption the runs not
    // yet started are skipped.
    let results: Vec<Option<Result<EvalRow, String>>> = pool.install(|| {
        use rayon::prelude::*;
        jobs.par_iter()
            .map(|job| {
                if stop.load(Ordering::Relaxed) {
                    return None;
                }
                let result = one_run(job, loop_mode, args, &recordings, &out);
                let what = format!("{}/{}", job.scenario, job.label);
                if let Err(e) = &result {
                    bar.println(format!("error: {what}: {e:#}"));
                    if e.downcast_ref::<LaunchError>()
                        .is_some_and(|e| matches!(e, LaunchError::Interrupted))
                    {
                        stop.store(true, Ordering::Relaxed);
                    }
                }
                bar.set_message(what);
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
                scenario: jobs[i].scenario.clone(),
                estimator: jobs[i].label.clone(),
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
        estimators: labels,
        rows,
        errors,
        learning,
        wall_s: started.elapsed().as_secs_f64(),
    };
    let markdown = write_report(&report, &out, &plots)?;
    Ok(Evaluation {
        report,
        markdown,
        out,
        runs: jobs.len(),
    })
}

/// `report.json`, the figures and `report.md`; the Markdown.
fn write_report(report: &Report, out: &Path, plots: &Path) -> Result<String> {
    std::fs::write(
        out.join("report.json"),
        serde_json::to_string_pretty(report)? + "\n",
    )
    .context("writing report.json")?;
    let figures = figures::draw(report, out, plots);
    let markdown = markdown::report(report, &figures);
    std::fs::write(out.join("report.md"), &markdown).context("writing report.md")?;
    Ok(markdown)
}

fn one_run(
    job: &Job,
    loop_mode: LoopMode,
    args: &EvalOptions,
    recordings: &Path,
    out: &Path,
) -> Result<EvalRow> {
    let scenario = job.scenario.as_str();
    let mut spec = RunSpec::new(scenario, job.variant);
    spec.loop_mode = Some(loop_mode);
    spec.models = job.models.clone();
    spec.sort_window = args.sort_window;
    let stem = Path::new(scenario)
        .file_stem()
        .map_or_else(|| scenario.to_owned(), |s| s.to_string_lossy().into_owned());
    let file_label: String = job
        .label
        .chars()
        .map(|c| {
            if c.is_alphanumeric() || c == '-' || c == '_' {
                c
            } else {
                '-'
            }
        })
        .collect();
    let mcap = recordings.join(format!("{stem}-{file_label}.mcap"));
    let options = LaunchOptions {
        mode: Mode::Lockstep,
        record: Some(mcap.clone()),
        ..LaunchOptions::default()
    };
    let summary = slipstream_services::launch(&spec, options)?;
    let run = summary.run;
    Ok(EvalRow {
        scenario: run.scenario,
        estimator: job.label.clone(),
        rmse: run.rmse,
        stop_distance_m: run.stop_distance_m,
        stop_time_s: run.stop_time_s,
        stopped: run.stopped,
        wheel_locked: run.wheel_locked,
        locked_ticks: run.locked_ticks,
        longest_lock_ticks: run.longest_lock_ticks,
        releases: run.releases,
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

/// A claim judged on the scenarios where `holds` can tell; `None` where it can on none.
fn judge(
    scenarios: &[String],
    text: &str,
    target: usize,
    holds: &dyn Fn(&str) -> Option<bool>,
) -> Option<Comparison> {
    let judged: Vec<(&String, bool)> = scenarios
        .iter()
        .filter_map(|s| holds(s).map(|h| (s, h)))
        .collect();
    if judged.is_empty() {
        return None;
    }
    Some(Comparison {
        claim: text.to_owned(),
        holds_in: judged.iter().filter(|(_, h)| *h).count(),
        of: judged.len(),
        target: target.min(judged.len()),
        exceptions: judged
            .iter()
            .filter(|(_, h)| !*h)
            .map(|(s, _)| (*s).clone())
            .collect(),
    })
}

/// A target given as a count of the 17 suite scenarios, scaled to `n` scenarios.
fn scaled(of_17: usize, n: usize) -> usize {
    (of_17 * n).div_ceil(17)
}

/// Records a claim: its text, how many scenarios it should hold in, and whether it holds in
/// one (`None` where a variant it needs did not run there).
type Claim<'a> = dyn FnMut(&str, usize, &dyn Fn(&str) -> Option<bool>) + 'a;

/// The paper's claims (issue targets) where the variants they speak of were run.
fn comparisons(rows: &[EvalRow], scenarios: &[String], loop_mode: LoopMode) -> Vec<Comparison> {
    use VariantCode::*;
    let mut out = Vec::new();
    let mut claim = |text: &str, target: usize, holds: &dyn Fn(&str) -> Option<bool>| {
        out.extend(judge(scenarios, text, target, holds));
    };
    let n = scenarios.len();
    claim(
        "kal has a lower RMSE than mlp-s and mlp-d",
        scaled(12, n),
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
        closed_loop_claims(rows, n, &mut claim);
    }
    out
}

/// The claims about braking, judged in closed loop only.
fn closed_loop_claims(rows: &[EvalRow], n: usize, claim: &mut Claim<'_>) {
    use VariantCode::*;
    for v in [MlpS, MlpD, Kal] {
        claim(
            &format!("{} stops shorter than rls", v.name()),
            scaled(14, n),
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
    claim("fuse (recommended) stops within 2 % of gt", n, &|s| {
        let (r, g) = (row(rows, s, Fuse.name())?, row(rows, s, Gt.name())?);
        Some(r.stop_distance_m <= 1.02 * g.stop_distance_m)
    });
    // The model-free baseline against the fixed-slip practice it would replace.
    claim("esc (model-free) stops shorter than fixed", n, &|s| {
        let (e, f) = (row(rows, s, Esc.name())?, row(rows, s, Fixed.name())?);
        Some(e.stop_distance_m < f.stop_distance_m)
    });
    // The paper's future work: what a twentieth of the network keeps.
    claim(
        "mlp-r (reduced) stops within 2 % of mlp-cl or shorter",
        n,
        &|s| {
            let (r, m) = (row(rows, s, MlpR.name())?, row(rows, s, MlpCl.name())?);
            Some(r.stop_distance_m <= 1.02 * m.stop_distance_m)
        },
    );
}
