//! Monte-Carlo sweeps (SPEC §10's scenarios, many times over): a [`Spec`] says which estimators
//! run and how each run's scenario is drawn; [`Spec::draw`] gives run `i`'s scenario as plain
//! scenario TOML, reproducible from (spec, i) alone; [`Row`]s are one JSON line per (run,
//! estimator); [`Report`] summarises them (ratios to `gt`, bootstrap intervals, wins, locks).
//!
//! No running here: the command line runs the drawn scenarios in-process or through the stack,
//! locally or sharded over a cluster, and every path ends in the same [`Report`].

mod draw;
mod report;
mod spec;

pub use report::{EstimatorStats, Interval, Report, Row, WorstRun};
pub use spec::{Draw, Spec, SpecError};
