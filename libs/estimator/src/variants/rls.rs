//! `rls`: recursive least squares on a linearly parametrised friction curve
//! μ ≈ H(λ) θ, H(λ) = [1, λ, e^(−4.99λ), e^(−18.43λ), e^(−65.62λ)] (de Castro et al. 2011,
//! paper §4), with λ̂* the peak of the fitted curve.

use super::{EstimatorInput, OptimalSlipEstimator, RawEstimate};
use nalgebra::{SMatrix, SVector};
use slipstream_schemas::VariantCode;

type Vector5 = SVector<f64, 5>;
type Matrix5 = SMatrix<f64, 5, 5>;

/// Decay rates of the exponential regressors.
const RATES: [f64; 3] = [4.99, 18.43, 65.62];

/// Settings of the RLS estimator (authors' values by default).
#[derive(serde::Serialize, Debug, Clone, Copy, PartialEq)]
pub struct RlsConfig {
    /// Forgetting factor.
    pub forgetting: f64,
    /// Initial covariance P0 = p0 · I.
    pub initial_covariance: f64,
    /// Initial parameters θ0.
    pub initial_parameters: [f64; 5],
    /// Bound on trace(P). In closed loop the slip sits at the set point, most directions of θ
    /// get no excitation, and forgetting makes P grow by 1/0.999 per tick in them (e^20 over
    /// a 20 s stop) until noise throws the fit about. Scaling P back to this trace keeps the
    /// filter alert without that blow-up; `None` is plain RLS.
    pub max_covariance_trace: Option<f64>,
    /// `rls-cd`: restart the covariance at P0 when the surface changes (see
    /// [`ChangeDetection`]); `None` is the paper's `rls`.
    pub change_detection: Option<ChangeDetection>,
    /// Scale of the reported σ of λ̂* (1: as the covariance gives it), chosen so that the 2σ
    /// band covers about 95 % of ticks on the generalisation sweep.
    pub sigma_scale: f64,
    /// `rls-cd`: adapt the change threshold and the covariance bound to the measured noise of
    /// μ̂ (see [`NoiseAdaptation`]); `None` keeps them fixed.
    pub noise_adaptation: Option<NoiseAdaptation>,
}

/// A guard against sensor noise. The fixed change threshold and covariance bound are right for
/// the noise they were tuned at; under ten times that noise the threshold is crossed by noise
/// alone (restarts every few dozen ticks) and the bounded covariance turns the noise into a
/// wandering fit. So the filter keeps a robust running level of its innovations (a forgotten
/// mean of |innovation|, each clipped at three times the level, so that a change of surface
/// moves it little), and once that level exceeds `reference` the threshold grows in proportion
/// and the covariance bound shrinks with its square: the fit then moves as far per tick, in
/// noise, as at the reference noise. At and below the reference nothing changes.
#[derive(serde::Serialize, Debug, Clone, Copy, PartialEq)]
pub struct NoiseAdaptation {
    /// The innovation level (mean |μ̂ − fit|) up to which the fixed settings hold.
    pub reference: f64,
    /// Weight of a new innovation in the level (1 / ticks of memory).
    pub rate: f64,
}

impl NoiseAdaptation {
    pub const DEFAULT: Self = Self {
        reference: 0.008,
        rate: 0.002,
    };
}

/// A change of surface, told by the fit: |μ̂ − H(λ̂) θ| above `innovation` for `ticks`
/// updates in a row. The fitted curve then describes the runway left behind, and with the
/// slip held at its set point the data cannot move it: one point of the new curve, repeated.
/// Restarting P at P0 (θ kept) lets the next pairs reshape the fit as if it were new. The
/// defaults were chosen on the suite (`sim`, all 17 scenarios; BENCHMARKS.md): 0.02 is about
/// seven times μ̂'s noise, and 10 ticks let a lone outlier pass.
#[derive(serde::Serialize, Debug, Clone, Copy, PartialEq)]
pub struct ChangeDetection {
    pub innovation: f64,
    pub ticks: u32,
}

