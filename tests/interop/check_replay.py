"""Reads what `slipstream replay --out` wrote with Foxglove's Python `mcap` + `mcap-ros2-support`
and checks it against the replay's JSON report and the original recording.

usage: check_replay.py REPLAYED.mcap REPORT.json RECORDED_VARIANT
"""

import json
import math
import sys

from mcap.reader import make_reader
from mcap_ros2.decoder import DecoderFactory

checks = []


def check(name, ok, detail=""):
    checks.append(ok)
    print(f"{'ok  ' if ok else 'FAIL'} {name}{': ' + detail if detail and not ok else ''}")


def main(path, report_path, recorded_variant):
    with open(report_path) as f:
        report = json.load(f)
    rows = {r["estimator"]: r for r in report["rows"]}
    truth = {}
    estimates = {}
    recorded = {}
    measurements = 0
    with open(path, "rb") as f:
        reader = make_reader(f, validate_crcs=True, decoder_factories=[DecoderFactory()])
        for _, channel, _, decoded in reader.iter_decoded_messages():
            topic = channel.topic
            if topic == "/plant/measurement":
                measurements += 1
            elif topic == "/plant/truth":
                truth[decoded.tick] = decoded.optimal_slip
            elif topic == "/estimator/estimate":
                recorded[decoded.tick] = decoded.optimal_slip
            elif topic.startswith("/replay/"):
                variant = topic.split("/")[2]
                estimates.setdefault(variant, []).append(decoded)
        metadata = [m.name for m in reader.iter_metadata()]
    check("the run manifest is kept", "slipstream.run" in metadata, str(metadata))
    for variant, row in rows.items():
        series = estimates.get(variant, [])
        check(f"/replay/{variant}/estimate: one per measurement", len(series) == measurements,
              f"{len(series)} vs {measurements}")
        # As the report counts it: where a variant offers no estimate (a learned variant's
        # warm-up) the controller's default fallback set point, 0.05.
        offered = lambda e: e.optimal_slip if e.valid and math.isfinite(e.optimal_slip) else 0.05
        errors = [(offered(e) - truth[e.tick]) ** 2 for e in series if e.tick in truth]
        rmse = math.sqrt(sum(errors) / len(errors)) if errors else float("nan")
        check(f"{variant}: RMSE from the decoded messages equals the report's",
              abs(rmse - row["rmse"]) < 1e-12, f"{rmse} vs {row['rmse']}")
    def same_value(a, b):
        return a == b or (a is not None and math.isnan(a) and math.isnan(b))

    same = all(same_value(recorded.get(e.tick), e.optimal_slip)
               for e in estimates.get(recorded_variant, []))
    check(f"/replay/{recorded_variant}/estimate equals /estimator/estimate", same)
    print(f"{sum(checks)} of {len(checks)} checks passed")
    return 0 if all(checks) else 1


if __name__ == "__main__":
    sys.exit(main(*sys.argv[1:4]))
