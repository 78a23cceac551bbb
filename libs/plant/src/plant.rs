//! The quarter-car plant (paper eq. 1–3) integrated tick by tick.

use crate::faults::{FaultInjector, SensorFault};
use crate::{Friction, Runway, Vehicle, TICK_NS, TICK_S};
use rand::{rngs::StdRng, SeedableRng};
use rand_distr::{Distribution, Normal};
use slipstream_schemas::{Measurement, Truth};

/// Slip at or above which the wheel counts as locked.
const LOCKED_SLIP: f64 = 0.99;
/// Largest slip-eigenvalue × sub-step product allowed: RK4 is stable to 2.78 and accurate to
/// about 1e-4 per step at 0.5.
const STIFFNESS_STEP: f64 = 0.5;
/// Upper bound on sub-steps per tick, reached only near standstill.
const MAX_SUBSTEPS: u32 = 256;

/// Standard deviations of the additive white Gaussian sensor noise.
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct SensorNoise {
    /// On the measured ground speed [m/s].
    pub speed_sigma_mps: f64,
    /// On the measured wheel speed [rad/s].
    pub wheel_speed_sigma_radps: f64,
}

impl SensorNoise {
    /// No noise at all.
    pub const NONE: Self = Self {
        speed_sigma_mps: 0.0,
        wheel_speed_sigma_radps: 0.0,
    };
    /// The authors' band-limited noise of power 1e-7 at 5 ms, as white noise (docs/physics.md#sensors-and-noise).
    pub const AUTHORS: Self = Self {
        speed_sigma_mps: 0.0045,
        wheel_speed_sigma_radps: 0.0045,
    };
}

/// Everything that defines one braking run of the plant.
#[derive(Debug, Clone, PartialEq)]
pub struct PlantConfig {
    pub vehicle: Vehicle,
    pub runway: Runway,
    /// Ground speed at touchdown; the wheel starts free-rolling (zero slip).
    pub initial_speed_mps: f64,
    /// The run ends when the ground speed falls to this.
    pub stop_speed_mps: f64,
    /// The run ends at this simulated time if it has not stopped.
    pub time_limit_s: f64,
    pub noise: SensorNoise,
    /// Seed of the sensor noise.
    pub seed: u64,
    /// Faults injected into the measurements (none in the suite).
    pub faults: Vec<SensorFault>,
}

/// A configuration the plant cannot run.
#[derive(Debug, Clone, PartialEq, thiserror::Error)]
pub enum PlantError {
    #[error("vehicle parameters must be finite and positive: {0:?}")]
    Vehicle(Vehicle),
    #[error("initial speed {initial} m/s must be finite and above the stop speed {stop} m/s, which must be positive")]
    Speeds { initial: f64, stop: f64 },
    #[error("time limit {0} s must be finite and positive")]
    TimeLimit(f64),
    #[error("sensor noise must be finite and non-negative: {0:?}")]
    Noise(SensorNoise),
}

/// Where the run stands.
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
pub enum PlantStatus {
    Running,
    /// Ground speed reached the stop speed.
    Stopped,
    /// The time limit passed first.
    TimeLimit,
}

/// The samples the plant publishes at a tick.
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct Tick {
    pub measurement: Measurement,
    pub truth: Truth,
}

#[derive(Debug, Clone, Copy)]
struct State {
    position_m: f64,
    speed_mps: f64,
    wheel_speed_radps: f64,
}

/// The braking plant: call [`Plant::observe`] for tick k's samples, then [`Plant::advance`] with
/// the command to integrate to tick k + 1.
#[derive(Debug)]
pub struct Plant {
    config: PlantConfig,
    state: State,
    tick: u64,
    /// Torque applied over the last interval.
    torque_nm: f64,
    status: PlantStatus,
    segment_hint: usize,
    rng: StdRng,
    speed_noise: Normal<f64>,
    wheel_noise: Normal<f64>,
    injector: FaultInjector,
}

