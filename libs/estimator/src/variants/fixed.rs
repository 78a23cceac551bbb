use super::{EstimatorInput, OptimalSlipEstimator, RawEstimate};
use slipstream_schemas::VariantCode;

/// `fixed`: one set point for every surface, the usual practice of fixed-slip anti-skid systems.
#[derive(Debug, Clone)]
pub struct FixedSetPoint {
    pub slip: f64,
    /// The σ it offers: a constant, the spread of the runways' λ* about `slip`.
    pub sigma: f64,
}

impl OptimalSlipEstimator for FixedSetPoint {
    fn variant(&self) -> VariantCode {
        VariantCode::Fixed
    }

    fn estimate(&mut self, _input: &EstimatorInput) -> RawEstimate {
        RawEstimate {
            optimal_slip: self.slip,
            sigma: self.sigma,
            valid: true,
        }
    }

    fn reset(&mut self) {}
}
