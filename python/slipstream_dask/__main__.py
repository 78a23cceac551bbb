"""``slipstream-dask SCHEDULER SPEC --shards N [--out DIR]``: a sweep on a cluster.

Every host of the cluster installs this package (``pip install './python[dask]'``), so the
scheduler, the workers and this driver share one environment; then the cluster is started with
Dask's own commands: ``dask scheduler`` on one host, ``dask worker tcp://HOST:8786`` on each
worker host (or dask-jobqueue / dask-kubernetes).
"""

import argparse
import sys

from distributed import Client

from . import sweep


def main() -> int:
    parser = argparse.ArgumentParser(prog="slipstream-dask")
    parser.add_argument("scheduler", help="address of the Dask scheduler, e.g. tcp://host:8786")
    parser.add_argument("spec", help="the sweep spec, a path valid on every worker")
    parser.add_argument("--shards", type=int, required=True, help="Dask tasks to split the runs into")
    parser.add_argument("--runs", type=int, help="runs (default: the spec's)")
    parser.add_argument("--out", default="runs/sweep-dask", help="where runs.jsonl and the report go")
    parser.add_argument("--binary", default="target/release/slipstream",
                        help="the slipstream binary, a path valid on every worker")
    parser.add_argument("--jobs", type=int, default=0, help="runs at a time per task (0: one per core)")
    args = parser.parse_args()
    if args.shards < 1:
        parser.error("--shards must be at least 1")
    with Client(args.scheduler) as client:
        rows = sweep(client, args.binary, args.spec, args.out, args.shards, args.runs, args.jobs)
    print(f"{rows}: gathered; report in {rows.parent / 'report.md'}", file=sys.stderr)
    return 0


if __name__ == "__main__":
    sys.exit(main())
