use super::{EstimatorInput, OptimalSlipEstimator, RawEstimate, LOCKED_SLIP};
use crate::pipeline::{MAX_PLAUSIBLE_OPTIMAL_SLIP, MIN_PLAUSIBLE_OPTIMAL_SLIP};
use slipstream_schemas::{VariantCode, TICK_S};

/// `esc`: extremum seeking, the model-free scheme of anti-skid practice
/// (docs/estimators.md#esc). No curve and no network: the set point is a centre plus a sine
/// dither, the dither's echo in the measured friction tells which side of the peak the centre
/// is on, and the centre climbs the slope towards the peak.
///
/// The local slope dμ/dλ is the ratio of the dither's echoes in high-passed μ̂ and in
/// high-passed λ̂: each is demodulated at the dither's frequency (a forgotten mean of the
/// signal times e^(−iωt), about one period of memory) and the slope is Re(F / S). Both echoes
/// carry the same lag of the slip loop and the actuator, so the ratio does not depend on it
/// (plain demodulation against the commanded sine loses the slope when the lag nears 90°),
/// and a change of surface, which moves λ̂ and μ̂ without the dither's rhythm, averages out of
/// both. The centre moves by at most `rate_per_s` a second, in proportion
/// to slope / (|slope| + `slope_scale`), so that the steep rise before a peak and the gentle
/// fall past a snowy one both move it at a useful speed. A locking wheel's pairs say the set
/// point is more than the runway holds: they step the centre down at the full rate, and the
/// echoes start again once the wheel turns.
#[derive(Debug, Clone)]
pub struct ExtremumSeeking {
    config: EscConfig,
    centre: f64,
    /// Previous (λ̂, μ̂), for the high-pass filters; `None` after a gap.
    previous: Option<(f64, f64)>,
    high_passed: (f64, f64),
    /// The dither's echo in λ̂ and in μ̂: forgotten means of hp(λ̂)·e^(−iωt) and of
    /// hp(μ̂)·e^(−iωt), as (in-phase, quadrature).
    slip_echo: (f64, f64),
    friction_echo: (f64, f64),
    /// The dithered set point of the last tick, asked of the controller: the centre is the
    /// answer, the dither is excitation (docs/estimators.md#answer-and-target).
    target: f64,
}

/// Settings of `esc`.
#[derive(serde::Serialize, Debug, Clone, Copy, PartialEq)]
pub struct EscConfig {
    /// Centre at the first tick.
    pub initial_slip: f64,
    /// Dither amplitude (slip).
    pub amplitude: f64,
    /// Dither period.
    pub period_ticks: u64,
    /// Time constant of the high-pass filters that take the dither's echo out of λ̂ and μ̂.
    pub high_pass_tau_s: f64,
    /// Memory of the echoes' demodulation (a forgotten mean of about this many ticks).
    pub memory_ticks: f64,
    /// Fastest speed of the centre.
    pub rate_per_s: f64,
    /// Slope at which the centre moves at half its fastest speed.
    pub slope_scale: f64,
    /// Range of the centre. With the dither about it, the set point must stay in the range
    /// of peaks some runway has (docs/estimators.md#physical-sanity): bounded there, the
    /// dither's low half would be cut off and its echo would no longer show the slope.
    pub min_slip: f64,
    pub max_slip: f64,
    /// The σ it offers: a constant, as `fixed` (the method has no measure of its own error),
    /// sized so that its 2σ band covers about 95 % of the generalisation sweep's ticks.
    pub sigma: f64,
}

impl EscConfig {
    /// Chosen on the suite and the generalisation sweep (docs/estimators.md#esc).
    pub const DEFAULT: Self = Self {
        initial_slip: 0.1,
        amplitude: 0.015,
        period_ticks: 200,
        high_pass_tau_s: 0.032,
        memory_ticks: 200.0,
        rate_per_s: 0.3,
        slope_scale: 1.5,
        min_slip: 0.045,
        max_slip: 0.5,
        sigma: 0.09,
    };

