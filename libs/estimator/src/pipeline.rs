//! The estimator pipeline: inverse model → variant → output filter → estimate sample.

use crate::filters::OutputFilter;
use crate::learned::Learned;
use crate::variants::{EstimatorInput, OptimalSlipEstimator, RawEstimate};
use crate::{BuildError, EstimatorConfig, InverseModel, InverseModelConfig, SlipFriction};
use slipstream_schemas::{Estimate, Measurement, VariantCode};
use slipstream_vehicle::Vehicle;

/// One estimator: what the estimator process, replay and the tests run.
pub struct Estimator {
    inverse: InverseModel,
    core: Box<dyn OptimalSlipEstimator>,
    filters: Filters,
}

/// The output filters of one estimator: one for λ̂*, one for the slip it asks the controller to
/// hold where that is not λ̂* ([`OptimalSlipEstimator::target`]), both alike.
#[derive(Debug, Clone)]
struct Filters {
    answer: Option<OutputFilter>,
    target: Option<OutputFilter>,
}

impl Filters {
    fn new(filter: Option<OutputFilter>) -> Self {
        Self {
            answer: filter,
            target: filter,
        }
    }

    /// After the tick's estimate: both follow the variant's noise.
    fn follow_noise(&mut self, factor: f64) {
        for filter in [&mut self.answer, &mut self.target].into_iter().flatten() {
            filter.follow_noise(factor);
        }
    }

    fn reset(&mut self) {
        for filter in [&mut self.answer, &mut self.target].into_iter().flatten() {
            filter.reset();
        }
    }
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
        output_filter: Option<OutputFilter>,
    ) -> Self {
        Self {
            inverse: InverseModel::new(vehicle, inverse),
            core,
            filters: Filters::new(output_filter),
        }
    }

    pub fn variant(&self) -> VariantCode {
        self.core.variant()
    }

    /// Whether the variant reads the plant's true λ* (see [`OptimalSlipEstimator::reads_truth`]).
    pub fn reads_truth(&self) -> bool {
        self.core.reads_truth()
    }

    /// Why the last measurement was rejected, if it was (the estimate then holds or is
    /// flagged invalid).
    pub fn measurement_fault(&self) -> Option<slipstream_vehicle::MeasurementFault> {
        self.inverse.fault()
    }

    /// Tick k: measurement k in, estimate k out. `true_optimal_slip` is the plant's λ* for the
    /// `gt` variant (NaN where unknown). `compute_ns` is left 0: the caller owns the clock.
    #[inline]
    pub fn step(&mut self, measurement: &Measurement, true_optimal_slip: f64) -> Estimate {
        let pair = self.inverse.update(measurement);
        let raw = self
            .core
            .estimate(&input(measurement, &pair, true_optimal_slip));
        self.filters.follow_noise(self.core.noise_factor());
        let mut estimate = output(
            measurement,
            &pair,
            (raw, self.core.target(), self.core.target_step()),
            &mut self.filters,
            self.core.variant(),
        );
        estimate.release = u32::from(self.core.release_requested());
        estimate
    }

    /// The variant inside, for a [`Bank`].
    fn into_core(self) -> Box<dyn OptimalSlipEstimator> {
        self.core
    }

    pub fn reset(&mut self) {
        self.inverse.reset();
        self.core.reset();
        self.filters.reset();
    }
}

/// What a variant sees of tick k.
#[inline]
fn input(measurement: &Measurement, pair: &SlipFriction, true_optimal_slip: f64) -> EstimatorInput {
    EstimatorInput {
        tick: measurement.tick,
        t_ns: measurement.t_ns,
        slip: pair.slip,
        friction: pair.friction,
        valid: pair.valid,
        true_optimal_slip,
    }
}

/// The largest optimal slip an estimator may offer (docs/estimators.md#physical-sanity). A
/// fitted or learned peak further out is no runway's — a fit of pairs that all lie before the
/// peak (a curve still rising at λ = 1), or of a locked wheel's pairs, looks like that — and is
/// bounded to this, flagged `implausible`: the slip then rises far enough for the fit to see
/// the curve turn, where a conservative fallback would hold it where nothing can be learned.
/// The references (`gt`, `oracle`) pass the truth as it is.
pub const MAX_PLAUSIBLE_OPTIMAL_SLIP: f64 = 0.6;

/// The smallest optimal slip an estimator may offer. The slipperiest named surface (snow) has
/// its peak at 0.06 and the flattest curve the sweeps draw at 0.035; a fitted peak at the low
/// end of the range comes from a fit thrown about just after a change of surface (its pairs
/// few, noisy and all at one slip) and would all but take the brake off. Bounded to this and
/// flagged `implausible`, as above.
pub const MIN_PLAUSIBLE_OPTIMAL_SLIP: f64 = 0.03;

