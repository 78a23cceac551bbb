"""A PyTorch-style network as an estimator: the stack's model layout, a numpy forward pass.

    slipstream run --scenario dws --estimator mlp-cl --estimator-cmd 'python3 python/examples/mlp.py'
    slipstream run --scenario dws --estimator mlp-cl --estimator-cmd 'python3 python/examples/mlp.py MY.safetensors'

It reads a safetensors file in the layout of docs/learning.md#model-files (what
`safetensors.torch.save_file(model.state_dict(), …)` writes for three `Linear` layers named
fc1, fc2, fc3: 100 → 250 → 250 → 1, ReLU) — `models/mlp-cl.safetensors` by default — and feeds
it the window the stack's learned variants see: the newest 50 (λ̂, μ̂) pairs, one every 5
ticks, newest first, interleaved `[λ1, μ1, λ2, μ2, …]` (docs/estimators.md#learned-variants).
The output is clipped to [0.001, 1] and passed through the run's output filter. Where the run's
settings hold the answer through a locked wheel (`hold_when_locked`, on for `mlp-cl`), the
network is not run while a pair of the window has λ̂ ≥ 0.9. No PyTorch is
needed; numpy sums in another order than the stack's kernels, so it follows `mlp-cl` closely
but not bit for bit.
"""

import math
import os
import sys

import numpy as np
from safetensors.numpy import load_file

from slipstream_tools.inverse import InverseModel, LowPass
from slipstream_tools.stack import Estimator, main_of

TAPS = 50
EVERY_TICKS = 5
OUTPUT_RANGE = (0.001, 1.0)
LOCKED_SLIP = 0.9
SHIPPED = os.path.join(os.path.dirname(__file__), "..", "..", "models", "mlp-cl.safetensors")


class Mlp(Estimator):
    def __init__(self, run, path=None):
        super().__init__(run)
        path = path or (sys.argv[1] if len(sys.argv) > 1 else SHIPPED)
        tensors = load_file(path)
        missing = [n for n in ("fc1.weight", "fc1.bias", "fc2.weight", "fc2.bias", "fc3.weight", "fc3.bias")
                   if n not in tensors]
        if missing:
            raise SystemExit(f"{path}: no {', '.join(missing)} (it has {', '.join(sorted(tensors))})")
        self.layers = [(tensors[f"fc{i}.weight"].astype(np.float32), tensors[f"fc{i}.bias"].astype(np.float32))
                       for i in (1, 2, 3)]
        self.window = np.zeros(2 * TAPS, dtype=np.float32)
        self.inverse = InverseModel.of_run(run)
        tau = run.estimator_config["output_filter_tau_s"]
        self.output = LowPass(tau) if tau is not None else None
        self.answer = math.nan
        # The σ the labelled variant offers (mlp-cl's constant), if it has one.
        learned = run.estimator_config.get("learned", {})
        sigma = learned.get("constant_sigma")
        self.sigma = math.nan if sigma is None else sigma
        self.hold_when_locked = bool(learned.get("hold_when_locked", False))

    def forward(self, x):
        for i, (weight, bias) in enumerate(self.layers):
            x = weight @ x + bias
            if i < len(self.layers) - 1:
                x = np.maximum(x, 0.0)
        return float(x[0])

    def estimate(self, measurement):
        pair = self.inverse.update(measurement)
        usable = pair.valid and math.isfinite(pair.slip) and math.isfinite(pair.friction)
        if usable and measurement.tick % EVERY_TICKS == 0:
            self.window[2:] = self.window[:-2].copy()
            self.window[0], self.window[1] = pair.slip, pair.friction
            # The slips as the stack compares them: each f32 widened to f64.
            held = self.hold_when_locked and bool(np.any(self.window[0::2].astype(np.float64) >= LOCKED_SLIP))
            if not held:
                self.answer = min(max(self.forward(self.window), OUTPUT_RANGE[0]), OUTPUT_RANGE[1])
        if not math.isfinite(self.answer):
            return None  # no pair yet: the controller holds its fallback set point
        optimal = self.output.update(self.answer) if self.output is not None else self.answer
        return optimal, self.sigma


if __name__ == "__main__":
    main_of(Mlp)
