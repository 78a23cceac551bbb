//! Learning for the `mlp-s` and `mlp-d` estimators (docs/learning.md#the-diagonal-dataset): the dataset of windows over
//! Burckhardt curves, training with candle on the CPU, and the learning report.
//!
//! Only the `slipstream train` command links this crate; the estimator loads the weights it
//! writes with its own kernel and never links the ML framework.

/// The ML framework training runs on, for benchmarks that compare against it (they reach it
/// through this crate, behind the `train` feature, so the other benches build without it).
pub use {candle_core, candle_nn};

pub mod closed_loop;
pub mod dataset;
mod report;
pub mod study;
mod trainer;

pub use dataset::{Dataset, DatasetConfig, Split, SplitRule, WindowShuffle, Windows};
pub use report::{evaluate, Card, LearningRow};
pub use trainer::{
    framework_forward, train, train_on, EpochReport, Keep, TrainConfig, TrainError, Trained,
};