/// Whether a variant's λ̂* is one that some runway has: inside
/// [[`MIN_PLAUSIBLE_OPTIMAL_SLIP`], [`MAX_PLAUSIBLE_OPTIMAL_SLIP`]].
pub fn plausible(optimal_slip: f64) -> bool {
    (MIN_PLAUSIBLE_OPTIMAL_SLIP..=MAX_PLAUSIBLE_OPTIMAL_SLIP).contains(&optimal_slip)
}

/// A variant's value bounded to the plausible range (unless it is a reference's) and through
/// its output filter, and whether it was bounded. An invalid answer leaves the filter as it was.
#[inline]
fn bounded_and_filtered(
    value: f64,
    valid: bool,
    reference: bool,
    filter: &mut Option<OutputFilter>,
) -> (f64, bool) {
    let implausible = !reference && valid && value.is_finite() && !plausible(value);
    let value = if implausible {
        value.clamp(MIN_PLAUSIBLE_OPTIMAL_SLIP, MAX_PLAUSIBLE_OPTIMAL_SLIP)
    } else {
        value
    };
    let out = match (filter, valid) {
        (Some(filter), true) => filter.update(value),
        (Some(filter), false) => filter.value().unwrap_or(f64::NAN),
        (None, _) => value,
    };
    (out, implausible)
}

/// The estimate sample of tick k from a variant's raw answer and target, through the output
/// filters, and the target's step after its filter (bounded with it).
#[inline]
fn output(
    measurement: &Measurement,
    pair: &SlipFriction,
    (raw, target, step): (RawEstimate, Option<f64>, f64),
    filters: &mut Filters,
    variant: VariantCode,
) -> Estimate {
    let reference = matches!(variant, VariantCode::Gt | VariantCode::Oracle);
    let (optimal_slip, implausible) =
        bounded_and_filtered(raw.optimal_slip, raw.valid, reference, &mut filters.answer);
    let (target_slip, target_implausible) = match target {
        Some(target) => {
            let valid = raw.valid && target.is_finite();
            let (slip, bounded) =
                bounded_and_filtered(target, valid, reference, &mut filters.target);
            let stepped = slip + step;
            let over = !reference && stepped > MAX_PLAUSIBLE_OPTIMAL_SLIP;
            let slip = if over {
                MAX_PLAUSIBLE_OPTIMAL_SLIP
            } else {
                stepped
            };
            (if valid { slip } else { f64::NAN }, bounded || over)
        }
        None => (optimal_slip, false),
    };
    Estimate {
        tick: measurement.tick,
        t_ns: measurement.t_ns,
        slip: pair.slip,
        friction: pair.friction,
        optimal_slip,
        // What the variant said, bounded or not.
        raw_optimal_slip: raw.optimal_slip,
        sigma: raw.sigma,
        compute_ns: 0,
        run_delay_ns: 0,
        variant: variant.code(),
        valid: u32::from(raw.valid && optimal_slip.is_finite()),
        release: 0,
        implausible: u32::from(implausible || target_implausible),
        target_slip,
    }
}

/// Where one estimator of a [`Bank`] gets its raw answer.
enum Source {
    /// Its own variant.
    Own(Box<dyn OptimalSlipEstimator>),
    /// A `kal` of the bank, built here so that `mlp-d` can read its passes.
    Kalman(Box<Learned>),
    /// `mlp-d`: the passes of the `kal` at this index, which has the same settings.
    DropoutOf(usize),
}

struct Member {
    variant: VariantCode,
    /// Index of its inverse model in [`Bank::inverse`].
    inverse: usize,
    source: Source,
    filters: Filters,
    raw: RawEstimate,
}

/// Several estimators fed the same measurements, each giving exactly what its own [`Estimator`]
/// would, with the work they have in common done once: one inverse model per distinct
/// configuration, and one set of MC-dropout passes for `mlp-d` and `kal` when their settings
/// agree. What replay runs.
pub struct Bank {
    inverse: Vec<(InverseModelConfig, InverseModel, SlipFriction)>,
    members: Vec<Member>,
}

