use super::{EstimatorInput, OptimalSlipEstimator, RawEstimate};
use slipstream_schemas::VariantCode;

/// `gt`: passes the plant's true λ* through, as the reference a perfect estimator would give.
#[derive(Debug, Clone, Default)]
pub struct GroundTruth;

impl OptimalSlipEstimator for GroundTruth {
    fn variant(&self) -> VariantCode {
        VariantCode::Gt
    }

    fn estimate(&mut self, input: &EstimatorInput) -> RawEstimate {
        if input.true_optimal_slip.is_finite() {
            RawEstimate {
                optimal_slip: input.true_optimal_slip,
                sigma: 0.0,
                valid: true,
            }
        } else {
            RawEstimate::INVALID
        }
    }

    fn reset(&mut self) {}
}
