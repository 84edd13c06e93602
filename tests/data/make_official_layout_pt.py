#!/usr/bin/env python3
"""Writes official_layout.pt: a PyTorch zip checkpoint laid out like the
official tttLRM release ({"model": state_dict, "step": ...}, with
training-only depth_anything.* / perceptual_loss_module.* keys inside the
state dict), holding the tensors of a parity fixture's weights.safetensors.

Needs only the Python standard library (no torch): it writes the same pickle
that torch.save does (protocol 2, _rebuild_tensor_v2, persistent storage ids).

    python3 make_official_layout_pt.py ../../../shared/fixtures/tttlrm-parity/full_sh0/weights.safetensors official_layout.pt

With --plain it writes a plain state dict instead (no wrapper, no training-only keys), as
StreamVGGT's checkpoints.pth and VGGT-1B's model.pt are:

    python3 make_official_layout_pt.py --plain ../fixtures/streamvggt-parity/weights.safetensors streamvggt_plain.pt
"""
import collections
import io
import json
import pickle
import struct
import sys
import types
import zipfile

# Stand-ins named like torch's globals, so the pickle refers to them by name.
torch = types.ModuleType("torch")
torch_utils = types.ModuleType("torch._utils")


class FloatStorage:
    pass


FloatStorage.__module__ = "torch"
torch.FloatStorage = FloatStorage


def _rebuild_tensor_v2(*args):
    raise RuntimeError("only for pickling")


_rebuild_tensor_v2.__module__ = "torch._utils"
torch_utils._rebuild_tensor_v2 = _rebuild_tensor_v2
sys.modules["torch"] = torch
sys.modules["torch._utils"] = torch_utils


class Storage:
    def __init__(self, key, numel):
        self.key, self.numel = key, numel


class Tensor:
    def __init__(self, storage, shape):
        self.storage, self.shape = storage, tuple(shape)

    def __reduce__(self):
        stride, acc = [], 1
        for n in reversed(self.shape):
            stride.insert(0, acc)
            acc *= n
        return (_rebuild_tensor_v2, (self.storage, 0, self.shape, tuple(stride), False, collections.OrderedDict()))


class Pickler(pickle.Pickler):
    def persistent_id(self, obj):
        if isinstance(obj, Storage):
            return ("storage", FloatStorage, obj.key, "cpu", obj.numel)
        return None


def read_safetensors(path):
    data = open(path, "rb").read()
    (n,) = struct.unpack("<Q", data[:8])
    header = json.loads(data[8 : 8 + n])
    body = data[8 + n :]
    out = {}
    for name, info in header.items():
        if name == "__metadata__":
            continue
        assert info["dtype"] == "F32", name
        a, b = info["data_offsets"]
        out[name] = (info["shape"], body[a:b])
    return out


def main(src, dst, plain=False):
    tensors = read_safetensors(src)
    if not plain:
        # Training-only modules, as a training checkpoint holds them.
        tensors["depth_anything.pretrained.patch_embed.proj.weight"] = ([2, 3], struct.pack("<6f", *range(6)))
        tensors["perceptual_loss_module.vgg.0.weight"] = ([4], struct.pack("<4f", 1, 2, 3, 4))
    storages, state = {}, collections.OrderedDict()
    for i, (name, (shape, raw)) in enumerate(sorted(tensors.items())):
        key = str(i)
        storages[key] = raw
        state[name] = Tensor(Storage(key, len(raw) // 4), shape)
    buf = io.BytesIO()
    if plain:
        Pickler(buf, protocol=2).dump(state)
    else:
        Pickler(buf, protocol=2).dump({"model": state, "step": 123456, "note": "ttt-studio test checkpoint"})
    prefix = "checkpoints" if plain else "official_layout"
    with zipfile.ZipFile(dst, "w", zipfile.ZIP_STORED) as z:
        z.writestr(f"{prefix}/data.pkl", buf.getvalue())
        z.writestr(f"{prefix}/byteorder", "little")
        for key, raw in storages.items():
            z.writestr(f"{prefix}/data/{key}", raw)
        z.writestr(f"{prefix}/version", "3\n")


if __name__ == "__main__":
    args = [a for a in sys.argv[1:] if a != "--plain"]
    main(args[0], args[1], plain="--plain" in sys.argv[1:])