impl Bank {
    /// One estimator per configuration, in that order.
    pub fn new(vehicle: Vehicle, configs: &[EstimatorConfig]) -> Result<Self, BuildError> {
        let mut inverse: Vec<(InverseModelConfig, InverseModel, SlipFriction)> = Vec::new();
        let mut members = Vec::with_capacity(configs.len());
        for config in configs {
            let index = match inverse
                .iter()
                .position(|(c, ..)| *c == config.inverse_model)
            {
                Some(i) => i,
                None => {
                    inverse.push((
                        config.inverse_model,
                        InverseModel::new(vehicle, config.inverse_model),
                        SlipFriction::INVALID,
                    ));
                    inverse.len() - 1
                }
            };
            // Built as the live estimator builds it; a kal as its concrete type, so that an
            // mlp-d can read its passes.
            let source = match config.variant {
                VariantCode::Kal => {
                    config.validate()?;
                    Source::Kalman(Box::new(config.learned()?))
                }
                _ => Source::Own(config.build(vehicle)?.into_core()),
            };
            members.push(Member {
                variant: config.variant,
                inverse: index,
                source,
                filters: Filters::new(config.output_filter()),
                raw: RawEstimate::INVALID,
            });
        }
        // mlp-d reads the passes of a kal with the same settings and inverse model, if any.
        for i in 0..members.len() {
            if members[i].variant != VariantCode::MlpD {
                continue;
            }
            let partner = members.iter().position(|m| match &m.source {
                Source::Kalman(kal) => {
                    m.inverse == members[i].inverse && *kal.config() == configs[i].learned
                }
                _ => false,
            });
            if let Some(k) = partner {
                members[i].source = Source::DropoutOf(k);
            }
        }
        Ok(Self { inverse, members })
    }

    pub fn len(&self) -> usize {
        self.members.len()
    }

    pub fn is_empty(&self) -> bool {
        self.members.is_empty()
    }

    /// The variants, in the order of the configurations.
    pub fn variants(&self) -> impl Iterator<Item = VariantCode> + '_ {
        self.members.iter().map(|m| m.variant)
    }

    /// Tick k for every estimator: `out[i]` is what estimator i gives.
    pub fn step(
        &mut self,
        measurement: &Measurement,
        true_optimal_slip: f64,
        out: &mut [Estimate],
    ) {
        assert_eq!(out.len(), self.members.len(), "one estimate per estimator");
        for (_, model, pair) in &mut self.inverse {
            *pair = model.update(measurement);
        }
        // Own answers first, so that mlp-d can read the kal it shares passes with.
        for member in &mut self.members {
            let pair = &self.inverse[member.inverse].2;
            let input = input(measurement, pair, true_optimal_slip);
            member.raw = match &mut member.source {
                Source::Own(core) => core.estimate(&input),
                Source::Kalman(kal) => kal.estimate(&input),
                Source::DropoutOf(_) => continue,
            };
        }
        for i in 0..self.members.len() {
            if let Source::DropoutOf(k) = self.members[i].source {
                if let Source::Kalman(kal) = &self.members[k].source {
                    self.members[i].raw = kal.dropout_estimate().unwrap_or(RawEstimate::INVALID);
                }
            }
        }
        for (member, out) in self.members.iter_mut().zip(out) {
            let pair = &self.inverse[member.inverse].2;
            // After this tick's estimate, as `Estimator::step` does.
            let (target, step) = match &member.source {
                Source::Own(core) => {
                    member.filters.follow_noise(core.noise_factor());
                    (core.target(), core.target_step())
                }
                _ => (None, 0.0),
            };
            *out = output(
                measurement,
                pair,
                (member.raw, target, step),
                &mut member.filters,
                member.variant,
            );
            if let Source::Own(core) = &member.source {
                out.release = u32::from(core.release_requested());
            }
        }
    }
}

impl std::fmt::Debug for Bank {
    fn fmt(&self, f: &mut std::fmt::Formatter<'_>) -> std::fmt::Result {
        f.debug_struct("Bank")
            .field("variants", &self.variants().collect::<Vec<_>>())
            .field("inverse_models", &self.inverse.len())
            .finish_non_exhaustive()
    }
}

/// Root mean square of λ̂* − λ* over the ticks added, in the order added: what runs report.
#[derive(Debug, Clone, Copy, Default, PartialEq)]
pub struct Rmse {
    squared_error: f64,
    ticks: u64,
}

impl Rmse {
    #[inline]
    pub fn add(&mut self, estimate: f64, truth: f64) {
        let error = estimate - truth;
        self.squared_error += error * error;
        self.ticks += 1;
    }

    pub fn ticks(&self) -> u64 {
        self.ticks
    }

