//! The estimator interface and its variants (docs/estimators.md#interface-and-variants).

mod esc;
mod fixed;
mod fused;
mod gt;
mod rls;

pub use esc::{EscConfig, ExtremumSeeking};
pub use fixed::FixedSetPoint;
pub use fused::{fuse, Climb, FuseConfig, Fused, NoiseTrust, Probe};
pub use gt::GroundTruth;
pub use rls::{ChangeDetection, NoiseAdaptation, PeakFinder, Rls, RlsConfig, LOCKED_SLIP};

use slipstream_schemas::VariantCode;

/// What a variant sees at a tick.
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct EstimatorInput {
    pub tick: u64,
    pub t_ns: u64,
    /// λ̂ from the inverse model.
    pub slip: f64,
    /// μ̂ from the inverse model.
    pub friction: f64,
    /// Whether (λ̂, μ̂) is usable.
    pub valid: bool,
    /// The plant's true λ*, offered to the `gt` reference variant only; NaN when unknown.
    pub true_optimal_slip: f64,
}

#[cfg(test)]
impl EstimatorInput {
    /// A valid pair (λ̂, μ̂) at `tick`, without the truth: what the unit tests feed.
    pub(crate) fn pair(tick: u64, slip: f64, friction: f64) -> Self {
        Self {
            tick,
            t_ns: tick * 1_000_000,
            slip,
            friction,
            valid: true,
            true_optimal_slip: f64::NAN,
        }
    }
}

/// What a variant answers at a tick, before the output filter.
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct RawEstimate {
    /// λ̂*.
    pub optimal_slip: f64,
    /// Uncertainty of λ̂*; NaN when the variant has none.
    pub sigma: f64,
    /// Whether λ̂* may be used as set point.
    pub valid: bool,
}

impl RawEstimate {
    /// No usable estimate.
    pub const INVALID: Self = Self {
        optimal_slip: f64::NAN,
        sigma: f64::NAN,
        valid: false,
    };
}

/// One estimator of the optimal slip, fed one (λ̂, μ̂) pair per tick.
///
/// Variants that work on a slower clock (the learned ones take a sample every 5 ms) keep their
/// own schedule inside `estimate` and repeat their latest answer between updates. The real-time
/// path calls `estimate` once per tick and it must not allocate.
pub trait OptimalSlipEstimator: Send {
    /// Which variant this is.
    fn variant(&self) -> VariantCode;

    /// Consumes tick k's pair and returns λ̂* for tick k.
    fn estimate(&mut self, input: &EstimatorInput) -> RawEstimate;

    /// The slip the last `estimate` asks the controller to hold, where it is not λ̂* itself:
    /// a variant that excites the curve to learn it (`fuse`'s probe) says here where it wants
    /// the slip, and its λ̂* stays its best answer (docs/estimators.md#answer-and-target). NaN
    /// when it asks for nothing usable; `None` (every other variant): λ̂*.
    fn target(&self) -> Option<f64> {
        None
    }

    /// A step added to the target after its output filter: a deliberate move the filter,
    /// there to average noise, must not delay (`fuse`'s climb). 0 for every other variant.
    fn target_step(&self) -> f64 {
        0.0
    }

    /// Whether the last `estimate` asks the controller to release the brake now (only the
    /// `oracle` reference does).
    fn release_requested(&self) -> bool {
        false
    }

    /// Whether `estimate` reads the plant's true λ* (`gt` and `oracle`): the estimator process
    /// subscribes to the truth channel only then.
    fn reads_truth(&self) -> bool {
        false
    }

    /// Back to the state before the first tick.
    fn reset(&mut self);

    /// How far the noise of the pairs, as the variant measures it, is above the noise it was
    /// tuned at: 1 at or below it, and for a variant that does not measure it. The output
    /// filter of a variant that asks for it averages longer when it is above 1.
    fn noise_factor(&self) -> f64 {
        1.0
    }
}
