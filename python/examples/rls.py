"""`rls` in Python: recursive least squares on μ ≈ H(λ) θ, λ̂* the peak of the fitted curve.

    slipstream run --scenario dws --estimator rls --estimator-cmd 'python3 python/examples/rls.py'

The stack's `rls` (docs/estimators.md#rls) written again on the package's inverse model, in
the same order of operations: every sum runs from the first term to the last as the Rust one
does (not numpy's BLAS dot), so the estimates agree with `slipstream sim --estimator rls` to
rounding. numpy scans the peak's grid; the 5 × 5 update is plain floats, which for arrays this
small is several times faster. The settings come from the run (`--estimator rls` labels it).
"""

import math

import numpy as np

from slipstream_tools.inverse import InverseModel, LowPass
from slipstream_tools.stack import Estimator, bounded, main_of

# Decay rates of the exponential regressors.
RATES = (4.99, 18.43, 65.62)
# Pairs of at least this slip are a locking wheel's and are not fitted.
LOCKED_SLIP = 0.9
GRID = 100


def regressor(slip):
    return [1.0, slip, *(math.exp(-r * slip) for r in RATES)]


def dot(a, b):
    """a · b summed first to last, as the Rust one (numpy's dot sums in another order)."""
    total = 0.0
    for x, y in zip(a, b):
        total += x * y
    return total


def mat_vec(m, v):
    """m v, each row summed first to last (m a list of rows)."""
    return [dot(row, v) for row in m]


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
        # Each grid point's H(λ)·θ summed first to last, for all points at once.
        values = self.grid[:, 0] * theta[0]
        for j in range(1, 5):
            values = values + self.grid[:, j] * theta[j]
        best = int(np.argmax(values))
        best_value = float(values[best])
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
        self.theta = [float(x) for x in config["initial_parameters"]]
        self.covariance = [[self.p0 if i == j else 0.0 for j in range(5)] for i in range(5)]
        self.residual_variance = 0.0
        self.peaks = PeakFinder()
        self.optimal_slip = self.peaks.peak(self.theta)
        self.sigma = math.nan
        self.inverse = InverseModel.of_run(run)
        tau = run.estimator_config["output_filter_tau_s"]
        self.output = LowPass(tau) if tau is not None else None

    def update(self, slip, friction):
        # 5 × 5 algebra in plain floats: for arrays this small numpy's per-call cost dominates.
        f = self.forgetting
        h = regressor(slip)
        ph = mat_vec(self.covariance, h)
        denominator = f + dot(h, ph)
        gain = [x / denominator for x in ph]
        innovation = friction - dot(h, self.theta)
        self.residual_variance = f * self.residual_variance + (1.0 - f) * innovation * innovation
        theta = [t + g * innovation for t, g in zip(self.theta, gain)]
        covariance = [[(p - g * q) / f for p, q in zip(row, ph)] for row, g in zip(self.covariance, gain)]
        if all(map(math.isfinite, theta)) and all(math.isfinite(x) for row in covariance for x in row):
            self.theta = theta
            covariance = [[(covariance[i][j] + covariance[j][i]) * 0.5 for j in range(5)] for i in range(5)]
            if self.max_trace is not None:
                trace = 0.0
                for i in range(5):
                    trace += covariance[i][i]
                if trace > self.max_trace:
                    scale = self.max_trace / trace
                    covariance = [[x * scale for x in row] for row in covariance]
            self.covariance = covariance

    def peak_sigma(self):
        x = self.optimal_slip
        _, d2 = derivatives(self.theta, x)
        if not d2 < 0.0 or x <= 0.0 or x >= 1.0:
            return math.nan
        dfdtheta = [0.0, 1.0, *(-r * math.exp(-r * x) for r in RATES)]
        g = [v / -d2 for v in dfdtheta]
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
        optimal = bounded(self.optimal_slip)
        if self.output is not None:
            optimal = self.output.update(optimal)
        return optimal, self.sigma


if __name__ == "__main__":
    main_of(Rls)