    /// 0 before the first tick.
    pub fn value(&self) -> f64 {
        if self.ticks == 0 {
            0.0
        } else {
            (self.squared_error / self.ticks as f64).sqrt()
        }
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    fn answered(variant: VariantCode, optimal_slip: f64) -> Estimate {
        let pair = SlipFriction {
            slip: 0.1,
            friction: 0.5,
            valid: true,
        };
        let raw = RawEstimate {
            optimal_slip,
            sigma: 0.02,
            valid: true,
        };
        output(
            &Measurement::default(),
            &pair,
            (raw, None, 0.0),
            &mut Filters::new(None),
            variant,
        )
    }

    #[test]
    fn a_peak_no_runway_has_is_bounded_flagged_and_kept_as_said() {
        let low = answered(VariantCode::RlsCd, 0.004);
        assert_eq!(low.optimal_slip, MIN_PLAUSIBLE_OPTIMAL_SLIP);
        assert_eq!((low.implausible, low.valid), (1, 1));
        assert_eq!(low.raw_optimal_slip, 0.004);
        let high = answered(VariantCode::Rls, 0.97);
        assert_eq!(high.optimal_slip, MAX_PLAUSIBLE_OPTIMAL_SLIP);
        assert_eq!((high.implausible, high.raw_optimal_slip), (1, 0.97));
        let fine = answered(VariantCode::Fuse, 0.12);
        assert_eq!((fine.optimal_slip, fine.implausible), (0.12, 0));
        // The references pass the truth as it is.
        let truth = answered(VariantCode::Gt, 0.004);
        assert_eq!((truth.optimal_slip, truth.implausible), (0.004, 0));
        assert!(plausible(0.035) && !plausible(0.02) && !plausible(0.7) && !plausible(f64::NAN));
    }

    fn with_target(target: f64, filters: &mut Filters) -> Estimate {
        stepped(target, 0.0, filters)
    }

    fn stepped(target: f64, step: f64, filters: &mut Filters) -> Estimate {
        let pair = SlipFriction {
            slip: 0.1,
            friction: 0.5,
            valid: true,
        };
        let raw = RawEstimate {
            optimal_slip: 0.12,
            sigma: 0.02,
            valid: true,
        };
        output(
            &Measurement::default(),
            &pair,
            (raw, Some(target), step),
            filters,
            VariantCode::Fuse,
        )
    }

    #[test]
    fn a_target_is_bounded_and_filtered_apart_from_the_answer() {
        // Without a target the slip asked of the controller is the answer.
        assert_eq!(answered(VariantCode::RlsCd, 0.15).target_slip, 0.15);
        let mut unfiltered = Filters::new(None);
        let e = with_target(0.9, &mut unfiltered);
        assert_eq!(
            (e.optimal_slip, e.target_slip),
            (0.12, MAX_PLAUSIBLE_OPTIMAL_SLIP)
        );
        assert_eq!((e.implausible, e.raw_optimal_slip), (1, 0.12));
        assert!(with_target(f64::NAN, &mut unfiltered).target_slip.is_nan());
        // Each through its own filter: the first sample sets each state, the next moves each
        // by α of its own step.
        let mut filters = Filters::new(Some(OutputFilter::new(0.15, 1.0, 0.001)));
        let first = with_target(0.2, &mut filters);
        assert_eq!((first.optimal_slip, first.target_slip), (0.12, 0.2));
        let next = with_target(0.3, &mut filters);
        assert_eq!(next.optimal_slip, 0.12);
        let alpha = 1.0 - (-0.001f64 / 0.15).exp();
        assert!(
            (next.target_slip - (0.2 + alpha * 0.1)).abs() < 1e-15,
            "{next:?}"
        );
        assert_eq!(next.implausible, 0);
    }

    #[test]
    fn a_target_step_skips_the_filter_and_is_bounded() {
        // The step lands whole on the tick it comes, on top of the filtered target.
        let mut filters = Filters::new(Some(OutputFilter::new(0.15, 1.0, 0.001)));
        assert_eq!(stepped(0.2, 0.0, &mut filters).target_slip, 0.2);
        let alpha = 1.0 - (-0.001f64 / 0.15).exp();
        let e = stepped(0.3, 0.05, &mut filters);
        assert!((e.target_slip - (0.2 + alpha * 0.1 + 0.05)).abs() < 1e-15);
        assert_eq!((e.optimal_slip, e.implausible), (0.12, 0));
        // And leaves the filter's state alone: gone the next tick.
        let e = stepped(0.3, 0.0, &mut filters);
        assert!((e.target_slip - (0.2 + alpha * 0.1 * (2.0 - alpha))).abs() < 1e-15);
        // A step past the plausible range is bounded and flagged.
        let e = stepped(0.58, 0.05, &mut Filters::new(None));
        assert_eq!(
            (e.target_slip, e.implausible),
            (MAX_PLAUSIBLE_OPTIMAL_SLIP, 1)
        );
        // No step on an invalid target.
        assert!(stepped(f64::NAN, 0.05, &mut filters).target_slip.is_nan());
    }
}