impl Plant {
    pub fn new(config: PlantConfig) -> Result<Self, PlantError> {
        if !config.vehicle.is_physical() {
            return Err(PlantError::Vehicle(config.vehicle));
        }
        let (initial, stop) = (config.initial_speed_mps, config.stop_speed_mps);
        if !(initial.is_finite() && stop.is_finite() && stop > 0.0 && initial > stop) {
            return Err(PlantError::Speeds { initial, stop });
        }
        if !(config.time_limit_s.is_finite() && config.time_limit_s > 0.0) {
            return Err(PlantError::TimeLimit(config.time_limit_s));
        }
        let noise = config.noise;
        let sigma_ok = |s: f64| s.is_finite() && s >= 0.0;
        if !(sigma_ok(noise.speed_sigma_mps) && sigma_ok(noise.wheel_speed_sigma_radps)) {
            return Err(PlantError::Noise(noise));
        }
        let (Ok(speed_noise), Ok(wheel_noise)) = (
            Normal::new(0.0, noise.speed_sigma_mps),
            Normal::new(0.0, noise.wheel_speed_sigma_radps),
        ) else {
            return Err(PlantError::Noise(noise));
        };
        let state = State {
            position_m: 0.0,
            speed_mps: initial,
            wheel_speed_radps: config.vehicle.rolling_wheel_speed(initial),
        };
        let injector = FaultInjector::new(config.faults.clone());
        Ok(Self {
            rng: StdRng::seed_from_u64(config.seed),
            config,
            state,
            tick: 0,
            torque_nm: 0.0,
            status: PlantStatus::Running,
            segment_hint: 0,
            speed_noise,
            wheel_noise,
            injector,
        })
    }

    pub fn config(&self) -> &PlantConfig {
        &self.config
    }

    /// The tick the next [`Plant::observe`] describes.
    pub fn tick(&self) -> u64 {
        self.tick
    }

    pub fn status(&self) -> PlantStatus {
        self.status
    }

    /// Simulated time of the current tick [s].
    pub fn time_s(&self) -> f64 {
        self.tick as f64 * TICK_S
    }

    /// Tick k's measurement (with fresh sensor noise) and truth.
    pub fn observe(&mut self) -> Tick {
        let vehicle = &self.config.vehicle;
        let State {
            position_m,
            speed_mps,
            wheel_speed_radps,
        } = self.state;
        let t_s = self.time_s();
        let segment = self
            .config
            .runway
            .segment_at(t_s, position_m, &mut self.segment_hint);
        let slip = vehicle.slip(speed_mps, wheel_speed_radps);
        let t_ns = self.tick * TICK_NS;
        let truth = Truth {
            tick: self.tick,
            t_ns,
            position_m,
            speed_mps,
            wheel_speed_radps,
            slip,
            friction: segment.friction.mu(slip),
            optimal_slip: segment.optimum.slip,
            optimal_friction: segment.optimum.friction,
            torque_nm: self.torque_nm,
            surface: segment.surface.code(),
            wheel_locked: u32::from(slip >= LOCKED_SLIP),
        };
        let measurement = Measurement {
            tick: self.tick,
            t_ns,
            speed_mps: speed_mps + self.speed_noise.sample(&mut self.rng),
            wheel_speed_radps: wheel_speed_radps + self.wheel_noise.sample(&mut self.rng),
            torque_nm: self.torque_nm,
        };
        let measurement = self.injector.apply(t_s, measurement);
        Tick { measurement, truth }
    }

    /// Applies `torque_nm` (clamped to ≥ 0: a brake cannot drive the wheel) over
    /// [t_k, t_k+1), integrates to tick k + 1 and returns the new status.
    pub fn advance(&mut self, torque_nm: f64) -> PlantStatus {
        self.integrate_tick(torque_nm, 1)
    }

    /// [`Plant::advance`] with `factor` times the usual sub-steps, for the convergence tests.
    #[cfg(test)]
    fn advance_with_substeps(&mut self, torque_nm: f64, factor: u32) -> PlantStatus {
        self.integrate_tick(torque_nm, factor.max(1))
    }