impl ChangeDetection {
    pub const DEFAULT: Self = Self {
        innovation: 0.02,
        ticks: 10,
    };
}

impl Default for RlsConfig {
    fn default() -> Self {
        Self {
            forgetting: 0.999,
            initial_covariance: 20.0,
            initial_parameters: [0.61, -0.225, 0.09, -0.595, -0.125],
            max_covariance_trace: Some(100.0),
            change_detection: None,
            sigma_scale: 25.0,
            noise_adaptation: None,
        }
    }
}

/// The regressor H(λ).
#[inline]
fn regressor(slip: f64) -> Vector5 {
    Vector5::new(
        1.0,
        slip,
        (-RATES[0] * slip).exp(),
        (-RATES[1] * slip).exp(),
        (-RATES[2] * slip).exp(),
    )
}

/// Finds the peak of H(λ) θ on [0, 1] without a fine scan: the curve is evaluated on a coarse
/// grid whose regressors are computed once, and the best grid point is refined by safeguarded
/// Newton steps on the curve's derivative inside its bracket.
#[derive(Debug, Clone)]
pub struct PeakFinder {
    grid: Vec<Vector5>,
}

impl PeakFinder {
    /// Grid intervals: fine enough that the bracket holds one peak of the smooth fitted curve.
    const INTERVALS: usize = 100;

    pub fn new() -> Self {
        let n = Self::INTERVALS;
        Self {
            grid: (0..=n).map(|i| regressor(i as f64 / n as f64)).collect(),
        }
    }

    /// Slip in [0, 1] that maximises H(λ) θ.
    pub fn peak(&self, theta: &Vector5) -> f64 {
        let n = Self::INTERVALS;
        let mut best = 0;
        let mut best_value = f64::NEG_INFINITY;
        for (i, h) in self.grid.iter().enumerate() {
            let value = h.dot(theta);
            if value > best_value {
                best_value = value;
                best = i;
            }
        }
        let step = 1.0 / n as f64;
        let (mut lo, mut hi) = (
            best.saturating_sub(1) as f64 * step,
            (best + 1).min(n) as f64 * step,
        );
        let mut x = best as f64 * step;
        for _ in 0..12 {
            let (d1, d2) = derivatives(theta, x);
            if d1 > 0.0 {
                lo = x;
            } else {
                hi = x;
            }
            // Newton on f' = 0 where the curve is concave, bisection of the bracket elsewhere.
            let newton = x - d1 / d2;
            let next = if d2 < 0.0 && newton > lo && newton < hi {
                newton
            } else {
                0.5 * (lo + hi)
            };
            let done = (next - x).abs() < 1e-10;
            x = next;
            if done {
                break;
            }
        }
        if regressor(x).dot(theta) >= best_value {
            x
        } else {
            best as f64 * step
        }
    }
}

impl Default for PeakFinder {
    fn default() -> Self {
        Self::new()
    }
}

/// First and second derivative of H(λ) θ.
#[inline]
fn derivatives(theta: &Vector5, slip: f64) -> (f64, f64) {
    let mut d1 = theta[1];
    let mut d2 = 0.0;
    for (j, rate) in RATES.iter().enumerate() {
        let term = theta[2 + j] * (-rate * slip).exp();
        d1 -= rate * term;
        d2 += rate * rate * term;
    }
    (d1, d2)
}

/// Pairs of at least this slip are a locking wheel's and are not fitted.
pub const LOCKED_SLIP: f64 = 0.9;

/// The RLS estimator.
#[derive(Debug, Clone)]
pub struct Rls {
    config: RlsConfig,
    theta: Vector5,
    covariance: Matrix5,
    peaks: PeakFinder,
    optimal_slip: f64,
    /// Updates in a row whose innovation exceeded the change threshold.
    surprised: u32,
    /// Covariance restarts so far (`rls-cd`).
    restarts: u64,
    /// Exponentially forgotten mean of the squared innovation: the variance of μ̂ about the
    /// fitted curve, which scales P into the covariance of θ.
    residual_variance: f64,
    /// Standard deviation of the peak, from the covariance of θ through the peak's sensitivity.
    sigma: f64,
    /// Robust level of the innovations (forgotten mean of clipped |innovation|), for
    /// [`NoiseAdaptation`].
    noise_level: f64,
}

