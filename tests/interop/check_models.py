"""Networks brought from Python run in slipstream: a folder written as a PyTorch user writes it
(`safetensors` + numpy, names as `state_dict()` gives them) passes `slipstream models check` and
brakes exactly as the shipped files do; the converter renames another layout's layers and reads
a PyTorch zip checkpoint without PyTorch; a spoiled file is refused by name.

usage: check_models.py SLIPSTREAM MODELS_DIR SCRATCH
"""

import collections
import io
import json
import pickle
import subprocess
import sys
import types
import zipfile
from pathlib import Path

import numpy as np
from safetensors.numpy import load_file, save_file

from slipstream_tools import checkpoint

checks = []


def check(name, ok, detail=""):
    checks.append(ok)
    print(f"{'ok  ' if ok else 'FAIL'} {name}{': ' + detail if detail and not ok else ''}")


def run(*args):
    return subprocess.run([str(a) for a in args], capture_output=True, text=True)


def sim(slipstream, estimator, models=None):
    extra = ["--models", models] if models else []
    out = run(slipstream, "sim", "--scenario", "dws", "--estimator", estimator, "--json", *extra)
    if out.returncode != 0:
        return {"error": out.stderr}
    return json.loads(out.stdout)


def fake_torch_checkpoint(path, tensors):
    """A zip checkpoint laid out as `torch.save(model.state_dict(), path)` writes it: a pickle
    of an OrderedDict of `torch._utils._rebuild_tensor_v2(storage, 0, size, stride)` with the
    storages as persistent ids, and each storage's bytes in `archive/data/KEY`."""
    utils = types.ModuleType("torch._utils")
    torch = types.ModuleType("torch")

    def _rebuild_tensor_v2(*args):  # noqa: ARG001 - only its name is pickled
        raise AssertionError

    class FloatStorage:
        pass

    _rebuild_tensor_v2.__module__ = "torch._utils"
    _rebuild_tensor_v2.__qualname__ = "_rebuild_tensor_v2"
    FloatStorage.__module__ = "torch"
    FloatStorage.__qualname__ = "FloatStorage"
    utils._rebuild_tensor_v2 = _rebuild_tensor_v2
    torch.FloatStorage = FloatStorage
    saved = {k: sys.modules.get(k) for k in ("torch", "torch._utils")}
    sys.modules.update({"torch": torch, "torch._utils": utils})

    class Storage:
        def __init__(self, key):
            self.key = key

    class Tensor:
        def __init__(self, key, shape):
            self.key, self.shape = key, shape

        def __reduce__(self):
            stride = [int(np.prod(self.shape[i + 1:])) for i in range(len(self.shape))]
            return (_rebuild_tensor_v2, (Storage(self.key), 0, tuple(self.shape), tuple(stride), False, collections.OrderedDict()))

    class Writer(pickle.Pickler):
        def persistent_id(self, obj):
            if isinstance(obj, Storage):
                n = int(np.prod(tensors[obj.key].shape))
                return ("storage", FloatStorage, obj.key, "cuda:0", n)
            return None

    state = collections.OrderedDict((k, Tensor(k, v.shape)) for k, v in tensors.items())
    buffer = io.BytesIO()
    try:
        Writer(buffer, protocol=2).dump(state)
    finally:
        for k, v in saved.items():
            if v is None:
                sys.modules.pop(k, None)
            else:
                sys.modules[k] = v
    with zipfile.ZipFile(path, "w") as z:
        z.writestr("archive/data.pkl", buffer.getvalue())
        for k, v in tensors.items():
            z.writestr(f"archive/data/{k}", np.ascontiguousarray(v, dtype="<f4").tobytes())
        z.writestr("archive/version", "3\n")


