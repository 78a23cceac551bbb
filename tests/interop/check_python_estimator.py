"""A researcher's estimator written in Python runs in the real stack (`run --estimator-cmd`):

- the `fixed` example, in lockstep, brakes exactly as `slipstream sim --estimator fixed`;
- the numpy `rls` example gives every estimate of `dws` within 1e-9 of the stack's own `rls`,
  and brakes as it does; the `esc` example equals the stack's `esc` on every estimate; the network example (the shipped mlp-cl and mlp-r files, numpy forward
  pass) brakes as `mlp-cl` and `mlp-r` to 0.1 %;
- the recording's manifest names the command; the package replays a recording through the
  Python `rls` with the RMSE that `slipstream replay` gives for `rls`;
- one that raises, hangs, prints garbage or is killed: the run stops with an error naming it
  (and the signal), the recording is kept, no process and no shared memory is left behind.

usage: python3 check_python_estimator.py SLIPSTREAM OUT_DIR
"""

import json
import math
import os
import signal
import subprocess
import sys
import time

from mcap.reader import make_reader

from slipstream_tools import samples
from slipstream_tools.inverse import InverseModel
from slipstream_tools.replay import read, replay

slipstream, out_dir = sys.argv[1:3]
python = sys.executable
examples = os.path.join(os.path.dirname(__file__), "..", "..", "python", "examples")
failed = 0


def check(name, ok, detail=""):
    global failed
    print(f"{'ok  ' if ok else 'FAIL'} {name}{'' if ok else ': ' + str(detail)}", flush=True)
    failed += 0 if ok else 1


def example(name):
    return f"{python} {os.path.join(examples, name)}"


def run(*args, timeout=120):
    return subprocess.run([slipstream, *args], capture_output=True, text=True, timeout=timeout)


def estimates(path):
    with open(path, "rb") as f:
        reader = make_reader(f)
        return [samples.Estimate.from_cdr(m.data) for _, c, m in reader.iter_messages(topics=["/estimator/estimate"])]


def manifest(path):
    with open(path, "rb") as f:
        for record in make_reader(f).iter_metadata():
            if record.name == "slipstream.run":
                return dict(record.metadata)
    return {}


BRAKING = ["stop_distance_m", "stop_time_s", "ticks", "rmse", "locked_ticks", "longest_lock_ticks",
           "releases", "fallback_ticks", "stopped", "within_2_sigma_ticks", "sigma_ticks"]


def same_braking(name, ours, theirs):
    differ = {k: (ours.get(k), theirs.get(k)) for k in BRAKING if ours.get(k) != theirs.get(k)}
    check(name, not differ, differ)


def leftovers(launcher_pid):
    """Processes of a finished run still alive, and services of its namespace still in shared
    memory (iceoryx2's own listing)."""
    from slipstream_tools.stack import _iox2

    iox2 = _iox2()
    alive = subprocess.run(["pgrep", "-f", "broken_|python/examples|slipstream-(plant|controller|estimator|recorder)"],
                           capture_output=True, text=True).stdout.split()
    alive = [p for p in alive if int(p) != os.getpid()]
    prefix = f"slipstream/run-{launcher_pid}-"
    services = [d.name().to_string() for d in iox2.Service.list(iox2.config.global_config(), iox2.ServiceType.Ipc)]
    return alive, [s for s in services if s.startswith(prefix)]


# 1. fixed, lockstep: bit for bit the in-process run.
sim = json.loads(run("sim", "--scenario", "dws", "--estimator", "fixed", "--json").stdout)
out = run("run", "--scenario", "dws", "--estimator", "fixed", "--estimator-cmd", example("fixed.py"),
          "--out", f"{out_dir}/py-fixed.mcap", "--json")
check("the Python fixed runs in the stack", out.returncode == 0, out.stderr[-2000:])
if out.returncode == 0:
    stack = json.loads(out.stdout)
    same_braking("Python fixed in lockstep equals sim --estimator fixed", stack, sim)
    check("the summary names the command", stack.get("estimator_cmd") == example("fixed.py"), stack.get("estimator_cmd"))
    meta = manifest(f"{out_dir}/py-fixed.mcap")
    check("the manifest names the command", meta.get("estimator_cmd") == example("fixed.py"), meta.get("estimator_cmd"))
    check("the manifest's command line repeats it", "--estimator-cmd" in meta.get("command_line", ""), meta.get("command_line"))

