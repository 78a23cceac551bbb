//! The evaluation's figures: bars per scenario and estimator, time responses and the pairs
//! each estimator was fed (paper Fig. 5 and 7), drawn from the runs' recordings.

use crate::{EvalRow, Report};
use anyhow::Result;
use slipstream_report::plot;
use std::path::{Path, PathBuf};

/// The figures drawn so far, each as (caption, file relative to the report).
struct Figures<'a> {
    out: &'a Path,
    drawn: Vec<(String, String)>,
}

impl Figures<'_> {
    /// Lists a figure that was drawn; one that could not be is a warning, not the report's end.
    fn add(&mut self, caption: String, path: PathBuf, result: Result<()>) {
        match result {
            Ok(()) => self.drawn.push((
                caption,
                path.strip_prefix(self.out)
                    .unwrap_or(&path)
                    .display()
                    .to_string(),
            )),
            Err(e) => eprintln!("warning: {}: {e:#}", path.display()),
        }
    }
}

/// Draws the report's figures; returns (caption, file relative to the report) per figure.
pub(crate) fn draw(report: &Report, out: &Path, plots: &Path) -> Vec<(String, String)> {
    let mut figures = Figures {
        out,
        drawn: Vec::new(),
    };
    if report.loop_mode == "closed" {
        stop_distance_bars(report, plots, &mut figures);
    }
    let path = plots.join("rmse.svg");
    let result = plot::grouped_bars(
        &path,
        "RMSE of λ̂* per scenario and estimator",
        "RMSE of λ̂*",
        &report.scenarios,
        &per_estimator(report, |r| r.rmse),
    );
    figures.add("RMSE of λ̂*".to_owned(), path, result);

    for scenario in &report.scenarios {
        scenario_figures(report, out, plots, scenario, &mut figures);
    }
    figures.drawn
}

/// Each estimator's `value` in every scenario, in the report's order; NaN where it has no run.
fn per_estimator(report: &Report, value: fn(&EvalRow) -> f64) -> Vec<(&str, Vec<f64>)> {
    report
        .estimators
        .iter()
        .map(|v| {
            let values = report
                .scenarios
                .iter()
                .map(|s| report.run(s, v).map_or(f64::NAN, value))
                .collect();
            (v.as_str(), values)
        })
        .collect()
}

/// The stopping distances (closed loop only): as they are, and as excess over gt's.
fn stop_distance_bars(report: &Report, plots: &Path, figures: &mut Figures<'_>) {
    let path = plots.join("stop-distance.svg");
    let result = plot::grouped_bars(
        &path,
        "Stopping distance per scenario and estimator",
        "distance [m]",
        &report.scenarios,
        &per_estimator(report, |r| r.stop_distance_m),
    );
    figures.add("Stopping distance".to_owned(), path, result);
    let path = plots.join("stop-distance-vs-gt.svg");
    let result = plot::grouped_bars(
        &path,
        "Stopping distance beyond gt's, per scenario and estimator",
        "distance / gt − 1 [%]",
        &report.scenarios,
        &excess_over_gt(report),
    );
    figures.add("Stopping distance against gt".to_owned(), path, result);
}

/// Each estimator's stopping distance beyond gt's [%], per scenario: snow's 1,700 m no longer
/// hides 10 % on dry. NaN where either run is missing.
fn excess_over_gt(report: &Report) -> Vec<(&str, Vec<f64>)> {
    report
        .estimators
        .iter()
        .filter(|v| v.as_str() != "gt")
        .map(|v| {
            let values = report
                .scenarios
                .iter()
                .map(|s| match (report.run(s, v), report.run(s, "gt")) {
                    (Some(r), Some(gt)) => 100.0 * (r.stop_distance_m / gt.stop_distance_m - 1.0),
                    _ => f64::NAN,
                })
                .collect();
            (v.as_str(), values)
        })
        .collect()
}

/// A scenario's time response (paper Fig. 5 and 7: its λ* and every variant's λ̂* and σ) and
/// the pairs each variant was fed, from the recordings.
fn scenario_figures(
    report: &Report,
    out: &Path,
    plots: &Path,
    scenario: &str,
    figures: &mut Figures<'_>,
) {
    let recordings = recordings(report, out, scenario);
    // λ* of the longest run, which covers the others' time: where the surfaces change by
    // position, the change comes at a different time in each run.
    let Some((_, longest)) = recordings
        .iter()
        .max_by_key(|(_, rec)| rec.measurements.len())
    else {
        return;
    };
    let lines: Vec<plot::Line<'_>> = recordings
        .iter()
        .map(|(name, rec)| plot::Line::of_estimates(name, &rec.estimates))
        .collect();
    let stem = Path::new(scenario)
        .file_stem()
        .map_or_else(|| scenario.to_owned(), |s| s.to_string_lossy().into_owned());
    let path = plots.join(format!("{stem}.svg"));
    let result = plot::time_response(
        &path,
        &format!("{scenario} ({} loop): λ*, λ̂* and σ", report.loop_mode),
        &longest.times_s(),
        &longest.optimal_slip,
        &lines,
    );
    figures.add(format!("Time response, {scenario}"), path, result);

    // The pairs each variant was fed (the learned ones' delay line takes one every 5 ms),
    // over the scenario's true curves: why a variant found the peak or did not.
    let pairs: Vec<plot::Pairs<'_>> = recordings
        .iter()
        .map(|(name, rec)| plot::Pairs::of_estimates(name, &rec.estimates, 5))
        .collect();
    let path = plots.join(format!("{stem}-windows.svg"));
    let result = plot::windows(
        &path,
        &format!(
            "{scenario} ({} loop): the (λ̂, μ̂) pairs each estimator was fed, over the true curves",
            report.loop_mode
        ),
        &true_curves(scenario),
        &pairs,
    );
    figures.add(format!("Pairs fed, {scenario}"), path, result);
}

/// The recordings of a scenario's runs, by estimator; one that cannot be read is a warning.
fn recordings<'a>(
    report: &'a Report,
    out: &Path,
    scenario: &str,
) -> Vec<(&'a str, slipstream_replay::Recording)> {
    let mut recordings = Vec::new();
    for r in report.rows.iter().filter(|r| r.scenario == scenario) {
        match slipstream_replay::read(&out.join(&r.mcap)) {
            Ok(rec) => recordings.push((r.estimator.as_str(), rec)),
            Err(e) => eprintln!("warning: {e}"),
        }
    }
    recordings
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
