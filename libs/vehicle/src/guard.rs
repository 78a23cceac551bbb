//! The plausibility check every consumer of measurements applies (the estimator and the
//! controller), and the readings it names.

use crate::Vehicle;
use slipstream_schemas::{Measurement, TICK_S};

/// Which reading a fault hits.
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
pub enum Signal {
    Speed,
    WheelSpeed,
    Torque,
}

impl Signal {
    pub const NAMES: &'static str = "speed, wheel_speed, torque";

    pub fn from_name(name: &str) -> Option<Self> {
        match name {
            "speed" => Some(Self::Speed),
            "wheel_speed" => Some(Self::WheelSpeed),
            "torque" => Some(Self::Torque),
            _ => None,
        }
    }

    /// The reading this signal names in a measurement.
    pub fn of(self, m: &mut Measurement) -> &mut f64 {
        match self {
            Self::Speed => &mut m.speed_mps,
            Self::WheelSpeed => &mut m.wheel_speed_radps,
            Self::Torque => &mut m.torque_nm,
        }
    }
}

/// Why a measurement was rejected.
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
pub enum MeasurementFault {
    /// NaN or ±∞ in a reading.
    NotFinite(Signal),
    /// Ground speed below the minimum the inverse model works at (zero or negative included).
    SpeedTooLow,
    /// Wheel speed below zero or above the free-rolling speed.
    WheelSpeedImplausible,
    /// Speed and wheel speed repeated exactly for several ticks: a stuck sensor.
    Frozen,
    /// Wheel speed changed more in one tick than the brake and the runway can make it.
    WheelSpeedJump,
}

impl std::fmt::Display for MeasurementFault {
    fn fmt(&self, f: &mut std::fmt::Formatter<'_>) -> std::fmt::Result {
        match self {
            Self::NotFinite(s) => {
                let name = match s {
                    Signal::Speed => "speed",
                    Signal::WheelSpeed => "wheel speed",
                    Signal::Torque => "torque",
                };
                write!(f, "{name} is not a finite number")
            }
            Self::SpeedTooLow => write!(f, "speed below the minimum (zero or negative?)"),
            Self::WheelSpeedImplausible => {
                write!(f, "wheel speed negative or above free rolling")
            }
            Self::Frozen => write!(f, "speed and wheel speed frozen (stuck sensor)"),
            Self::WheelSpeedJump => write!(f, "wheel speed jumped more than physics allows"),
        }
    }
}

/// The plausibility check every consumer of measurements applies: finite readings, a speed
/// above the minimum, a wheel speed between about 0 (a locked wheel reads noise around it) and
/// just above free rolling (a braked wheel never turns faster), no exact repeats for [`MeasurementGuard::FROZEN_TICKS`] ticks, and no
/// change of wheel speed beyond what the measured brake torque and the grip of the best runway
/// can cause, J Δω ∈ [−T, r F_z μ_max − T]·Δt (twice that, plus a margin for noise). A jump
/// that stays is accepted as the new level after [`MeasurementGuard::REACQUIRE_TICKS`] ticks.
#[derive(Debug, Clone)]
pub struct MeasurementGuard {
    min_speed_mps: f64,
    wheel_radius_m: f64,
    /// Δt / J [1/(N·m·s)·s²]: Δω per tick per N·m of net torque.
    step_per_torque: f64,
    /// r F_z μ_max: the most torque the runway can give the wheel [N·m].
    max_grip_torque_nm: f64,
    last_accepted: Option<Measurement>,
    repeats: u32,
    rejected_jumps: u32,
}

impl MeasurementGuard {
    /// Exact repeats of (v, ω) after which the sensor counts as frozen.
    pub const FROZEN_TICKS: u32 = 5;
    /// Ticks a jumped wheel speed is rejected before it is taken as the new level.
    pub const REACQUIRE_TICKS: u32 = 50;
    /// Peak friction coefficient no runway exceeds, for the jump bound.
    const MAX_FRICTION: f64 = 1.5;

    /// Slack on the wheel-speed bounds [rad/s] (sensor noise is ~0.005).
    const WHEEL_MARGIN_RADPS: f64 = 0.5;

    pub fn new(vehicle: &Vehicle, min_speed_mps: f64) -> Self {
        Self {
            min_speed_mps,
            wheel_radius_m: vehicle.wheel_radius_m,
            step_per_torque: TICK_S / vehicle.wheel_inertia_kgm2,
            max_grip_torque_nm: vehicle.wheel_radius_m
                * vehicle.normal_force_n
                * Self::MAX_FRICTION,
            last_accepted: None,
            repeats: 0,
            rejected_jumps: 0,
        }
    }

    /// Checks tick k's measurement; an accepted one becomes the reference for the next.
    pub fn check(&mut self, m: &Measurement) -> Result<(), MeasurementFault> {
        for (signal, value) in [
            (Signal::Speed, m.speed_mps),
            (Signal::WheelSpeed, m.wheel_speed_radps),
            (Signal::Torque, m.torque_nm),
        ] {
            if !value.is_finite() {
                return Err(MeasurementFault::NotFinite(signal));
            }
        }
        if m.speed_mps < self.min_speed_mps {
            return Err(MeasurementFault::SpeedTooLow);
        }
        let free_rolling = m.speed_mps / self.wheel_radius_m;
        if m.wheel_speed_radps < -Self::WHEEL_MARGIN_RADPS
            || m.wheel_speed_radps > 1.05 * free_rolling + Self::WHEEL_MARGIN_RADPS
        {
            return Err(MeasurementFault::WheelSpeedImplausible);
        }
        if let Some(last) = self.last_accepted {
            let same = m.speed_mps.to_bits() == last.speed_mps.to_bits()
                && m.wheel_speed_radps.to_bits() == last.wheel_speed_radps.to_bits();
            self.repeats = if same { self.repeats + 1 } else { 0 };
            if self.repeats >= Self::FROZEN_TICKS {
                return Err(MeasurementFault::Frozen);
            }
            let ticks = m.tick.saturating_sub(last.tick).max(1) as f64;
            let torque = m.torque_nm.abs().max(last.torque_nm.abs());
            let lowest = -2.0 * self.step_per_torque * torque * ticks;
            let highest =
                2.0 * self.step_per_torque * (self.max_grip_torque_nm - torque).max(0.0) * ticks;
            let step = m.wheel_speed_radps - last.wheel_speed_radps;
            if step < lowest - Self::WHEEL_MARGIN_RADPS || step > highest + Self::WHEEL_MARGIN_RADPS
            {
                self.rejected_jumps += 1;
                if self.rejected_jumps < Self::REACQUIRE_TICKS {
                    return Err(MeasurementFault::WheelSpeedJump);
                }
            }
        }
        self.rejected_jumps = 0;
        self.last_accepted = Some(*m);
        Ok(())
    }

    /// Back to the state before the first measurement.
    pub fn reset(&mut self) {
        self.last_accepted = None;
        self.repeats = 0;
        self.rejected_jumps = 0;
    }
}
