//! Discrete filters of the estimator, exact (zero-order-hold) discretisations at the tick rate.

/// First-order low-pass 1 / (τ s + 1) (the output filter, docs/estimators.md#output-filter; τ = 0.15 s).
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct LowPass {
    alpha: f64,
    state: Option<f64>,
}

impl LowPass {
    /// A filter with time constant `tau_s` sampled every `dt_s`.
    pub fn new(tau_s: f64, dt_s: f64) -> Self {
        Self {
            alpha: 1.0 - (-dt_s / tau_s).exp(),
            state: None,
        }
    }

    /// Feeds one sample and returns the output. The first sample sets the state, so the output
    /// does not start with a transient from zero.
    #[inline]
    pub fn update(&mut self, input: f64) -> f64 {
        let y = match self.state {
            None => input,
            Some(y) => y + self.alpha * (input - y),
        };
        self.state = Some(y);
        y
    }

    /// The last output, if any sample was fed.
    pub fn value(&self) -> Option<f64> {
        self.state
    }

    pub fn reset(&mut self) {
        self.state = None;
    }
}

/// The output filter: a [`LowPass`] of time constant τ₀ whose τ grows with the noise the
/// variant measures, τ = τ₀ · min(f, `max_stretch`) for a noise factor f ≥ 1 (1 at the noise
/// the variant was tuned at; docs/estimators.md#output-filter). The noisier the pairs, the
/// less a single estimate is worth and the longer the filter averages.
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct OutputFilter {
    low_pass: LowPass,
    tau_s: f64,
    dt_s: f64,
    max_stretch: f64,
    stretch: f64,
}

impl OutputFilter {
    /// A filter of time constant `tau_s` at the tuned noise, at most `max_stretch` times that.
    pub fn new(tau_s: f64, max_stretch: f64, dt_s: f64) -> Self {
        Self {
            low_pass: LowPass::new(tau_s, dt_s),
            tau_s,
            dt_s,
            max_stretch: max_stretch.max(1.0),
            stretch: 1.0,
        }
    }

    /// Follows the variant's noise factor (a factor that is not finite counts as 1).
    #[inline]
    pub fn follow_noise(&mut self, factor: f64) {
        let factor = if factor.is_finite() { factor } else { 1.0 };
        let stretch = factor.clamp(1.0, self.max_stretch);
        if stretch != self.stretch {
            self.stretch = stretch;
            self.low_pass = LowPass {
                state: self.low_pass.state,
                ..LowPass::new(self.tau_s * stretch, self.dt_s)
            };
        }
    }

    /// The time constant in use [s].
    pub fn tau_s(&self) -> f64 {
        self.tau_s * self.stretch
    }

    #[inline]
    pub fn update(&mut self, input: f64) -> f64 {
        self.low_pass.update(input)
    }

    pub fn value(&self) -> Option<f64> {
        self.low_pass.value()
    }

    /// Back to no state, at τ₀.
    pub fn reset(&mut self) {
        self.stretch = 1.0;
        self.low_pass = LowPass::new(self.tau_s, self.dt_s);
    }
}

/// Band-limited differentiator s / (τ s + 1)² (the authors' τ = 0.01 s), realised as two
/// cascaded first-order lags x₁ = u / (τ s + 1), x₂ = x₁ / (τ s + 1), whose derivative is
/// ẋ₂ = (x₁ − x₂) / τ. It gives the derivative and the twice-lagged input, so a signal combined
/// with a derivative can be delayed by the same filter.
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct BandLimitedDifferentiator {
    a: f64,
    b1: f64,
    c: f64,
    d: f64,
    inv_tau: f64,
    x1: f64,
    x2: f64,
    primed: bool,
}

/// Output of a [`BandLimitedDifferentiator`] step.
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct Filtered {
    /// The input passed through 1 / (τ s + 1)².
    pub value: f64,
    /// The input passed through s / (τ s + 1)².
    pub derivative: f64,
}

impl BandLimitedDifferentiator {
    pub fn new(tau_s: f64, dt_s: f64) -> Self {
        let mut filter = Self {
            a: 0.0,
            b1: 0.0,
            c: 0.0,
            d: 0.0,
            inv_tau: 0.0,
            x1: 0.0,
            x2: 0.0,
            primed: false,
        };
        filter.set_tau(tau_s, dt_s);
        filter
    }

    /// Changes τ and keeps the states: the filter goes on from where it is.
    pub fn set_tau(&mut self, tau_s: f64, dt_s: f64) {
        let a = (-dt_s / tau_s).exp();
        let r = dt_s / tau_s;
        self.a = a;
        self.b1 = 1.0 - a;
        self.c = r * a;
        self.d = 1.0 - a - r * a;
        self.inv_tau = 1.0 / tau_s;
    }

    /// Feeds one sample. The first sample sets both states, as if the input had been constant
    /// before: the derivative starts at zero instead of with a spike.
    #[inline]
    pub fn update(&mut self, input: f64) -> Filtered {
        if !self.primed {
            self.x1 = input;
            self.x2 = input;
            self.primed = true;
        } else {
            let x1 = self.a * self.x1 + self.b1 * input;
            self.x2 = self.a * self.x2 + self.c * self.x1 + self.d * input;
            self.x1 = x1;
        }
        Filtered {
            value: self.x2,
            derivative: (self.x1 - self.x2) * self.inv_tau,
        }
    }