    /// What is wrong with the settings, if anything.
    pub fn problem(&self) -> Option<String> {
        let positive = |x: f64| x.is_finite() && x > 0.0;
        if !(positive(self.min_slip) && self.min_slip < self.max_slip && self.max_slip < 1.0) {
            Some(format!(
                "centre range [{}, {}] must lie inside (0, 1)",
                self.min_slip, self.max_slip
            ))
        } else if !(self.min_slip..=self.max_slip).contains(&self.initial_slip) {
            Some(format!(
                "initial slip {} must lie in the centre range [{}, {}]",
                self.initial_slip, self.min_slip, self.max_slip
            ))
        } else if !(self.amplitude.is_finite() && (0.0..0.2).contains(&self.amplitude)) {
            Some(format!(
                "dither amplitude {} must be in [0, 0.2)",
                self.amplitude
            ))
        } else if !(self.min_slip - self.amplitude >= MIN_PLAUSIBLE_OPTIMAL_SLIP
            && self.max_slip + self.amplitude <= MAX_PLAUSIBLE_OPTIMAL_SLIP)
        {
            Some(format!(
                "centre range [{}, {}] ± the dither {} must stay inside the plausible optima [{MIN_PLAUSIBLE_OPTIMAL_SLIP}, {MAX_PLAUSIBLE_OPTIMAL_SLIP}]",
                self.min_slip, self.max_slip, self.amplitude
            ))
        } else if self.period_ticks < 4 {
            Some(format!(
                "dither period {} ticks must be at least 4",
                self.period_ticks
            ))
        } else if !(positive(self.high_pass_tau_s)
            && self.memory_ticks.is_finite()
            && self.memory_ticks >= 1.0
            && positive(self.rate_per_s)
            && positive(self.slope_scale)
            && positive(self.sigma))
        {
            Some(
                "high-pass time constant, rate, slope scale and σ must be finite and positive, memory at least 1 tick"
                    .to_owned(),
            )
        } else {
            None
        }
    }
}

impl ExtremumSeeking {
    pub fn new(config: EscConfig) -> Self {
        Self {
            config,
            centre: config.initial_slip,
            previous: None,
            high_passed: (0.0, 0.0),
            slip_echo: (0.0, 0.0),
            friction_echo: (0.0, 0.0),
            target: f64::NAN,
        }
    }

    /// The centre of the dither: the current estimate of the peak.
    pub fn centre(&self) -> f64 {
        self.centre
    }

    /// The measured slope dμ/dλ about the centre; 0 while the dither has not yet shown one.
    pub fn slope(&self) -> f64 {
        // The two echoes share the slip loop's lag, so the ratio of the phasors is the slope
        // whatever that lag: Re(F / S) = Re(F · S̄) / |S|².
        let (s, f) = (self.slip_echo, self.friction_echo);
        let power = s.0 * s.0 + s.1 * s.1;
        // Where the slip's echo is under 4 % of the dither's own (amplitude / 2), the echoes
        // are noise: no slope. (A low set point at high speed is followed at about 10 %.)
        let floor = (0.02 * self.config.amplitude).powi(2);
        if power > floor.max(1e-24) {
            (f.0 * s.0 + f.1 * s.1) / power
        } else {
            0.0
        }
    }

    /// The dither's phase at `tick` [rad].
    fn phase(&self, tick: u64) -> f64 {
        let period = self.config.period_ticks;
        std::f64::consts::TAU * (tick % period) as f64 / period as f64
    }

    fn dither(&self, tick: u64) -> f64 {
        self.config.amplitude * self.phase(tick).sin()
    }

    fn learn(&mut self, tick: u64, slip: f64, friction: f64) {
        let c = &self.config;
        let alpha = c.high_pass_tau_s / (c.high_pass_tau_s + TICK_S);
        if let Some((last_slip, last_friction)) = self.previous {
            let (hs, hf) = self.high_passed;
            self.high_passed = (
                alpha * (hs + slip - last_slip),
                alpha * (hf + friction - last_friction),
            );
            let (hs, hf) = self.high_passed;
            let weight = 1.0 / c.memory_ticks;
            let (sin, cos) = self.phase(tick).sin_cos();
            let mean = |echo: &mut (f64, f64), x: f64| {
                echo.0 += weight * (x * sin - echo.0);
                echo.1 += weight * (x * cos - echo.1);
            };
            mean(&mut self.slip_echo, hs);
            mean(&mut self.friction_echo, hf);
            let slope = self.slope();
            self.centre += c.rate_per_s * TICK_S * slope / (slope.abs() + c.slope_scale);
        }
        self.previous = Some((slip, friction));
    }
}

impl OptimalSlipEstimator for ExtremumSeeking {
    fn variant(&self) -> VariantCode {
        VariantCode::Esc
    }

