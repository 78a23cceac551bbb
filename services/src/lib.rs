//! The multi-process stack (docs/timing.md#ticks-and-their-order): plant, estimator and controller as separate processes
//! exchanging the samples of `slipstream-schemas` through iceoryx2 shared memory (the
//! `slipstream-ipc` layer), and the launcher that starts, watches and stops them. Each process
//! is a thin loop around the algorithm libraries; the in-process loop of `slipstream-sim` is the
//! oracle they match.

pub mod launcher;
mod observe;
pub mod roles;

pub use launcher::{launch, LaunchError, LaunchOptions, LiveOptions, LiveSummary, StackSummary};
pub use observe::{MissCauses, OverrunEvent, COMPUTE_BUDGET_NS, WAIT_BUDGET_NS};
