//! One JSON line per (run, estimator), and the report built from them.

use rand::rngs::StdRng;
use rand::{RngExt, SeedableRng};
use serde::{Deserialize, Serialize};
use std::collections::BTreeMap;
use std::fmt::Write as _;

/// One run of one estimator, as a line of `runs.jsonl`.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
pub struct Row {
    pub run: u64,
    pub estimator: String,
    /// The classes of the drawn scenario (see the spec's draw).
    pub tags: Vec<String>,
    /// The drawn scenario, as the TOML `slipstream run --scenario` takes.
    pub scenario: String,
    /// What `slipstream sim --json` prints for the run; absent when it failed.
    #[serde(skip_serializing_if = "Option::is_none")]
    pub summary: Option<serde_json::Value>,
    /// Stopping distance over `gt`'s on the same scenario.
    #[serde(skip_serializing_if = "Option::is_none")]
    pub ratio_to_gt: Option<f64>,
    /// Why the run failed.
    #[serde(skip_serializing_if = "Option::is_none")]
    pub error: Option<String>,
}

impl Row {
    fn field(&self, name: &str) -> Option<&serde_json::Value> {
        self.summary.as_ref()?.get(name)
    }

    pub fn stop_distance_m(&self) -> Option<f64> {
        self.field("stop_distance_m")?.as_f64()
    }

    pub fn wheel_locked(&self) -> bool {
        self.field("wheel_locked").and_then(|v| v.as_bool()) == Some(true)
    }

    /// A count of the run's summary (0 where the summary has none: older rows).
    fn count(&self, name: &str) -> u64 {
        self.field(name).and_then(|v| v.as_u64()).unwrap_or(0)
    }

    /// The longest lock, in ticks (rows from before it was recorded: the locked ticks).
    pub fn longest_lock_ticks(&self) -> u64 {
        self.field("longest_lock_ticks")
            .and_then(|v| v.as_u64())
            .unwrap_or_else(|| self.count("locked_ticks"))
    }

    /// Fills in `ratio_to_gt` of every row of a run from its `gt` row.
    pub fn set_ratios(rows: &mut [Row]) {
        let gt = rows
            .iter()
            .find(|r| r.estimator == "gt")
            .and_then(Row::stop_distance_m);
        for row in rows {
            row.ratio_to_gt = match (row.stop_distance_m(), gt) {
                (Some(d), Some(g)) if g > 0.0 => Some(d / g),
                _ => None,
            };
        }
    }
}

/// A 95 % bootstrap confidence interval.
#[derive(Debug, Clone, Copy, PartialEq, Serialize)]
pub struct Interval {
    pub low: f64,
    pub high: f64,
}

/// One estimator over the sweep.
#[derive(Debug, Clone, PartialEq, Serialize)]
pub struct EstimatorStats {
    pub estimator: String,
    /// Runs with a ratio (both it and `gt` finished).
    pub runs: usize,
    pub failed: usize,
    pub mean: f64,
    pub mean_ci: Interval,
    pub median: f64,
    pub median_ci: Interval,
    pub p95: f64,
    pub worst: f64,
    /// Runs that stopped within 3 % of `gt`'s distance (ratio ≤ 1.03).
    pub within_3_percent: usize,
    /// Share of the runs it stops shorter than `rls` / `fixed` on (where those ran).
    #[serde(skip_serializing_if = "Option::is_none")]
    pub beats_rls: Option<f64>,
    #[serde(skip_serializing_if = "Option::is_none")]
    pub beats_fixed: Option<f64>,
    /// Runs in which the wheel locked, and those of them in which `gt`'s did not.
    pub wheel_locks: usize,
    pub locks_gt_avoids: usize,
    /// Locked ticks over all runs, and the longest lock of any run [ticks = ms].
    pub locked_ticks: u64,
    pub longest_lock_ticks: u64,
    /// Runs locked for longer than 100 ms and than 1 s at a stretch.
    pub runs_locked_over_100ms: usize,
    pub runs_locked_over_1s: usize,
    /// Releases of the anti-lock guard over all runs.
    pub releases: u64,
    /// Runs that did not slow to the stop speed within their time limit.
    pub not_stopped: usize,
    /// Share of the ticks with a σ where |λ̂* − λ*| ≤ 2σ (none for variants without σ).
    #[serde(skip_serializing_if = "Option::is_none")]
    pub within_2_sigma: Option<f64>,
}

