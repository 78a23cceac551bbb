//! The learned variants (docs/estimators.md#interface-and-variants): `mlp-s`, `mlp-d` (MC dropout) and `kal` (MC dropout + Kalman
//! filter), with the real-time kernels they run on.
//!
//! A delay line takes one (λ̂, μ̂) pair every 5 ms; each time it does, the network runs on the 50
//! newest pairs and the estimate is refreshed; between samples the latest estimate stands.

pub mod check;
mod delay_line;
mod denormals;
mod dropout;
mod kalman;
mod masks;
mod model;
mod network;

pub use delay_line::DelayLine;
pub use denormals::FlushToZero;
pub use dropout::{dense_mc_dropout, passes_reference, GapSampler, McDropout, McEstimate};
pub use kalman::{KalmanConfig, KalmanModel, SlipKalman};
pub use masks::share_masks_across_runs;
pub use model::{
    flush_subnormals, load, load_file, parse, ModelError, ModelSource, NetworkKind, SHIPPED_MLP_CL,
    SHIPPED_MLP_D, SHIPPED_MLP_R, SHIPPED_MLP_S,
};
pub use network::{Mlp, HIDDEN, INPUT, REDUCED_HIDDEN};

use crate::variants::{EstimatorInput, OptimalSlipEstimator, RawEstimate, LOCKED_SLIP};
use slipstream_schemas::VariantCode;

/// How the window is laid out for the network.
#[derive(serde::Serialize, Debug, Clone, Copy, PartialEq, Eq)]
pub enum WindowOrder {
    /// Newest first, as the authors feed it.
    Time,
    /// Highest slip first, the order of the training windows whatever the slip did: when the
    /// slip falls, a time-ordered window is the mirror image of anything seen in training.
    SlipDescending,
}

/// Settings of the learned variants.
#[derive(serde::Serialize, Debug, Clone, PartialEq)]
pub struct LearnedConfig {
    /// Pairs in the network's window.
    pub taps: usize,
    /// The delay line takes a pair every this many ticks.
    pub sample_every_ticks: u64,
    /// Layout of the window fed to the network.
    pub window_order: WindowOrder,
    /// Stochastic passes of `mlp-d` and `kal`.
    pub passes: usize,
    /// Seed of the dropout masks.
    pub seed: u64,
    /// Add the τ⁻¹ model-precision term to the MC variance (off, as the authors).
    pub tau_inverse: Option<f64>,
    /// Warm-up: no estimate is offered (it is marked invalid, and the controller holds its
    /// conservative fallback set point) until this many ticks after the first usable pair.
    /// The pairs of that time still enter the window. At touchdown μ̂ is off by 0.05–0.27
    /// for the first 150 ms while the wheel spins down under the brake, and settles within
    /// 0.01 after about 200 ms (`slip_hat`, `friction_hat` of a `sim --trace` on `d`). 0 offers
    /// an estimate from the first pair, as the authors; the default, 200, shortens `mlp-s`'s
    /// stop on the suite by up to 10 % (`d` 1.133 → 1.053 × gt, `dws` 1.223 → 1.099) and
    /// `kal`'s by up to 3.5 % (`dws` 1.131 → 1.094), and lengthens none by more than 0.4 %.
    /// `mlp-cl` has none: it learned the touchdown windows where it drives them (with 200 it
    /// stops up to 1.9 % longer).
    pub warm_up_ticks: u64,
    pub kalman: KalmanConfig,
    /// The σ offered by a network without dropout passes (`mlp-s`, `mlp-cl`): a constant,
    /// calibrated on the generalisation sweep (docs/estimators.md#sigma-of-the-networks-without-dropout).
    pub constant_sigma: Option<f64>,
    /// Hold the last answer, instead of running the network, while the window holds a pair of
    /// a locking wheel (λ̂ ≥ [`LOCKED_SLIP`]). On for `mlp-cl`: it learned from braking that
    /// never locks (the guard releases first) and answers such windows with a peak far from
    /// any runway's (docs/estimators.md#physical-sanity). The paper's networks learned whole
    /// curves, locked end included, and keep answering.
    pub hold_when_locked: bool,
    /// Where the weights come from.
    pub models: ModelSource,
}