impl Rls {
    pub fn new(config: RlsConfig) -> Self {
        let theta = Vector5::from(config.initial_parameters);
        let peaks = PeakFinder::new();
        let optimal_slip = peaks.peak(&theta);
        Self {
            config,
            theta,
            covariance: Matrix5::identity() * config.initial_covariance,
            peaks,
            optimal_slip,
            surprised: 0,
            restarts: 0,
            residual_variance: 0.0,
            sigma: f64::NAN,
            noise_level: config.noise_adaptation.map_or(0.0, |n| n.reference),
        }
    }

    /// σ of the peak λ* of the fitted curve: λ* solves f'(λ; θ) = 0, so dλ*/dθ = −∂f'/∂θ / f''
    /// and σ² = s² gᵀ P g with g that gradient, P the RLS covariance and s² the residual
    /// variance. NaN where the peak is not an interior maximum (f'' ≥ 0: at an end of the range).
    fn peak_sigma(&self) -> f64 {
        let x = self.optimal_slip;
        let (_, d2) = derivatives(&self.theta, x);
        // Written so that a NaN curvature also refuses.
        if d2.is_nan() || d2 >= 0.0 || x <= 0.0 || x >= 1.0 {
            return f64::NAN;
        }
        let dfdtheta = Vector5::new(
            0.0,
            1.0,
            -RATES[0] * (-RATES[0] * x).exp(),
            -RATES[1] * (-RATES[1] * x).exp(),
            -RATES[2] * (-RATES[2] * x).exp(),
        );
        let g = dfdtheta / -d2;
        let variance = self.residual_variance * g.dot(&(self.covariance * g));
        (self.config.sigma_scale * variance.max(0.0).sqrt()).min(1.0)
    }

    /// How often `rls-cd` restarted its covariance on a change of surface.
    pub fn restarts(&self) -> u64 {
        self.restarts
    }

    /// Current parameter estimate θ.
    pub fn parameters(&self) -> [f64; 5] {
        self.theta.into()
    }

    /// One RLS update with the pair (λ, μ).
    #[inline]
    fn update(&mut self, slip: f64, friction: f64) {
        let h = regressor(slip);
        let ph = self.covariance * h;
        let denominator = self.config.forgetting + h.dot(&ph);
        let gain = ph / denominator;
        let innovation = friction - h.dot(&self.theta);
        let f = self.config.forgetting;
        self.residual_variance = f * self.residual_variance + (1.0 - f) * innovation * innovation;
        if let Some(noise) = self.config.noise_adaptation {
            let clipped = innovation.abs().min(3.0 * self.noise_level);
            self.noise_level += noise.rate * (clipped - self.noise_level);
        }
        let noise = self.noise_factor();
        if let Some(change) = self.config.change_detection {
            self.surprised = if innovation.abs() > change.innovation * noise {
                self.surprised + 1
            } else {
                0
            };
            if self.surprised >= change.ticks {
                self.surprised = 0;
                self.restarts += 1;
                self.covariance = Matrix5::identity() * self.config.initial_covariance;
            }
        }
        let theta = self.theta + gain * innovation;
        let covariance = (self.covariance - gain * ph.transpose()) / self.config.forgetting;
        // A non-finite update (a wild pair) would poison the fit for good: keep the old one.
        if theta.iter().all(|x| x.is_finite()) && covariance.iter().all(|x| x.is_finite()) {
            self.theta = theta;
            // Symmetrise to keep rounding from breaking P = Pᵀ over thousands of updates.
            let mut covariance = (covariance + covariance.transpose()) * 0.5;
            if let Some(max) = self.config.max_covariance_trace {
                let max = max / (noise * noise);
                let trace = covariance.trace();
                if trace > max {
                    covariance *= max / trace;
                }
            }
            self.covariance = covariance;
        }
    }
}

