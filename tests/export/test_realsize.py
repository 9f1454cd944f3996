"""Real size, opt in (`pytest -m realsize -s`): the internvl2-1b preset with random weights, float32 and int8.

Minutes and about 15 GB of memory on 2 cores. Prints export time, bundle size and peak memory; the
numbers in docs/export.md come from this test.
"""

import json
import resource
import time

import numpy as np
import onnxruntime as ort
import pytest
import torch
from linkvla.core.embedded import TINY_TOKENIZER
from linkvla.export import LinkVLA, init_weights, preset
from linkvla.export.bundle import write_bundle
from linkvla.export.check import check_golden_into_manifest
from linkvla.runtime.bundle import Bundle

pytestmark = pytest.mark.realsize

ORT_TYPES = {"tensor(float)": "float32", "tensor(int64)": "int64"}


@pytest.fixture(scope="module")
def model():
    torch.set_num_threads(2)
    # Random weights; the prompts use the tiny tokenizer (its ids are valid text ids of the real vocabulary).
    return init_weights(LinkVLA(preset("internvl2-1b")), seed=0).eval()


@pytest.mark.parametrize("recipe", ["float32", "int8"])
def test_realsize_export_loads_with_the_contract_shapes(model, tmp_path, recipe):
    t0 = time.perf_counter()
    path = write_bundle(model, TINY_TOKENIZER, tmp_path / recipe, recipe=recipe, golden_cases=1,
                        source={"kind": "random", "preset": "internvl2-1b", "seed": 0},
                        progress=lambda s: print(f"  [{time.perf_counter() - t0:6.0f} s] {s}", flush=True))
    export_s = time.perf_counter() - t0
    golden = check_golden_into_manifest(path)
    bundle = Bundle.open(path)
    cfg = model.cfg
    for name, entry in bundle.manifest["graphs"].items():
        sess = ort.InferenceSession(str(bundle.graph_file(name)), providers=["CPUExecutionProvider"])
        assert [(v.name, ORT_TYPES[v.type], v.shape) for v in sess.get_inputs()] == \
            [(w["name"], w["dtype"], w["shape"]) for w in entry["inputs"]]
        assert [(v.name, v.shape) for v in sess.get_outputs()] == [(w["name"], w["shape"]) for w in entry["outputs"]]
        del sess
    vision = bundle.manifest["graphs"]["vision"]["outputs"][0]["shape"]
    assert vision == ["image_tokens", 896] and cfg.tokens_per_tile == 256
    sizes = {f: e["bytes"] for f, e in bundle.manifest["files"].items()}
    params = sum(p.numel() for p in model.parameters())
    peak_gb = resource.getrusage(resource.RUSAGE_SELF).ru_maxrss / 2**20
    report = {"recipe": recipe, "export_s": round(export_s, 1), "bundle_mb": round(sum(sizes.values()) / 1e6, 1),
              "weights_mb": round(sizes["weights.bin"] / 1e6, 1), "bytes_per_param": round(sizes["weights.bin"] / params, 3),
              "peak_rss_gb_so_far": round(peak_gb, 1), "golden": golden}
    print(json.dumps(report))
    if recipe == "float32":
        assert 3.9 <= sizes["weights.bin"] / params <= 4.05  # every weight once, in float32
        if np.isfinite(bundle.manifest["quantization"]["golden_min_logit_r"]):
            assert "tokens identical" in golden
    else:
        assert sizes["weights.bin"] / params < 1.3  # int8 weights with their scales; norms stay float
