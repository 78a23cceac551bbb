use super::{EstimatorInput, OptimalSlipEstimator, RawEstimate};
use crate::pipeline::{MAX_PLAUSIBLE_OPTIMAL_SLIP, MIN_PLAUSIBLE_OPTIMAL_SLIP};
use slipstream_schemas::VariantCode;

/// `fuse`: two estimators fed the same pairs, their answers weighed by their variances
/// (docs/estimators.md#fuse) — the paper's rule "trust the estimate that is surer", applied
/// across estimators instead of inside one.
///
/// With σ₁ and σ₂ both finite and positive, λ̂* = (σ₂² λ₁ + σ₁² λ₂) / (σ₁² + σ₂²), the mean of
/// the product of the two Gaussians. Its σ² is the product's variance plus the weighted spread
/// of the two answers about it, w₁ w₂ (λ₁ − λ₂)², so that two confident estimators that
/// disagree do not make a confident fusion. Where only one answer is usable, it is the answer.
///
/// A fit of pairs that all lie at one slip cannot see where the curve turns: after a change
/// to a grippier runway both parts can agree on the old, low optimum and the set point never
/// moves far enough to learn better. The fusion therefore asks the controller to hold its
/// fusion plus a small [`Probe`], a dither sized by its σ, so that an unsure estimate keeps
/// exciting the fit, and plus a [`Climb`] while the slip lies far below it
/// ([`OptimalSlipEstimator::target`]; the climb after the output filter,
/// [`OptimalSlipEstimator::target_step`]). Neither acts at touchdown until the slip has first
/// come within the climb's margin of the fusion ([`FuseConfig::wait_for_brake`]).
///
/// What it answers as λ̂* is its best guess, not that target: the probe left out, and where
/// the fit has no interior peak (`rls-cd`'s σ NaN: its curve still rising, or falling, at the
/// end of the range) the network's answer alone, with the network's own σ. The mean with such
/// a peak is what raises the set point far enough for the fit to see the curve turn, but it is
/// no estimate of where the curve turns (docs/estimators.md#answer-and-target).
pub struct Fused {
    parts: [Box<dyn OptimalSlipEstimator>; 2],
    config: FuseConfig,
    /// The slip asked of the controller at the last estimate before its climb (NaN: none).
    target: f64,
    /// The climb of the last estimate, added after the output filter.
    climb: f64,
    /// The first tick of the slip's present stay far below the fusion (None: not below).
    below_since: Option<u64>,
    /// Tick of the last pair whose slip ran away past the fusion ([`Climb`]).
    runaway: Option<u64>,
    /// What the climb remembers to tell a wheel spinning up.
    gain: GainWatch,
    /// Whether the slip has come within the climb's margin of the fusion since the start
    /// (or the last reset): the brake has built up.
    braking: bool,
}

/// What the [`Climb`] remembers between ticks to tell a wheel spinning up on a grippier
/// runway, and the grip gain it holds.
#[derive(Debug, Clone, Copy, PartialEq)]
struct GainWatch {
    /// The highest recent slip, falling by [`Climb::gain_decay`] a tick (NaN: none yet).
    recent_slip: f64,
    /// The fusion when the slip was last at that highest recent slip; NaN where the slip
    /// then lay more than `below` above it (coming down from an overshoot, not spinning up).
    recent_fused: f64,
    /// The gain held: the fusion the climb measures from, and the tick it began.
    held: Option<(f64, u64)>,
}

impl GainWatch {
    const NEW: Self = Self {
        recent_slip: f64::NAN,
        recent_fused: f64::NAN,
        held: None,
    };

    /// Where the climb measures from at `tick`: the fusion, or the fusion a grip gain is held
    /// at. A gain is a wheel spinning up: its slip falling by more than `gain_fall` below its
    /// recent highest, faster than the probe or the PI move it, to more than `below` under
    /// the fusion of that moment. Not while `calm` is false (after a runaway the slip falls
    /// too, with the brake released on a runway that lost grip).
    fn climb_from(&mut self, c: &Climb, tick: u64, slip: f64, fused: f64, calm: bool) -> f64 {
        let decayed = self.recent_slip - c.gain_decay;
        // A new highest (or the first slip, or the climb off): remember it and its fusion.
        if !calm || self.recent_slip.is_nan() || decayed <= slip {
            self.recent_slip = slip;
            self.recent_fused = if slip <= fused + c.below {
                fused
            } else {
                f64::NAN
            };
        } else {
            self.recent_slip = decayed;
        }
        if let Some((from, since)) = self.held {
            let from = from.max(fused);
            if calm && slip < from - c.below && tick - since <= c.gain_hold_ticks {
                return from;
            }
            self.held = None;
        }
        let before = self.recent_fused;
        let spinning_up = self.recent_slip - slip > c.gain_fall && slip < before - c.below;
        if calm && c.gain_hold_ticks > 0 && spinning_up {
            let from = before.min(MAX_PLAUSIBLE_OPTIMAL_SLIP);
            self.held = Some((from, tick));
            // The next gain is a new fall, from where the slip is now.
            self.recent_slip = slip;
            self.recent_fused = f64::NAN;
            return from.max(fused);
        }
        fused
    }
}

