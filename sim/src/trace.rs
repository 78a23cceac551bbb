//! `--trace`: every tick as a CSV row, for a quick look in a spreadsheet or a plot script. The
//! same file for `sim` (in-process) and `run` (the stack's observer hands each tick over, as a
//! [`TickSink`]).

use crate::{RunConfig, RunSummary, SimError, TickRecord};
use std::io::{BufWriter, Write};
use std::path::Path;

/// Where complete ticks go, in order (the launcher's observer hands each one over).
pub trait TickSink: Send {
    fn tick(&mut self, record: &TickRecord) -> std::io::Result<()>;
    /// After the last tick.
    fn finish(&mut self) -> std::io::Result<()>;
}

/// Header of the per-tick CSV trace.
const TRACE_HEADER: &str = "t_s,position_m,speed_mps,slip,friction,optimal_slip,surface,\
slip_hat,friction_hat,optimal_slip_hat,raw_optimal_slip_hat,target_slip_hat,sigma,torque_nm,set_point,fallback";

/// One tick as a CSV row of [`TRACE_HEADER`]; floats print as their shortest exact form, so two
/// traces are equal as text exactly when the runs are equal bit for bit.
fn write_trace_row(out: &mut impl std::io::Write, r: &TickRecord) -> std::io::Result<()> {
    let (t, e, c) = (&r.truth, &r.estimate, &r.command);
    writeln!(
        out,
        "{},{},{},{},{},{},{},{},{},{},{},{},{},{},{},{}",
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
        e.target_slip,
        e.sigma,
        c.torque_nm,
        c.set_point,
        c.fallback
    )
}

/// A trace file being written.
pub struct TraceWriter {
    out: BufWriter<std::fs::File>,
}

impl TraceWriter {
    /// Creates `path` and writes the header.
    pub fn create(path: &Path) -> std::io::Result<Self> {
        let mut out = BufWriter::new(std::fs::File::create(path)?);
        writeln!(out, "{TRACE_HEADER}")?;
        Ok(Self { out })
    }
}

impl TickSink for TraceWriter {
    fn tick(&mut self, record: &TickRecord) -> std::io::Result<()> {
        write_trace_row(&mut self.out, record)
    }

    fn finish(&mut self) -> std::io::Result<()> {
        self.out.flush()
    }
}

/// Runs the scenario in-process and writes the trace; the outer error is the file's.
pub fn run_traced(
    config: &RunConfig,
    path: &Path,
) -> std::io::Result<Result<RunSummary, SimError>> {
    let mut trace = TraceWriter::create(path)?;
    let mut failure = None;
    let summary = crate::run_with(config, |r| {
        if failure.is_none() {
            failure = trace.tick(r).err();
        }
    });
    if let Some(err) = failure.or_else(|| trace.finish().err()) {
        return Err(err);
    }
    Ok(summary)
}