/// A run worth a look: the largest ratios.
#[derive(Debug, Clone, PartialEq, Serialize)]
pub struct WorstRun {
    pub run: u64,
    pub estimator: String,
    pub ratio_to_gt: f64,
    pub tags: Vec<String>,
}

/// What `report.json` holds.
#[derive(Debug, Clone, PartialEq, Serialize)]
pub struct Report {
    pub sweep: String,
    pub runs: u64,
    pub estimators: Vec<EstimatorStats>,
    /// Per class of scenario (`named`, `burckhardt`, …, or the suite scenario), per estimator.
    pub by_class: BTreeMap<String, Vec<EstimatorStats>>,
    pub worst: Vec<WorstRun>,
    pub errors: Vec<Row>,
}

use slipstream_stats::{median, quantile};

/// 95 % percentile-bootstrap interval of `statistic` over `values`, 1000 resamples, seeded so
/// the same rows give the same report.
fn bootstrap(values: &[f64], statistic: impl Fn(&mut [f64]) -> f64) -> Interval {
    if values.len() < 2 {
        let v = values.first().copied().unwrap_or(f64::NAN);
        return Interval { low: v, high: v };
    }
    let mut rng = StdRng::seed_from_u64(0x5eed);
    let mut sample = vec![0.0; values.len()];
    let mut stats: Vec<f64> = (0..1000)
        .map(|_| {
            for s in sample.iter_mut() {
                *s = values[rng.random_range(0..values.len())];
            }
            statistic(&mut sample)
        })
        .collect();
    stats.sort_by(f64::total_cmp);
    Interval {
        low: quantile(&stats, 0.025),
        high: quantile(&stats, 0.975),
    }
}

fn mean(v: &mut [f64]) -> f64 {
    v.iter().sum::<f64>() / v.len() as f64
}

fn find<'a>(rows: &[&'a Row], name: &str) -> Option<&'a Row> {
    rows.iter().find(|r| r.estimator == name).copied()
}

/// `estimator`'s statistics over the runs of `by_run` (rows of one run each).
fn stats(estimator: &str, by_run: &BTreeMap<u64, Vec<&Row>>) -> EstimatorStats {
    let mut ratios = Vec::new();
    let (mut failed, mut locks, mut locks_gt_avoids) = (0, 0, 0);
    let (mut locked_ticks, mut longest, mut over_100ms, mut over_1s) = (0, 0, 0, 0);
    let (mut releases, mut not_stopped) = (0, 0);
    let (mut sigma_ticks, mut within) = (0, 0);
    let (mut vs_rls, mut vs_fixed) = ((0usize, 0usize), (0usize, 0usize));
    for rows in by_run.values() {
        let Some(row) = find(rows, estimator) else {
            continue;
        };
        if row.error.is_some() {
            failed += 1;
            continue;
        }
        if row.wheel_locked() {
            locks += 1;
            if !find(rows, "gt").is_some_and(Row::wheel_locked) {
                locks_gt_avoids += 1;
            }
        }
        let lock = row.longest_lock_ticks();
        locked_ticks += row.count("locked_ticks");
        longest = longest.max(lock);
        over_100ms += usize::from(lock > 100);
        over_1s += usize::from(lock > 1000);
        releases += row.count("releases");
        sigma_ticks += row.count("sigma_ticks");
        within += row.count("within_2_sigma_ticks");
        not_stopped += usize::from(row.field("stopped").and_then(|v| v.as_bool()) == Some(false));
        let Some(ratio) = row.ratio_to_gt else {
            continue;
        };
        ratios.push(ratio);
        for (other, tally) in [("rls", &mut vs_rls), ("fixed", &mut vs_fixed)] {
            if let Some(theirs) = find(rows, other).and_then(|r| r.ratio_to_gt) {
                tally.1 += 1;
                // A skid is never a win, however short the stop.
                tally.0 += usize::from(ratio < theirs && !row.wheel_locked());
            }
        }
    }
    let mut sorted = ratios.clone();
    sorted.sort_by(f64::total_cmp);
    let share = |(wins, of): (usize, usize)| {
        (of > 0 && estimator != "rls" && estimator != "fixed").then(|| wins as f64 / of as f64)
    };
    EstimatorStats {
        estimator: estimator.to_owned(),
        runs: ratios.len(),
        failed,
        // NaN where there are none.
        mean: mean(&mut ratios.clone()),
        mean_ci: bootstrap(&ratios, mean),
        median: quantile(&sorted, 0.5),
        median_ci: bootstrap(&ratios, median),
        p95: quantile(&sorted, 0.95),
        worst: sorted.last().copied().unwrap_or(f64::NAN),
        within_3_percent: sorted.iter().filter(|&&r| r <= 1.03).count(),
        beats_rls: share(vs_rls),
        beats_fixed: share(vs_fixed),
        wheel_locks: locks,
        locks_gt_avoids,
        locked_ticks,
        longest_lock_ticks: longest,
        runs_locked_over_100ms: over_100ms,
        runs_locked_over_1s: over_1s,
        releases,
        not_stopped,
        within_2_sigma: (sigma_ticks > 0).then(|| within as f64 / sigma_ticks as f64),
    }
}