/// Settings of `fuse`.
#[derive(serde::Serialize, Debug, Clone, Copy, PartialEq)]
pub struct FuseConfig {
    /// The σ given to the second part's answer in place of its own (`None`: its own).
    pub second_sigma: Option<f64>,
    /// How that σ narrows as the first part's measured noise grows.
    pub trust: NoiseTrust,
    pub probe: Probe,
    pub climb: Climb,
    /// Scale of the σ reported with the fusion's answer (the probe reads the σ unscaled),
    /// chosen so that the 2σ band holds λ* on about 95 % of ticks (docs/estimators.md#answer-and-target).
    pub sigma_scale: f64,
    /// Neither probe nor climb until the slip has first come within the climb's margin
    /// (`climb.below`) of the fusion. At touchdown the slip lies under the set point because
    /// the brake is still building up, not because the runway gained grip, and the build-up
    /// sweeps the curve by itself; a set point raised above the prior then carries the slip
    /// past a steep peak (docs/estimators.md#touchdown-the-probe-and-the-climb-wait-for-the-brake).
    pub wait_for_brake: bool,
}

impl FuseConfig {
    /// `mlp-cl` enters the fusion with σ 0.7, not its calibrated 0.11
    /// (docs/estimators.md#fuse: its error is a bias that lasts, not noise that averages out).
    pub const DEFAULT: Self = Self {
        second_sigma: Some(0.7),
        trust: NoiseTrust::DEFAULT,
        probe: Probe::DEFAULT,
        climb: Climb::DEFAULT,
        sigma_scale: 0.5,
        wait_for_brake: true,
    };
}

/// Under heavy noise the network is trusted more: the σ given to it is divided by
/// max(1, f / `from_factor`)^`power`, f the noise factor `rls-cd`'s part measures
/// ([`OptimalSlipEstimator::noise_factor`]). `rls-cd`'s σ comes from its covariance, which its
/// noise adaptation bounds more tightly the noisier the pairs, so under heavy noise it claims
/// more than its fit knows; the network's error does not grow with the noise
/// (docs/estimators.md#trust-under-noise).
#[derive(serde::Serialize, Debug, Clone, Copy, PartialEq)]
pub struct NoiseTrust {
    pub from_factor: f64,
    pub power: f64,
}

impl NoiseTrust {
    /// Chosen by sweep (docs/estimators.md#trust-under-noise): from a noise factor of 1.8 (about
    /// 15× the default sensor noise, with the inverse model's noise stretch), as its square.
    pub const DEFAULT: Self = Self {
        from_factor: 1.8,
        power: 2.0,
    };

    /// The divisor of the network's σ at noise factor `factor`.
    pub fn divisor(&self, factor: f64) -> f64 {
        if factor <= self.from_factor {
            return 1.0;
        }
        (factor / self.from_factor).powf(self.power)
    }

    /// What is wrong with the settings, if anything.
    pub fn problem(&self) -> Option<String> {
        let ok = |x: f64| x.is_finite() && x > 0.0;
        if ok(self.from_factor) && self.power.is_finite() && self.power >= 0.0 {
            None
        } else {
            Some(format!(
                "network trust from noise factor {} (must be finite and positive) with power {} (finite, ≥ 0)",
                self.from_factor, self.power
            ))
        }
    }
}

