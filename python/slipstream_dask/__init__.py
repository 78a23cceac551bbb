"""A slipstream sweep on a Dask cluster.

The run indices of a sweep spec are split into shards; each shard is one Dask task that calls
the ``slipstream`` binary on the worker (``slipstream sweep SPEC --shard K/N``), which prints
one JSON line per (run, estimator). The lines are gathered, sorted by run index, written to
``OUT/runs.jsonl``, and the report is built from them by the same Rust code as a local sweep
(``slipstream sweep SPEC --report-from OUT/runs.jsonl --out OUT``).

A shard is a pure function of (spec, K, N): a task that is retried after its worker died gives
the same lines, and a shard's lines are taken once, from its one successful result, so no run
is lost or counted twice.
"""

from __future__ import annotations

import json
import subprocess
from pathlib import Path

__all__ = ["run_shard", "sweep"]


def run_shard(binary: str, spec: str, shard: int, shards: int, runs: int | None = None,
              jobs: int = 0) -> list[str]:
    """Runs shard ``shard`` of ``shards`` on this machine; its JSON lines."""
    command = [binary, "sweep", spec, "--shard", f"{shard}/{shards}", "--jobs", str(jobs)]
    if runs is not None:
        command += ["--runs", str(runs)]
    done = subprocess.run(command, capture_output=True, text=True, check=False)
    if done.returncode != 0:
        raise RuntimeError(
            f"shard {shard}/{shards}: {' '.join(command)} exited {done.returncode}: "
            f"{done.stderr.strip()}"
        )
    return [line for line in done.stdout.splitlines() if line.strip()]


def sweep(client, binary: str, spec: str, out: str, shards: int, runs: int | None = None,
          jobs: int = 0, retries: int = 3, task=run_shard) -> Path:
    """Runs the sweep on ``client``'s cluster and writes ``out``/runs.jsonl and the report.

    ``binary`` and ``spec`` must be valid paths on every worker (a shared file system, or the
    same checkout on each host). ``task`` runs one shard (``run_shard``'s signature; tests put
    a worker that dies in its place). Returns the path of runs.jsonl.
    """
    futures = client.map(
        task,
        [binary] * shards,
        [spec] * shards,
        list(range(shards)),
        [shards] * shards,
        [runs] * shards,
        [jobs] * shards,
        retries=retries,
        pure=False,
        key=[f"slipstream-shard-{k}-of-{shards}" for k in range(shards)],
    )
    lines = [line for shard_lines in client.gather(futures) for line in shard_lines]
    # Stable: the lines of one run come from one shard, in the spec's estimator order.
    lines.sort(key=lambda line: json.loads(line)["run"])
    out_dir = Path(out)
    out_dir.mkdir(parents=True, exist_ok=True)
    rows = out_dir / "runs.jsonl"
    rows.write_text("".join(line + "\n" for line in lines))
    report = [binary, "sweep", spec, "--report-from", str(rows), "--out", str(out_dir)]
    subprocess.run(report, check=True, stdout=subprocess.DEVNULL)
    return rows