impl LearnedConfig {
    /// `mlp-s`'s σ: its 2σ band holds λ* on 94.5 % of the generalisation sweep's ticks.
    pub const MLP_S_SIGMA: f64 = 0.17;
    /// `mlp-cl`'s σ: 97 % of the sweep's ticks.
    pub const MLP_CL_SIGMA: f64 = 0.11;
    /// `mlp-r`'s σ: `mlp-cl`'s, which holds λ* on 94 % of the sweep's ticks for `mlp-r` too.
    pub const MLP_R_SIGMA: f64 = Self::MLP_CL_SIGMA;
}

impl Default for LearnedConfig {
    fn default() -> Self {
        Self {
            taps: 50,
            sample_every_ticks: 5,
            window_order: WindowOrder::Time,
            passes: 100,
            seed: 1,
            tau_inverse: None,
            warm_up_ticks: 200,
            kalman: KalmanConfig::default(),
            constant_sigma: None,
            hold_when_locked: false,
            models: ModelSource::Shipped,
        }
    }
}

/// Output clipping of the networks (docs/estimators.md#output-clipping).
pub const OUTPUT_RANGE: (f64, f64) = (0.001, 1.0);

enum Head {
    Standard,
    Dropout(McDropout),
    DropoutKalman(McDropout, SlipKalman),
}

/// `mlp-d`'s answer from the passes' mean and variance, and the variance it stands on.
fn dropout_estimate(e: McEstimate, tau_inverse: Option<f64>) -> (RawEstimate, f64) {
    let (lo, hi) = OUTPUT_RANGE;
    let variance = e.variance + tau_inverse.unwrap_or(0.0);
    let estimate = RawEstimate {
        optimal_slip: e.mean.clamp(lo, hi),
        sigma: variance.sqrt(),
        valid: e.mean.is_finite(),
    };
    (estimate, variance)
}

/// One learned estimator: delay line → network (plain, MC dropout, or MC dropout + Kalman).
pub struct Learned {
    variant: VariantCode,
    config: LearnedConfig,
    net: Mlp,
    delay: DelayLine,
    window: Vec<f32>,
    pairs: Vec<(f32, f32)>,
    head: Head,
    last: RawEstimate,
    /// Tick of the first usable pair since the start or the last reset.
    first_pair_tick: Option<u64>,
    /// `kal`'s MC-dropout answer before the Kalman filter: what `mlp-d` with the same settings
    /// gives, so a replay asked for both runs the passes once.
    last_dropout: RawEstimate,
}

impl Learned {
    /// Builds `mlp-s`, `mlp-d` or `kal`; the network must take `2 × taps` inputs.
    pub fn new(variant: VariantCode, net: Mlp, config: LearnedConfig) -> Result<Self, ModelError> {
        let head = match variant {
            VariantCode::MlpS | VariantCode::MlpCl | VariantCode::MlpR => Head::Standard,
            VariantCode::MlpD => Head::Dropout(McDropout::new(&net, config.passes, config.seed)?),
            VariantCode::Kal => Head::DropoutKalman(
                McDropout::new(&net, config.passes, config.seed)?,
                SlipKalman::new(config.kalman),
            ),
            other => return Err(ModelError::NotLearned(other)),
        };
        if 2 * config.taps != INPUT {
            return Err(ModelError::Window {
                taps: config.taps,
                inputs: INPUT,
            });
        }
        Ok(Self {
            variant,
            delay: DelayLine::new(config.taps, config.sample_every_ticks),
            window: vec![0.0; INPUT],
            pairs: vec![(0.0, 0.0); config.taps],
            config,
            net,
            head,
            last: RawEstimate::INVALID,
            first_pair_tick: None,
            last_dropout: RawEstimate::INVALID,
        })
    }