    fn integrate_tick(&mut self, torque_nm: f64, factor: u32) -> PlantStatus {
        if self.status != PlantStatus::Running {
            return self.status;
        }
        let torque_nm = if torque_nm.is_finite() {
            torque_nm.max(0.0)
        } else {
            self.torque_nm
        };
        let t_s = self.time_s();
        let friction = self
            .config
            .runway
            .segment_at(t_s, self.state.position_m, &mut self.segment_hint)
            .friction;
        let substeps = self.substeps(&friction) * factor;
        let h = TICK_S / f64::from(substeps);
        for _ in 0..substeps {
            self.state = rk4_step(&self.config.vehicle, &friction, torque_nm, self.state, h);
        }
        self.torque_nm = torque_nm;
        self.tick += 1;
        self.status = if self.state.speed_mps <= self.config.stop_speed_mps {
            PlantStatus::Stopped
        } else if self.time_s() >= self.config.time_limit_s {
            PlantStatus::TimeLimit
        } else {
            PlantStatus::Running
        };
        self.status
    }

    /// Sub-steps this tick needs: the slip dynamics have an eigenvalue of about
    /// r² F_z μ'(0) / (J v), which grows as the aircraft slows.
    fn substeps(&self, friction: &Friction) -> u32 {
        let v = &self.config.vehicle;
        let eigenvalue =
            v.wheel_radius_m * v.wheel_radius_m * v.normal_force_n * friction.max_slope()
                / (v.wheel_inertia_kgm2 * self.state.speed_mps.max(1e-3));
        let n = (eigenvalue * TICK_S / STIFFNESS_STEP).ceil();
        (n as u32).clamp(1, MAX_SUBSTEPS)
    }
}

/// Time derivatives (ẋ, v̇, ω̇) of the quarter-car (paper eq. 1–2). A wheel at rest whose brake
/// holds more torque than the road exerts stays at rest.
#[inline]
fn derivative(vehicle: &Vehicle, friction: &Friction, torque_nm: f64, s: State) -> State {
    let slip = vehicle.slip(s.speed_mps, s.wheel_speed_radps);
    let force_n = friction.mu(slip) * vehicle.normal_force_n;
    let mut wheel_accel =
        (vehicle.wheel_radius_m * force_n - torque_nm) / vehicle.wheel_inertia_kgm2;
    if s.wheel_speed_radps <= 0.0 && wheel_accel < 0.0 {
        wheel_accel = 0.0;
    }
    State {
        position_m: s.speed_mps,
        speed_mps: -force_n / vehicle.mass_kg,
        wheel_speed_radps: wheel_accel,
    }
}

#[inline]
fn rk4_step(vehicle: &Vehicle, friction: &Friction, torque_nm: f64, s: State, h: f64) -> State {
    let f = |s| derivative(vehicle, friction, torque_nm, s);
    let add = |s: State, d: State, k: f64| State {
        position_m: s.position_m + k * d.position_m,
        speed_mps: s.speed_mps + k * d.speed_mps,
        wheel_speed_radps: s.wheel_speed_radps + k * d.wheel_speed_radps,
    };
    let k1 = f(s);
    let k2 = f(add(s, k1, h / 2.0));
    let k3 = f(add(s, k2, h / 2.0));
    let k4 = f(add(s, k3, h));
    let mut next = State {
        position_m: s.position_m
            + h / 6.0 * (k1.position_m + 2.0 * (k2.position_m + k3.position_m) + k4.position_m),
        speed_mps: s.speed_mps
            + h / 6.0 * (k1.speed_mps + 2.0 * (k2.speed_mps + k3.speed_mps) + k4.speed_mps),
        wheel_speed_radps: s.wheel_speed_radps
            + h / 6.0
                * (k1.wheel_speed_radps
                    + 2.0 * (k2.wheel_speed_radps + k3.wheel_speed_radps)
                    + k4.wheel_speed_radps),
    };
    next.wheel_speed_radps = next.wheel_speed_radps.max(0.0);
    next
}

