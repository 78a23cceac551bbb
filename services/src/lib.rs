//! The multi-process stack (SPEC §4): plant, estimator and controller as separate processes
//! exchanging the samples of `slipstream-schemas` through iceoryx2 shared memory, and the
//! launcher that starts, watches and stops them. Each process is a thin loop around the
//! algorithm libraries; the in-process loop of `slipstream-sim` is the oracle they match.

pub mod ipc;
pub mod launcher;
pub mod manifest;
pub mod roles;
pub mod spec;

pub use launcher::{launch, LaunchOptions, StackSummary};
pub use spec::{Mode, RunSpec};