impl Report {
    /// The report of `rows` (any order), for the estimators in `order`.
    pub fn new(sweep: &str, order: &[String], rows: &[Row]) -> Self {
        let mut by_run: BTreeMap<u64, Vec<&Row>> = BTreeMap::new();
        for row in rows {
            by_run.entry(row.run).or_default().push(row);
        }
        let estimators = order.iter().map(|e| stats(e, &by_run)).collect();
        let mut classes: BTreeMap<String, BTreeMap<u64, Vec<&Row>>> = BTreeMap::new();
        for (run, rows) in &by_run {
            for tag in rows.first().map(|r| r.tags.as_slice()).unwrap_or_default() {
                classes
                    .entry(tag.clone())
                    .or_default()
                    .insert(*run, rows.clone());
            }
        }
        let by_class = classes
            .iter()
            .map(|(class, runs)| {
                (
                    class.clone(),
                    order.iter().map(|e| stats(e, runs)).collect(),
                )
            })
            .collect();
        let mut worst: Vec<WorstRun> = rows
            .iter()
            .filter(|r| r.estimator != "gt")
            .filter_map(|r| {
                Some(WorstRun {
                    run: r.run,
                    estimator: r.estimator.clone(),
                    ratio_to_gt: r.ratio_to_gt?,
                    tags: r.tags.clone(),
                })
            })
            .collect();
        worst.sort_by(|a, b| {
            b.ratio_to_gt
                .total_cmp(&a.ratio_to_gt)
                .then(a.run.cmp(&b.run))
        });
        worst.truncate(10);
        Self {
            sweep: sweep.to_owned(),
            runs: by_run.len() as u64,
            estimators,
            by_class,
            worst,
            errors: rows.iter().filter(|r| r.error.is_some()).cloned().collect(),
        }
    }

    /// `report.md`: the tables, the worst runs with the commands that re-run them, the figure.
    pub fn markdown(&self, spec_path: &str, figures: &[(&str, &str)]) -> String {
        let mut md = format!("# Sweep `{}`: {} runs\n\n", self.sweep, self.runs);
        md += "Stopping distance over `gt`'s on the same drawn scenario (1.000 = braking as if λ* \
               were known); 95 % bootstrap intervals; wins are runs stopped shorter than `rls` / \
               `fixed` (a run whose wheel locked is never a win); locks `gt` avoids are runs where the \
               wheel locked and `gt`'s did not; locked time is over all runs (1 tick = 1 ms), \
               with the longest lock of any run.\n\n";
        md += &table(&self.estimators);
        for (caption, path) in figures {
            let _ = writeln!(md, "\n![{caption}]({path})\n");
        }
        md += "\n## By class of scenario\n";
        for (class, stats) in &self.by_class {
            let _ = writeln!(
                md,
                "\n### {class} ({} runs)\n",
                stats.iter().map(|s| s.runs + s.failed).max().unwrap_or(0)
            );
            md += &table(stats);
        }
        md += "\n## Worst runs\n\n";
        let mut worst = slipstream_report::Table::new([
            ("run", slipstream_report::Align::Right),
            ("estimator", slipstream_report::Align::Left),
            ("ratio", slipstream_report::Align::Right),
            ("classes", slipstream_report::Align::Left),
            ("re-run", slipstream_report::Align::Left),
        ]);
        for w in &self.worst {
            let run = w.run;
            worst.row([
                run.to_string(),
                w.estimator.clone(),
                format!("{:.3}", w.ratio_to_gt),
                w.tags.join(", "),
                format!(
                    "`slipstream sweep {spec_path} --draw {run} > run-{run}.toml && slipstream run --scenario run-{run}.toml --estimator {}`",
                    w.estimator
                ),
            ]);
        }
        md += &worst.render();
        if !self.errors.is_empty() {
            md += "\n## Failed runs\n\n";
            for e in &self.errors {
                let _ = writeln!(
                    md,
                    "- run {} `{}`: {}",
                    e.run,
                    e.estimator,
                    e.error.as_deref().unwrap_or("")
                );
            }
        }
        md
    }
}