def side_by_side(variant):
    """`dws` recorded with the stack's `variant` and with its Python example: (ours, theirs, our
    estimates, theirs), the estimates None unless both runs succeeded."""
    ours = run("run", "--scenario", "dws", "--estimator", variant, "--out", f"{out_dir}/rust-{variant}.mcap", "--json")
    theirs = run("run", "--scenario", "dws", "--estimator", variant, "--estimator-cmd", example(f"{variant}.py"),
                 "--out", f"{out_dir}/py-{variant}.mcap", "--json")
    check(f"the Python {variant} runs in the stack", theirs.returncode == 0, theirs.stderr[-2000:])
    if ours.returncode != 0 or theirs.returncode != 0:
        return ours, theirs, None, None
    return ours, theirs, estimates(f"{out_dir}/rust-{variant}.mcap"), estimates(f"{out_dir}/py-{variant}.mcap")


# 2. rls in numpy against the stack's own rls, estimate by estimate.
ours, theirs, a, b = side_by_side("rls")
if a is not None:
    check("one estimate a tick from both", len(a) == len(b) and len(a) > 1000, (len(a), len(b)))
    worst = max(abs(x.optimal_slip - y.optimal_slip) for x, y in zip(a, b))
    worst_sigma = max(abs(x.sigma - y.sigma) for x, y in zip(a, b)
                      if math.isfinite(x.sigma) or math.isfinite(y.sigma))
    print(f"     largest difference of λ̂* {worst:.3g}, of σ {worst_sigma:.3g} over {len(a)} ticks")
    check("Python rls within 1e-9 of ours on every estimate of dws", worst <= 1e-9, worst)
    check("and its σ too", worst_sigma <= 1e-9, worst_sigma)
    same_braking("Python rls brakes as ours", json.loads(theirs.stdout), json.loads(ours.stdout))
    # The summary times the program's estimates as it reports them (`compute_ns`, from `serve`).
    timed, ours_timed = (json.loads(r.stdout)["estimate_compute_us"] for r in (theirs, ours))
    recorded = sorted(e.compute_ns for e in b)
    median = recorded[(len(recorded) - 1) // 2] / 1000, recorded[len(recorded) // 2] / 1000
    check("the summary's compute max is the Python estimator's slowest recorded estimate",
          timed["max"] == recorded[-1] / 1000, (timed, recorded[-1]))
    check("… and its median lies between the recorded middle ones",
          median[0] <= timed["p50"] <= median[1], (timed, median))
    check("… above ours", timed["p50"] > ours_timed["p50"], (timed, ours_timed))

    # 3. The same Python estimator over a recording: replay's RMSE row.
    report = json.loads(run("replay", f"{out_dir}/rust-rls.mcap", "--estimators", "rls", "--json",
                            "--out", f"{out_dir}/replay").stdout)
    row = next(r for r in report["rows"] if r["estimator"] == "rls")
    sys.path.insert(0, examples)
    from rls import Rls  # noqa: E402

    mine = replay(f"{out_dir}/rust-rls.mcap", Rls)
    print(f"     replay rmse: slipstream {row['rmse']:.9f}, Python {mine['rmse']:.9f}")
    check("Python replay gives replay's RMSE row", abs(mine["rmse"] - row["rmse"]) <= 1e-9, (mine, row))
    check("over the same ticks", mine["ticks"] == row["ticks"], (mine["ticks"], row["ticks"]))


# 3a. esc, a dithered set point: the same arithmetic in plain floats, so bit for bit.
ours, theirs, a, b = side_by_side("esc")
if a is not None:
    differ = [x.tick for x, y in zip(a, b)
              if (x.optimal_slip, x.sigma, x.target_slip) != (y.optimal_slip, y.sigma, y.target_slip)]
    check("Python esc equals ours on every estimate of dws", len(a) == len(b) > 1000 and not differ,
          (len(a), len(b), differ[:5]))
    same_braking("Python esc brakes as ours", json.loads(theirs.stdout), json.loads(ours.stdout))

# 3c. The inverse model's noise stretch (fuse, docs/physics.md#noise-stretch): the package's
# InverseModel, fed a recording's measurements with its estimator's settings, gives the pairs
# the stack's estimator recorded, at 20× the default noise, where τ grows.
noisy = os.path.join(out_dir, "wds-20x.toml")
with open(os.path.join(os.path.dirname(__file__), "..", "..", "scenarios", "wds.toml")) as f:
    text = f.read()
with open(noisy, "w") as f:
    f.write(text.replace("sigma_mps = 0.0045", "sigma_mps = 0.09").replace("sigma_radps = 0.0045", "sigma_radps = 0.09"))
out = run("run", "--scenario", noisy, "--estimator", "fuse", "--out", f"{out_dir}/fuse-20x.mcap", "--json")
check("fuse runs at 20× the noise", out.returncode == 0, out.stderr[-2000:])
if out.returncode == 0:
    meta, measured, _ = read(f"{out_dir}/fuse-20x.mcap")
    config = meta["estimator_config"]["inverse_model"]
    check("fuse's manifest carries its noise stretch", config.get("noise_stretch") is not None, config)
    model = InverseModel(meta["vehicle"], config)
    recorded = {e.tick: e for e in estimates(f"{out_dir}/fuse-20x.mcap")}
    differ = []
    for m in measured:
        pair, e = model.update(m), recorded[m.tick]
        if pair.valid and (pair.slip, pair.friction) != (e.slip, e.friction):
            differ.append(m.tick)
    print(f"     τ at the end {model.tau * 1e3:.2f} ms (noise {model.noise.factor():.1f}× the reference)")
    check("τ grew under the noise", model.tau > 1.5 * model.tau0, model.tau)
    check("the Python pairs equal the stack's on every tick", not differ, differ[:5])

# 3b. A PyTorch-style network (the shipped mlp-cl file, numpy forward pass): not the stack's
# summation order, so close to mlp-cl rather than equal; and the same program on the narrow
# mlp-r file, whose width it reads from the file.
models = os.path.join(os.path.dirname(__file__), "..", "..", "models")
for variant in ("mlp-cl", "mlp-r"):
    sim = json.loads(run("sim", "--scenario", "dws", "--estimator", variant, "--json").stdout)
    command = f"{example('mlp.py')} {os.path.join(models, variant + '.safetensors')}"
    out = run("run", "--scenario", "dws", "--estimator", variant, "--estimator-cmd", command, "--no-record", "--json")
    check(f"the Python network runs in the stack as {variant}", out.returncode == 0, out.stderr[-2000:])
    if out.returncode == 0:
        mine = json.loads(out.stdout)
        gap = abs(mine["stop_distance_m"] / sim["stop_distance_m"] - 1)
        print(f"     numpy {variant} stops in {mine['stop_distance_m']:.4f} m, the stack's in {sim['stop_distance_m']:.4f} m")
        check(f"it brakes as the stack's {variant} to 0.1 %", gap < 1e-3, gap)
        check("with its RMSE to 1e-4", abs(mine["rmse"] - sim["rmse"]) < 1e-4, (mine["rmse"], sim["rmse"]))

# 4. Broken estimators: a clear error naming the command, nothing lost, nothing left.
def broken(name, code, expect, kill=None):
    path = os.path.join(out_dir, f"broken_{name}.py")
    with open(path, "w") as f:
        f.write(code)
    cmd = f"{python} {path}"
    mcap = f"{out_dir}/broken-{name}.mcap"
    started = time.monotonic()
    proc = subprocess.Popen([slipstream, "run", "--scenario", "s", "--estimator", "fixed", "--estimator-cmd", cmd,
                             "--out", mcap, "--json"], stdout=subprocess.PIPE, stderr=subprocess.PIPE, text=True,
                            env={**os.environ, "PYTHONPATH": os.pathsep.join(sys.path)})
    if kill:
        time.sleep(2.0)
        # The launcher's own command line names the path too: only its child that runs it.
        pids = subprocess.run(["pgrep", "-P", str(proc.pid), "-f", path], capture_output=True, text=True).stdout.split()
        check(f"{name}: one estimator process to kill", len(pids) == 1, pids)
        for pid in pids:
            os.kill(int(pid), kill)
    stdout, stderr = proc.communicate(timeout=60)
    took = time.monotonic() - started
    check(f"{name}: the run fails", proc.returncode != 0, proc.returncode)
    check(f"{name}: the error names the command and what happened", cmd in stderr and expect in stderr, stderr[-1500:])
    check(f"{name}: stdout is no summary", stdout.strip() == "" or not stdout.lstrip().startswith("{"), stdout[:200])
    check(f"{name}: the recording is kept", os.path.getsize(mcap) > 0 if os.path.exists(mcap) else False)
    alive, shm = leftovers(proc.pid)
    check(f"{name}: no process left", not alive, alive)
    check(f"{name}: no shared memory left", not shm, shm)
    print(f"     {name}: stopped after {took:.1f} s")


RAISES = """
from slipstream_tools.stack import Estimator, main_of
class Raises(Estimator):
    def estimate(self, m):
        if m.tick == 500:
            raise ValueError("my estimator gave up at tick 500")
        return 0.06
main_of(Raises)
"""
HANGS = """
import time
from slipstream_tools.stack import Estimator, main_of
class Hangs(Estimator):
    def estimate(self, m):
        if m.tick == 500:
            time.sleep(3600)
        return 0.06
main_of(Hangs)
"""
GARBAGE = """
import sys
from slipstream_tools.stack import Estimator, main_of
class Garbage(Estimator):
    def estimate(self, m):
        print("λ* is probably fine", m.tick)
        return "not a number" if m.tick == 300 else 0.06
main_of(Garbage)
"""
KILLED = """
import time
from slipstream_tools.stack import Estimator, main_of
class Slow(Estimator):
    def estimate(self, m):
        if m.tick > 1000:
            time.sleep(0.001)  # so that the kill at 2 s finds it mid-run
        return 0.06
main_of(Slow)
"""
broken("raises", RAISES, "ValueError: my estimator gave up at tick 500")
broken("hangs", HANGS, "stopped answering")
broken("garbage", GARBAGE, "could not convert string to float")
broken("killed", KILLED, "was killed by signal 9 (SIGKILL)", kill=signal.SIGKILL)

# 5. A tap on a running realtime stack: the run is found by its namespace, its truth arrives in
# numpy batches, tick after tick.
from slipstream_tools.stack import namespaces, tap  # noqa: E402

live = subprocess.Popen([slipstream, "run", "--scenario", "s", "--estimator", "rls-cd", "--mode", "realtime",
                         "--no-record"], stdout=subprocess.DEVNULL, stderr=subprocess.DEVNULL)
try:
    ours = []
    for _ in range(100):
        ours = [n for n in namespaces() if n.startswith(f"run-{live.pid}-")]
        if ours:
            break
        time.sleep(0.1)
    check("namespaces() finds the running stack", len(ours) == 1, namespaces())
    ticks = []
    if ours:
        started = time.monotonic()
        for batch in tap(ours[0], samples.Truth, batch=200):
            ticks.extend(int(t) for t in batch["tick"])
            if time.monotonic() - started > 1.5:
                break
    # In order, and nearly no gap. A realtime plant skips the ticks of an overrun (a host stall
    # of 84 ms skips 84 ticks that were never published), so a gap's length is the host's; a
    # tap that lost samples would show many gaps, one each time its full queue drained.
    steps = sorted({b - a for a, b in zip(ticks, ticks[1:])})
    gaps = sum(1 for a, b in zip(ticks, ticks[1:]) if b - a > 1)
    span = ticks[-1] - ticks[0] + 1 if ticks else 0
    print(f"     tapped {len(ticks)} truth samples of {span} ticks in 1.5 s (steps {steps[:6]}, {gaps} gaps)")
    check("the tap yields the truth in order, nearly every tick",
          len(ticks) > 500 and steps[0] >= 1 and gaps <= 0.02 * len(ticks), (len(ticks), span, steps[:6], gaps))
finally:
    live.terminate()
    live.wait(timeout=30)

# 6. Started by hand, outside a run: one line that says what to do.
alone = subprocess.run([python, os.path.join(examples, "fixed.py")], capture_output=True, text=True,
                       env={k: v for k, v in os.environ.items() if not k.startswith("SLIPSTREAM_")})
check("started by hand: a one-line error that names --estimator-cmd",
      alone.returncode != 0 and "--estimator-cmd" in alone.stderr and "Traceback" not in alone.stderr, alone.stderr)

sys.exit(1 if failed else 0)
