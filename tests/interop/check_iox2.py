"""iceoryx2's own command line (iox2, crate iceoryx2-cli of the stack's iceoryx2 version) sees a
running stack: every channel and wake-up of the run as a service in the run's namespace, and
every process's node, alive, with its pid and role.

usage: python3 check_iox2.py SLIPSTREAM IOX2 OUT_DIR
"""

import json
import subprocess
import sys
import time

slipstream, iox2, out_dir = sys.argv[1:4]
TOPICS = ["plant/measurement", "plant/truth", "estimator/estimate", "controller/command", "stack/timing", "stack/log"]
WAKES = ["wake/plant", "wake/estimator", "wake/controller"]
ROLES = {"launcher": "slipstream", "observer": "slipstream", "recorder": "slipstream-recorder",
         "live": "slipstream-live", "plant": "slipstream-plant", "estimator": "slipstream-estimator",
         "controller": "slipstream-controller"}

failed = 0


def check(name, ok, detail=""):
    global failed
    print(f"{'ok  ' if ok else 'FAIL'} {name}{'' if ok else ': ' + detail}")
    failed += 0 if ok else 1


def iox2_json(*args):
    out = subprocess.run([iox2, *args, "--format", "JSON"], capture_output=True, text=True, check=True)
    return json.loads(out.stdout)


def expected(ours):
    """The run's services as `iox2 service list` names them, by the namespace of `ours`."""
    if not ours:
        return []
    namespace = ours[0][: ours[0].index("/", len(prefix))]
    return [("PublishSubscribe", f"{namespace}/{t}") for t in TOPICS] + [("Event", f"{namespace}/{w}") for w in WAKES]


# A realtime run with the recorder and the live view: every process of the stack is there. On
# snow it lasts 35 s, far longer than the checks; they all read one listing of the services and
# one of the nodes, taken while every process is alive (a run that ended between two listings
# would otherwise look like missing services).
run = subprocess.Popen([slipstream, "run", "--scenario", "s", "--estimator", "rls-cd", "--mode", "realtime",
                        "--out", f"{out_dir}/iox2.mcap", "--live", "127.0.0.1:18799"],
                       stdout=subprocess.DEVNULL, stderr=subprocess.DEVNULL)
prefix = f"slipstream/run-{run.pid}-0-"
try:
    deadline = time.monotonic() + 20
    while True:
        listing = iox2_json("service", "list")
        services = [name for entry in listing for name in entry.values()]
        ours = [s for s in services if s.startswith(prefix)]
        nodes = [n for n in iox2_json("node", "list")["details"] if n.get("pid") is not None]
        alive = {n["name"]: n for n in nodes if n["state"] == "Alive" and n["name"] in ROLES}
        every_service = all({kind: f} in listing for kind, f in expected(ours))
        if (len(alive) == len(ROLES) and every_service) or time.monotonic() > deadline:
            break
        time.sleep(0.2)
    namespace = ours[0][: ours[0].index("/", len(prefix))] if ours else prefix
    for topic in TOPICS:
        check(f"iox2 service list: {namespace}/{topic} (publish-subscribe)",
              {"PublishSubscribe": f"{namespace}/{topic}"} in listing, str(ours))
    for wake in WAKES:
        check(f"iox2 service list: {namespace}/{wake} (event)",
              {"Event": f"{namespace}/{wake}"} in listing, str(ours))
    check("no other service in the run's namespace", len(ours) == len(TOPICS) + len(WAKES), str(ours))
    for role, executable in ROLES.items():
        node = alive.get(role)
        check(f"iox2 node list: `{role}` alive in {executable}",
              node is not None and node["executable"] == executable, json.dumps(node))
    check("the launcher's nodes carry its pid", alive.get("launcher", {}).get("pid") == run.pid, json.dumps(alive.get("launcher")))
finally:
    run.terminate()
    run.wait(timeout=20)
sys.exit(1 if failed else 0)
