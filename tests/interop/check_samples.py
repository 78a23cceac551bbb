"""The generated ctypes layouts (`slipstream_tools.samples`) read a recording's messages as
Foxglove's ros2msg decoder does: every field of every message of every topic the same. (The
recorder writes `/stack/log` as Foxglove's `rcl_interfaces/msg/Log`, so the raw `Log` layout is
that of the live iceoryx2 service only.)

usage: check_samples.py RECORDING.mcap
"""

import math
import sys

from mcap.reader import make_reader
from mcap_ros2.decoder import DecoderFactory
from slipstream_tools import samples

checks = []


def check(name, ok, detail=""):
    checks.append(ok)
    print(f"{'ok  ' if ok else 'FAIL'} {name}{': ' + detail if detail and not ok else ''}")


def same(a, b):
    if isinstance(a, float) and math.isnan(a):
        return isinstance(b, float) and math.isnan(b)
    return a == b


def main(path):
    counts = {topic: 0 for topic in samples.SAMPLES if topic != samples.Log.TOPIC}
    mismatches = []
    with open(path, "rb") as f:
        reader = make_reader(f, decoder_factories=[DecoderFactory()])
        for schema, channel, message, decoded in reader.iter_decoded_messages():
            if channel.topic not in counts:
                continue
            layout = samples.SAMPLES[channel.topic]
            check_schema = schema.name == layout.SCHEMA_NAME
            if not check_schema:
                mismatches.append(f"{channel.topic}: schema {schema.name}")
                continue
            sample = layout.from_cdr(message.data)
            for field, _ in layout._fields_:
                ours = getattr(sample, field)
                if not isinstance(ours, (int, float)):
                    ours = list(ours)
                theirs = getattr(decoded, field)
                if isinstance(theirs, (bytes, bytearray)):
                    theirs = list(theirs)
                if not same(ours, theirs) and len(mismatches) < 5:
                    mismatches.append(f"{channel.topic} tick {sample.tick} {field}: {ours} vs {theirs}")
            counts[channel.topic] += 1
    for topic, n in counts.items():
        check(f"{topic}: {n} messages read with the generated layout", n > 0)
    check("every field equals the ros2msg decoder's", not mismatches, "; ".join(mismatches))
    failed = checks.count(False)
    print(f"{len(checks) - failed}/{len(checks)} checks passed")
    return 1 if failed else 0


if __name__ == "__main__":
    sys.exit(main(*sys.argv[1:]))
