"""The summaries the study scripts print of ``slipstream run --json`` output.

``scripts/soak``, ``scripts/sched-study`` and ``scripts/bench-live`` run the stack, keep its JSON
summaries under ``runs/`` and call ``slipstream-summary soak|sched-study|bench-live`` on them;
the functions behind those commands are in :mod:`slipstream_tools.summaries`.
"""

from .summaries import bench_live, sched_study, soak

__all__ = ["bench_live", "sched_study", "soak"]