/// Optimism below the peak. When the runway gains grip the wheel spins up, the slip falls far
/// below the set point, and every pair the fit then sees lies on the rising side of the new
/// curve: the fit is unsure and keeps the old, low optimum, and the PI raises the torque only
/// as fast as its error allows (`sds`: the second after the snow gives way to dry). While the
/// measured slip has lain more than `below` under the fusion for `below_ticks` ticks, `fuse`
/// asks for min(`sigmas` · σ, `max`) more: on the rising side a set point too high costs a
/// little slip, never the grip. The climb is added after the output filter, whose lag (up to
/// 0.45 s under heavy noise) would hold back the spin-up it is there to speed and its end
/// after a runaway; the `below_ticks` wait keeps a dip of sensor noise, which the filter used
/// to average away, from switching it on and off (docs/estimators.md#climb).
/// Not within `hold_ticks` of a runaway — a slip more than `runaway` above the fusion, a wheel
/// losing grip — since after the guard's release the slip lies under the set point too, on a
/// runway with less grip, where asking for more would lock the wheel again.
///
/// The fit itself falls with the slip: the pairs of the spin-up, at a low slip with a rising
/// friction, mixed with the old surface's, place a peak at the low slip they sit at, most of
/// all under heavy noise, where the change is seen late. So when the wheel spins up — its slip
/// falling more than `gain_fall` below its recent highest, which decays by `gain_decay` a tick,
/// to more than `below` under the fusion it had there — the climb measures from that fusion
/// (bounded to the plausible range) until the slip is back within `below` of it, for at most
/// `gain_hold_ticks` (docs/estimators.md#holding-a-grip-gain).
#[derive(serde::Serialize, Debug, Clone, Copy, PartialEq)]
pub struct Climb {
    pub sigmas: f64,
    pub max: f64,
    pub below: f64,
    pub runaway: f64,
    pub hold_ticks: u64,
    pub gain_fall: f64,
    pub gain_decay: f64,
    /// How long a grip gain is held at most (0: not at all).
    pub gain_hold_ticks: u64,
    /// How long the slip must have lain far below before the climb starts (0: at once).
    pub below_ticks: u64,
}

impl Climb {
    /// Chosen by sweep (docs/estimators.md#climb).
    pub const DEFAULT: Self = Self {
        sigmas: 0.25,
        max: 0.1,
        below: 0.02,
        runaway: 0.1,
        hold_ticks: 1000,
        gain_fall: 0.04,
        gain_decay: 0.00025,
        gain_hold_ticks: 500,
        below_ticks: 20,
    };

    /// What is wrong with the settings, if anything.
    pub fn problem(&self) -> Option<String> {
        let finite = |x: f64| x.is_finite() && x >= 0.0;
        if !(finite(self.sigmas) && finite(self.below) && finite(self.runaway)) {
            Some(format!(
                "climb amplitude {} σ, margin {} and runaway {} must be finite and ≥ 0",
                self.sigmas, self.below, self.runaway
            ))
        } else if !(self.max.is_finite() && (0.0..0.5).contains(&self.max)) {
            Some(format!("climb bound {} must be in [0, 0.5)", self.max))
        } else if !(finite(self.gain_fall) && finite(self.gain_decay)) {
            Some(format!(
                "grip-gain fall {} and decay {} a tick must be finite and ≥ 0",
                self.gain_fall, self.gain_decay
            ))
        } else {
            None
        }
    }
}

/// A sine dither on the estimate, of amplitude min(`sigmas` · σ, `max`) and period
/// `period_ticks`: none when σ is 0 or unknown. Deterministic (a function of the tick).
#[derive(serde::Serialize, Debug, Clone, Copy, PartialEq)]
pub struct Probe {
    pub sigmas: f64,
    pub max: f64,
    pub period_ticks: u64,
}

impl Probe {
    /// Chosen by sweep (docs/estimators.md#fuse): half a σ, at most 0.06, every 0.5 s.
    pub const DEFAULT: Self = Self {
        sigmas: 0.5,
        max: 0.06,
        period_ticks: 500,
    };
    /// The offset at `tick` for an estimate of uncertainty `sigma`.
    pub fn offset(&self, tick: u64, sigma: f64) -> f64 {
        if !(sigma.is_finite() && sigma > 0.0 && self.sigmas > 0.0 && self.period_ticks > 0) {
            return 0.0;
        }
        let phase = (tick % self.period_ticks) as f64 / self.period_ticks as f64;
        (self.sigmas * sigma).min(self.max) * (std::f64::consts::TAU * phase).sin()
    }

    /// What is wrong with the settings, if anything.
    pub fn problem(&self) -> Option<String> {
        if !(self.sigmas.is_finite() && self.sigmas >= 0.0) {
            Some(format!(
                "probe amplitude {} σ must be finite and ≥ 0",
                self.sigmas
            ))
        } else if !(self.max.is_finite() && (0.0..0.5).contains(&self.max)) {
            Some(format!("probe bound {} must be in [0, 0.5)", self.max))
        } else if self.period_ticks < 2 {
            Some(format!(
                "probe period {} ticks must be at least 2",
                self.period_ticks
            ))
        } else {
            None
        }
    }
}

