"""Summaries of ``slipstream run --json`` output, one function per study script.

Each function yields the lines it prints, one at a time, so that a summary cut short by a
malformed input has printed what came before it.
"""

from __future__ import annotations

import json
import statistics
from collections.abc import Iterator, Mapping
from pathlib import Path

__all__ = ["bench_live", "load_json", "sched_study", "soak", "total"]


def load_json(path: str | Path) -> dict:
    """The JSON document at ``path`` (what ``slipstream run --json`` wrote there)."""
    with open(path, encoding="utf-8") as f:
        return json.load(f)


def total(counts: Mapping[str, int]) -> int:
    """The sum over the topics of a per-topic count (``forwarded``, ``lost``, ...)."""
    return sum(counts.values())


def soak(path: str | Path) -> Iterator[str]:
    """``scripts/soak``: ticks, deadline misses and their causes, overruns, loop-latency
    percentiles and, per topic, recorded against published counts of one realtime run."""
    s = load_json(path)
    l = s["loop_latency_us"]
    yield f"ticks {s['ticks']} ({s['stop_time_s']:.1f} s), {s['ticks_per_s']:.1f} ticks/s"
    yield f"deadline misses {s['deadline_misses']}: " + ", ".join(
        f"{k.replace('_', ' ')} {v}" for k, v in s["miss_causes"].items()
    )
    yield f"overruns {s['overruns']} ({s['skipped_ticks']} ticks skipped)" + "".join(
        f", {o['late_ms']:.1f} ms at tick {o['tick']}" for o in s["overrun_events"][:10]
    )
    yield f"loop latency p50 {l['p50']:.1f} µs, p99 {l['p99']:.1f} µs, max {l['max']:.1f} µs"
    for topic, n in s["published"].items():
        r = s["recorded"].get(topic)
        yield f"{topic:<22} published {n:>8} recorded {r:>8} {'ok' if r == n else 'LOST'}"


def sched_study(name: str, path: str | Path) -> Iterator[str]:
    """``scripts/sched-study``: the one line of a scheduling choice ``name`` from its run."""
    s = load_json(path)
    l, c = s["loop_latency_us"], s["miss_causes"]
    yield (
        f"{name:<20} p50 {l['p50']:6.1f} µs  p99 {l['p99']:7.1f} µs  max {l['max']:8.1f} µs  misses {s['deadline_misses']:4d} "
        f"(after overrun {c['after_overrun']}, compute {c['compute']}, waited {c['waited_for_core']}, steal {c['steal']}, unexplained {c['unexplained']})  overruns {s['overruns']}"
    )


def bench_live(out: str | Path, pairs: int) -> Iterator[str]:
    """``scripts/bench-live``: from the runs in folder ``out`` (``lockstep-{plain,live,client}-I.json``
    for I in 1..``pairs``, ``realtime-{plain,client}.json``), what the live view costs."""
    load = lambda name: load_json(f"{out}/{name}")  # noqa: E731
    yield f"lockstep dws/kal, {pairs} runs each (median ticks/s; min–max):"
    for kind in ["plain", "live", "client"]:
        runs = [load(f"lockstep-{kind}-{i}.json") for i in range(1, pairs + 1)]
        rates = [r["ticks_per_s"] for r in runs]
        line = f"  {kind:<7} {statistics.median(rates):8.0f} ({min(rates):.0f}–{max(rates):.0f})"
        if "live" in runs[0]:
            live = [r["live"] for r in runs]
            line += f", bridge CPU {statistics.median(l['cpu_share'] for l in live) * 100:.1f} % of a core"
            line += f", forwarded {statistics.median(total(l['forwarded']) for l in live):.0f}"
        yield line
    yield "realtime 60 s kal:"
    for kind in ["plain", "client"]:
        r = load(f"realtime-{kind}.json")
        l = r["loop_latency_us"]
        line = f"  {kind:<7} misses {r['deadline_misses']} ({r['miss_causes']}), p99 {l['p99']:.0f} µs, max {l['max']:.0f} µs"
        if "live" in r:
            live = r["live"]
            line += f", bridge CPU {live['cpu_share'] * 100:.1f} % of a core, forwarded {total(live['forwarded'])}, not received {total(live['lost'])}"
        yield line


def cyclictest_histogram(path: str | Path) -> dict:
    """The wakes of a ``cyclictest -h N --histfile=PATH`` run (one thread): how many, how many
    at least 1 ms late (the buckets ≥ 1000 µs and the overflows past N), and the latest [µs]."""
    wakes = late = 0
    latest = 0
    overflows = 0
    with open(path, encoding="utf-8") as f:
        for line in f:
            if line.startswith("# Max Latencies:"):
                latest = int(line.split(":")[1].split()[0])
            elif line.startswith("# Histogram Overflows:"):
                overflows = int(line.split(":")[1].split()[0])
            elif line and line[0].isdigit():
                bucket, count = (int(x) for x in line.split()[:2])
                wakes += count
                late += count if bucket >= 1000 else 0
    return {"wakes": wakes + overflows, "late_1ms": late + overflows, "max_us": latest}


def host_jitter(run_path: str | Path, histogram_path: str | Path) -> Iterator[str]:
    """``scripts/host-jitter``: the realtime run's overruns and misses beside the host's own
    late wakes (≥ 1 ms) in the same minute."""
    s = load_json(run_path)
    h = cyclictest_histogram(histogram_path)
    l = s["loop_latency_us"]
    yield (f"host (cyclictest, 1 ms period, SCHED_FIFO): {h['wakes']} wakes, "
           f"{h['late_1ms']} at least 1 ms late, latest {h['max_us'] / 1000:.1f} ms")
    yield (f"stack ({s['scenario']}, {s['estimator']}, realtime): {s['ticks']} ticks, "
           f"{s['overruns']} overruns ({s['skipped_ticks']} ticks skipped), "
           f"{s['deadline_misses']} deadline misses, loop p99 {l['p99']:.0f} µs")
    c = s.get("estimate_compute_us")
    if c is not None:
        by = f" (`{s['estimator_cmd']}`)" if s.get("estimator_cmd") else ""
        yield (f"compute, the estimator's{by}, each estimate: p50 {c['p50']:.1f} µs, "
               f"p99 {c['p99']:.1f} µs, max {c['max']:.1f} µs")
    yield f"overruns / host late wakes: {s['overruns']} / {h['late_1ms']}"
