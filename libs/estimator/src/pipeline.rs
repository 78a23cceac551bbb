//! The estimator pipeline: inverse model → variant → output filter → estimate sample.

use crate::filters::LowPass;
use crate::variants::{EstimatorInput, OptimalSlipEstimator};
use crate::{InverseModel, InverseModelConfig};
use slipstream_plant::{Vehicle, TICK_S};
use slipstream_schemas::{Estimate, Measurement, VariantCode};

/// One estimator: what the estimator process, replay and the tests run.
pub struct Estimator {
    inverse: InverseModel,
    core: Box<dyn OptimalSlipEstimator>,
    output_filter: Option<LowPass>,
}

impl std::fmt::Debug for Estimator {
    fn fmt(&self, f: &mut std::fmt::Formatter<'_>) -> std::fmt::Result {
        f.debug_struct("Estimator")
            .field("variant", &self.variant())
            .finish_non_exhaustive()
    }
}

impl Estimator {
    pub fn new(
        vehicle: Vehicle,
        inverse: InverseModelConfig,
        core: Box<dyn OptimalSlipEstimator>,
        output_filter_tau_s: Option<f64>,
    ) -> Self {
        Self {
            inverse: InverseModel::new(vehicle, inverse),
            core,
            output_filter: output_filter_tau_s.map(|tau| LowPass::new(tau, TICK_S)),
        }
    }

    pub fn variant(&self) -> VariantCode {
        self.core.variant()
    }

    /// Tick k: measurement k in, estimate k out. `true_optimal_slip` is the plant's λ* for the
    /// `gt` variant (NaN where unknown). `compute_ns` is left 0: the caller owns the clock.
    #[inline]
    pub fn step(&mut self, measurement: &Measurement, true_optimal_slip: f64) -> Estimate {
        let pair = self.inverse.update(measurement);
        let input = EstimatorInput {
            tick: measurement.tick,
            t_ns: measurement.t_ns,
            slip: pair.slip,
            friction: pair.friction,
            valid: pair.valid,
            true_optimal_slip,
        };
        let raw = self.core.estimate(&input);
        let optimal_slip = match (&mut self.output_filter, raw.valid) {
            (Some(filter), true) => filter.update(raw.optimal_slip),
            (Some(filter), false) => filter.value().unwrap_or(f64::NAN),
            (None, _) => raw.optimal_slip,
        };
        Estimate {
            tick: measurement.tick,
            t_ns: measurement.t_ns,
            slip: pair.slip,
            friction: pair.friction,
            optimal_slip,
            raw_optimal_slip: raw.optimal_slip,
            sigma: raw.sigma,
            compute_ns: 0,
            variant: self.variant().code(),
            valid: u32::from(raw.valid && optimal_slip.is_finite()),
        }
    }

    pub fn reset(&mut self) {
        self.inverse.reset();
        self.core.reset();
        if let Some(filter) = &mut self.output_filter {
            filter.reset();
        }
    }
}