#[cfg(test)]
mod tests {
    use super::*;
    use slipstream_schemas::SurfaceCode;

    fn config(surface: SurfaceCode) -> PlantConfig {
        PlantConfig {
            vehicle: Vehicle::REFERENCE,
            runway: Runway::uniform(surface).unwrap(),
            initial_speed_mps: 80.0,
            stop_speed_mps: 15.0,
            time_limit_s: 120.0,
            noise: SensorNoise::NONE,
            seed: 1,
            faults: Vec::new(),
        }
    }

    /// Brakes with a torque that holds the slip near `slip` by a crude proportional law, so the
    /// test exercises the stiff regime at low speed.
    fn stop_distance(mut plant: Plant, factor: Option<u32>) -> (f64, u64) {
        let mut torque = 0.0;
        loop {
            let tick = plant.observe();
            torque =
                (torque + 20_000.0 * (0.1 - tick.truth.slip) * TICK_S * 100.0).clamp(0.0, 3764.0);
            let status = match factor {
                Some(f) => plant.advance_with_substeps(torque, f),
                None => plant.advance(torque),
            };
            if status != PlantStatus::Running {
                return (plant.observe().truth.position_m, plant.tick());
            }
        }
    }

    #[test]
    fn integration_has_converged_at_the_chosen_step() {
        for surface in [SurfaceCode::DryAsphalt, SurfaceCode::Snow] {
            let (coarse, ticks) = stop_distance(Plant::new(config(surface)).unwrap(), None);
            let (fine, fine_ticks) = stop_distance(Plant::new(config(surface)).unwrap(), Some(8));
            assert_eq!(ticks, fine_ticks, "{surface}");
            assert!(
                (coarse - fine).abs() < 1e-3,
                "{surface}: {coarse} m vs {fine} m with 8× the sub-steps"
            );
        }
    }

    #[test]
    fn free_rolling_wheel_does_not_slow_down() {
        let mut plant = Plant::new(config(SurfaceCode::DryAsphalt)).unwrap();
        for _ in 0..1000 {
            plant.advance(0.0);
        }
        let truth = plant.observe().truth;
        assert!((truth.speed_mps - 80.0).abs() < 1e-9);
        assert!(truth.slip.abs() < 1e-9);
        assert!((truth.position_m - 80.0).abs() < 1e-6);
    }

    #[test]
    fn excessive_torque_locks_the_wheel_and_keeps_it_locked() {
        let mut plant = Plant::new(config(SurfaceCode::WetAsphalt)).unwrap();
        for _ in 0..2000 {
            plant.advance(3764.0);
        }
        let truth = plant.observe().truth;
        assert_eq!(truth.wheel_speed_radps, 0.0);
        assert_eq!(truth.wheel_locked, 1);
        assert!(truth.speed_mps < 80.0);
    }

    #[test]
    fn noise_is_seeded() {
        let mut cfg = config(SurfaceCode::Snow);
        cfg.noise = SensorNoise::AUTHORS;
        let run = |seed| {
            let mut cfg = cfg.clone();
            cfg.seed = seed;
            let mut plant = Plant::new(cfg).unwrap();
            (0..10)
                .map(|_| {
                    let m = plant.observe().measurement;
                    plant.advance(500.0);
                    m.speed_mps
                })
                .collect::<Vec<_>>()
        };
        assert_eq!(run(3), run(3));
        assert_ne!(run(3), run(4));
    }

    #[test]
    fn bad_configurations_are_refused() {
        let mut cfg = config(SurfaceCode::Snow);
        cfg.stop_speed_mps = 90.0;
        assert!(matches!(Plant::new(cfg), Err(PlantError::Speeds { .. })));
        let mut cfg = config(SurfaceCode::Snow);
        cfg.noise.speed_sigma_mps = -1.0;
        assert!(matches!(Plant::new(cfg), Err(PlantError::Noise(_))));
    }
}
