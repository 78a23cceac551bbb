//! Vehicle parameters of the quarter-car model.

use crate::GRAVITY_MPS2;

/// Mass, wheel inertia and radius of the braked quarter of the aircraft.
#[derive(serde::Serialize, Debug, Clone, Copy, PartialEq)]
pub struct Vehicle {
    /// Mass M carried by the wheel [kg].
    pub mass_kg: f64,
    /// Wheel moment of inertia J [kg·m²].
    pub wheel_inertia_kgm2: f64,
    /// Wheel radius r [m].
    pub wheel_radius_m: f64,
    /// Normal load F_z [N].
    pub normal_force_n: f64,
    /// Largest torque the brake can apply [N·m]; the controller's output scale.
    pub max_brake_torque_nm: f64,
}

impl Vehicle {
    /// The authors' public simulation model (profile `reference`, docs/physics.md#vehicle-profiles).
    pub const REFERENCE: Self = Self::with_weight(800.0, 0.45, 0.3, 3764.0);
    /// The values printed in the paper (profile `paper-text`); braking its heavy wheel needs
    /// about 150 kN·m.
    pub const PAPER_TEXT: Self = Self::with_weight(1600.0, 4500.0, 0.3, 200_000.0);

    /// A vehicle whose normal load is its weight, F_z = M g.
    pub const fn with_weight(
        mass_kg: f64,
        wheel_inertia_kgm2: f64,
        wheel_radius_m: f64,
        max_brake_torque_nm: f64,
    ) -> Self {
        Self {
            mass_kg,
            wheel_inertia_kgm2,
            wheel_radius_m,
            normal_force_n: mass_kg * GRAVITY_MPS2,
            max_brake_torque_nm,
        }
    }

    /// Whether every parameter is finite and positive.
    pub fn is_physical(&self) -> bool {
        [
            self.mass_kg,
            self.wheel_inertia_kgm2,
            self.wheel_radius_m,
            self.normal_force_n,
            self.max_brake_torque_nm,
        ]
        .iter()
        .all(|x| x.is_finite() && *x > 0.0)
    }

    /// Wheel speed of a free-rolling wheel at ground speed v (zero slip).
    pub fn rolling_wheel_speed(&self, speed_mps: f64) -> f64 {
        speed_mps / self.wheel_radius_m
    }

    /// Slip λ = 1 − r ω / v (paper eq. 3).
    #[inline]
    pub fn slip(&self, speed_mps: f64, wheel_speed_radps: f64) -> f64 {
        1.0 - self.wheel_radius_m * wheel_speed_radps / speed_mps
    }
}
