"""`esc` in Python: extremum seeking, a dithered set point that climbs the measured slope.

    slipstream run --scenario dws --estimator esc --estimator-cmd 'python3 python/examples/esc.py'

The stack's `esc` (docs/estimators.md#esc) written again on the package's inverse model, in
the same order of operations, so that its estimates equal `slipstream sim --estimator esc`'s.
Plain floats throughout: a handful of scalars a tick. The settings come from the run
(`--estimator esc` labels it).
"""

import math

from slipstream_tools.inverse import InverseModel
from slipstream_tools.stack import Estimator, main_of

# Pairs of at least this slip are a locking wheel's.
LOCKED_SLIP = 0.9
# The stack's tick [s].
DT_S = 1e-3


class Echo:
    """The dither's echo in λ̂ and μ̂: high-passed, then demodulated at the dither's frequency."""

    def __init__(self):
        self.restart()

    def restart(self):
        self.previous = None
        self.high_passed = (0.0, 0.0)
        self.slip = (0.0, 0.0)  # forgotten mean of hp(λ̂)·e^(−iωt): (in-phase, quadrature)
        self.friction = (0.0, 0.0)

    def feed(self, alpha, weight, phase, slip, friction):
        fed = self.previous is not None
        if fed:
            last_slip, last_friction = self.previous
            hs, hf = self.high_passed
            hs, hf = alpha * (hs + slip - last_slip), alpha * (hf + friction - last_friction)
            self.high_passed = (hs, hf)
            sin, cos = math.sin(phase), math.cos(phase)

            def mean(echo, x):
                return (echo[0] + weight * (x * sin - echo[0]), echo[1] + weight * (x * cos - echo[1]))

            self.slip = mean(self.slip, hs)
            self.friction = mean(self.friction, hf)
        self.previous = (slip, friction)
        return fed

    def slope(self, amplitude):
        """Re(F / S): the phasors share the slip loop's lag, so their ratio is dμ/dλ."""
        (s0, s1), (f0, f1) = self.slip, self.friction
        power = s0 * s0 + s1 * s1
        floor = (0.02 * amplitude) ** 2
        return (f0 * s0 + f1 * s1) / power if power > max(floor, 1e-24) else 0.0


class Esc(Estimator):
    def __init__(self, run):
        super().__init__(run)
        c = run.estimator_config["esc"]
        self.amplitude = c["amplitude"]
        self.period = c["period_ticks"]
        self.alpha = c["high_pass_tau_s"] / (c["high_pass_tau_s"] + DT_S)
        self.weight = 1.0 / c["memory_ticks"]
        self.rate = c["rate_per_s"]
        self.scale = c["slope_scale"]
        self.bounds = (c["min_slip"], c["max_slip"])
        self.sigma = c["sigma"]
        self.centre = c["initial_slip"]
        self.echo = Echo()
        self.inverse = InverseModel.of_run(run)

    def phase(self, tick):
        return math.tau * (tick % self.period) / self.period

    def estimate(self, measurement):
        pair = self.inverse.update(measurement)
        usable = pair.valid and math.isfinite(pair.slip) and math.isfinite(pair.friction)
        if usable and pair.slip >= LOCKED_SLIP:
            # The set point is more than the runway holds: down at the full rate.
            self.centre -= self.rate * DT_S
            self.echo.restart()
        elif usable:
            if self.echo.feed(self.alpha, self.weight, self.phase(measurement.tick), pair.slip, pair.friction):
                slope = self.echo.slope(self.amplitude)
                self.centre += self.rate * DT_S * slope / (abs(slope) + self.scale)
        else:
            self.echo.previous = None
        self.centre = min(max(self.centre, self.bounds[0]), self.bounds[1])
        # The answer is the centre; the dithered set point is the slip the controller holds.
        target = self.centre + self.amplitude * math.sin(self.phase(measurement.tick))
        return self.centre, self.sigma, target


if __name__ == "__main__":
    main_of(Esc)
