"""A running stack from Python, over the stack's own iceoryx2 services.

Two things, both with the `stack` extra (`pip install './python[stack]'`: iceoryx2 of the
stack's version, numpy):

- `serve(MyEstimator)`: the main loop of an estimator process that `slipstream run
  --estimator-cmd CMD` starts in place of `slipstream-estimator`. Subclass `Estimator`, answer
  each measurement in `estimate`, and the launcher does the rest (docs/python.md).
- `tap(namespace, Truth)`: batches of any topic's samples as numpy structured arrays, for a
  live plot in Jupyter; `namespaces()` lists the runs that are up.
"""

from __future__ import annotations

import ctypes
import json
import math
import os
import sys
import time
from dataclasses import dataclass
from typing import Any, Callable, Iterator

from . import samples

# The service settings every process of the stack opens its services with (the `ipc` crate):
# an opener whose settings differ would not connect. A loop process's queue holds BUFFER
# samples, an observer's (the tap) OBSERVER_BUFFER, the most a service allows.
BUFFER = 256
OBSERVER_BUFFER = 2048
MAX_PUBLISHERS = 4
MAX_SUBSCRIBERS = 8
EVENT_MAX_NOTIFIERS = 8
EVENT_MAX_LISTENERS = 2

# The range of optimal slips some runway has: an estimate outside it is bounded to it and
# flagged implausible, as the stack's own estimators do (docs/estimators.md#physical-sanity).
MIN_PLAUSIBLE_OPTIMAL_SLIP = 0.03
MAX_PLAUSIBLE_OPTIMAL_SLIP = 0.6


def bounded(optimal_slip: float) -> float:
    """λ̂* bounded to the plausible range (a NaN stays NaN)."""
    return min(max(optimal_slip, MIN_PLAUSIBLE_OPTIMAL_SLIP), MAX_PLAUSIBLE_OPTIMAL_SLIP)

# How long one wait for a wake-up blocks before the loop looks for a termination request.
IDLE_S = 0.05
# How long the estimator spins on its queue before it blocks. In lockstep the next measurement
# comes within microseconds, as for `slipstream-estimator`. In realtime it spins through the
# tick: it runs on the loop's core at ordinary priority, so the plant and the controller
# (SCHED_FIFO) preempt it the moment they wake, and a Python process woken from sleep would
# start each tick with cold caches (its estimate then takes 2-3 times as long).
SPIN_S = {"lockstep": 100e-6, "realtime": 2e-3, "replay": 0.0}


def _iox2():
    try:
        import iceoryx2  # noqa: PLC0415 (only the stack needs it)
    except ImportError as e:
        raise SystemExit(
            "slipstream_tools.stack needs the iceoryx2 bindings: pip install './python[stack]'"
        ) from e
    iceoryx2.set_log_level(iceoryx2.LogLevel.Error)
    return iceoryx2


def service_name(namespace: str, topic: str) -> str:
    """The iceoryx2 service of `topic` (say `/plant/truth`) in the run `namespace`."""
    return f"slipstream/{namespace}{topic}"


class NotInARun(RuntimeError):
    """The environment an estimator command gets from the launcher is missing or broken."""


@dataclass
class Run:
    """What the launcher tells an estimator command about its run (its environment)."""

    namespace: str
    # "lockstep" or "realtime".
    mode: str
    launcher_pid: int | None
    scenario: str
    seed: int
    # mass_kg, wheel_inertia_kgm2, wheel_radius_m, normal_force_n, max_brake_torque_nm.
    vehicle: dict[str, float]
    # The configuration of the variant `--estimator` names (inverse model, fixed_slip, rls…).
    estimator_config: dict[str, Any]
    # The variant's code, put in each estimate's `variant` field.
    variant_code: int

    @classmethod
    def from_environment(cls, environ: dict[str, str] | None = None) -> "Run":
        env = os.environ if environ is None else environ
        needed = ("SLIPSTREAM_NAMESPACE", "SLIPSTREAM_MODE", "SLIPSTREAM_RUN")
        missing = [k for k in needed if not env.get(k)]
        if missing:
            raise NotInARun(
                f"{', '.join(missing)} not set: an estimator process is started by "
                "`slipstream run --estimator-cmd CMD`, which sets them"
            )
        try:
            run = json.loads(env["SLIPSTREAM_RUN"])
        except json.JSONDecodeError as e:
            raise NotInARun(f"SLIPSTREAM_RUN is not the launcher's JSON: {e}") from e
        pid = env.get("SLIPSTREAM_LAUNCHER_PID")
        return cls(
            namespace=env["SLIPSTREAM_NAMESPACE"],
            mode=env["SLIPSTREAM_MODE"],
            launcher_pid=int(pid) if pid else None,
            scenario=run["scenario"],
            seed=run["seed"],
            vehicle=run["vehicle"],
            estimator_config=run["estimator_config"],
            variant_code=run["variant_code"],
        )