    /// For `kal`: the latest MC-dropout estimate before the Kalman filter, equal bit for bit to
    /// what `mlp-d` with the same settings answers at this tick. `None` for the other variants.
    pub fn dropout_estimate(&self) -> Option<RawEstimate> {
        matches!(self.head, Head::DropoutKalman(..)).then_some(self.last_dropout)
    }

    pub fn config(&self) -> &LearnedConfig {
        &self.config
    }

    /// Whether the answer is held: the setting is on and a pair of the window is a locking
    /// wheel's.
    fn held(&self) -> bool {
        self.config.hold_when_locked
            && self
                .delay
                .window()
                .chunks_exact(2)
                .any(|pair| f64::from(pair[0]) >= LOCKED_SLIP)
    }

    /// Runs the network on the current window.
    fn evaluate(&mut self) -> RawEstimate {
        let (lo, hi) = OUTPUT_RANGE;
        self.window.copy_from_slice(self.delay.window());
        if self.config.window_order == WindowOrder::SlipDescending {
            for (pair, window) in self.pairs.iter_mut().zip(self.window.chunks_exact(2)) {
                *pair = (window[0], window[1]);
            }
            self.pairs.sort_unstable_by(|a, b| b.0.total_cmp(&a.0));
            for (window, pair) in self.window.chunks_exact_mut(2).zip(&self.pairs) {
                (window[0], window[1]) = *pair;
            }
        }
        match &mut self.head {
            Head::Standard => {
                let y = f64::from(self.net.forward(&self.window));
                RawEstimate {
                    optimal_slip: y.clamp(lo, hi),
                    sigma: self.config.constant_sigma.unwrap_or(f64::NAN),
                    valid: y.is_finite(),
                }
            }
            Head::Dropout(mc) => {
                dropout_estimate(mc.run(&self.net, &self.window), self.config.tau_inverse).0
            }
            Head::DropoutKalman(mc, kalman) => {
                let (dropout, variance) =
                    dropout_estimate(mc.run(&self.net, &self.window), self.config.tau_inverse);
                self.last_dropout = dropout;
                let x = kalman.update(dropout.optimal_slip, variance);
                RawEstimate {
                    optimal_slip: x,
                    sigma: dropout.sigma,
                    valid: x.is_finite(),
                }
            }
        }
    }
}

impl OptimalSlipEstimator for Learned {
    fn variant(&self) -> VariantCode {
        self.variant
    }

    fn estimate(&mut self, input: &EstimatorInput) -> RawEstimate {
        let usable = input.valid && input.slip.is_finite() && input.friction.is_finite();
        if usable
            && self
                .delay
                .offer(input.tick, input.slip as f32, input.friction as f32)
        {
            let first = *self.first_pair_tick.get_or_insert(input.tick);
            if input.tick.saturating_sub(first) >= self.config.warm_up_ticks && !self.held() {
                self.last = self.evaluate();
            }
        }
        self.last
    }

