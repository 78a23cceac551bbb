"""A sweep on a Dask cluster equals the same sweep run locally, line for line, even when a
worker dies in the middle of a task.

    check_dask.py SLIPSTREAM SPEC WORKDIR

Starts a local Dask cluster (two worker processes with nannies, as `dask worker` runs them),
runs the spec's first runs locally with `slipstream sweep` and on the cluster with
`slipstream_dask.sweep` in four shards, one of whose tasks kills its worker process the first
time it runs (after doing the work, before handing back the result), and compares runs.jsonl
and report.json.
"""

import json
import os
import subprocess
import sys
from pathlib import Path

from distributed import Client, LocalCluster

import slipstream_dask

RUNS = 12
SHARDS = 4


def dies_once(marker, binary, spec, shard, shards, runs, jobs):
    """Shard 1 kills its worker the first time; every shard does the real work."""
    lines = slipstream_dask.run_shard(binary, spec, shard, shards, runs, jobs)
    if shard == 1 and not os.path.exists(marker):
        Path(marker).write_text("died once\n")
        os._exit(1)
    return lines


def main() -> int:
    binary, spec, work = sys.argv[1], sys.argv[2], Path(sys.argv[3])
    work.mkdir(parents=True, exist_ok=True)
    local, remote = work / "local", work / "dask"
    marker = work / "worker-died"
    marker.unlink(missing_ok=True)
    subprocess.run(
        [binary, "sweep", spec, "--runs", str(RUNS), "--out", str(local)],
        check=True,
        stdout=subprocess.DEVNULL,
    )
    with LocalCluster(n_workers=2, threads_per_worker=1, processes=True,
                      dashboard_address=None) as cluster, Client(cluster) as client:
        task = lambda *a: dies_once(str(marker), *a)  # noqa: E731
        slipstream_dask.sweep(client, binary, spec, str(remote), SHARDS, RUNS, jobs=1,
                              task=task)
    failures = []

    def check(what, ok, detail=""):
        print(("ok   " if ok else "FAIL ") + what + (f": {detail}" if detail and not ok else ""))
        if not ok:
            failures.append(what)

    check("a worker died mid-task", marker.exists())
    a = (local / "runs.jsonl").read_text().splitlines()
    b = (remote / "runs.jsonl").read_text().splitlines()
    runs = sorted({json.loads(line)["run"] for line in b})
    check("every run is there once", runs == list(range(RUNS)), str(runs))
    check("as many lines as the local sweep", len(a) == len(b), f"{len(a)} vs {len(b)}")
    same = [i for i, (x, y) in enumerate(zip(a, b)) if x != y]
    check("runs.jsonl equal line for line", not same, f"first difference at line {same[:1]}")
    ra = json.loads((local / "report.json").read_text())
    rb = json.loads((remote / "report.json").read_text())
    check("report.json equal", ra == rb)
    check("the report has every estimator", len(rb["estimators"]) >= 2, str(rb["estimators"]))
    print(f"{len(failures)} failed")
    return 1 if failures else 0


if __name__ == "__main__":
    sys.exit(main())
