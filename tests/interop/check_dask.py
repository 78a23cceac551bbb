"""The README's cluster steps, as written, on real Dask processes: a sweep on the cluster equals
the same sweep run locally, line for line, even when a worker is killed in the middle of a task.

    check_dask.py SLIPSTREAM SPEC WORKDIR VENV_BIN

VENV_BIN is the bin folder of a venv where this package is installed (`pip install
'./python[dask]'`). The check starts `dask scheduler` and two `dask worker tcp://HOST:PORT`
from the command line, as separate processes, runs the spec's first runs locally with
`slipstream sweep` and on the cluster with the `slipstream-dask` driver in four shards, kills
one worker process (SIGKILL) while it runs a shard, and compares runs.jsonl and report.json.
"""

import json
import os
import signal
import socket
import subprocess
import sys
import time
from pathlib import Path

RUNS = 12
SHARDS = 4


def free_port() -> int:
    with socket.socket() as s:
        s.bind(("127.0.0.1", 0))
        return s.getsockname()[1]


def children(pid: int) -> list[int]:
    found = []
    for entry in Path("/proc").iterdir():
        if not entry.name.isdigit():
            continue
        try:
            stat = (entry / "stat").read_text()
        except OSError:
            continue
        # The parent pid is the 2nd field after the command name, which is in parentheses.
        if int(stat.rsplit(")", 1)[1].split()[1]) == pid:
            found.append(int(entry.name))
    return found


def cmdline(pid: int) -> list[str]:
    try:
        return Path(f"/proc/{pid}/cmdline").read_bytes().decode().split("\0")
    except OSError:
        return []


def shard_runner(worker_pids: list[int]) -> tuple[int, int] | None:
    """(worker pid, shard process pid) of a worker that is running `slipstream sweep --shard`."""
    for worker in worker_pids:
        # Under a nanny, the worker is the nanny's child; the shard is the worker's child.
        for proc in [worker, *children(worker)]:
            for child in children(proc):
                if "--shard" in cmdline(child):
                    return proc, child
    return None


def wait_for_workers(scheduler: str, count: int, venv_bin: Path, deadline_s: float) -> None:
    probe = (
        "import sys; from distributed import Client\n"
        f"with Client({scheduler!r}, timeout=30) as c:\n"
        f"    c.wait_for_workers({count}, timeout={deadline_s})\n"
    )
    subprocess.run([str(venv_bin / "python"), "-c", probe], check=True)


def main() -> int:
    binary = str(Path(sys.argv[1]).resolve())
    spec = str(Path(sys.argv[2]).resolve())
    work, venv_bin = Path(sys.argv[3]).resolve(), Path(sys.argv[4]).resolve()
    work.mkdir(parents=True, exist_ok=True)
    local, remote = work / "local", work / "dask"
    subprocess.run(
        [binary, "sweep", spec, "--runs", str(RUNS), "--out", str(local)],
        check=True,
        stdout=subprocess.DEVNULL,
    )

    port = free_port()
    scheduler = f"tcp://127.0.0.1:{port}"
    # Outside the checkout, so nothing imports the package from the working directory.
    cwd = work
    logs = [open(work / name, "w") for name in ("scheduler.log", "worker-a.log", "worker-b.log")]
    procs = [subprocess.Popen([str(venv_bin / "dask"), "scheduler", "--host", "127.0.0.1",
                               "--port", str(port), "--no-dashboard"],
                              cwd=cwd, stdout=logs[0], stderr=subprocess.STDOUT)]
    time.sleep(1)
    for log in logs[1:]:
        procs.append(subprocess.Popen([str(venv_bin / "dask"), "worker", scheduler,
                                       "--nthreads", "1", "--no-dashboard"],
                                      cwd=cwd, stdout=log, stderr=subprocess.STDOUT))
    failures = []

    def check(what, ok, detail=""):
        print(("ok   " if ok else "FAIL ") + what + (f": {detail}" if detail and not ok else ""))
        if not ok:
            failures.append(what)

    try:
        wait_for_workers(scheduler, 2, venv_bin, 60)
        driver = subprocess.Popen(
            [str(venv_bin / "slipstream-dask"), scheduler, spec, "--shards", str(SHARDS),
             "--runs", str(RUNS), "--jobs", "1", "--out", str(remote), "--binary", binary],
            cwd=cwd,
        )
        killed = None
        deadline = time.monotonic() + 120
        while killed is None and driver.poll() is None and time.monotonic() < deadline:
            found = shard_runner([p.pid for p in procs[1:]])
            if found:
                worker, shard = found
                os.kill(worker, signal.SIGKILL)
                os.kill(shard, signal.SIGKILL)
                killed = (worker, " ".join(cmdline(shard)[-6:]))
            time.sleep(0.02)
        check("a worker process was killed while it ran a shard", killed is not None)
        if killed:
            print(f"     killed worker pid {killed[0]} in the middle of a shard")
        check("the driver exited 0", driver.wait(timeout=300) == 0)
    finally:
        for proc in reversed(procs):
            proc.send_signal(signal.SIGTERM)
        for proc in reversed(procs):
            try:
                proc.wait(timeout=20)
            except subprocess.TimeoutExpired:
                proc.kill()
        for log in logs:
            log.close()

    a = (local / "runs.jsonl").read_text().splitlines()
    b = (remote / "runs.jsonl").read_text().splitlines() if (remote / "runs.jsonl").exists() else []
    runs = sorted({json.loads(line)["run"] for line in b})
    check("every run is there once", runs == list(range(RUNS)), str(runs))
    check("as many lines as the local sweep", len(a) == len(b), f"{len(a)} vs {len(b)}")
    same = [i for i, (x, y) in enumerate(zip(a, b)) if x != y]
    check("runs.jsonl equal line for line", not same, f"first difference at line {same[:1]}")
    if (remote / "report.json").exists():
        ra = json.loads((local / "report.json").read_text())
        rb = json.loads((remote / "report.json").read_text())
        check("report.json equal", ra == rb)
        check("the report has every estimator", len(rb["estimators"]) >= 2, str(rb["estimators"]))
    else:
        check("report.json written", False)
    print(f"{len(failures)} failed")
    return 1 if failures else 0


if __name__ == "__main__":
    sys.exit(main())