def main(slipstream, models_dir, scratch):
    scratch = Path(scratch)
    shipped = {n: load_file(str(Path(models_dir) / f"{n}.safetensors")) for n in ("mlp-s", "mlp-d")}

    # As a PyTorch user saves: save_file(model.state_dict(), …), here with numpy arrays.
    mine = scratch / "from-python"
    mine.mkdir(parents=True, exist_ok=True)
    save_file(dict(shipped["mlp-s"]), str(mine / "mlp-s.safetensors"), metadata={"dropout": "0"})
    save_file(dict(shipped["mlp-d"]), str(mine / "mlp-d.safetensors"), metadata={"dropout": "0.075"})
    out = run(slipstream, "models", "check", mine, "--estimators", "mlp-s,mlp-d,kal")
    check("models check passes a folder written by Python safetensors", out.returncode == 0, out.stdout + out.stderr)
    check("…and says what each file serves", "ok for mlp-d, kal" in out.stdout, out.stdout)
    for v in ("mlp-s", "kal"):
        a, b = sim(slipstream, v), sim(slipstream, v, mine)
        check(f"{v} from the Python folder brakes as the shipped one (dws)",
              "error" not in b and a["stop_distance_m"] == b["stop_distance_m"] and a["rmse"] == b["rmse"],
              f"{a} vs {b}")

    # Another project's names (l1…l3, as the paper's first networks) through the converter.
    renamed = {k.replace("fc", "l"): v for k, v in shipped["mlp-s"].items()}
    np.savez(scratch / "l-names.npz", **renamed)
    other = scratch / "converted"
    other.mkdir(exist_ok=True)
    save_file(renamed, str(other / "mlp-s.safetensors"))
    out = run(slipstream, "models", "check", other, "--estimators", "mlp-s")
    check("models check refuses another layout's names, naming the missing tensor",
          out.returncode != 0 and "no tensor `fc1.weight`" in out.stdout and "l1.weight" in out.stdout, out.stdout)
    code = checkpoint.main([str(scratch / "l-names.npz"), str(other / "mlp-s.safetensors")])
    out = run(slipstream, "models", "check", other, "--estimators", "mlp-s")
    check("the converter renames the layers and the result passes", code == 0 and out.returncode == 0, out.stdout)

    # A PyTorch zip checkpoint, read without PyTorch.
    fake_torch_checkpoint(scratch / "Checkpoint-epoch90.pth", renamed)
    code = checkpoint.main([str(scratch / "Checkpoint-epoch90.pth"), str(other / "mlp-s.safetensors")])
    converted = load_file(str(other / "mlp-s.safetensors"))
    same = code == 0 and all(np.array_equal(converted[k], shipped["mlp-s"][k]) for k in shipped["mlp-s"])
    check("a .pth checkpoint converts without PyTorch, every weight the same", same)
    a, b = sim(slipstream, "mlp-s"), sim(slipstream, "mlp-s", other)
    check("…and brakes as the shipped network", "error" not in b and a["stop_distance_m"] == b["stop_distance_m"], f"{b}")

    # The folder holds two of the four kinds: checked whole, the error says how to check those.
    out = run(slipstream, "models", "check", mine)
    check("models check of a partial folder names --estimators for what it has",
          out.returncode != 0 and "--estimators mlp-s,mlp-d,kal" in out.stderr, out.stderr)

    # A weight saved as float64 by a careless user.
    spoiled = scratch / "float64"
    spoiled.mkdir(exist_ok=True)
    wide = dict(shipped["mlp-s"])
    wide["fc2.weight"] = wide["fc2.weight"].astype(np.float64)
    save_file(wide, str(spoiled / "mlp-s.safetensors"))
    out = run(slipstream, "models", "check", spoiled, "--estimators", "mlp-s")
    check("models check refuses a float64 tensor by name", out.returncode != 0 and "`fc2.weight` is F64" in out.stdout, out.stdout)

    failed = checks.count(False)
    print(f"{len(checks) - failed}/{len(checks)} checks passed")
    return 1 if failed else 0


if __name__ == "__main__":
    sys.exit(main(*sys.argv[1:]))
