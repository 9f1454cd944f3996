"""The graph cache: a bundle written from cached graphs is the bundle written by tracing them; keys move with
anything that changes a graph."""

from __future__ import annotations

import dataclasses
import json

import torch
from linkvla.core.contract import GRAPH_NAMES
from linkvla.export.bundle import write_bundle
from linkvla.export.default_model import default_model, default_source
from linkvla.export.graph_cache import GraphCache, model_key


def test_a_bundle_from_cached_graphs_equals_the_traced_one(bundles, graph_cache, tmp_path):
    model, tok = default_model()
    steps: list[str] = []
    out = write_bundle(model, tok, tmp_path / "again", recipe="float32", source=default_source(),
                       graph_cache=graph_cache, progress=steps.append)
    assert [s for s in steps if s.endswith("from the graph cache")] == [f"{g}: from the graph cache" for g in GRAPH_NAMES], steps
    assert not [s for s in steps if s.endswith(": export")]
    ours, traced = (json.loads((p / "bundle.json").read_text())["files"] for p in (out, bundles["float32"]))
    assert ours == traced  # every file, graphs and weights included, byte for byte (sha256)


def test_the_key_follows_weights_config_and_opset():
    model, _ = default_model()
    key = model_key(model, 18)
    assert model_key(model, 18) == key and len(key) == 32
    assert model_key(model, 17) != key
    with torch.no_grad():
        model.decoder.norm.weight[0] += 1e-3
    try:
        assert model_key(model, 18) != key
    finally:
        with torch.no_grad():
            model.decoder.norm.weight[0] -= 1e-3
    assert model_key(model, 18) == key
    model.cfg = dataclasses.replace(model.cfg, tiles_per_frame=1)
    assert model_key(model, 18) != key


def test_a_missing_entry_is_a_miss_and_a_second_store_keeps_the_first(tmp_path):
    cache = GraphCache(tmp_path / "cache")
    assert not cache.fetch("k", "decode", tmp_path / "out" / "decode.onnx")
    src = tmp_path / "src" / "decode.onnx"
    src.parent.mkdir()
    src.write_bytes(b"first")
    src.with_name("decode.onnx.data").write_bytes(b"weights")
    cache.store("k", "decode", src)
    src.write_bytes(b"second")
    cache.store("k", "decode", src)  # as when two processes export the same weights at once
    dst = tmp_path / "out" / "decode.onnx"
    assert cache.fetch("k", "decode", dst)
    assert dst.read_bytes() == b"first" and dst.with_name("decode.onnx.data").read_bytes() == b"weights"
    assert [p.name for p in (tmp_path / "cache").iterdir()] == ["k-decode"]  # no temporary folder left behind