    fn estimate(&mut self, input: &EstimatorInput) -> RawEstimate {
        let usable = input.valid && input.slip.is_finite() && input.friction.is_finite();
        if usable && input.slip >= LOCKED_SLIP {
            // The lock's pairs would swamp the echoes: start them again once the wheel turns,
            // from a lower centre.
            let centre = self.centre - self.config.rate_per_s * TICK_S;
            *self = Self {
                centre,
                ..Self::new(self.config)
            };
        } else if usable {
            self.learn(input.tick, input.slip, input.friction);
        } else {
            self.previous = None;
        }
        self.centre = self
            .centre
            .clamp(self.config.min_slip, self.config.max_slip);
        self.target = self.centre + self.dither(input.tick);
        RawEstimate {
            optimal_slip: self.centre,
            sigma: self.config.sigma,
            valid: true,
        }
    }

    fn target(&self) -> Option<f64> {
        Some(self.target)
    }

    fn reset(&mut self) {
        *self = Self::new(self.config);
    }
}

#[cfg(test)]
mod tests {
    use super::*;
    use slipstream_plant::Friction;
    use slipstream_schemas::SurfaceCode;

    /// The wheel follows the set point exactly: the centre should settle on the curve's peak.
    fn seek(surface: SurfaceCode, from: f64, ticks: u64) -> ExtremumSeeking {
        let friction = Friction::of_surface(surface).unwrap();
        let mut esc = ExtremumSeeking::new(EscConfig {
            initial_slip: from,
            ..EscConfig::DEFAULT
        });
        let mut set_point = from;
        for tick in 0..ticks {
            let answer = esc.estimate(&EstimatorInput::pair(
                tick,
                set_point,
                friction.mu(set_point),
            ));
            // The answer is the centre; the slip asked of the controller carries the dither.
            assert_eq!(answer.optimal_slip, esc.centre());
            set_point = esc.target().unwrap();
            assert!(
                (set_point - answer.optimal_slip).abs() <= EscConfig::DEFAULT.amplitude + 1e-12
            );
        }
        esc
    }

    #[test]
    fn the_centre_climbs_to_the_peak_from_either_side() {
        for surface in [
            SurfaceCode::DryAsphalt,
            SurfaceCode::WetAsphalt,
            SurfaceCode::Snow,
        ] {
            let optimum = Friction::of_surface(surface).unwrap().optimum().slip;
            for from in [0.03, 0.3] {
                // Past a snowy peak the friction falls by only 0.06 per unit of slip: the
                // centre comes down at about 0.012 a second, the price of a model-free method.
                let ticks = if surface == SurfaceCode::Snow && from > optimum {
                    30_000
                } else {
                    5_000
                };
                let esc = seek(surface, from, ticks);
                assert!(
                    (esc.centre() - optimum).abs() < 0.015,
                    "{surface} from {from}: centre {} vs λ* {optimum}",
                    esc.centre()
                );
            }
        }
    }

    #[test]
    fn a_locking_wheel_steps_the_centre_down() {
        let mut esc = ExtremumSeeking::new(EscConfig::DEFAULT);
        let before = esc.centre();
        for tick in 0..100 {
            esc.estimate(&EstimatorInput::pair(tick, 1.0, 0.1));
        }
        let expected = before - 100.0 * EscConfig::DEFAULT.rate_per_s * TICK_S;
        assert!((esc.centre() - expected).abs() < 1e-12, "{}", esc.centre());
        assert_eq!(esc.slope(), 0.0);
    }

    #[test]
    fn the_answer_is_deterministic_and_reset_restarts_it() {
        let run = |esc: &mut ExtremumSeeking| {
            (0..300)
                .map(|t| {
                    let answer =
                        esc.estimate(&EstimatorInput::pair(t, 0.05 + 1e-4 * t as f64, 0.5));
                    (answer.optimal_slip, esc.target().unwrap())
                })
                .collect::<Vec<_>>()
        };
        let mut esc = ExtremumSeeking::new(EscConfig::DEFAULT);
        let first = run(&mut esc);
        esc.reset();
        assert_eq!(run(&mut esc), first);
    }

    #[test]
    fn bad_settings_are_named() {
        assert!(EscConfig::DEFAULT.problem().is_none());
        let bad = EscConfig {
            period_ticks: 2,
            ..EscConfig::DEFAULT
        };
        assert!(bad.problem().unwrap().contains("period"));
        let bad = EscConfig {
            initial_slip: 0.9,
            ..EscConfig::DEFAULT
        };
        assert!(bad.problem().unwrap().contains("initial slip"));
        let bad = EscConfig {
            min_slip: 0.03,
            initial_slip: 0.03,
            ..EscConfig::DEFAULT
        };
        assert!(bad.problem().unwrap().contains("plausible"), "{bad:?}");
    }
}