impl Fused {
    pub fn new(
        first: Box<dyn OptimalSlipEstimator>,
        second: Box<dyn OptimalSlipEstimator>,
        config: FuseConfig,
    ) -> Self {
        Self {
            parts: [first, second],
            config,
            target: f64::NAN,
            climb: 0.0,
            below_since: None,
            runaway: None,
            gain: GainWatch::NEW,
            braking: false,
        }
    }

    /// Whether the probe and the climb may act ([`FuseConfig::wait_for_brake`]).
    fn brake_built_up(&self) -> bool {
        self.braking || !self.config.wait_for_brake
    }

    /// The [`Climb`] of tick `input` for the fusion `fused`, after noting a runaway.
    fn climb(&mut self, input: &EstimatorInput, fused: &RawEstimate) -> f64 {
        let c = self.config.climb;
        let slip = input.slip;
        if !(input.valid && slip.is_finite() && fused.valid) {
            return 0.0;
        }
        if slip > fused.optimal_slip + c.runaway {
            self.runaway = Some(input.tick);
        }
        let calm = self
            .runaway
            .is_none_or(|t| input.tick.saturating_sub(t) > c.hold_ticks);
        let from = self
            .gain
            .climb_from(&c, input.tick, slip, fused.optimal_slip, calm);
        self.braking |= slip >= from - c.below;
        if !self.brake_built_up() {
            self.below_since = None;
            return 0.0;
        }
        if !(calm && fused.sigma.is_finite() && slip < from - c.below) {
            self.below_since = None;
            return 0.0;
        }
        let since = *self.below_since.get_or_insert(input.tick);
        if input.tick.saturating_sub(since) >= c.below_ticks {
            from - fused.optimal_slip + (c.sigmas * fused.sigma).min(c.max)
        } else {
            0.0
        }
    }
}

/// A part's answer counts when it is valid and not below every runway's peak: a fit thrown to
/// the low end of the range just after a change of surface would otherwise pull the fusion
/// down with it and all but take the brake off. A peak past the top of the range still counts,
/// as the pipeline bounds it (docs/estimators.md#physical-sanity): the slip rising towards it
/// is what lets the fit see the curve turn.
fn usable(e: &RawEstimate) -> bool {
    e.valid && e.optimal_slip >= MIN_PLAUSIBLE_OPTIMAL_SLIP
}

/// The fusion of two raw estimates (see [`Fused`]).
pub fn fuse(a: RawEstimate, b: RawEstimate) -> RawEstimate {
    match (usable(&a), usable(&b)) {
        (false, false) => RawEstimate::INVALID,
        (true, false) => a,
        (false, true) => b,
        (true, true) => {
            let (va, vb) = (a.sigma * a.sigma, b.sigma * b.sigma);
            if !(va > 0.0 && vb > 0.0 && va.is_finite() && vb.is_finite()) {
                // A part without a usable σ says nothing about how far to trust it: the plain mean.
                return RawEstimate {
                    optimal_slip: 0.5 * (a.optimal_slip + b.optimal_slip),
                    sigma: f64::NAN,
                    valid: true,
                };
            }
            let wa = vb / (va + vb);
            let wb = 1.0 - wa;
            let spread = a.optimal_slip - b.optimal_slip;
            RawEstimate {
                optimal_slip: wa * a.optimal_slip + wb * b.optimal_slip,
                sigma: (va * vb / (va + vb) + wa * wb * spread * spread).sqrt(),
                valid: true,
            }
        }
    }
}

/// `fuse`'s λ̂*: the fusion (its σ scaled by `sigma_scale`), but the second part's own answer
/// where the first has no interior peak to offer (σ not finite) and the second is usable (see
/// [`Fused`]).
fn answer(
    first: RawEstimate,
    second: RawEstimate,
    fused: RawEstimate,
    sigma_scale: f64,
) -> RawEstimate {
    if first.valid && !first.sigma.is_finite() && usable(&second) {
        second
    } else {
        RawEstimate {
            sigma: fused.sigma * sigma_scale,
            ..fused
        }
    }
}

impl OptimalSlipEstimator for Fused {
    fn variant(&self) -> VariantCode {
        VariantCode::Fuse
    }

    fn estimate(&mut self, input: &EstimatorInput) -> RawEstimate {
        let [first, second] = &mut self.parts;
        let (a, own) = (first.estimate(input), second.estimate(input));
        let mut b = own;
        if let Some(sigma) = self.config.second_sigma {
            b.sigma = sigma / self.config.trust.divisor(first.noise_factor());
        }
        let fused = fuse(a, b);
        self.climb = self.climb(input, &fused);
        let probe = if self.brake_built_up() {
            self.config.probe.offset(input.tick, fused.sigma)
        } else {
            0.0
        };
        self.target = if fused.valid {
            fused.optimal_slip + probe
        } else {
            f64::NAN
        };
        answer(a, own, fused, self.config.sigma_scale)
    }

