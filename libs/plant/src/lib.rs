//! The braking plant of SPEC §5: a quarter-car model of a landing aircraft's braked wheel on a
//! runway whose surface changes, with noisy speed sensors.
//!
//! Pure library: time comes in as ticks, randomness from a seeded generator, no I/O.

pub mod faults;
pub mod friction;
mod plant;
mod runway;
mod vehicle;

pub use faults::{FaultKind, MeasurementFault, MeasurementGuard, SensorFault, Signal};
pub use friction::{Friction, FrictionError, Optimum};
pub use plant::{Plant, PlantConfig, PlantError, PlantStatus, SensorNoise, Tick, TICK_NS, TICK_S};
pub use runway::{Basis, Runway, RunwayError, Segment};
pub use vehicle::Vehicle;

/// Standard gravity [m/s²].
pub const GRAVITY_MPS2: f64 = 9.81;
