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
    /// Lengthen τ as the measured sensor noise grows (`None`: τ stays `differentiator_tau_s`).
    pub noise_stretch: Option<NoiseStretch>,
}

impl Default for InverseModelConfig {
    fn default() -> Self {
        Self {
            differentiator_tau_s: 0.01,
            wheel_equation_weight: 0.5,
            min_speed_mps: 1.0,
            align_slip: true,
            noise_stretch: None,
        }
    }
}

/// How far the differentiator's τ grows with the sensor noise (docs/physics.md#noise-stretch):
/// τ = `differentiator_tau_s` · clamp((f / `from_factor`)^`power`, 1, `max`), f the noise
/// factor of the measured ground speed (its noise over the reference σ 0.0045 m/s). μ̂ is a derivative, and its noise
/// falls about as τ^−1.5 while its lag grows as 2τ: under heavy noise a slower, cleaner μ̂ tells
/// the fit more than a fast one.
#[derive(serde::Serialize, Debug, Clone, Copy, PartialEq)]
pub struct NoiseStretch {
    pub from_factor: f64,
    pub power: f64,
    pub max: f64,
}

impl NoiseStretch {
    /// Chosen by sweep for `fuse` (docs/physics.md#noise-stretch): nothing up to twice the
    /// reference noise, then τ · (f / 2)^0.3, at most 2τ (reached at 20×).
    pub const DEFAULT: Self = Self {
        from_factor: 2.0,
        power: 0.3,
        max: 2.0,
    };

    /// The factor on τ at noise factor `factor`.
    pub fn stretch(&self, factor: f64) -> f64 {
        if factor <= self.from_factor {
            // No power to take at the usual noise, every tick.
            return 1.0;
        }
        (factor / self.from_factor)
            .powf(self.power)
            .clamp(1.0, self.max)
    }

    /// What is wrong with the settings, if anything.
    pub fn problem(&self) -> Option<String> {
        let positive = |x: f64| x.is_finite() && x > 0.0;
        if !(positive(self.from_factor) && positive(self.power)) {
            Some(format!(
                "noise stretch from {} and power {} must be finite and positive",
                self.from_factor, self.power
            ))
        } else if !(self.max.is_finite() && self.max >= 1.0) {
            Some(format!(
                "noise stretch bound {} must be finite and at least 1",
                self.max
            ))
        } else {
            None
        }
    }
}

/// The noise on the measured ground speed, as a multiple of the reference noise the estimators'
/// settings were chosen at (σ 0.0045 m/s, the suite's). The vehicle decelerates smoothly, so at
/// 1 kHz the second difference v[k] − 2 v[k−1] + v[k−2] is the sensor's noise, √6 σ, with a
/// blip of about Δv̇ · Δt at a change of surface; its mean absolute value is the level. The
/// level starts at the reference and is the plain mean of the first [`SpeedNoise::START`]
/// differences, then a forgotten mean (weight [`SpeedNoise::WEIGHT`] a tick) of differences
/// clipped at three times the level, so that a transient moves it little.
#[derive(Debug, Clone, PartialEq)]
struct SpeedNoise {
    level: f64,
    /// The last two accepted speeds, oldest first, and how many of them there are.
    history: [f64; 2],
    in_history: usize,
    differences: u32,
}

impl SpeedNoise {
    /// The speed noise the settings were chosen at [m/s].
    const REFERENCE_SIGMA_MPS: f64 = 0.0045;
    const START: u32 = 200;
    const WEIGHT: f64 = 0.002;

    /// E|v[k] − 2 v[k−1] + v[k−2]| at the reference noise: σ √6 √(2/π).
    fn reference_level() -> f64 {
        Self::REFERENCE_SIGMA_MPS * 6f64.sqrt() * (2.0 / std::f64::consts::PI).sqrt()
    }

    fn new() -> Self {
        Self {
            level: Self::reference_level(),
            history: [0.0; 2],
            in_history: 0,
            differences: 0,
        }
    }

    /// Feeds an accepted measurement's ground speed.
    fn update(&mut self, speed_mps: f64) {
        if self.in_history == 2 {
            let [older, last] = self.history;
            let d2 = (speed_mps - 2.0 * last + older).abs();
            self.differences = self.differences.saturating_add(1);
            if self.differences <= Self::START {
                self.level += (d2 - self.level) / f64::from(self.differences);
            } else {
                self.level += Self::WEIGHT * (d2.min(3.0 * self.level) - self.level);
            }
        }
        self.history = [self.history[1], speed_mps];
        self.in_history = (self.in_history + 1).min(2);
    }

    /// A gap in the measurements: the next difference starts after it.
    fn gap(&mut self) {
        self.in_history = 0;
    }