    fn target(&self) -> Option<f64> {
        Some(self.target)
    }

    fn target_step(&self) -> f64 {
        self.climb
    }

    /// The noisier of its parts' (its `rls-cd` part measures it).
    fn noise_factor(&self) -> f64 {
        self.parts[0]
            .noise_factor()
            .max(self.parts[1].noise_factor())
    }

    fn reset(&mut self) {
        for part in &mut self.parts {
            part.reset();
        }
        self.target = f64::NAN;
        self.climb = 0.0;
        self.below_since = None;
        self.runaway = None;
        self.gain = GainWatch::NEW;
        self.braking = false;
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    fn raw(optimal_slip: f64, sigma: f64) -> RawEstimate {
        RawEstimate {
            optimal_slip,
            sigma,
            valid: true,
        }
    }

    #[test]
    fn the_surer_estimate_weighs_more() {
        let f = fuse(raw(0.10, 0.01), raw(0.20, 0.03));
        assert!((f.optimal_slip - 0.11).abs() < 1e-12, "{f:?}");
        // Product variance 9e-6 / 1e-5 = 9e-5 plus the spread 0.9 · 0.1 · 0.01 = 9e-4.
        assert!((f.sigma - (9e-5f64 + 9e-4).sqrt()).abs() < 1e-12, "{f:?}");
        let even = fuse(raw(0.10, 0.02), raw(0.20, 0.02));
        assert!((even.optimal_slip - 0.15).abs() < 1e-12);
    }

    #[test]
    fn the_network_is_trusted_more_only_under_heavy_noise() {
        let t = NoiseTrust::DEFAULT;
        assert_eq!(t.divisor(1.0), 1.0);
        assert_eq!(t.divisor(1.8), 1.0);
        assert!((t.divisor(3.6) - 4.0).abs() < 1e-12);
        assert!(t.problem().is_none());
        assert!(NoiseTrust {
            from_factor: 0.0,
            ..t
        }
        .problem()
        .is_some());
        assert!(NoiseTrust { power: -1.0, ..t }.problem().is_some());
        // In the fusion: a part that reports a noise factor of 3.6 gives the network a
        // quarter of its σ (0.7 / 4), so the fusion moves towards the network's answer.
        struct Noisy(RawEstimate, f64);
        impl OptimalSlipEstimator for Noisy {
            fn variant(&self) -> VariantCode {
                VariantCode::RlsCd
            }
            fn estimate(&mut self, _: &EstimatorInput) -> RawEstimate {
                self.0
            }
            fn noise_factor(&self) -> f64 {
                self.1
            }
            fn reset(&mut self) {}
        }
        let (fit, network) = (raw(0.13, 0.3), raw(0.06, 0.11));
        let answer = |factor| {
            let mut f = Fused::new(
                Box::new(Noisy(fit, factor)),
                Box::new(Constant(network)),
                FuseConfig::DEFAULT,
            );
            f.estimate(&EstimatorInput::pair(0, 0.1, 0.2)).optimal_slip
        };
        assert_eq!(answer(1.0), fuse(fit, raw(0.06, 0.7)).optimal_slip);
        assert_eq!(answer(3.6), fuse(fit, raw(0.06, 0.175)).optimal_slip);
        assert!(answer(3.6) < answer(1.0) - 0.02);
    }

    #[test]
    fn agreement_makes_the_fusion_surer_than_either_part() {
        let f = fuse(raw(0.15, 0.02), raw(0.15, 0.02));
        assert!((f.sigma - 0.02 / 2f64.sqrt()).abs() < 1e-12, "{f:?}");
    }

    #[test]
    fn the_probe_scales_with_sigma_is_bounded_and_needs_a_sigma() {
        let p = Probe::DEFAULT;
        // A quarter period in: the crest of the sine.
        assert!((p.offset(125, 0.04) - 0.02).abs() < 1e-12);
        assert!((p.offset(125, 1.0) - 0.06).abs() < 1e-12);
        assert!((p.offset(375, 0.04) + 0.02).abs() < 1e-12);
        assert_eq!(p.offset(0, 0.04), 0.0);
        assert_eq!(p.offset(125, 0.0), 0.0);
        assert_eq!(p.offset(125, f64::NAN), 0.0);
        let off = Probe { sigmas: 0.0, ..p };
        assert_eq!(off.offset(125, 0.04), 0.0);
        let mean: f64 = (0..500).map(|t| p.offset(t, 0.04)).sum::<f64>() / 500.0;
        assert!(mean.abs() < 1e-12, "{mean}");
        assert!(p.problem().is_none());
        let bad = Probe {
            period_ticks: 1,
            ..p
        };
        assert!(bad.problem().unwrap().contains("period"));
    }

    /// A part that answers the friction it is given as its optimum, with σ 0.08: a test sets
    /// the fusion tick by tick.
    struct Echo;

    impl OptimalSlipEstimator for Echo {
        fn variant(&self) -> VariantCode {
            VariantCode::RlsCd
        }
        fn estimate(&mut self, input: &EstimatorInput) -> RawEstimate {
            raw(input.friction, 0.08)
        }
        fn reset(&mut self) {}
    }

    #[test]
    fn a_wheel_spinning_up_holds_the_climb_at_the_fusion_it_fell_from() {
        let c = Climb::DEFAULT;
        let config = FuseConfig {
            probe: Probe {
                sigmas: 0.0,
                ..Probe::DEFAULT
            },
            ..FuseConfig::DEFAULT
        };
        let mut f = Fused::new(
            Box::new(Echo),
            Box::new(Constant(RawEstimate::INVALID)),
            config,
        );
        let climb = (c.sigmas * 0.08).min(c.max);
        // The slip asked for at `tick` for a slip `slip` and a fusion `fused`: the target and
        // the climb added to it after the output filter.
        let mut at = |tick: u64, slip: f64, fused: f64| {
            f.estimate(&EstimatorInput::pair(tick, slip, fused));
            f.target().unwrap() + f.target_step()
        };
        // Tracking a fusion of 0.13.
        for tick in 0..100 {
            assert_eq!(at(tick, 0.13, 0.13), 0.13);
        }
        // The wheel spins up (0.13 to 0.07 in a tick) and the fusion falls with it, to 0.08:
        // after `below_ticks` the climb measures from 0.13, up to `gain_hold_ticks` after the
        // fall.
        let start = 100 + c.below_ticks;
        for tick in 100..start {
            assert_eq!(at(tick, 0.07, 0.08), 0.08, "tick {tick}");
        }
        for tick in start..=100 + c.gain_hold_ticks {
            assert!(
                (at(tick, 0.07, 0.08) - (0.13 + climb)).abs() < 1e-12,
                "tick {tick}"
            );
        }
        assert_eq!(at(101 + c.gain_hold_ticks, 0.07, 0.08), 0.08);
        // Back at the fusion, a fall that ends within `below` of the slip: the hold ends
        // where the slip is back within `below` of 0.13.
        for tick in 700..800 {
            at(tick, 0.13, 0.13);
        }
        for tick in 800..800 + c.below_ticks {
            at(tick, 0.07, 0.08);
        }
        assert!((at(800 + c.below_ticks, 0.07, 0.08) - (0.13 + climb)).abs() < 1e-12);
        assert_eq!(at(801 + c.below_ticks, 0.115, 0.08), 0.08);
        // A slip that falls no faster than the recent highest decays (a probe, the PI): no
        // hold, however far it goes.
        for tick in 900..1000 {
            at(tick, 0.13, 0.13);
        }
        let mut slip = 0.13;
        for tick in 1000..1300 {
            slip -= 0.9 * c.gain_decay;
            let target = at(tick, slip, slip + 0.01);
            assert!(
                (target - (slip + 0.01)).abs() < 1e-12,
                "tick {tick}: {target}"
            );
        }
        // Coming down from an overshoot above the fusion (not far enough to be a runaway):
        // no hold either.
        at(1300, 0.2, 0.13);
        for tick in 1301..1400 {
            assert_eq!(at(tick, 0.07, 0.08), 0.08, "tick {tick}");
        }
        // Not within `hold_ticks` of a runaway: the brake released on a runway that lost grip.
        for tick in 1400..1500 {
            at(tick, 0.13, 0.13);
        }
        at(1500, 0.13 + 2.0 * c.runaway, 0.13);
        at(1501, 0.13, 0.13);
        for tick in 1502..1600 {
            assert_eq!(at(tick, 0.07, 0.08), 0.08, "tick {tick}");
        }
        // Without the hold, the climb measures from the fusion itself.
        let mut plain = Fused::new(
            Box::new(Echo),
            Box::new(Constant(RawEstimate::INVALID)),
            FuseConfig {
                climb: Climb {
                    gain_hold_ticks: 0,
                    ..c
                },
                ..config
            },
        );
        for tick in 0..100 {
            plain.estimate(&EstimatorInput::pair(tick, 0.13, 0.13));
        }
        for tick in 100..=100 + c.below_ticks {
            plain.estimate(&EstimatorInput::pair(tick, 0.07, 0.08));
            assert_eq!(plain.target(), Some(0.08));
            assert_eq!(plain.target_step(), 0.0);
        }
        assert!(Climb {
            gain_fall: f64::NAN,
            ..c
        }
        .problem()
        .unwrap()
        .contains("grip-gain"));
    }

    /// A part that answers the same every tick.
    struct Constant(RawEstimate);

    impl OptimalSlipEstimator for Constant {
        fn variant(&self) -> VariantCode {
            VariantCode::Fixed
        }
        fn estimate(&mut self, _: &EstimatorInput) -> RawEstimate {
            self.0
        }
        fn reset(&mut self) {}
    }

    fn fused(a: RawEstimate, b: RawEstimate, tick: u64) -> (RawEstimate, f64) {
        let mut f = Fused::new(
            Box::new(Constant(a)),
            Box::new(Constant(b)),
            FuseConfig::DEFAULT,
        );
        // A slip within the climb's margin of the fusion: no climb.
        let answer = f.estimate(&EstimatorInput::pair(tick, 0.11, 0.5));
        (answer, f.target().unwrap())
    }

    #[test]
    fn the_answer_leaves_out_the_probe_and_the_target_carries_it() {
        let sure = raw(0.12, 0.02);
        let network = raw(0.2, 0.11);
        // A quarter period in, the probe is at its crest.
        let (answer, target) = fused(sure, network, 125);
        let expected = fuse(sure, raw(0.2, 0.7));
        assert_eq!(answer.optimal_slip, expected.optimal_slip);
        assert_eq!(
            answer.sigma,
            expected.sigma * FuseConfig::DEFAULT.sigma_scale
        );
        // The probe reads the fusion's own σ.
        let probe = Probe::DEFAULT.offset(125, expected.sigma);
        assert!(probe > 0.0);
        assert_eq!(target, expected.optimal_slip + probe);
    }

    #[test]
    fn at_touchdown_neither_probe_nor_climb_acts_until_the_brake_has_built_up() {
        let (sure, network) = (raw(0.12, 0.2), raw(0.2, 0.11));
        let expected = fuse(sure, raw(0.2, 0.7));
        let build_up = |config: FuseConfig| {
            let mut f = Fused::new(
                Box::new(Constant(sure)),
                Box::new(Constant(network)),
                config,
            );
            // The brake builds up: the slip rises from 0 to just under the climb's margin
            // below the fusion over 150 ticks, past the probe's crest (tick 125).
            let top = expected.optimal_slip - 1.01 * config.climb.below;
            let asked = (0..150)
                .map(|t| {
                    f.estimate(&EstimatorInput::pair(t, top * t as f64 / 149.0, 0.5));
                    f.target().unwrap() + f.target_step() - expected.optimal_slip
                })
                .collect::<Vec<_>>();
            // Then it reaches the margin: from there on, the probe.
            f.estimate(&EstimatorInput::pair(
                150,
                top + 0.02 * config.climb.below,
                0.5,
            ));
            let after = f.target().unwrap() - expected.optimal_slip;
            (asked, after)
        };
        let (waiting, after) = build_up(FuseConfig::DEFAULT);
        assert!(waiting.iter().all(|x| x.abs() < 1e-12), "{waiting:?}");
        let probe = Probe::DEFAULT.offset(150, expected.sigma);
        assert!(
            probe.abs() > 1e-3 && (after - probe).abs() < 1e-12,
            "{after}"
        );
        // Without the wait the probe and, after `below_ticks`, the climb raise the set point
        // while the brake is still building up.
        let (eager, _) = build_up(FuseConfig {
            wait_for_brake: false,
            ..FuseConfig::DEFAULT
        });
        let crest = Probe::DEFAULT.offset(125, expected.sigma);
        let climb = (Climb::DEFAULT.sigmas * expected.sigma).min(Climb::DEFAULT.max);
        assert!(
            (eager[125] - (crest + climb)).abs() < 1e-12,
            "{}",
            eager[125]
        );
    }

    #[test]
    fn the_target_climbs_while_the_slip_lies_below_and_not_after_a_runaway() {
        let (sure, network) = (raw(0.12, 0.2), raw(0.2, 0.11));
        let expected = fuse(sure, raw(0.2, 0.7));
        let mut f = Fused::new(
            Box::new(Constant(sure)),
            Box::new(Constant(network)),
            FuseConfig::DEFAULT,
        );
        let c = Climb::DEFAULT;
        // The climb after a slip `slip` from `tick - below_ticks` to `tick`; the target, at
        // ticks that are whole probe periods (the probe 0), is the fusion without it.
        let at = |f: &mut Fused, tick: u64, slip: f64| {
            for t in tick - c.below_ticks..=tick {
                f.estimate(&EstimatorInput::pair(t, slip, 0.5));
            }
            assert!((f.target().unwrap() - expected.optimal_slip).abs() < 1e-12);
            f.target_step()
        };
        let climb = (c.sigmas * expected.sigma).min(c.max);
        assert!(climb > 0.0);
        // At the set point, and a little under it: nothing.
        assert!((at(&mut f, 500, expected.optimal_slip)).abs() < 1e-12);
        assert!((at(&mut f, 1000, expected.optimal_slip - 0.5 * c.below)).abs() < 1e-12);
        // Far under it: the climb, once the slip has lain there `below_ticks` ticks, and not
        // for a dip of one tick less.
        f.estimate(&EstimatorInput::pair(1100, expected.optimal_slip, 0.5));
        for t in 1101..1101 + c.below_ticks {
            f.estimate(&EstimatorInput::pair(t, 0.01, 0.5));
            assert_eq!(f.target_step(), 0.0, "tick {t}");
        }
        f.estimate(&EstimatorInput::pair(1101 + c.below_ticks, 0.01, 0.5));
        assert!((f.target_step() - climb).abs() < 1e-12);
        assert!((at(&mut f, 1250, 0.01) - climb).abs() < 1e-12);
        // A wheel running away past the fusion, then under it again: held off for a while.
        assert!((at(&mut f, 1500, expected.optimal_slip + 2.0 * c.runaway)).abs() < 1e-12);
        assert!((at(&mut f, 2000, 0.01)).abs() < 1e-12);
        assert!((at(&mut f, 1500 + c.hold_ticks + 500, 0.01) - climb).abs() < 1e-12);
        // Reset forgets the runaway, and that the brake had built up: no climb until the
        // slip has first come within `below` of the fusion, then the climb at once.
        at(&mut f, 5000, 0.9);
        f.reset();
        assert!((at(&mut f, 5500, 0.01)).abs() < 1e-12);
        at(&mut f, 6000, expected.optimal_slip - c.below);
        assert!((at(&mut f, 6500, 0.01) - climb).abs() < 1e-12);
        // Without a σ the fusion has no climb (the mean with a fit that has no peak reaches up
        // already).
        let mut peakless = Fused::new(
            Box::new(Constant(raw(0.9, f64::NAN))),
            Box::new(Constant(network)),
            FuseConfig::DEFAULT,
        );
        peakless.estimate(&EstimatorInput::pair(0, 0.01, 0.5));
        assert!((peakless.target().unwrap() - 0.55).abs() < 1e-12);
        assert!(c.problem().is_none());
        assert!(Climb { max: 0.5, ..c }.problem().unwrap().contains("bound"));
    }

    #[test]
    fn a_fit_without_an_interior_peak_leaves_the_answer_to_the_network() {
        // `rls-cd` with its peak at the top of the range and no σ: the target is the plain
        // mean, which drives the slip up to where the fit can see the curve turn; the answer
        // is the network's own, with its own σ.
        let peakless = raw(0.9, f64::NAN);
        let network = raw(0.08, 0.11);
        let (answer, target) = fused(peakless, network, 125);
        assert_eq!(answer, network);
        assert!((target - 0.49).abs() < 1e-12, "{target}");
        // Without a usable network answer the fit is all there is.
        let (answer, _) = fused(peakless, RawEstimate::INVALID, 125);
        assert_eq!((answer.optimal_slip, answer.valid), (0.9, true));
        let (answer, target) = fused(RawEstimate::INVALID, RawEstimate::INVALID, 125);
        assert!(!answer.valid && target.is_nan());
    }

    #[test]
    fn an_unusable_part_leaves_the_other() {
        let good = raw(0.12, 0.05);
        assert_eq!(fuse(good, RawEstimate::INVALID), good);
        assert_eq!(fuse(RawEstimate::INVALID, good), good);
        assert!(!fuse(RawEstimate::INVALID, RawEstimate::INVALID).valid);
        // A part thrown to the low end of the range leaves the other; one past the top counts.
        assert_eq!(fuse(raw(0.004, 0.01), good), good);
        assert_eq!(fuse(good, raw(0.01, f64::NAN)), good);
        let high = fuse(raw(0.9, 0.05), good);
        assert!((high.optimal_slip - 0.51).abs() < 1e-12, "{high:?}");
        let no_sigma = fuse(raw(0.1, f64::NAN), raw(0.2, 0.05));
        assert!((no_sigma.optimal_slip - 0.15).abs() < 1e-12 && no_sigma.sigma.is_nan());
    }
}