impl OptimalSlipEstimator for Rls {
    fn variant(&self) -> VariantCode {
        if self.config.change_detection.is_some() {
            VariantCode::RlsCd
        } else {
            VariantCode::Rls
        }
    }

    fn estimate(&mut self, input: &EstimatorInput) -> RawEstimate {
        // A locked (or locking) wheel's pairs sit at the end of the curve, where no runway has
        // its peak; fitted, they pull the peak there and then confirm it (docs/estimators.md#physical-sanity).
        let locked = input.slip >= LOCKED_SLIP;
        if input.valid && !locked && input.slip.is_finite() && input.friction.is_finite() {
            self.update(input.slip.clamp(0.0, 1.0), input.friction);
            self.optimal_slip = self.peaks.peak(&self.theta);
            self.sigma = self.peak_sigma();
        }
        RawEstimate {
            optimal_slip: self.optimal_slip,
            sigma: self.sigma,
            valid: true,
        }
    }

    /// How far the measured noise is above the reference: 1 at or below it (or without the
    /// adaptation).
    fn noise_factor(&self) -> f64 {
        self.config
            .noise_adaptation
            .map_or(1.0, |n| (self.noise_level / n.reference).max(1.0))
    }

    fn reset(&mut self) {
        *self = Self::new(self.config);
    }
}

#[cfg(test)]
mod tests {
    use super::*;
    use slipstream_plant::Friction;
    use slipstream_schemas::SurfaceCode;

    fn scan(theta: &Vector5, points: usize) -> f64 {
        (0..=points)
            .map(|i| i as f64 / points as f64)
            .max_by(|a, b| {
                regressor(*a)
                    .dot(theta)
                    .total_cmp(&regressor(*b).dot(theta))
            })
            .unwrap()
    }

    fn fit(friction: &Friction) -> Vector5 {
        let mut rls = Rls::new(RlsConfig::default());
        for k in 0..4000 {
            let slip = (k % 400) as f64 / 400.0;
            rls.update(slip, friction.mu(slip));
        }
        rls.theta
    }

    #[test]
    fn refined_peak_matches_a_dense_scan() {
        let mut thetas = vec![Vector5::from(RlsConfig::default().initial_parameters)];
        for &surface in SurfaceCode::ALL {
            if let Some(friction) = Friction::of_surface(surface) {
                thetas.push(fit(&friction));
            }
        }
        // Arbitrary curves, some with the peak at a bound or in a kink of the grid.
        thetas.push(Vector5::new(0.0, 1.0, 0.0, 0.0, 0.0));
        thetas.push(Vector5::new(0.3, -0.9, 0.2, -0.4, 0.1));
        thetas.push(Vector5::new(1.0, -0.5, 0.5, -0.8, -0.7));
        let finder = PeakFinder::new();
        for theta in &thetas {
            let fast = finder.peak(theta);
            let dense = scan(theta, 200_000);
            let value = |x: f64| regressor(x).dot(theta);
            // Same peak as the authors' 5000-point scan, to the scan's own resolution…
            assert!((fast - scan(theta, 5000)).abs() <= 2e-4, "θ = {theta:?}");
            // …and never a lower curve value than a 200,000-point scan finds.
            assert!(
                (fast - dense).abs() <= 1e-5 || value(fast) >= value(dense),
                "θ = {theta:?}: {fast} vs {dense}"
            );
        }
    }

    #[test]
    fn fit_over_the_whole_curve_peaks_near_the_true_optimum() {
        for surface in [
            SurfaceCode::DryAsphalt,
            SurfaceCode::WetAsphalt,
            SurfaceCode::Snow,
        ] {
            let friction = Friction::of_surface(surface).unwrap();
            let peak = PeakFinder::new().peak(&fit(&friction));
            // The five regressors approximate Burckhardt curves only roughly: on wet asphalt
            // the fitted peak sits about 0.02 above the true one even on perfect data.
            assert!(
                (peak - friction.optimum().slip).abs() < 0.03,
                "{surface}: {peak}"
            );
        }
    }