    /// The measured noise over the reference (1 until measured).
    fn factor(&self) -> f64 {
        self.level / Self::reference_level()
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
    noise: SpeedNoise,
    /// The differentiators' τ now [s].
    tau_s: f64,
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
            noise: SpeedNoise::new(),
            tau_s: config.differentiator_tau_s,
        }
    }

    /// The differentiators' τ now [s]: `differentiator_tau_s`, or more under noise with a
    /// [`NoiseStretch`].
    pub fn tau_s(&self) -> f64 {
        self.tau_s
    }

    /// Follows the measured noise with τ, where the settings ask for it. τ moves in steps of
    /// at least 1 %, so that its filters are not recomputed every tick.
    fn follow_noise(&mut self, speed_mps: f64) {
        let Some(stretch) = self.config.noise_stretch else {
            return;
        };
        self.noise.update(speed_mps);
        let tau = self.config.differentiator_tau_s * stretch.stretch(self.noise.factor());
        if (tau / self.tau_s - 1.0).abs() > 0.01 {
            self.retune(tau);
        }
    }

    fn retune(&mut self, tau_s: f64) {
        self.tau_s = tau_s;
        for filter in [
            &mut self.speed,
            &mut self.wheel_speed,
            &mut self.torque,
            &mut self.slip,
        ] {
            filter.set_tau(tau_s, TICK_S);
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
            self.noise.gap();
            self.last.valid = false;
            return self.last;
        }
        self.follow_noise(m.speed_mps);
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
        self.noise = SpeedNoise::new();
        if self.tau_s != self.config.differentiator_tau_s {
            self.retune(self.config.differentiator_tau_s);
        }
        self.last = SlipFriction {
            slip: 0.0,
            friction: 0.0,
            valid: false,
        };
    }
}

#[cfg(test)]
mod tests {
    use super::*;
    use rand::rngs::Xoshiro256PlusPlus;
    use rand::{RngExt, SeedableRng};

    /// A braking run's measurements: v falling at 8 m/s², the wheel at a slip of 0.1, both
    /// speeds with Gaussian noise of `factor` times the reference σ.
    fn measurements(factor: f64, ticks: u64) -> impl Iterator<Item = Measurement> {
        let vehicle = Vehicle::REFERENCE;
        let mut rng = Xoshiro256PlusPlus::seed_from_u64(7);
        let sigma = factor * SpeedNoise::REFERENCE_SIGMA_MPS;
        let mut gauss = move || {
            let (u, w): (f64, f64) = (rng.random(), rng.random());
            (-2.0 * (1.0 - u).ln()).sqrt() * (std::f64::consts::TAU * w).cos()
        };
        (0..ticks).map(move |tick| {
            let v = 80.0 - 8.0 * tick as f64 * TICK_S;
            Measurement {
                tick,
                t_ns: tick * 1_000_000,
                speed_mps: v + sigma * gauss(),
                wheel_speed_radps: 0.9 * v / vehicle.wheel_radius_m + sigma * gauss(),
                torque_nm: 1500.0,
            }
        })
    }

    #[test]
    fn the_speed_noise_reads_the_factor_of_the_reference() {
        for factor in [1.0, 3.0, 10.0, 20.0] {
            let mut noise = SpeedNoise::new();
            assert_eq!(noise.factor(), 1.0);
            for m in measurements(factor, 3000) {
                noise.update(m.speed_mps);
            }
            let read = noise.factor();
            assert!((read / factor - 1.0).abs() < 0.1, "{factor}×: read {read}");
        }
    }

    #[test]
    fn tau_stretches_under_noise_only_where_asked() {
        let stretched = InverseModelConfig {
            noise_stretch: Some(NoiseStretch::DEFAULT),
            ..InverseModelConfig::default()
        };
        for (config, factor, tau) in [
            (stretched, 1.0, 0.01),
            (stretched, 20.0, 0.02),
            (InverseModelConfig::default(), 20.0, 0.01),
        ] {
            let mut model = InverseModel::new(Vehicle::REFERENCE, config);
            for m in measurements(factor, 3000) {
                assert!(model.update(&m).valid, "{m:?}");
            }
            assert!(
                (model.tau_s() / tau - 1.0).abs() < 0.02,
                "{factor}×, {:?}: τ {}",
                config.noise_stretch,
                model.tau_s()
            );
            model.reset();
            assert_eq!(model.tau_s(), 0.01);
        }
        // From twice the reference, τ (f / 2)^0.3, at most 2τ.
        let s = NoiseStretch::DEFAULT;
        assert_eq!(s.stretch(1.5), 1.0);
        assert!((s.stretch(10.0) - 5f64.powf(0.3)).abs() < 1e-12);
        assert_eq!(s.stretch(100.0), 2.0);
        assert!(NoiseStretch { max: 0.5, ..s }
            .problem()
            .unwrap()
            .contains("bound"));
        assert!(NoiseStretch {
            power: f64::NAN,
            ..s
        }
        .problem()
        .is_some());
        assert!(s.problem().is_none());
    }
}
