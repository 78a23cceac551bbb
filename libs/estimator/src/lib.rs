//! From sensor readings to an optimal-slip set point (docs/physics.md#inverse-model and docs/estimators.md#interface-and-variants).
//!
//! The [`InverseModel`] turns each measurement into a (λ̂, μ̂) pair; a variant implementing
//! [`OptimalSlipEstimator`] turns the pairs into λ̂*; the [`Estimator`] pipeline chains the two
//! with the output low-pass filter and produces the `/estimator/estimate` sample. The live
//! estimator process, replay and the tests all run this same code.

mod config;
pub mod filters;
mod inverse;
pub mod learned;
mod pipeline;
pub mod variants;

pub use config::{BuildError, EstimatorConfig};
pub use inverse::{InverseModel, InverseModelConfig, NoiseStretch, SlipFriction};
pub use pipeline::{
    plausible, Bank, Estimator, Rmse, MAX_PLAUSIBLE_OPTIMAL_SLIP, MIN_PLAUSIBLE_OPTIMAL_SLIP,
};
pub use variants::{EstimatorInput, OptimalSlipEstimator, RawEstimate};
