//! Variants as named configurations of the one estimator pipeline.

use crate::filters::OutputFilter;
use crate::learned::{self, Learned, LearnedConfig, ModelError, NetworkKind};
use crate::variants::{
    ChangeDetection, EscConfig, ExtremumSeeking, FixedSetPoint, FuseConfig, Fused, GroundTruth,
    NoiseAdaptation, OptimalSlipEstimator, Rls, RlsConfig,
};
use crate::{Estimator, InverseModelConfig, NoiseStretch};
use slipstream_schemas::{VariantCode, TICK_S};
use slipstream_vehicle::Vehicle;

/// Everything that defines an estimator: the variant and its settings.
#[derive(serde::Serialize, Debug, Clone, PartialEq)]
pub struct EstimatorConfig {
    pub variant: VariantCode,
    pub inverse_model: InverseModelConfig,
    /// Set point of the `fixed` variant.
    pub fixed_slip: f64,
    pub rls: RlsConfig,
    /// Settings of `mlp-s`, `mlp-d` and `kal`.
    pub learned: LearnedConfig,
    /// Settings of `fuse` (its parts take `rls` and `learned`).
    pub fuse: FuseConfig,
    /// Settings of `esc`.
    pub esc: EscConfig,
    /// Time constant of the output low-pass 1 / (τ s + 1); `None` leaves the output unfiltered.
    pub output_filter_tau_s: Option<f64>,
    /// How many times `output_filter_tau_s` the filter may average for as the variant's measured
    /// noise grows (τ · min(noise factor, this); 1 keeps τ fixed; docs/estimators.md#output-filter).
    pub output_filter_max_stretch: f64,
}

/// Why an estimator could not be built.
#[derive(Debug, Clone, PartialEq, thiserror::Error)]
pub enum BuildError {
    /// A network was asked of a variant that has none.
    #[error("estimator variant `{0}` has no network to load; the learned variants are mlp-s, mlp-d, kal, mlp-cl, mlp-r and fuse")]
    NoNetwork(VariantCode),
    #[error("inverse model: {0}")]
    InverseModel(String),
    #[error("fixed set point {0} must be a slip in (0, 1)")]
    FixedSlip(f64),
    #[error("output filter time constant {0} s must be finite and positive")]
    FilterTau(f64),
    #[error("output filter stretch {0} must be finite and at least 1")]
    FilterStretch(f64),
    #[error("fuse: {0}")]
    Fuse(String),
    #[error("esc: {0}")]
    Esc(String),
    #[error(transparent)]
    Model(#[from] ModelError),
}

impl EstimatorConfig {
    /// Output filter of the authors (docs/estimators.md#output-filter), applied to `rls` and the unfiltered networks.
    pub const OUTPUT_FILTER_TAU_S: f64 = 0.15;
    /// Default set point of `fixed`: a typical fixed-slip anti-skid target.
    pub const DEFAULT_FIXED_SLIP: f64 = 0.1;
    /// Most the output filter of `fuse` stretches under noise (docs/estimators.md#output-filter).
    pub const FUSE_FILTER_MAX_STRETCH: f64 = 3.0;
    /// σ of `fixed`: its 2σ band holds λ* on 90 % of the generalisation sweep's ticks
    /// (docs/estimators.md#fixed).
    pub const FIXED_SIGMA: f64 = 0.15;

    /// The default configuration of a variant.
    pub fn for_variant(variant: VariantCode) -> Self {
        let filtered = matches!(
            variant,
            VariantCode::Rls
                | VariantCode::RlsCd
                | VariantCode::MlpS
                | VariantCode::MlpD
                | VariantCode::MlpCl
                | VariantCode::MlpR
                | VariantCode::Fuse
        );
        let detects = matches!(variant, VariantCode::RlsCd | VariantCode::Fuse);
        let rls = RlsConfig {
            change_detection: detects.then_some(ChangeDetection::DEFAULT),
            noise_adaptation: detects.then_some(NoiseAdaptation::DEFAULT),
            ..RlsConfig::default()
        };
        let closed_loop_net = matches!(
            variant,
            VariantCode::MlpCl | VariantCode::MlpR | VariantCode::Fuse
        );
        let defaults = LearnedConfig::default();
        let learned = LearnedConfig {
            constant_sigma: match variant {
                VariantCode::MlpS => Some(LearnedConfig::MLP_S_SIGMA),
                VariantCode::MlpR => Some(LearnedConfig::MLP_R_SIGMA),
                _ if closed_loop_net => Some(LearnedConfig::MLP_CL_SIGMA),
                _ => None,
            },
            warm_up_ticks: if closed_loop_net {
                0
            } else {
                defaults.warm_up_ticks
            },
            hold_when_locked: closed_loop_net,
            ..defaults
        };
        Self {
            variant,
            inverse_model: InverseModelConfig {
                noise_stretch: (variant == VariantCode::Fuse).then_some(NoiseStretch::DEFAULT),
                ..InverseModelConfig::default()
            },
            fixed_slip: Self::DEFAULT_FIXED_SLIP,
            rls,
            learned,
            fuse: FuseConfig::DEFAULT,
            esc: EscConfig::DEFAULT,
            output_filter_tau_s: filtered.then_some(Self::OUTPUT_FILTER_TAU_S),
            output_filter_max_stretch: if variant == VariantCode::Fuse {
                Self::FUSE_FILTER_MAX_STRETCH
            } else {
                1.0
            },
        }
    }

