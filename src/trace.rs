//! `sim --trace`: every tick as a CSV row, for a quick look in a spreadsheet or a plot script.

use anyhow::{Context, Result};
use slipstream_sim::{write_trace_row, RunConfig, RunSummary, SimError, TRACE_HEADER};
use std::io::{BufWriter, Write};
use std::path::Path;

/// Runs the scenario and writes the trace.
pub fn run_traced(config: &RunConfig, path: &Path) -> Result<Result<RunSummary, SimError>> {
    let file = std::fs::File::create(path)
        .with_context(|| format!("cannot create trace file {}", path.display()))?;
    let mut out = BufWriter::new(file);
    writeln!(out, "{TRACE_HEADER}")?;
    let mut failure = None;
    let summary = slipstream_sim::run_with(config, |r| {
        if failure.is_none() {
            failure = write_trace_row(&mut out, r).err();
        }
    });
    if let Some(err) = failure {
        return Err(err).with_context(|| format!("cannot write trace file {}", path.display()));
    }
    out.flush()
        .with_context(|| format!("cannot write trace file {}", path.display()))?;
    Ok(summary)
}
