"""``slipstream-summary soak|sched-study|bench-live ...``: the summaries of the study scripts.

    slipstream-summary soak FILE              runs/soak.json of scripts/soak
    slipstream-summary sched-study NAME FILE  one choice of scripts/sched-study
    slipstream-summary bench-live DIR PAIRS   the runs of scripts/bench-live in DIR
    slipstream-summary host-jitter RUN HIST   scripts/host-jitter: the run beside cyclictest's
"""

import argparse
import sys

from . import summaries


def main() -> int:
    parser = argparse.ArgumentParser(prog="slipstream-summary",
                                     description="the summaries the study scripts print")
    commands = parser.add_subparsers(dest="command", required=True, metavar="COMMAND")
    soak = commands.add_parser("soak", help="scripts/soak: one ten-minute realtime run")
    soak.add_argument("file", help="its `slipstream run --json` output (runs/soak.json)")
    sched = commands.add_parser("sched-study", help="scripts/sched-study: one scheduling choice")
    sched.add_argument("name", help="the choice's name, the first column")
    sched.add_argument("file", help="its `slipstream run --json` output (runs/sched-study/NAME.json)")
    live = commands.add_parser("bench-live", help="scripts/bench-live: the cost of the live view")
    live.add_argument("dir", help="the folder of the runs (runs/bench-live)")
    live.add_argument("pairs", type=int, help="lockstep runs of each kind in it (lockstep-KIND-1..PAIRS.json)")
    jitter = commands.add_parser("host-jitter", help="scripts/host-jitter: the run beside the host's late wakes")
    jitter.add_argument("run", help="the realtime run's `slipstream run --json` output")
    jitter.add_argument("histogram", help="cyclictest's --histfile of the same minute")
    args = parser.parse_args()
    if args.command == "soak":
        lines = summaries.soak(args.file)
    elif args.command == "sched-study":
        lines = summaries.sched_study(args.name, args.file)
    elif args.command == "host-jitter":
        lines = summaries.host_jitter(args.run, args.histogram)
    else:
        lines = summaries.bench_live(args.dir, args.pairs)
    for line in lines:
        print(line)
    return 0


if __name__ == "__main__":
    sys.exit(main())
