"""A folder of float32 ONNX graphs as torch.onnx.export wrote them, keyed by what decides their bytes.

torch.onnx's dynamo exporter traces and decomposes each graph afresh: most of an export's time at tiny
size (about 15 s a graph on 2 cores), minutes at real size. Exporting the same weights again in another
recipe (float32, int8, int4, other calibration frames) gives the same float32 graphs before quantization,
so `linkvla-export --graph-cache DIR` keeps them and copies them back instead.

The key covers everything that decides a graph: the graph's name and opset, the model config, every
parameter's name, dtype, shape and bytes, the torch, onnx and onnxscript versions, and the source of the
toolkit's export and core packages (a change to the model's code makes a new key, never a stale graph).
Entries are written to a temporary folder and renamed into place, so a run killed mid-write leaves none.
"""

from __future__ import annotations

import hashlib
import json
import os
import shutil
import tempfile
from importlib.metadata import version
from pathlib import Path

import torch

from .model import LinkVLA

_PACKAGES = (Path(__file__).resolve().parent, Path(__file__).resolve().parent.parent / "core")


def _code_digest() -> str:
    h = hashlib.sha256()
    for root in _PACKAGES:
        for f in sorted(root.glob("*.py")):
            h.update(f.name.encode() + b"\0" + f.read_bytes())
    return h.hexdigest()


def model_key(model: LinkVLA, opset: int) -> str:
    """The cache key of `model`'s graphs at `opset` (hashes every weight once: about 2 s a GB)."""
    h = hashlib.sha256()
    meta = {"config": model.cfg.to_dict(), "opset": opset, "code": _code_digest(),
            "versions": {p: version(p) for p in ("torch", "onnx", "onnxscript")}}
    h.update(json.dumps(meta, sort_keys=True).encode())
    for name, t in sorted(model.state_dict().items()):
        h.update(f"{name}:{t.dtype}:{tuple(t.shape)}".encode())
        h.update(t.detach().contiguous().reshape(-1).view(torch.uint8).numpy())  # the tensor's bytes, not a copy
    return h.hexdigest()[:32]


class GraphCache:
    def __init__(self, root: Path):
        self.root = Path(root)

    def _entry(self, key: str, name: str) -> Path:
        return self.root / f"{key}-{name}"

    @staticmethod
    def _files(path: Path) -> tuple[Path, Path]:
        return path, path.with_name(path.name + ".data")  # the graph names its data file: names never change

    def fetch(self, key: str, name: str, path: Path) -> bool:
        """Copy the cached graph (and its .data file) to `path`, `{name}.onnx`; False when there is none."""
        entry = self._entry(key, name)
        if not (entry / path.name).is_file():
            return False
        path.parent.mkdir(parents=True, exist_ok=True)
        for f in self._files(entry / path.name):  # copies: the recipes write their fused graphs beside the raw one
            if f.is_file():
                shutil.copyfile(f, path.parent / f.name)
        return True

    def store(self, key: str, name: str, path: Path) -> None:
        """Keep the freshly exported `path` (and the .data file beside it) under `key`."""
        entry = self._entry(key, name)
        if entry.exists():
            return
        self.root.mkdir(parents=True, exist_ok=True)
        tmp = Path(tempfile.mkdtemp(prefix=".tmp-", dir=self.root))
        for f in self._files(path):
            if f.is_file():
                shutil.copyfile(f, tmp / f.name)
        try:
            os.rename(tmp, entry)
        except OSError:
            shutil.rmtree(tmp, ignore_errors=True)
            if not entry.is_dir():
                raise
            # else another process stored the same key first: its entry holds the same bytes