    /// `rls-cd` held at one slip on dry asphalt (as in closed loop), μ̂ with noise of standard
    /// deviation `sigma`, low-passed over about ten ticks as the inverse model's differentiator
    /// leaves it (deterministic); its restarts and its final peak.
    fn held(sigma: f64, adapt: bool) -> (u64, f64) {
        let (restarts, peak, _) = held_with_noise(sigma, adapt);
        (restarts, peak)
    }

    /// [`held`], and the noise factor it ends with.
    fn held_with_noise(sigma: f64, adapt: bool) -> (u64, f64, f64) {
        let friction = Friction::of_surface(SurfaceCode::DryAsphalt).unwrap();
        let mut rls = Rls::new(RlsConfig {
            change_detection: Some(ChangeDetection::DEFAULT),
            noise_adaptation: adapt.then_some(NoiseAdaptation::DEFAULT),
            ..RlsConfig::default()
        });
        let mut state = 0x2545_f491_4f6c_dd1du64;
        let mut uniform = || {
            state ^= state << 13;
            state ^= state >> 7;
            state ^= state << 17;
            (state >> 11) as f64 / (1u64 << 53) as f64 - 0.5
        };
        let (mut peak, mut noise) = (0.0, 0.0);
        let a: f64 = 0.9;
        for k in 0..8000 {
            // A sweep up to the set point first, then the set point held.
            let slip = if k < 400 {
                0.15 * k as f64 / 400.0
            } else {
                0.15
            };
            let white: f64 = (0..12).map(|_| uniform()).sum::<f64>() * sigma;
            noise = a * noise + (1.0 - a * a).sqrt() * white;
            rls.update(slip, friction.mu(slip) + noise);
            peak = rls.peaks.peak(&rls.theta);
        }
        (rls.restarts(), peak, rls.noise_factor())
    }

    #[test]
    fn the_noise_factor_is_one_at_the_tuned_noise_and_grows_with_it() {
        let tuned = held_with_noise(0.003, true).2;
        let (ten, twenty) = (held_with_noise(0.03, true).2, held_with_noise(0.06, true).2);
        assert_eq!(tuned, 1.0);
        assert!(ten > 2.0 && twenty > 1.5 * ten, "{ten} {twenty}");
        // Without the adaptation the variant does not measure it.
        assert_eq!(held_with_noise(0.03, false).2, 1.0);
    }

    #[test]
    fn noise_adaptation_keeps_the_detector_quiet_under_ten_times_the_noise() {
        // At the tuned noise (μ̂ noise about 0.003) the adaptation changes little…
        let (quiet, adapted_quiet) = (held(0.003, false), held(0.003, true));
        assert!(
            quiet.0 <= 1 && adapted_quiet.0 <= 1,
            "{quiet:?} {adapted_quiet:?}"
        );
        assert!(
            (quiet.1 - adapted_quiet.1).abs() < 0.015,
            "{quiet:?} {adapted_quiet:?}"
        );
        // …at ten times it, the fixed threshold restarts again and again on noise alone, and
        // the adapted one seldom does.
        let (fixed, _) = held(0.03, false);
        let (adapted, peak) = held(0.03, true);
        assert!(fixed >= 50, "{fixed} restarts with the fixed threshold");
        assert!(
            adapted <= fixed / 10,
            "{adapted} restarts adapted, {fixed} fixed"
        );
        assert!((peak - 0.17).abs() < 0.05, "adapted peak {peak}");
    }

    #[test]
    fn non_finite_pairs_are_ignored() {
        let mut rls = Rls::new(RlsConfig::default());
        let before = rls.parameters();
        let input = EstimatorInput::pair(0, f64::NAN, 0.3);
        let out = rls.estimate(&input);
        assert_eq!(rls.parameters(), before);
        assert!(out.optimal_slip.is_finite());
    }
}
