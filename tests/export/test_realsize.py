"""Real size, opt in (`pytest -m realsize -s`): the internvl2-1b preset with random weights, float32 and int8,
and the published InternVL2-1B layout at real dimensions through the command line.

Minutes and about 15 GB of memory on 2 cores. Prints export time, bundle size and peak memory; the
numbers in docs/export.md come from this test.
"""

import json
import os
import resource
import subprocess
import sys
import time
from pathlib import Path

import numpy as np
import onnxruntime as ort
import pytest
import torch
from linkvla.core.camera import SIMLINGO_CAMERA
from linkvla.core.prompt import build_prompt
from linkvla.export import LinkVLA, init_weights, preset
from linkvla.export.bundle import write_bundle
from linkvla.export.cache_export import preset_tokenizer
from linkvla.export.check import check_golden_into_manifest
from linkvla.runtime.bundle import Bundle
from linkvla.sim.render import render
from linkvla.sim.seeds import golden_scenes

pytestmark = pytest.mark.realsize

ORT_TYPES = {"tensor(float)": "float32", "tensor(int64)": "int64"}


@pytest.fixture(scope="module")
def model():
    torch.set_num_threads(2)
    # Random weights; the prompts use Qwen2's tokenizer, as the preset's cached bundles do.
    return init_weights(LinkVLA(preset("internvl2-1b")), seed=0).eval()


@pytest.mark.parametrize("recipe", ["float32", "int8"])
def test_realsize_export_loads_with_the_contract_shapes(model, tmp_path, recipe):
    t0 = time.perf_counter()
    tokenizer = preset_tokenizer(model.cfg, tmp_path)
    path = write_bundle(model, tokenizer, tmp_path / recipe, recipe=recipe, golden_cases=1,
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


LAYOUT_SCRIPT = Path(__file__).with_name("published_layout.py")


def _measured(cmd: list[str]) -> tuple[int, float, float, str]:
    """(exit code, seconds, peak RSS in GB of that process alone, its output)."""
    t0 = time.perf_counter()
    proc = subprocess.Popen(cmd, stdout=subprocess.PIPE, stderr=subprocess.STDOUT, text=True)
    out = proc.stdout.read()
    _, status, usage = os.wait4(proc.pid, 0)
    proc.returncode = os.waitstatus_to_exitcode(status)
    return proc.returncode, time.perf_counter() - t0, usage.ru_maxrss / 2**20, out


def test_published_layout_at_real_size_exports_checks_and_plans(tmp_path):
    ckpt, bundle, bin_dir = tmp_path / "InternVL2-1B", tmp_path / "bundle", Path(sys.executable).parent
    code, write_s, write_gb, out = _measured([sys.executable, str(LAYOUT_SCRIPT), str(ckpt), "--preset", "internvl2-1b"])
    assert code == 0, out
    assert not (ckpt / "tokenizer.json").exists()
    code, export_s, export_gb, out = _measured([str(bin_dir / "linkvla-export"), str(ckpt), "--quantize", "-o", str(bundle)])
    assert code == 0, out
    code, check_s, check_gb, check_out = _measured([str(bin_dir / "linkvla-export"), "--check", str(bundle)])
    assert code == 0 and "bounds for untrained action rows (drawn at import, seed 0)" in check_out, check_out
    scene = next(iter(golden_scenes(("none",))))
    import cv2

    cv2.imwrite(str(tmp_path / "frame.png"), render(scene, SIMLINGO_CAMERA))
    code, run_s, run_gb, run_out = _measured([str(bin_dir / "linkvla-run"), str(bundle), "--image", str(tmp_path / "frame.png"),
                                              "--speed", "6", "--target", "30,-2", "--instruction", "go faster"])
    assert code == 0, run_out
    plan = json.loads(run_out.strip().splitlines()[-1])
    assert len(plan["path"]) == 20 and len(plan["speed_waypoints"]) == 10
    b = Bundle.open(bundle)
    from linkvla.runtime import Engine

    engine = Engine.load(bundle, threads=2)
    prompt = build_prompt(engine.tokenizer, engine.layout, engine.codebook, n_image_tokens=engine.n_image_tokens,
                          speed=6.0, target=np.array([[30.0, -2.0]]), instruction="go faster", template=engine.template)
    report = {"checkpoint_gb": round(sum(f.stat().st_size for f in ckpt.iterdir()) / 1e9, 2),
              "write_layout_s": round(write_s), "write_layout_peak_gb": round(write_gb, 1),
              "export_s": round(export_s), "export_peak_rss_gb": round(export_gb, 1),
              "check_s": round(check_s), "check_peak_rss_gb": round(check_gb, 1),
              "run_one_frame_s": round(run_s, 1), "run_peak_rss_gb": round(run_gb, 2),
              "bundle_mb": round(sum(e["bytes"] for e in b.manifest["files"].values()) / 1e6),
              "prompt_tokens": len(prompt.ids), "golden": [ln for ln in check_out.splitlines() if ln.startswith("golden")]}
    print(json.dumps(report, indent=1))
    assert len(prompt.ids) == engine.n_image_tokens + 36  # 512 image tokens + the text of FRAME_INPUTS, Qwen2's lengths