fn table(stats: &[EstimatorStats]) -> String {
    use slipstream_report::{Align::*, Table};
    let pct = |v: Option<f64>| v.map_or("–".to_owned(), |v| format!("{:.0} %", 100.0 * v));
    let mut table = Table::new([
        ("estimator", Left),
        ("runs", Right),
        ("mean [95 % CI]", Right),
        ("median [95 % CI]", Right),
        ("p95", Right),
        ("worst", Right),
        ("within 3 %", Right),
        ("beats rls", Right),
        ("beats fixed", Right),
        ("locks (gt avoids)", Right),
        ("locked ms (longest)", Right),
        ("locked > 100 ms / > 1 s", Right),
        ("releases", Right),
        ("not stopped", Right),
        ("within 2σ", Right),
        ("failed", Right),
    ]);
    for s in stats {
        table.row([
            s.estimator.clone(),
            s.runs.to_string(),
            format!(
                "{:.4} [{:.4}, {:.4}]",
                s.mean, s.mean_ci.low, s.mean_ci.high
            ),
            format!(
                "{:.4} [{:.4}, {:.4}]",
                s.median, s.median_ci.low, s.median_ci.high
            ),
            format!("{:.4}", s.p95),
            format!("{:.4}", s.worst),
            s.within_3_percent.to_string(),
            pct(s.beats_rls),
            pct(s.beats_fixed),
            format!("{} ({})", s.wheel_locks, s.locks_gt_avoids),
            format!("{} ({})", s.locked_ticks, s.longest_lock_ticks),
            format!("{} / {}", s.runs_locked_over_100ms, s.runs_locked_over_1s),
            s.releases.to_string(),
            s.not_stopped.to_string(),
            pct(s.within_2_sigma),
            s.failed.to_string(),
        ]);
    }
    table.render()
}

#[cfg(test)]
mod tests {
    use super::*;

    fn row(run: u64, estimator: &str, distance: f64, locked: bool) -> Row {
        Row {
            run,
            estimator: estimator.to_owned(),
            tags: vec!["named".to_owned()],
            scenario: String::new(),
            summary: Some(serde_json::json!({"stop_distance_m": distance, "wheel_locked": locked})),
            ratio_to_gt: None,
            error: None,
        }
    }

    #[test]
    fn ratios_wins_locks_and_quantiles() {
        let mut rows = Vec::new();
        for run in 0..20u64 {
            let mut r = vec![
                row(run, "gt", 100.0, false),
                row(run, "rls", 100.0 + run as f64, false),
                row(run, "kal", 110.0 - run as f64, run == 3),
            ];
            Row::set_ratios(&mut r);
            rows.extend(r);
        }
        rows.push(Row {
            error: Some("boom".into()),
            summary: None,
            ..row(20, "kal", 0.0, false)
        });
        let order = ["gt", "rls", "kal"].map(String::from);
        let report = Report::new("t", &order, &rows);
        let kal = &report.estimators[2];
        assert_eq!((kal.runs, kal.failed), (20, 1));
        assert!((kal.median - 1.005).abs() < 1e-12, "{kal:?}");
        assert!((kal.worst - 1.10).abs() < 1e-12);
        // kal is shorter than rls where 110 − k < 100 + k, i.e. k ≥ 6: 14 of 20.
        assert_eq!(kal.beats_rls, Some(0.7));
        assert_eq!((kal.wheel_locks, kal.locks_gt_avoids), (1, 1));
        assert!(kal.median_ci.low <= kal.median && kal.median <= kal.median_ci.high);
        assert!(kal.mean_ci.low < kal.mean_ci.high);
        let gt = &report.estimators[0];
        assert_eq!((gt.median, gt.worst), (1.0, 1.0));
        assert_eq!(report.worst[0].ratio_to_gt, 1.19);
        assert_eq!(report.errors.len(), 1);
        assert!(report.markdown("s.toml", &[]).contains("--draw 19"));
    }
}
