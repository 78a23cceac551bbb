"""`rls` in numpy: recursive least squares on μ ≈ H(λ) θ, λ̂* the peak of the fitted curve.

    slipstream run --scenario dws --estimator rls --estimator-cmd 'python3 python/examples/rls.py'

The stack's `rls` (docs/estimators.md#rls) written again with numpy, on the package's inverse
model, in the same order of operations: every sum runs from the first term to the last as the
Rust one does (numpy's cumsum, not its BLAS dot), so the estimates agree with `slipstream sim
--estimator rls` to rounding. The settings come from the run (`--estimator rls` labels it).
"""

import math

import numpy as np

from slipstream_tools.inverse import InverseModel, LowPass
from slipstream_tools.stack import MAX_PLAUSIBLE_OPTIMAL_SLIP, Estimator, main_of

# Decay rates of the exponential regressors.
RATES = (4.99, 18.43, 65.62)
# Pairs of at least this slip are a locking wheel's and are not fitted.
LOCKED_SLIP = 0.9
GRID = 100


def regressor(slip):
    return np.array([1.0, slip, *(math.exp(-r * slip) for r in RATES)])


def dot(a, b):
    """a · b summed first to last (numpy's dot sums in another order)."""
    return float(np.cumsum(a * b)[-1])


def mat_vec(m, v):
    """m v as a sum of columns, first to last."""
    out = m[:, 0] * v[0]
    for j in range(1, len(v)):
        out = m[:, j] * v[j] + out
    return out


def derivatives(theta, slip):
    d1, d2 = theta[1], 0.0
    for j, rate in enumerate(RATES):
        term = theta[2 + j] * math.exp(-rate * slip)
        d1 -= rate * term
        d2 += rate * rate * term
    return d1, d2


class PeakFinder:
    """The best point of a coarse grid, refined by safeguarded Newton steps on f'."""

    def __init__(self):
        self.grid = np.array([regressor(i / GRID) for i in range(GRID + 1)])

    def peak(self, theta):
        values = self.grid[:, 0] * theta[0]
        for j in range(1, 5):
            values = values + self.grid[:, j] * theta[j]
        best = int(np.argmax(values))
        best_value = values[best]
        step = 1.0 / GRID
        lo, hi = max(best - 1, 0) * step, min(best + 1, GRID) * step
        x = best * step
        for _ in range(12):
            d1, d2 = derivatives(theta, x)
            if d1 > 0.0:
                lo = x
            else:
                hi = x
            newton = x - d1 / d2 if d2 != 0.0 else math.nan
            nxt = newton if d2 < 0.0 and lo < newton < hi else 0.5 * (lo + hi)
            done = abs(nxt - x) < 1e-10
            x = nxt
            if done:
                break
        return x if dot(regressor(x), theta) >= best_value else best * step


class Rls(Estimator):
    def __init__(self, run):
        super().__init__(run)
        config = run.estimator_config["rls"]
        self.forgetting = config["forgetting"]
        self.p0 = config["initial_covariance"]
        self.max_trace = config["max_covariance_trace"]
        self.sigma_scale = config["sigma_scale"]
        self.theta = np.array(config["initial_parameters"], dtype=float)
        self.covariance = np.eye(5) * self.p0
        self.residual_variance = 0.0
        self.peaks = PeakFinder()
        self.optimal_slip = self.peaks.peak(self.theta)
        self.sigma = math.nan
        self.inverse = InverseModel.of_run(run)
        tau = run.estimator_config["output_filter_tau_s"]
        self.output = LowPass(tau) if tau is not None else None

    def update(self, slip, friction):
        f = self.forgetting
        h = regressor(slip)
        ph = mat_vec(self.covariance, h)
        gain = ph / (f + dot(h, ph))
        innovation = friction - dot(h, self.theta)
        self.residual_variance = f * self.residual_variance + (1.0 - f) * innovation * innovation
        theta = self.theta + gain * innovation
        covariance = (self.covariance - np.outer(gain, ph)) / f
        if np.isfinite(theta).all() and np.isfinite(covariance).all():
            self.theta = theta
            covariance = (covariance + covariance.T) * 0.5
            if self.max_trace is not None:
                trace = float(np.cumsum(np.diag(covariance))[-1])
                if trace > self.max_trace:
                    covariance = covariance * (self.max_trace / trace)
            self.covariance = covariance

    def peak_sigma(self):
        x = self.optimal_slip
        _, d2 = derivatives(self.theta, x)
        if not d2 < 0.0 or x <= 0.0 or x >= 1.0:
            return math.nan
        dfdtheta = np.array([0.0, 1.0, *(-r * math.exp(-r * x) for r in RATES)])
        g = dfdtheta / -d2
        variance = self.residual_variance * dot(g, mat_vec(self.covariance, g))
        # As Rust's f64::max and min, which pass over a NaN.
        sigma = self.sigma_scale * math.sqrt(variance if variance > 0.0 else 0.0)
        return min(sigma, 1.0)

    def estimate(self, measurement):
        pair = self.inverse.update(measurement)
        locked = pair.slip >= LOCKED_SLIP
        if pair.valid and not locked and math.isfinite(pair.slip) and math.isfinite(pair.friction):
            self.update(min(max(pair.slip, 0.0), 1.0), pair.friction)
            self.optimal_slip = self.peaks.peak(self.theta)
            self.sigma = self.peak_sigma()
        # The stack bounds a peak no runway has before its output filter, and so does this.
        optimal = min(self.optimal_slip, MAX_PLAUSIBLE_OPTIMAL_SLIP)
        if self.output is not None:
            optimal = self.output.update(optimal)
        return optimal, self.sigma


if __name__ == "__main__":
    main_of(Rls)
