use super::{EstimatorInput, OptimalSlipEstimator, RawEstimate};
use slipstream_schemas::VariantCode;

/// `gt`: passes the plant's true λ* through, as the reference a perfect estimator would give.
/// As `oracle` it also asks the controller to release the brake at the exact tick the runway
/// loses grip (its λ* falls), the earliest any anti-lock guard could act.
#[derive(Debug, Clone, Default)]
pub struct GroundTruth {
    /// `oracle` rather than `gt`.
    pub oracle: bool,
    last: Option<f64>,
    release: bool,
}

impl GroundTruth {
    pub fn new(oracle: bool) -> Self {
        Self {
            oracle,
            ..Self::default()
        }
    }
}

impl OptimalSlipEstimator for GroundTruth {
    fn variant(&self) -> VariantCode {
        if self.oracle {
            VariantCode::Oracle
        } else {
            VariantCode::Gt
        }
    }

    fn estimate(&mut self, input: &EstimatorInput) -> RawEstimate {
        let truth = input.true_optimal_slip;
        self.release =
            self.oracle && truth.is_finite() && self.last.is_some_and(|last| truth < last - 1e-9);
        if truth.is_finite() {
            self.last = Some(truth);
            RawEstimate {
                optimal_slip: truth,
                sigma: 0.0,
                valid: true,
            }
        } else {
            RawEstimate::INVALID
        }
    }

    fn release_requested(&self) -> bool {
        self.release
    }

    fn reads_truth(&self) -> bool {
        true
    }

    fn reset(&mut self) {
        *self = Self::new(self.oracle);
    }
}
