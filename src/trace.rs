//! `sim --trace`: every tick as a CSV row, for a quick look in a spreadsheet or a plot script.

use anyhow::{Context, Result};
use slipstream_sim::{RunConfig, RunSummary, SimError};
use std::io::{BufWriter, Write};
use std::path::Path;

const HEADER: &str = "t_s,position_m,speed_mps,slip,friction,optimal_slip,surface,\
slip_hat,friction_hat,optimal_slip_hat,raw_optimal_slip_hat,sigma,torque_nm,set_point,fallback";

/// Runs the scenario and writes the trace; I/O errors stop the run's output, not the run.
pub fn run_traced(config: &RunConfig, path: &Path) -> Result<Result<RunSummary, SimError>> {
    let file = std::fs::File::create(path)
        .with_context(|| format!("cannot create trace file {}", path.display()))?;
    let mut out = BufWriter::new(file);
    writeln!(out, "{HEADER}")?;
    let mut failure = None;
    let summary = slipstream_sim::run_with(config, |r| {
        if failure.is_some() {
            return;
        }
        let (t, e, c) = (&r.truth, &r.estimate, &r.command);
        let row = writeln!(
            out,
            "{},{},{},{},{},{},{},{},{},{},{},{},{},{},{}",
            t.t_ns as f64 * 1e-9,
            t.position_m,
            t.speed_mps,
            t.slip,
            t.friction,
            t.optimal_slip,
            t.surface,
            e.slip,
            e.friction,
            e.optimal_slip,
            e.raw_optimal_slip,
            e.sigma,
            c.torque_nm,
            c.set_point,
            c.fallback
        );
        if let Err(err) = row {
            failure = Some(err);
        }
    });
    if let Some(err) = failure {
        return Err(err).with_context(|| format!("cannot write trace file {}", path.display()));
    }
    out.flush()
        .with_context(|| format!("cannot write trace file {}", path.display()))?;
    Ok(summary)
}
