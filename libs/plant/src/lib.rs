//! The braking plant (docs/physics.md#quarter-car-model): a quarter-car model of a landing aircraft's braked wheel on a
//! runway whose surface changes, with noisy speed sensors.
//!
//! Pure library: time comes in as ticks, randomness from a seeded generator, no I/O.

pub mod faults;
pub mod friction;
mod plant;
mod runway;

pub use faults::{FaultKind, SensorFault};
pub use friction::{max_steady_torque_nm, Friction, FrictionError, Optimum};
pub use plant::{Plant, PlantConfig, PlantError, PlantStatus, SensorNoise, Tick};
pub use runway::{Basis, Runway, RunwayError, Segment};
pub use slipstream_schemas::{TICK_NS, TICK_S};
pub use slipstream_vehicle::{MeasurementFault, MeasurementGuard, Signal, Vehicle, GRAVITY_MPS2};
