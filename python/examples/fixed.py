"""`fixed` in Python: one set point for every runway, as the stack's own `fixed` variant.

    slipstream run --scenario dws --estimator fixed --estimator-cmd 'python3 python/examples/fixed.py'

It takes the set point from the run (`--estimator fixed` labels it, so the run's configuration
is fixed's), so its braking equals `slipstream sim --estimator fixed` bit for bit.
"""

from slipstream_tools.stack import Estimator, main_of

# σ the stack's `fixed` offers: its 2σ band holds λ* on 90 % of the generalisation sweep's ticks.
SIGMA = 0.15


class Fixed(Estimator):
    def __init__(self, run):
        super().__init__(run)
        self.slip = run.estimator_config["fixed_slip"]

    def estimate(self, measurement):
        return self.slip, SIGMA


if __name__ == "__main__":
    main_of(Fixed)
