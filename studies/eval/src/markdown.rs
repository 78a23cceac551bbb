//! `report.md` of the evaluation: the paper's tables, its claims, failed runs, figures.

use crate::{EvalRow, Report};
use slipstream_report::{Align, Table};
use std::fmt::Write as _;

/// The learning table of the card (Table 3).
fn learning(report: &Report) -> String {
    let mut table = Table::left([
        "network",
        "train",
        "validation",
        "test",
        "dry",
        "wet",
        "snow",
    ]);
    for n in report.learning.as_array().into_iter().flatten() {
        let f = |k: &str| {
            n.get(k)
                .and_then(|v| v.as_f64())
                .map_or("–".to_owned(), |v| format!("{v:.4}"))
        };
        let network = n.get("network").and_then(|v| v.as_str()).unwrap_or("?");
        table.row([
            network.to_owned(),
            f("train"),
            f("validation"),
            f("test"),
            f("dry"),
            f("wet"),
            f("snow"),
        ]);
    }
    table.render()
}

/// One value per scenario and estimator; the lowest of the variants (not `gt`, the reference)
/// in bold.
fn per_scenario(report: &Report, value: fn(&EvalRow) -> f64, digits: usize) -> String {
    let mut table = Table::left(
        std::iter::once("scenario".to_owned()).chain(report.estimators.iter().cloned()),
    );
    for s in &report.scenarios {
        let values: Vec<Option<f64>> = report
            .estimators
            .iter()
            .map(|v| report.run(s, v).map(value))
            .collect();
        let best = values
            .iter()
            .zip(&report.estimators)
            .filter(|(_, v)| *v != "gt")
            .filter_map(|(x, _)| *x)
            .reduce(f64::min);
        let cells = values.iter().zip(&report.estimators).map(|(x, v)| match x {
            None => "–".to_owned(),
            Some(x) if v != "gt" && Some(*x) == best => format!("**{x:.digits$}**"),
            Some(x) => format!("{x:.digits$}"),
        });
        table.row(std::iter::once(s.clone()).chain(cells));
    }
    table.render()
}

/// Per scenario and estimator: `locked (longest) / releases`.
fn locks(report: &Report) -> String {
    let mut table = Table::left(
        std::iter::once("scenario".to_owned()).chain(report.estimators.iter().cloned()),
    );
    for s in &report.scenarios {
        let cells = report.estimators.iter().map(|v| {
            report.run(s, v).map_or("–".to_owned(), |r| {
                format!(
                    "{} ({}) / {}",
                    r.locked_ticks, r.longest_lock_ticks, r.releases
                )
            })
        });
        table.row(std::iter::once(s.clone()).chain(cells));
    }
    table.render()
}

/// Closed loop with `--compare-models`: each learned variant's stop distance / gt's on our
/// weights and on the compared ones, per scenario, where each is better by more than 0.5 %, and
/// how far ours is behind at most.
fn against_compared(report: &Report) -> String {
    let pairs: Vec<(&String, &String)> = report
        .estimators
        .iter()
        .filter_map(|theirs| {
            let (ours, _) = theirs.split_once('@')?;
            report
                .estimators
                .iter()
                .find(|e| *e == ours)
                .map(|ours| (ours, theirs))
        })
        .collect();
    if pairs.is_empty() || report.loop_mode != "closed" {
        return String::new();
    }
    let mut md =
        String::from("\n## Our networks against the compared ones: stop distance / gt's\n\n");
    let mut header = vec!["scenario".to_owned()];
    for (ours, theirs) in &pairs {
        header.extend([(*ours).clone(), (*theirs).clone()]);
    }
    let mut table = Table::left(header);
    let mut tally = vec![(0usize, 0usize, 0usize); pairs.len()];
    // Per pair, where ours is furthest behind theirs: (ours / theirs − 1, scenario).
    let mut behind: Vec<Option<(f64, &String)>> = vec![None; pairs.len()];
    for s in &report.scenarios {
        let Some(gt) = report.run(s, "gt") else {
            continue;
        };
        let ratio = |e: &str| {
            report
                .run(s, e)
                .map(|r| r.stop_distance_m / gt.stop_distance_m)
        };
        let mut cells = vec![s.clone()];
        for (i, (ours, theirs)) in pairs.iter().enumerate() {
            let (a, b) = (ratio(ours), ratio(theirs));
            if let (Some(a), Some(b)) = (a, b) {
                tally[i].2 += 1;
                tally[i].0 += usize::from(a < b * 0.995);
                tally[i].1 += usize::from(b < a * 0.995);
                let lag = a / b - 1.0;
                if behind[i].is_none_or(|(worst, _)| lag > worst) {
                    behind[i] = Some((lag, s));
                }
            }
            let show = |x: Option<f64>, bold: bool| {
                x.map_or("–".to_owned(), |x| {
                    if bold {
                        format!("**{x:.3}**")
                    } else {
                        format!("{x:.3}")
                    }
                })
            };
            let a_better = matches!((a, b), (Some(a), Some(b)) if a < b * 0.995);
            let b_better = matches!((a, b), (Some(a), Some(b)) if b < a * 0.995);
            cells.extend([show(a, a_better), show(b, b_better)]);
        }
        table.row(cells);
    }
    md += &table.render();
    md.push('\n');
    for (((ours, theirs), (a, b, of)), behind) in pairs.iter().zip(&tally).zip(&behind) {
        let lag = match behind {
            // Behind by less than 0.005 % is level at the precision printed.
            Some((lag, s)) if *lag >= 5e-5 => {
                format!("{ours} at most {:+.2} % behind, on {s}", 100.0 * lag)
            }
            _ => format!("{ours} behind on none (to 0.01 %)"),
        };
        let _ = writeln!(
            md,
            "- {ours} better than {theirs} by more than 0.5 % in {a} of {of} scenarios; {theirs} better in {b}; {lag}."
        );
    }
    md
}

pub(crate) fn report(report: &Report, figures: &[(String, String)]) -> String {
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
    let _ = writeln!(md, "## Learning (Table 3): RMSE of λ* on the windows\n");
    md += &learning(report);
    let number = if report.loop_mode == "closed" { 5 } else { 4 };
    let _ = writeln!(md, "\n## RMSE of λ̂* against λ* (Table {number})\n");
    md += &per_scenario(report, |r| r.rmse, 4);
    if report.loop_mode == "closed" {
        let _ = writeln!(md, "\n## Stopping distance [m] (Table 5)\n");
        md += &per_scenario(report, |r| r.stop_distance_m, 1);
        let _ = writeln!(md, "\n## Stopping time [s] (Table 5)\n");
        md += &per_scenario(report, |r| r.stop_time_s, 2);
        let _ = writeln!(
            md,
            "\n## Locked wheel: locked ms over the run (longest lock), anti-lock releases\n"
        );
        md += &locks(report);
    }
    md += &against_compared(report);
    if !report.comparisons.is_empty() {
        let _ = writeln!(md, "\n## Against the paper's claims\n");
        let mut table = Table::new([
            ("claim", Align::Left),
            ("holds in", Align::Left),
            ("target", Align::Left),
            ("exceptions", Align::Left),
        ]);
        for c in &report.comparisons {
            let mark = if c.holds_in >= c.target { "✔" } else { "✘" };
            table.row([
                c.claim.clone(),
                format!("{} of {} {mark}", c.holds_in, c.of),
                format!("≥ {}", c.target),
                c.exceptions.join(", "),
            ]);
        }
        md += &table.render();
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
