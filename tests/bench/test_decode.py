"""The decode benchmark's GEMV chain holds exactly the weights a decode step reads."""

from __future__ import annotations

import json

import numpy as np
import onnx
from linkvla.bench.decode import write_gemv_chain
from linkvla.core.shipped import DEFAULT_BUNDLE_DIR


def test_the_gemv_chain_has_the_decoders_weight_shapes(tmp_path):
    manifest = json.loads((DEFAULT_BUNDLE_DIR / "bundle.json").read_text())
    lang = manifest["model"]["language"]
    a, f, n_layers, v = lang["hidden"], lang["intermediate"], lang["layers"], manifest["layout"]["vocab_size"]
    kv = a // lang["heads"] * lang["kv_heads"]
    write_gemv_chain(tmp_path / "chain.onnx", manifest)
    model = onnx.load(str(tmp_path / "chain.onnx"))
    shapes = sorted(tuple(t.dims) for t in model.graph.initializer)
    # per Qwen2 layer: q and o (A x A), k and v (A x kv), gate and up (A x F), down (F x A); then the unified head
    want = sorted([(a, a)] * 2 * n_layers + [(a, kv)] * 2 * n_layers + [(a, f)] * 2 * n_layers + [(f, a)] * n_layers
                  + [(a, v)])
    assert shapes == want
    assert int(np.sum([np.prod(s) for s in shapes])) == n_layers * (2 * a * a + 2 * a * kv + 3 * a * f) + a * v
