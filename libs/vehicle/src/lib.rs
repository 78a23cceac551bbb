//! What the plant, the estimator and the controller share about the aircraft: its parameters and
//! the plausibility check of a measurement. Small on purpose, so that the estimator and the
//! controller do not link the simulator.

mod guard;
mod vehicle;

pub use guard::{MeasurementFault, MeasurementGuard, Signal};
pub use vehicle::Vehicle;

/// Standard gravity [m/s²].
pub const GRAVITY_MPS2: f64 = 9.81;
