"""Reads a slipstream recording with rerun's own MCAP loader (`rerun mcap convert`) and checks
that every fixed-layout topic arrives whole, as a struct column holding every field.

usage: check_rerun.py RERUN RECORDING.mcap SUMMARY.json WORKDIR
"""

import json
import os
import re
import subprocess
import sys

from mcap.reader import make_reader


def main(rerun, recording, summary_path, workdir):
    summary = json.load(open(summary_path))
    subprocess.run([rerun, "analytics", "disable"], check=False, capture_output=True)
    rrd = os.path.join(workdir, "interop.rrd")
    subprocess.run([rerun, "mcap", "convert", recording, "-o", rrd], check=True, capture_output=True)
    verify = subprocess.run([rerun, "rrd", "verify", rrd], capture_output=True, text=True)
    brief = subprocess.run([rerun, "rrd", "print", rrd], check=True, capture_output=True, text=True).stdout
    printed = subprocess.run([rerun, "rrd", "print", "-vv", rrd], check=True, capture_output=True, text=True).stdout
    # Every struct column rerun built, as its list of field names.
    structs = [re.findall(r'"(\w+)": ', m) for m in re.findall(r"type: List\(Struct\((.*?)\)\) ", printed)]

    # The fields each schema declares, from the file itself.
    fields = {}
    with open(recording, "rb") as f:
        reader = make_reader(f)
        for channel_id, channel in reader.get_summary().channels.items():
            schema = reader.get_summary().schemas[channel.schema_id]
            if schema.name.startswith("slipstream/"):
                text = schema.data.decode()
                fields[channel.topic] = [line.split()[1] for line in text.splitlines() if line.strip()]

    results = [("rerun verifies the converted recording", verify.returncode == 0, verify.stderr[-300:])]
    # Rows per entity, from the chunk headers: "with N rows (...) - /topic - data columns: [x:message]".
    rows = {}
    for count, topic in re.findall(r"with (\d+) rows \([^)]*\) - (\S+) - data columns: \[[^\]]*:message\]", brief):
        rows[topic] = rows.get(topic, 0) + int(count)
    for topic, names in sorted(fields.items()):
        n = summary["recorded"][topic]
        results.append((f"{topic}: {n} rows", rows.get(topic) == n, f"rerun has {rows.get(topic)}"))
        results.append((f"{topic}: every field is a column", names in structs, f"fields {names}, rerun structs {structs}"))

    # The log topic arrives as rerun's TextLog archetype.
    textlog = re.search(r"- /stack/log - data columns: \[[^\]]*TextLog:text[^\]]*\]", brief)
    results.append(("/stack/log is a TextLog", textlog is not None, "no TextLog:text column"))

    for name, ok, detail in results:
        print(f"{'ok  ' if ok else 'FAIL'} {name}{'' if ok else ': ' + detail}")
    failed = sum(1 for _, ok, _ in results if not ok)
    print(f"{len(results) - failed} passed, {failed} failed")
    return 1 if failed else 0


if __name__ == "__main__":
    if len(sys.argv) != 5:
        sys.exit(__doc__)
    sys.exit(main(*sys.argv[1:]))