    pub fn reset(&mut self) {
        self.primed = false;
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn differentiator_recovers_the_slope_of_a_ramp_and_a_sine() {
        let mut d = BandLimitedDifferentiator::new(0.01, 1e-3);
        let mut out = Filtered {
            value: 0.0,
            derivative: 0.0,
        };
        for k in 0..1000 {
            out = d.update(3.0 - 2.5 * k as f64 * 1e-3);
        }
        // The sampled (staircase) input leaves a ripple of a fraction of a percent.
        assert!((out.derivative + 2.5).abs() < 5e-3, "{out:?}");
        // A ramp lags by 2τ through (τ s + 1)², give or take the half tick of the sampling.
        let lag_s = (3.0 - out.value) / 2.5;
        assert!((0.999 - lag_s - 0.02).abs() <= 1e-3, "{out:?}");

        // A slow sine (1 Hz) is differentiated with a small phase lag only.
        let mut d = BandLimitedDifferentiator::new(0.01, 1e-3);
        let w = 2.0 * std::f64::consts::PI;
        let mut worst: f64 = 0.0;
        for k in 0..3000 {
            let t = k as f64 * 1e-3;
            let out = d.update((w * t).sin());
            if t > 1.0 {
                worst = worst.max((out.derivative - w * (w * (t - 0.02)).cos()).abs());
            }
        }
        assert!(worst < 0.02 * w, "worst error {worst}");
    }

    /// The inverse model moves τ in steps of about 1 % (docs/physics.md#noise-stretch): the
    /// states are kept, so each step changes the derivative by about as much. While τ doubles
    /// over a second the derivative reads a few percent low; then it settles on the new τ's lag.
    #[test]
    fn a_new_tau_keeps_the_state_and_takes_its_own_lag() {
        let ramp = |k: usize| 3.0 - 2.5 * k as f64 * 1e-3;
        let mut d = BandLimitedDifferentiator::new(0.01, 1e-3);
        for k in 0..500 {
            d.update(ramp(k));
        }
        let mut tau = 0.01;
        for k in 500..1500 {
            if k % 5 == 0 && tau < 0.02 {
                tau = (tau * 1.01f64).min(0.02);
                d.set_tau(tau, 1e-3);
            }
            let out = d.update(ramp(k));
            assert!(
                (out.derivative + 2.5).abs() < 0.25,
                "tick {k}, τ {tau}: {out:?}"
            );
        }
        let out = d.update(ramp(1500));
        assert!((out.derivative + 2.5).abs() < 5e-3, "{out:?}");
        // The lag of (τ s + 1)² with the new τ: 2τ = 40 ms.
        let lag_s = (out.value - ramp(1500)) / 2.5;
        assert!((lag_s - 0.04).abs() <= 1e-3, "{out:?}");
    }

    #[test]
    fn low_pass_has_the_time_constant() {
        let mut lp = LowPass::new(0.15, 1e-3);
        lp.update(0.0);
        let mut y = 0.0;
        for _ in 0..150 {
            y = lp.update(1.0);
        }
        assert!((y - (1.0 - (-1.0f64).exp())).abs() < 1e-9, "{y}");
    }

    /// The step response after `ticks` ticks of a filter that has seen 0, at noise `factor`.
    fn step(filter: &mut OutputFilter, factor: f64, ticks: usize) -> f64 {
        filter.update(0.0);
        filter.follow_noise(factor);
        (0..ticks).fold(0.0, |_, _| filter.update(1.0))
    }

    #[test]
    fn the_output_filter_averages_longer_under_noise_up_to_its_bound() {
        let e = 1.0 - (-1.0f64).exp();
        let mut f = OutputFilter::new(0.15, 2.0, 1e-3);
        // At or below the tuned noise (and for a factor that is not finite): τ itself.
        for factor in [1.0, 0.3, f64::NAN] {
            f.reset();
            assert!((step(&mut f, factor, 150) - e).abs() < 1e-9, "{factor}");
            assert_eq!(f.tau_s(), 0.15);
        }
        // 1.5 times the noise: τ 0.225 s; 5 times: the bound, 0.3 s.
        f.reset();
        assert!((step(&mut f, 1.5, 225) - e).abs() < 1e-9);
        f.reset();
        assert!((step(&mut f, 5.0, 300) - e).abs() < 1e-9);
        assert_eq!(f.tau_s(), 0.3);
        // A stretch keeps the output where it is: no jump when the noise changes.
        let before = f.value().unwrap();
        f.follow_noise(1.0);
        assert_eq!(f.value(), Some(before));
        assert_eq!(f.tau_s(), 0.15);
        // A bound of 1 never stretches.
        let mut fixed = OutputFilter::new(0.15, 1.0, 1e-3);
        assert!((step(&mut fixed, 5.0, 150) - e).abs() < 1e-9);
    }
}
