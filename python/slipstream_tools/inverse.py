"""The stack's inverse model in Python: (λ̂, μ̂) pairs from measured speeds and torque.

The same arithmetic as the `estimator` crate's `InverseModel` (docs/physics.md#inverse-model):
band-limited differentiators s / (τ s + 1)² on v, ω and the torque, the friction force as the
weighted mean of the wheel and vehicle equations, and the slip lagged like the derivatives. Fed
the same measurements it gives the same pairs, to the last bit, so an estimator written on it
sees what the stack's own estimators see.

Of the stack's measurement guard it keeps the checks of one measurement (finite, above the
minimum speed, wheel speed within free rolling); the frozen-sensor and jump checks, which look
at several, are the stack's alone. With `fuse`'s settings the differentiators' τ grows with
the measured speed noise, as the stack's does (docs/physics.md#noise-stretch).
"""

from __future__ import annotations

import math
from dataclasses import dataclass

TICK_S = 1e-3
# The guard's margin on the wheel speed [rad/s] (vehicle crate, MeasurementGuard).
WHEEL_MARGIN_RADPS = 0.5


class Differentiator:
    """s / (τ s + 1)² and its lag 1 / (τ s + 1)², discretised exactly at the tick."""

    def __init__(self, tau_s: float, dt_s: float = TICK_S):
        self.set_tau(tau_s, dt_s)
        self.x1 = self.x2 = 0.0
        self.primed = False

    def set_tau(self, tau_s: float, dt_s: float = TICK_S) -> None:
        """A new τ; the states are kept."""
        a = math.exp(-dt_s / tau_s)
        r = dt_s / tau_s
        self.a, self.b1, self.c, self.d = a, 1.0 - a, r * a, 1.0 - a - r * a
        self.inv_tau = 1.0 / tau_s

    def update(self, x: float) -> tuple[float, float]:
        """(the lagged value, the derivative) after input x."""
        if not self.primed:
            self.x1 = self.x2 = x
            self.primed = True
        else:
            x1 = self.a * self.x1 + self.b1 * x
            self.x2 = self.a * self.x2 + self.c * self.x1 + self.d * x
            self.x1 = x1
        return self.x2, (self.x1 - self.x2) * self.inv_tau


class SpeedNoise:
    """The measured ground speed's noise over the reference σ 0.0045 m/s: the mean absolute
    second difference of v, a plain mean over the first 200, then forgotten (weight 0.002) and
    clipped at three times the level (docs/physics.md#noise-stretch)."""

    REFERENCE_LEVEL = 0.0045 * math.sqrt(6.0) * math.sqrt(2.0 / math.pi)

    def __init__(self):
        self.level = self.REFERENCE_LEVEL
        self.history: list[float] = []
        self.differences = 0

    def update(self, speed_mps: float) -> None:
        if len(self.history) == 2:
            older, last = self.history
            d2 = abs(speed_mps - 2.0 * last + older)
            self.differences += 1
            if self.differences <= 200:
                self.level += (d2 - self.level) / self.differences
            else:
                self.level += 0.002 * (min(d2, 3.0 * self.level) - self.level)
        self.history = (self.history + [speed_mps])[-2:]

    def gap(self) -> None:
        self.history = []

    def factor(self) -> float:
        return self.level / self.REFERENCE_LEVEL


@dataclass
class Pair:
    slip: float
    friction: float
    # Whether the measurement could be inverted; the last pair is repeated when not.
    valid: bool


class InverseModel:
    """Turns measurements into (λ̂, μ̂), with the settings of the run's estimator."""

    def __init__(self, vehicle: dict, config: dict):
        self.v = vehicle
        self.weight = config["wheel_equation_weight"]
        self.min_speed = config["min_speed_mps"]
        self.align_slip = config["align_slip"]
        self.tau0 = self.tau = config["differentiator_tau_s"]
        # τ grows with the measured noise where the settings ask for it (`fuse`).
        self.stretch = config.get("noise_stretch")
        self.noise = SpeedNoise()
        self.speed, self.wheel, self.torque, self.slip = (Differentiator(self.tau) for _ in range(4))
        self.last = Pair(0.0, 0.0, False)

    def _follow_noise(self, speed_mps: float) -> None:
        s = self.stretch
        if s is None:
            return
        self.noise.update(speed_mps)
        factor = (self.noise.factor() / s["from_factor"]) ** s["power"]
        tau = self.tau0 * min(max(factor, 1.0), s["max"])
        if abs(tau / self.tau - 1.0) > 0.01:
            self.tau = tau
            for f in (self.speed, self.wheel, self.torque, self.slip):
                f.set_tau(tau)

    @classmethod
    def of_run(cls, run) -> "InverseModel":
        """The inverse model of a `stack.Run`: its vehicle and its estimator's settings."""
        return cls(run.vehicle, run.estimator_config["inverse_model"])

    def _plausible(self, m) -> bool:
        if not all(math.isfinite(x) for x in (m.speed_mps, m.wheel_speed_radps, m.torque_nm)):
            return False
        if m.speed_mps < self.min_speed:
            return False
        free_rolling = m.speed_mps / self.v["wheel_radius_m"]
        return -WHEEL_MARGIN_RADPS <= m.wheel_speed_radps <= 1.05 * free_rolling + WHEEL_MARGIN_RADPS

    def update(self, m) -> Pair:
        """The pair of measurement m (a `samples.Measurement` or anything with its fields)."""
        if not self._plausible(m):
            self.noise.gap()
            self.last = Pair(self.last.slip, self.last.friction, False)
            return self.last
        self._follow_noise(m.speed_mps)
        v = self.v
        _, speed_rate = self.speed.update(m.speed_mps)
        _, wheel_rate = self.wheel.update(m.wheel_speed_radps)
        torque, _ = self.torque.update(m.torque_nm)
        force_vehicle = -v["mass_kg"] * speed_rate
        force_wheel = (v["wheel_inertia_kgm2"] * wheel_rate + torque) / v["wheel_radius_m"]
        w = self.weight
        friction = (w * force_wheel + (1.0 - w) * force_vehicle) / v["normal_force_n"]
        raw_slip = 1.0 - v["wheel_radius_m"] * m.wheel_speed_radps / m.speed_mps
        slip = self.slip.update(raw_slip)[0] if self.align_slip else raw_slip
        self.last = Pair(slip, friction, True)
        return self.last


class LowPass:
    """First-order low-pass y += α (x − y), α = 1 − e^(−Δt/τ), starting at the first input."""

    def __init__(self, tau_s: float, dt_s: float = TICK_S):
        self.alpha = 1.0 - math.exp(-dt_s / tau_s)
        self.state: float | None = None

    def update(self, x: float) -> float:
        self.state = x if self.state is None else self.state + self.alpha * (x - self.state)
        return self.state