    /// The output filter these settings ask for, if any.
    pub(crate) fn output_filter(&self) -> Option<OutputFilter> {
        self.output_filter_tau_s
            .map(|tau| OutputFilter::new(tau, self.output_filter_max_stretch, TICK_S))
    }

    /// Variants this build can run.
    pub fn available() -> &'static [VariantCode] {
        VariantCode::ALL
    }

    /// Names of [`EstimatorConfig::available`].
    pub fn available_names() -> Vec<&'static str> {
        Self::available().iter().map(|v| v.name()).collect()
    }

    /// Checks the settings that are not a model: the output filter and the fixed set point.
    pub(crate) fn validate(&self) -> Result<(), BuildError> {
        if let Some(tau) = self.output_filter_tau_s {
            if !(tau.is_finite() && tau > 0.0) {
                return Err(BuildError::FilterTau(tau));
            }
        }
        let stretch = self.output_filter_max_stretch;
        if !(stretch.is_finite() && stretch >= 1.0) {
            return Err(BuildError::FilterStretch(stretch));
        }
        if let Some(problem) = self.inverse_model.noise_stretch.and_then(|n| n.problem()) {
            return Err(BuildError::InverseModel(problem));
        }
        if self.variant == VariantCode::Fixed && !(self.fixed_slip > 0.0 && self.fixed_slip < 1.0) {
            return Err(BuildError::FixedSlip(self.fixed_slip));
        }
        if self.variant == VariantCode::Esc {
            if let Some(problem) = self.esc.problem() {
                return Err(BuildError::Esc(problem));
            }
        }
        if self.variant == VariantCode::Fuse {
            let fuse = &self.fuse;
            if let Some(problem) = fuse
                .probe
                .problem()
                .or(fuse.climb.problem())
                .or(fuse.trust.problem())
            {
                return Err(BuildError::Fuse(problem));
            }
            if let Some(s) = self
                .fuse
                .second_sigma
                .filter(|s| !(s.is_finite() && *s > 0.0))
            {
                return Err(BuildError::Fuse(format!(
                    "the network's σ {s} must be finite and positive"
                )));
            }
            let scale = self.fuse.sigma_scale;
            if !(scale.is_finite() && scale > 0.0) {
                return Err(BuildError::Fuse(format!(
                    "the scale {scale} of the reported σ must be finite and positive"
                )));
            }
        }
        Ok(())
    }

    /// The learned variant of this configuration (`mlp-s`, `mlp-d`, `kal`, `mlp-cl` or `mlp-r`; the
    /// `mlp-cl` part of `fuse`) with its model.
    pub(crate) fn learned(&self) -> Result<Learned, BuildError> {
        let kind = NetworkKind::of(self.variant).ok_or(BuildError::NoNetwork(self.variant))?;
        let net = learned::load(kind, &self.learned.models)?;
        let variant = match self.variant {
            VariantCode::Fuse => VariantCode::MlpCl,
            other => other,
        };
        Ok(Learned::new(variant, net, self.learned.clone())?)
    }

    /// Builds the estimator for a vehicle (the inverse model needs its parameters).
    pub fn build(&self, vehicle: Vehicle) -> Result<Estimator, BuildError> {
        self.validate()?;
        let core: Box<dyn OptimalSlipEstimator> = match self.variant {
            VariantCode::Gt => Box::new(GroundTruth::new(false)),
            VariantCode::Oracle => Box::new(GroundTruth::new(true)),
            VariantCode::Fixed => Box::new(FixedSetPoint {
                slip: self.fixed_slip,
                sigma: Self::FIXED_SIGMA,
            }),
            VariantCode::Rls | VariantCode::RlsCd => Box::new(Rls::new(self.rls)),
            VariantCode::MlpS
            | VariantCode::MlpD
            | VariantCode::Kal
            | VariantCode::MlpCl
            | VariantCode::MlpR => Box::new(self.learned()?),
            VariantCode::Esc => Box::new(ExtremumSeeking::new(self.esc)),
            VariantCode::Fuse => Box::new(Fused::new(
                Box::new(Rls::new(self.rls)),
                Box::new(self.learned()?),
                self.fuse,
            )),
        };
        Ok(Estimator::new(
            vehicle,
            self.inverse_model,
            core,
            self.output_filter(),
        ))
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn bad_fusion_settings_are_refused_by_name() {
        let good = EstimatorConfig::for_variant(VariantCode::Fuse);
        assert!(good.validate().is_ok());
        let mut bad = good.clone();
        bad.fuse.sigma_scale = 0.0;
        let error = bad.validate().unwrap_err().to_string();
        assert!(error.contains("scale 0 of the reported σ"), "{error}");
        let mut bad = good.clone();
        bad.fuse.climb.max = 0.7;
        let error = bad.validate().unwrap_err().to_string();
        assert!(error.contains("climb bound 0.7"), "{error}");
        let mut bad = good;
        bad.fuse.second_sigma = Some(f64::NAN);
        let error = bad.validate().unwrap_err().to_string();
        assert!(error.contains("network's σ NaN"), "{error}");
    }
}
