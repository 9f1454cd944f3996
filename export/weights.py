"""One external-data file for all graphs: each distinct weight tensor is written once.

The exporter renames and pre-transposes weights (a Linear becomes MatMul on a folded `val_52`), so graphs
share tensors by content, not by name: the key is (dtype, shape, SHA-256 of the bytes). Quantization is
deterministic, so an int8 or int4 weight used by prefill, refine and decode is still one tensor.
"""

from __future__ import annotations

import hashlib
from pathlib import Path

import onnx
from onnx import numpy_helper
from onnx.external_data_helper import ExternalDataInfo, set_external_data

ALIGN = 4096  # page-aligned offsets let onnxruntime memory-map tensors instead of copying them
INLINE_BELOW = 1024  # bytes; smaller tensors stay inside the graph file


class WeightStore:
    def __init__(self, path: Path):
        self.path = path
        self._file = open(path, "wb")
        self._index: dict[tuple, tuple[int, int]] = {}
        self.bytes_written = 0  # tensor bytes, without alignment padding
        self.references = 0

    def __enter__(self) -> "WeightStore":
        return self

    def __exit__(self, *exc) -> None:
        self._file.close()

    @property
    def unique_tensors(self) -> int:
        return len(self._index)

    def _put(self, data: bytes, key: tuple) -> tuple[int, int]:
        if key not in self._index:
            offset = -(-self._file.tell() // ALIGN) * ALIGN
            self._file.write(b"\0" * (offset - self._file.tell()))
            self._file.write(data)
            self._index[key] = (offset, len(data))
            self.bytes_written += len(data)
        return self._index[key]

    def externalize(self, path: Path) -> onnx.ModelProto:
        """The graph at `path` with every large initializer moved into the store.

        Streams: the graph is loaded without its external data and each tensor is read from its data file
        by offset, so memory holds one tensor at a time (a real-size decoder graph has 2.5 GB of weights).
        """
        model = onnx.load(str(path), load_external_data=False)
        for node in model.graph.node:
            for attr in node.attribute:
                if attr.type == onnx.AttributeProto.TENSOR and len(attr.t.raw_data) >= INLINE_BELOW:
                    raise ValueError(f"node {node.name} holds a {len(attr.t.raw_data)}-byte constant; expected initializers")
        for t in model.graph.initializer:
            if t.data_location == onnx.TensorProto.EXTERNAL:
                data = _read_external(t, path.parent)
            else:
                data = t.raw_data if t.HasField("raw_data") else numpy_helper.to_array(t).tobytes()
            if len(data) < INLINE_BELOW:
                if t.data_location == onnx.TensorProto.EXTERNAL:  # keep small tensors inside the graph
                    del t.external_data[:]
                    t.data_location = onnx.TensorProto.DEFAULT
                    t.raw_data = data
                continue
            key = (t.data_type, tuple(t.dims), hashlib.sha256(data).hexdigest())
            offset, length = self._put(data, key)
            t.raw_data = data  # set_external_data wants raw_data present; it is cleared right after
            del t.external_data[:]
            set_external_data(t, location=self.path.name, offset=offset, length=length)
            for field in ("raw_data", "float_data", "int32_data", "int64_data", "double_data", "uint64_data", "string_data"):
                t.ClearField(field)
            t.data_location = onnx.TensorProto.EXTERNAL
            self.references += 1
        return model


def _read_external(t: onnx.TensorProto, base: Path) -> bytes:
    info = ExternalDataInfo(t)
    with open(base / info.location, "rb") as f:
        f.seek(info.offset or 0)
        return f.read(info.length) if info.length else f.read()
