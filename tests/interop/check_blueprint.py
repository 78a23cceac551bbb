"""The package's rerun blueprint: the SDK writes it, rerun reads it back whole, and every
entity it names is one that rerun's MCAP importer makes of a slipstream recording, each plotted
field a field of that entity's schema.

usage: check_blueprint.py RERUN RECORDING.mcap WORKDIR
"""

import os
import re
import subprocess
import sys

from mcap.reader import make_reader

from slipstream_tools import blueprint

rerun, recording, workdir = sys.argv[1:4]
failed = 0


def check(name, ok, detail=""):
    global failed
    print(f"{'ok  ' if ok else 'FAIL'} {name}{'' if ok else ': ' + str(detail)}", flush=True)
    failed += 0 if ok else 1


rbl = os.path.join(workdir, "slipstream.rbl")
rrd = os.path.join(workdir, "blueprint-check.rrd")
made = subprocess.run([sys.executable, "-m", "slipstream_tools.blueprint", rbl], capture_output=True, text=True)
check("the SDK writes the blueprint", made.returncode == 0 and os.path.getsize(rbl) > 0, made.stderr[-500:])
verify = subprocess.run([rerun, "rrd", "verify", rbl], capture_output=True, text=True)
check("rerun reads it back without error", verify.returncode == 0, verify.stderr[-500:])
printed = subprocess.run([rerun, "rrd", "print", rbl], capture_output=True, text=True).stdout
check(f"it is a blueprint of the application `{blueprint.APPLICATION_ID}`",
      re.search(rf'Blueprint,\s*"{blueprint.APPLICATION_ID}"', printed) is not None, printed[:300])

subprocess.run([rerun, "mcap", "convert", recording, "--application-id", blueprint.APPLICATION_ID, "-o", rrd],
               check=True, capture_output=True)
brief = subprocess.run([rerun, "rrd", "print", rrd], check=True, capture_output=True, text=True).stdout
has = set(re.findall(r" - (/\S+) - data columns:", brief))
named = set(blueprint.entities())
check("every entity it names is in the converted recording", named <= has, sorted(named - has))
# Overrides in the file itself, per entity: /view/<id>/ViewContents/overrides<entity>/visualizers.
overridden = set(re.findall(r"/ViewContents/overrides(/[a-z_]+/[a-z_]+)/visualizers", printed))
check("its plots read those entities", overridden and overridden <= has, sorted(overridden - has))
check("and every plot of the package is in the file", overridden == named - {"/stack/log"},
      sorted(overridden ^ (named - {"/stack/log"})))

# Each plotted field is a field of its topic's schema in the recording.
fields = {}
with open(recording, "rb") as f:
    summary = make_reader(f).get_summary()
    for channel in summary.channels.values():
        schema = summary.schemas[channel.schema_id]
        if not schema.name.startswith("slipstream/"):
            continue  # /stack/log is rcl_interfaces/Log, shown as a text log
        fields[channel.topic] = [line.split()[1] for line in schema.data.decode().splitlines() if line.strip()]
for title, series in blueprint.PLOTS:
    for entity, schema, field, _ in series:
        check(f"{title}: {entity}.{field} is a recorded field", field in fields.get(entity, []), fields.get(entity))

sys.exit(1 if failed else 0)