    fn reset(&mut self) {
        self.delay.reset();
        self.last = RawEstimate::INVALID;
        self.first_pair_tick = None;
        self.last_dropout = RawEstimate::INVALID;
        match &mut self.head {
            Head::Standard => {}
            Head::Dropout(mc) => mc.reseed(self.config.seed),
            Head::DropoutKalman(mc, kalman) => {
                mc.reseed(self.config.seed);
                *kalman = SlipKalman::new(self.config.kalman);
            }
        }
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    fn feed(order: WindowOrder, slips: impl Iterator<Item = f32>) -> f64 {
        let (mut net, _) = dropout::tests::random_net(3);
        net.b3 = 0.5; // keep the output inside the clipping range
        let config = LearnedConfig {
            window_order: order,
            warm_up_ticks: 0,
            ..LearnedConfig::default()
        };
        let mut estimator = Learned::new(VariantCode::MlpS, net, config).unwrap();
        let mut last = RawEstimate::INVALID;
        for (k, slip) in slips.enumerate() {
            let input = EstimatorInput::pair(5 * k as u64, f64::from(slip), f64::from(slip) * 3.0);
            last = estimator.estimate(&input);
        }
        last.optimal_slip
    }

    #[test]
    fn sorted_windows_do_not_care_whether_the_slip_rose_or_fell() {
        let rising = || (0..50).map(|k| 0.1 + 0.002 * k as f32);
        let falling = || (0..50).rev().map(|k| 0.1 + 0.002 * k as f32);
        let by_slip = (
            feed(WindowOrder::SlipDescending, rising()),
            feed(WindowOrder::SlipDescending, falling()),
        );
        assert!((by_slip.0 - by_slip.1).abs() < 1e-6, "{by_slip:?}");
        let by_time = (
            feed(WindowOrder::Time, rising()),
            feed(WindowOrder::Time, falling()),
        );
        assert!((by_time.0 - by_time.1).abs() > 1e-4, "{by_time:?}");
        // Rising slip, newest first, is already highest first.
        assert!((by_time.0 - by_slip.0).abs() < 1e-6);
    }

    #[test]
    fn the_estimate_holds_between_delay_line_samples() {
        let (net, _) = dropout::tests::random_net(4);
        let config = LearnedConfig {
            warm_up_ticks: 0,
            ..LearnedConfig::default()
        };
        let mut estimator = Learned::new(VariantCode::MlpD, net, config).unwrap();
        let input = |tick| EstimatorInput::pair(tick, 0.1, 0.5);
        let first = estimator.estimate(&input(0));
        for tick in 1..5 {
            assert_eq!(estimator.estimate(&input(tick)), first);
        }
        assert_ne!(estimator.estimate(&input(5)), first);
        assert!(first.sigma.is_finite() && first.valid);
    }

    /// Answers after each of `slips` (one pair per delay-line sample).
    fn answers(hold_when_locked: bool, slips: &[f64]) -> Vec<f64> {
        let (mut net, _) = dropout::tests::random_net(5);
        net.b3 = 0.5;
        let config = LearnedConfig {
            warm_up_ticks: 0,
            taps: 50,
            hold_when_locked,
            ..LearnedConfig::default()
        };
        let mut estimator = Learned::new(VariantCode::MlpCl, net, config).unwrap();
        slips
            .iter()
            .enumerate()
            .map(|(k, &slip)| {
                let input = EstimatorInput {
                    tick: 5 * k as u64,
                    t_ns: 0,
                    slip,
                    friction: 0.2 + 0.1 * (k % 7) as f64,
                    valid: true,
                    true_optimal_slip: f64::NAN,
                };
                estimator.estimate(&input).optimal_slip
            })
            .collect()
    }

    #[test]
    fn a_locked_pair_in_the_window_holds_the_answer_until_it_leaves() {
        // 60 pairs at slip 0.1, 10 of a locked wheel, then 60 at 0.1 again.
        let slips: Vec<f64> = (0..130)
            .map(|k| if (60..70).contains(&k) { 1.0 } else { 0.1 })
            .collect();
        let held = answers(true, &slips);
        let free = answers(false, &slips);
        assert_eq!(held[..60], free[..60]);
        // From the first locked pair until the last one leaves the 50-pair window, the answer
        // is the one given before the lock.
        for (k, y) in held.iter().enumerate().take(119).skip(60) {
            assert_eq!(*y, held[59], "pair {k}");
        }
        assert_ne!(free[65], free[59], "the network does answer locked windows");
        // The window is clean again: the network answers, as without the setting.
        assert_eq!(held[119], free[119]);
        assert_eq!(held[129], free[129]);
    }
}