class Node:
    """An iceoryx2 node in a run's namespace, opening services as the stack does."""

    def __init__(self, namespace: str, name: str):
        self.iox2 = _iox2()
        self.namespace = namespace
        self.node = (
            self.iox2.NodeBuilder.new()
            .name(self.iox2.NodeName.new(name))
            .signal_handling_mode(self.iox2.SignalHandlingMode.HandleTerminationRequests)
            .create(self.iox2.ServiceType.Ipc)
        )

    def _topic(self, sample_type):
        name = self.iox2.ServiceName.new(service_name(self.namespace, sample_type.TOPIC))
        return (
            self.node.service_builder(name)
            .publish_subscribe(sample_type)
            .max_publishers(MAX_PUBLISHERS)
            .max_subscribers(MAX_SUBSCRIBERS)
            .subscriber_max_buffer_size(OBSERVER_BUFFER)
            .history_size(0)
            .enable_safe_overflow(False)
            .open_or_create()
        )

    def publisher(self, sample_type):
        return self._topic(sample_type).publisher_builder().create()

    def subscriber(self, sample_type, depth: int = BUFFER):
        return self._topic(sample_type).subscriber_builder().buffer_size(depth).create()

    def _event(self, who: str):
        name = self.iox2.ServiceName.new(service_name(self.namespace, f"/wake/{who}"))
        return (
            self.node.service_builder(name)
            .event()
            .max_notifiers(EVENT_MAX_NOTIFIERS)
            .max_listeners(EVENT_MAX_LISTENERS)
            .open_or_create()
        )

    def listener(self, who: str):
        return self._event(who).listener_builder().create()

    def notifier(self, who: str):
        return self._event(who).notifier_builder().create()

    def termination_requested(self) -> bool:
        """Whether SIGTERM or SIGINT arrived (the node catches them for a clean exit)."""
        try:
            self.node.wait(self.iox2.Duration.from_secs(0))
        except self.iox2.NodeWaitFailure:
            return True
        return False


def receive(subscriber, sample_type):
    """The next sample as a copy of its own (the shared memory goes back at once), or None."""
    sample = subscriber.receive()
    if sample is None:
        return None
    value = sample_type()
    ctypes.memmove(ctypes.addressof(value), sample.payload_ptr, ctypes.sizeof(sample_type))
    sample.delete()
    return value


class Estimator:
    """An estimator of the optimal slip λ*, run by `serve` in place of `slipstream-estimator`.

    Subclass it and implement `estimate`. It gets each measurement (a `samples.Measurement`:
    tick, t_ns, speed_mps, wheel_speed_radps, torque_nm) in order, and returns one of:

    - λ̂* as a float, a (λ̂*, σ) pair, or (λ̂*, σ, target): the slip the controller is to hold
      where it is not λ̂* (an estimator that excites the curve to learn it, as `esc`'s dither);
    - a `samples.Estimate` with the fields it wants to fill (tick, t_ns and variant are set;
      `target_slip`, the slip the controller is to hold, is λ̂* itself where left at 0);
    - None: no estimate this tick (the controller holds its cautious fallback set point).

    `self.run` says which run it is in: the vehicle, the labelled variant's configuration.
    """

    def __init__(self, run: Run):
        self.run = run

    def estimate(self, measurement: samples.Measurement):
        raise NotImplementedError("an Estimator answers each measurement in estimate()")


def to_estimate(answer, measurement: samples.Measurement, variant_code: int) -> samples.Estimate:
    """The estimate sample of one answer of `Estimator.estimate`, bounded as the stack's are."""
    if isinstance(answer, samples.Estimate):
        estimate = answer
    else:
        estimate = samples.Estimate()
        estimate.slip = estimate.friction = estimate.sigma = math.nan
        if answer is None:
            estimate.optimal_slip = math.nan
        elif isinstance(answer, tuple):
            if len(answer) not in (2, 3):
                raise ValueError(
                    f"an estimate is λ̂*, (λ̂*, σ) or (λ̂*, σ, target slip); got {len(answer)} values"
                )
            estimate.optimal_slip, estimate.sigma = float(answer[0]), float(answer[1])
            if len(answer) == 3:
                estimate.target_slip = float(answer[2])
        else:
            estimate.optimal_slip = float(answer)
        estimate.valid = int(math.isfinite(estimate.optimal_slip))
    estimate.tick = measurement.tick
    estimate.t_ns = measurement.t_ns
    estimate.variant = variant_code
    estimate.raw_optimal_slip = estimate.optimal_slip
    if estimate.valid and not (
        MIN_PLAUSIBLE_OPTIMAL_SLIP <= estimate.optimal_slip <= MAX_PLAUSIBLE_OPTIMAL_SLIP
    ):
        estimate.optimal_slip = bounded(estimate.optimal_slip)
        estimate.implausible = 1
    # The slip the controller holds: λ̂* itself unless the estimator asked for another
    # (`target_slip` left at 0), bounded the same way.
    if not (math.isfinite(estimate.target_slip) and estimate.target_slip > 0.0):
        estimate.target_slip = estimate.optimal_slip
    elif estimate.valid and not (
        MIN_PLAUSIBLE_OPTIMAL_SLIP <= estimate.target_slip <= MAX_PLAUSIBLE_OPTIMAL_SLIP
    ):
        estimate.target_slip = bounded(estimate.target_slip)
        estimate.implausible = 1
    return estimate


