"""A Python estimator over a recording: what `slipstream replay` does for the stack's own.

    from slipstream_tools.replay import replay
    row = replay("runs/dws-rls-….mcap", MyEstimator)   # {"rmse": …, "ticks": …, "estimates": […]}

The recorded (v, ω, torque) stream goes through `MyEstimator.estimate` tick by tick, and the λ*
RMSE is counted as `slipstream replay` counts it: against the recorded truth, with the
controller's fallback set point (0.05) on ticks without a valid estimate. Needs Foxglove's
`mcap` reader (pip install mcap).
"""

from __future__ import annotations

import math
from typing import Callable

from . import samples
from .stack import Estimator, Run, to_estimate

# The controller's fallback set point, which a tick without a valid estimate runs on.
FALLBACK_SLIP = 0.05


def read(path: str, vehicle: dict | None = None):
    """(manifest, measurements, optimal slip by tick) of a recording; `vehicle` stands in for
    the parameters of a file recorded before the manifest kept them."""
    import json  # noqa: PLC0415

    from mcap.reader import make_reader  # noqa: PLC0415

    manifest: dict[str, str] = {}
    measurements, optimal = [], {}
    with open(path, "rb") as f:
        reader = make_reader(f)
        for record in reader.iter_metadata():
            if record.name == "slipstream.run":
                manifest = dict(record.metadata)
        topics = [samples.Measurement.TOPIC, samples.Truth.TOPIC]
        for _, channel, message in reader.iter_messages(topics=topics, log_time_order=False):
            if channel.topic == samples.Measurement.TOPIC:
                measurements.append(samples.Measurement.from_cdr(message.data))
            else:
                truth = samples.Truth.from_cdr(message.data)
                optimal[truth.tick] = truth.optimal_slip
    if not manifest:
        raise ValueError(f"{path}: no slipstream.run metadata; is it a slipstream recording?")
    if "vehicle" not in manifest and vehicle is None:
        raise ValueError(
            f"{path}: its manifest has no vehicle parameters (recorded by an older slipstream); "
            "pass vehicle={...} to replay()"
        )
    manifest["vehicle"] = vehicle or json.loads(manifest["vehicle"])
    manifest["estimator_config"] = json.loads(manifest["estimator_config"])
    measurements.sort(key=lambda m: m.tick)
    return manifest, measurements, optimal


def replay(
    path: str,
    make: Callable[[Run], Estimator],
    vehicle: dict | None = None,
    estimator_config: dict | None = None,
) -> dict:
    """Replays the recording at `path` through `make(run)`; returns its RMSE row and estimates.

    The estimator is told the recorded run (its vehicle and the recorded estimator's
    configuration) unless `vehicle` or `estimator_config` say otherwise."""
    manifest, measurements, optimal = read(path, vehicle)
    run = Run(
        namespace="",
        mode="replay",
        launcher_pid=None,
        scenario=manifest.get("scenario", ""),
        seed=int(manifest.get("seed", 0)),
        vehicle=manifest["vehicle"],
        estimator_config=estimator_config or manifest["estimator_config"],
        variant_code=0,
    )
    estimator = make(run)
    squared, ticks, estimates = 0.0, 0, []
    for m in measurements:
        e = to_estimate(estimator.estimate(m), m, run.variant_code)
        estimates.append(e)
        truth = optimal.get(m.tick, math.nan)
        if math.isfinite(truth):
            offered = e.optimal_slip if e.valid and math.isfinite(e.optimal_slip) else FALLBACK_SLIP
            error = offered - truth
            squared += error * error
            ticks += 1
    return {
        "file": path,
        "scenario": run.scenario,
        "rmse": math.sqrt(squared / ticks) if ticks else 0.0,
        "ticks": ticks,
        "estimates": estimates,
    }
