"""Reads a slipstream recording with Foxglove's Python `mcap` + `mcap-ros2-support` — readers
nobody on this project wrote — and checks it against the summary `slipstream run --json` printed.

usage: check_mcap.py RECORDING.mcap SUMMARY.json
"""

import json
import sys

from mcap.reader import make_reader
from mcap_ros2.decoder import DecoderFactory

checks = []


def check(name, ok, detail=""):
    checks.append(ok)
    print(f"{'ok  ' if ok else 'FAIL'} {name}{': ' + detail if detail and not ok else ''}")


def main(path, summary_path):
    with open(summary_path) as f:
        summary = json.load(f)
    counts = {}
    first, last = {}, {}
    logs = []
    with open(path, "rb") as f:
        # Validates every chunk's and the data section's CRC while reading.
        reader = make_reader(f, validate_crcs=True, decoder_factories=[DecoderFactory()])
        header_summary = reader.get_summary()
        for schema, channel, message, decoded in reader.iter_decoded_messages():
            topic = channel.topic
            check_encodings = schema.encoding == "ros2msg" and channel.message_encoding == "cdr"
            if not check_encodings:
                check(f"{topic} encodings", False, f"{schema.encoding}/{channel.message_encoding}")
            counts[topic] = counts.get(topic, 0) + 1
            first.setdefault(topic, decoded)
            last[topic] = decoded
            if topic == "/stack/log":
                logs.append(decoded.msg)
        metadata = {m.name: m.metadata for m in reader.iter_metadata()}

    check("the file decodes with CRCs checked", True)
    for topic, n in summary["recorded"].items():
        check(f"{topic}: {n} messages", counts.get(topic, 0) == n, f"decoded {counts.get(topic, 0)}")
        check(f"{topic}: recorded = published", summary["published"][topic] == n, f"published {summary['published'][topic]}")
    stats = header_summary.statistics.channel_message_counts
    check("summary statistics agree", sum(stats.values()) == sum(counts.values()))

    truth0, truth_n = first["/plant/truth"], last["/plant/truth"]
    check("first truth is touchdown", truth0.tick == 0 and truth0.speed_mps == 80.0 and truth0.position_m == 0.0)
    check("stop distance from /plant/truth", truth_n.position_m == summary["stop_distance_m"], f"{truth_n.position_m} vs {summary['stop_distance_m']}")
    check("stop time from /plant/truth", abs(truth_n.t_ns * 1e-9 - summary["stop_time_s"]) < 1e-9)
    check("last command is the last tick", last["/controller/command"].tick == summary["ticks"] - 1)
    m0 = first["/plant/measurement"]
    check("measurement fields decode", m0.tick == 0 and abs(m0.speed_mps - 80.0) < 0.1 and m0.torque_nm == 0.0)
    e = last["/estimator/estimate"]
    check("estimate fields decode", 0.0 < e.optimal_slip < 1.0 and e.variant == 6 and e.valid == 1)
    check("log decodes as rcl_interfaces/msg/Log", any("stopped" in text or "time limit" in text for text in logs), repr(logs[:3]))
    run = metadata.get("slipstream.run", {})
    check("manifest holds the scenario and seed", run.get("scenario") == summary["scenario"] and run.get("seed") == str(summary["seed"]))

    failed = checks.count(False)
    print(f"{len(checks) - failed} passed, {failed} failed")
    return 1 if failed else 0


if __name__ == "__main__":
    if len(sys.argv) != 3:
        sys.exit(__doc__)
    sys.exit(main(sys.argv[1], sys.argv[2]))