def serve(make: Callable[[Run], Estimator], environ: dict[str, str] | None = None) -> None:
    """The estimator process: measurement k in, estimate k out, until the launcher stops it.

    Exits 0 on SIGTERM (the end of every run); an exception in the estimator propagates, so
    the process dies with its traceback on stderr and the launcher stops the run, naming it.
    """
    run = Run.from_environment(environ)
    estimator = make(run)
    node = Node(run.namespace, "estimator")
    iox2 = node.iox2
    # Every port the plant waits for before its first tick (services/src/roles.rs).
    listener = node.listener("estimator")
    truths = node.subscriber(samples.Truth)
    measurements = node.subscriber(samples.Measurement)
    estimates = node.publisher(samples.Estimate)
    wake_controller = node.notifier("controller")
    idle = iox2.Duration.from_secs_f64(IDLE_S)
    spin_s = SPIN_S[run.mode]
    loops = 0
    while True:
        while (m := receive(measurements, samples.Measurement)) is not None:
            # Truth k comes before measurement k; only a reference would read it.
            while (sample := truths.receive()) is not None:
                sample.delete()
            started = time.perf_counter_ns()
            estimate = to_estimate(estimator.estimate(m), m, run.variant_code)
            estimate.compute_ns = time.perf_counter_ns() - started
            estimates.send_copy(estimate)
            wake_controller.notify()
        # Spin on the queue first (a look at shared memory), then block on the wake-up.
        until = time.perf_counter() + spin_s
        while not measurements.has_samples() and time.perf_counter() < until:
            pass
        try:
            woke = measurements.has_samples() or len(listener.timed_wait(idle)) > 0
            listener.try_wait()  # the wake-ups that came with what is waiting
        except iox2.ListenerWaitError:
            woke = False  # a signal: look at the flag below
        loops += 1
        if (not woke or loops % 64 == 0) and node.termination_requested():
            return


def namespaces() -> list[str]:
    """The namespaces of the runs whose services exist now, newest first."""
    iox2 = _iox2()
    found = set()
    prefix = "slipstream/"
    for details in iox2.Service.list(iox2.config.global_config(), iox2.ServiceType.Ipc):
        name = details.name().to_string()
        if name.startswith(prefix) and name.endswith(samples.Truth.TOPIC):
            found.add(name[len(prefix) : -len(samples.Truth.TOPIC)])
    return sorted(found, reverse=True)


def tap(
    namespace: str,
    sample_type=samples.Truth,
    batch: int = 1000,
    timeout_s: float = 2.0,
) -> Iterator[Any]:
    """Batches of `sample_type`'s samples from a running stack, as numpy structured arrays
    (one field per sample field); ends once no sample came for `timeout_s`. A tap is an
    observer: the plant does not wait for it, so a tap that starts late sees from then on,
    and one that reads slower than 1 kHz in a realtime run loses samples past its queue
    (OBSERVER_BUFFER samples, 2 s at 1 kHz)."""
    import numpy as np  # noqa: PLC0415

    dtype = np.dtype(sample_type)
    node = Node(namespace, "tap")
    subscriber = node.subscriber(sample_type, OBSERVER_BUFFER)
    rows: list[bytes] = []
    last = time.monotonic()
    while True:
        value = receive(subscriber, sample_type)
        if value is not None:
            rows.append(bytes(value))
            last = time.monotonic()
            if len(rows) >= batch:
                yield np.frombuffer(b"".join(rows), dtype=dtype)
                rows = []
            continue
        # Nothing waiting: hand over what came (a live plot wants it now), then wait a little.
        if rows:
            yield np.frombuffer(b"".join(rows), dtype=dtype)
            rows = []
        if time.monotonic() - last >= timeout_s or node.termination_requested():
            return
        time.sleep(0.002)


def main_of(make: Callable[[Run], Estimator]) -> None:
    """`serve(make)` as a script's main, with a one-line error for a process started by hand."""
    try:
        serve(make)
    except NotInARun as e:
        sys.exit(f"{sys.argv[0]}: {e}")
