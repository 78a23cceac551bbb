"""Convert a trained network to slipstream's model layout (docs/learning.md#model-files).

    slipstream-convert-checkpoint IN OUT.safetensors [--dropout P]

IN is a PyTorch checkpoint (`torch.save` of a `state_dict()`, or of a dict holding one under
`state_dict`), a safetensors file, or a numpy `.npz`. The three `Linear` layers are found in the
order they appear, whatever they are called (`l1`…, `fc1`…, `0`, `2`, `4` of a Sequential), and
written as `fc1`, `fc2`, `fc3`, float32, with the dropout probability in the metadata.

PyTorch is not needed: a `.pth` file is a zip of a pickle and raw storages, read here with an
unpickler that only builds arrays (it refuses anything else, so an untrusted file runs no code).
Check the result with `slipstream models check DIR`.
"""

from __future__ import annotations

import argparse
import collections
import pickle
import sys
import zipfile
from pathlib import Path

import numpy as np

# The layout: (name, shape) of each tensor, a Linear weight being out × in.
LAYOUT = [
    ("fc1.weight", (250, 100)),
    ("fc1.bias", (250,)),
    ("fc2.weight", (250, 250)),
    ("fc2.bias", (250,)),
    ("fc3.weight", (1, 250)),
    ("fc3.bias", (1,)),
]

_STORAGE_DTYPES = {
    "FloatStorage": np.float32,
    "DoubleStorage": np.float64,
    "HalfStorage": np.float16,
    "BFloat16Storage": None,
    "LongStorage": np.int64,
    "IntStorage": np.int32,
}


class _Opaque:
    """Anything of a checkpoint that is not a tensor (an optimiser's state, a config object):
    kept as an inert placeholder, never called."""

    def __init__(self, *args, **kwargs):
        pass

    def __setstate__(self, state):
        pass


def _rebuild_tensor(storage, offset, size, stride, *rest):
    item = storage.itemsize
    return np.lib.stride_tricks.as_strided(
        storage[offset:], shape=tuple(size), strides=tuple(s * item for s in stride)
    ).copy()


def _rebuild_parameter(data, *rest):
    return data


class _StateDictUnpickler(pickle.Unpickler):
    def __init__(self, file, archive: zipfile.ZipFile, root: str):
        super().__init__(file)
        self.archive = archive
        self.root = root

    def find_class(self, module, name):
        if (module, name) == ("collections", "OrderedDict"):
            return collections.OrderedDict
        if (module, name) == ("torch._utils", "_rebuild_tensor_v2"):
            return _rebuild_tensor
        if (module, name) == ("torch._utils", "_rebuild_parameter"):
            return _rebuild_parameter
        if module == "torch" and name in _STORAGE_DTYPES:
            return name
        return _Opaque

    def persistent_load(self, pid):
        # ('storage', storage type, key, location, number of elements)
        _, storage_type, key, _location, _numel = pid
        dtype = _STORAGE_DTYPES.get(storage_type)
        if dtype is None:
            raise ValueError(f"tensors stored as {storage_type} are not supported; save float32")
        data = self.archive.read(f"{self.root}/data/{key}")
        return np.frombuffer(data, dtype=np.dtype(dtype).newbyteorder("<"))


def read_pth(path: Path) -> dict:
    with zipfile.ZipFile(path) as archive:
        pickles = [n for n in archive.namelist() if n.endswith("/data.pkl")]
        if not pickles:
            raise ValueError(f"{path}: not a PyTorch zip checkpoint (torch ≥ 1.6 writes these)")
        root = pickles[0][: -len("/data.pkl")]
        with archive.open(pickles[0]) as f:
            return _StateDictUnpickler(f, archive, root).load()


def read_any(path: Path) -> dict:
    """The tensors of IN by name, as numpy arrays."""
    if path.suffix == ".safetensors":
        from safetensors.numpy import load_file

        return dict(load_file(str(path)))
    if path.suffix == ".npz":
        return dict(np.load(path))
    obj = read_pth(path)
    for key in ("state_dict", "model_state_dict", "model"):
        if isinstance(obj, dict) and isinstance(obj.get(key), dict):
            obj = obj[key]
            break
    tensors = {k: v for k, v in obj.items() if isinstance(v, np.ndarray)}
    if not tensors:
        raise ValueError(f"{path}: holds no tensors (expected a state_dict)")
    return tensors


def to_layout(tensors: dict) -> dict:
    """The three Linear layers, in the order they appear, as fc1, fc2, fc3 (float32)."""
    layers = []
    for name, value in tensors.items():
        if name.endswith(".weight") and value.ndim == 2:
            layers.append(name[: -len(".weight")])
    if len(layers) != 3:
        raise ValueError(
            f"expected 3 Linear layers (2-D `.weight` tensors), found {len(layers)}: {layers}"
        )
    out = {}
    for i, layer in enumerate(layers, start=1):
        for part in ("weight", "bias"):
            source = f"{layer}.{part}"
            if source not in tensors:
                raise ValueError(f"no `{source}`: every layer needs a weight and a bias")
            out[f"fc{i}.{part}"] = np.ascontiguousarray(tensors[source], dtype=np.float32)
    for name, shape in LAYOUT:
        if out[name].shape != shape:
            raise ValueError(
                f"`{name}` has shape {list(out[name].shape)}, the layout needs {list(shape)}"
            )
    # Subnormal weights change no output and are slow on many CPUs: zero them, as training does.
    for value in out.values():
        value[np.abs(value) < np.finfo(np.float32).tiny] = 0.0
    return out


def main(argv=None) -> int:
    parser = argparse.ArgumentParser(
        prog="slipstream-convert-checkpoint",
        description="Convert a trained 100-250-250-1 network to slipstream's safetensors layout.",
    )
    parser.add_argument("input", type=Path, help=".pth checkpoint, .safetensors or .npz")
    parser.add_argument("output", type=Path, help="mlp-s.safetensors, mlp-d.safetensors or mlp-cl.safetensors")
    parser.add_argument(
        "--dropout",
        type=float,
        default=0.0,
        help="the dropout probability the network was trained with (needed by mlp-d and kal)",
    )
    args = parser.parse_args(argv)
    if not 0.0 <= args.dropout < 1.0:
        parser.error(f"--dropout {args.dropout} is not a probability in [0, 1)")
    try:
        tensors = to_layout(read_any(args.input))
    except (OSError, ValueError, zipfile.BadZipFile, pickle.UnpicklingError) as e:
        print(f"slipstream-convert-checkpoint: {args.input}: {e}", file=sys.stderr)
        return 1
    from safetensors.numpy import save_file

    args.output.parent.mkdir(parents=True, exist_ok=True)
    save_file(tensors, str(args.output), metadata={"dropout": repr(args.dropout)})
    print(f"{args.output}: fc1–fc3 written (dropout {args.dropout}); check it with "
          f"`slipstream models check {args.output.parent}`")
    return 0


if __name__ == "__main__":
    sys.exit(main())
