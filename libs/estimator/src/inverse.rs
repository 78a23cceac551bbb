//! Inverse model: (λ̂, μ̂) from measured speeds and torque (docs/physics.md#inverse-model).

use crate::filters::BandLimitedDifferentiator;
use slipstream_schemas::Measurement;
use slipstream_schemas::TICK_S;
use slipstream_vehicle::{MeasurementFault, MeasurementGuard, Vehicle};

/// Settings of the inverse model.
#[derive(serde::Serialize, Debug, Clone, Copy, PartialEq)]
pub struct InverseModelConfig {
    /// Time constant τ of the differentiator s / (τ s + 1)² [s].
    pub differentiator_tau_s: f64,
    /// Weight of the wheel equation (J ω̇ + T_b) / r in the force estimate; the vehicle
    /// equation −M v̇ gets the rest. The authors average the two (0.5).
    pub wheel_equation_weight: f64,
    /// Below this measured ground speed the slip is not defined well enough to use.
    pub min_speed_mps: f64,
    /// Pass λ̂ through the differentiator's lag 1 / (τ s + 1)² too, so that each (λ̂, μ̂) pair
    /// holds values of the same age. Without it, μ̂ trails λ̂ by about 2τ = 20 ms, and the pairs
    /// of a fast slip transient describe a curve that is not there.
    pub align_slip: bool,
}

impl Default for InverseModelConfig {
    fn default() -> Self {
        Self {
            differentiator_tau_s: 0.01,
            wheel_equation_weight: 0.5,
            min_speed_mps: 1.0,
            align_slip: true,
        }
    }
}

/// A reconstructed (slip, friction) pair.
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct SlipFriction {
    /// λ̂ = 1 − r ω / v of the measurement (lagged like μ̂ when `align_slip` is set).
    pub slip: f64,
    /// μ̂ = F̂_x / F_z.
    pub friction: f64,
    /// Whether the measurement could be inverted (finite, above the minimum speed).
    pub valid: bool,
}

impl SlipFriction {
    /// No pair (before the first measurement).
    pub const INVALID: Self = Self {
        slip: f64::NAN,
        friction: f64::NAN,
        valid: false,
    };
}

/// Turns measurements into (λ̂, μ̂). The torque goes through the same lag as the derivatives so
/// that J ω̇ + T_b combines signals of the same age.
#[derive(Debug, Clone)]
pub struct InverseModel {
    vehicle: Vehicle,
    config: InverseModelConfig,
    speed: BandLimitedDifferentiator,
    wheel_speed: BandLimitedDifferentiator,
    torque: BandLimitedDifferentiator,
    slip: BandLimitedDifferentiator,
    last: SlipFriction,
    guard: MeasurementGuard,
    fault: Option<MeasurementFault>,
}

impl InverseModel {
    pub fn new(vehicle: Vehicle, config: InverseModelConfig) -> Self {
        let filter = || BandLimitedDifferentiator::new(config.differentiator_tau_s, TICK_S);
        Self {
            vehicle,
            config,
            speed: filter(),
            wheel_speed: filter(),
            torque: filter(),
            slip: filter(),
            last: SlipFriction {
                slip: 0.0,
                friction: 0.0,
                valid: false,
            },
            guard: MeasurementGuard::new(&vehicle, config.min_speed_mps),
            fault: None,
        }
    }

    /// Why the last measurement was rejected, if it was.
    pub fn fault(&self) -> Option<MeasurementFault> {
        self.fault
    }

    pub fn vehicle(&self) -> &Vehicle {
        &self.vehicle
    }

    /// Feeds tick k's measurement. One that fails the [`MeasurementGuard`] (non-finite, too
    /// slow, implausible, frozen, jumped) leaves the filters untouched and returns the last
    /// pair flagged invalid; [`InverseModel::fault`] says why.
    #[inline]
    pub fn update(&mut self, m: &Measurement) -> SlipFriction {
        self.fault = self.guard.check(m).err();
        if self.fault.is_some() {
            self.last.valid = false;
            return self.last;
        }
        let v = &self.vehicle;
        let speed = self.speed.update(m.speed_mps);
        let wheel = self.wheel_speed.update(m.wheel_speed_radps);
        let torque = self.torque.update(m.torque_nm);
        let force_vehicle_n = -v.mass_kg * speed.derivative;
        let force_wheel_n =
            (v.wheel_inertia_kgm2 * wheel.derivative + torque.value) / v.wheel_radius_m;
        let w = self.config.wheel_equation_weight;
        let friction = (w * force_wheel_n + (1.0 - w) * force_vehicle_n) / v.normal_force_n;
        let raw_slip = v.slip(m.speed_mps, m.wheel_speed_radps);
        let slip = if self.config.align_slip {
            self.slip.update(raw_slip).value
        } else {
            raw_slip
        };
        self.last = SlipFriction {
            slip,
            friction,
            valid: true,
        };
        self.last
    }

    pub fn reset(&mut self) {
        self.speed.reset();
        self.wheel_speed.reset();
        self.torque.reset();
        self.slip.reset();
        self.guard.reset();
        self.fault = None;
        self.last = SlipFriction {
            slip: 0.0,
            friction: 0.0,
            valid: false,
        };
    }
}
