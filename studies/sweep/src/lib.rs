//! Monte-Carlo sweeps (scenarios of docs/scenarios.md, many times over): a [`Spec`] says which estimators
//! run and how each run's scenario is drawn; [`Spec::draw`] gives run `i`'s scenario as plain
//! scenario TOML, reproducible from (spec, i) alone; [`Row`]s are one JSON line per (run,
//! estimator); [`Report`] summarises them (ratios to `gt`, bootstrap intervals, wins, locks).
//!
//! [`run_all`] runs the drawn scenarios in-process or through the stack ([`Runner`]), a whole
//! sweep or a shard of one for a cluster, and every path ends in the same [`Report`].

mod draw;
mod report;
mod run;
mod spec;

pub use report::{EstimatorStats, Interval, Report, Row, WorstRun};
pub use run::{estimators, read_lines, run_all, write_lines, write_report, Runner};
pub use spec::{Draw, Spec, SpecError};
