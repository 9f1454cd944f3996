"""Our decoder graphs against the onnxruntime-genai model builder's export of the same Qwen2 weights.

    # once, in a separate venv with onnxruntime-genai (it brings its own onnxruntime):
    python -m onnxruntime_genai.models.builder -i QWEN2_HF_DIR -o GENAI_DIR -p int4 -e cpu
    # then, in the project's venv, timing both with the same onnxruntime and session options:
    .venv/bin/python profiles/bench_genai.py BUNDLE GENAI_DIR [GENAI_DIR ...] [--hf QWEN2_HF_DIR]
With --hf, transformers' Qwen2ForCausalLM on the same weights (float32, eager, 2 threads) is timed too.

Phases (the ones the peer comparison is made on): a 300-token prefill, a 30-token chunk on a 300-token cache (our refine graph),
one decode step on a 330-token cache. Median of 7 runs after 2 warm-ups, 2 threads, 2 pinned cores.
"""

from __future__ import annotations

import json
import os
import sys
from pathlib import Path

import numpy as np
import onnxruntime as ort
from benchmarks import median_ms as _median_ms  # profiles/benchmarks.py, beside this script
from linkvla.runtime.bundle import Bundle
from linkvla.runtime.phases import Phases, session_options

RUNS = 7


def median_ms(fn) -> float:
    return round(_median_ms(fn, runs=RUNS), 2)


def ours(bundle_dir: Path) -> dict:
    ph = Phases(Bundle.open(bundle_dir, verify=False), threads=2)
    ids = np.random.default_rng(0).integers(0, 150000, 300)
    no_img = (np.zeros((0, ph.width), np.float32), np.zeros(0, np.int64))
    _, _, cache = ph.prefill(ids, *no_img, 0, ph.empty_cache())
    coarse = np.arange(30) * 100
    _, _, cache330 = ph.prefill(np.arange(30) + 1000, *no_img, 300, cache)
    return {"prefill_300": median_ms(lambda: ph.prefill(ids, *no_img, 0, ph.empty_cache())),
            "chunk_30_on_300": median_ms(lambda: ph.refine(coarse, np.arange(300, 330), cache)),
            "decode_on_330": median_ms(lambda: ph.decode_step(5, 330, cache330))}


def genai(model_dir: Path) -> dict:
    onnx_file = next(model_dir.glob("*.onnx"))
    s = ort.InferenceSession(str(onnx_file), session_options(2), providers=["CPUExecutionProvider"])
    inputs = {i.name: i for i in s.get_inputs()}
    past = [n for n in inputs if n.startswith("past_key_values")]
    dec = json.loads((model_dir / "genai_config.json").read_text())["model"]["decoder"]
    kv_shape = (1, dec["num_key_value_heads"], 0, dec["head_size"])  # the graph names head dim symbolically
    kv_type = np.float16 if "float16" in inputs[past[0]].type else np.float32
    outputs = [o.name for o in s.get_outputs()]

    def feed(ids: np.ndarray, cache: list[np.ndarray] | None, past_len: int) -> dict:
        t = len(ids)
        f = {"input_ids": ids.reshape(1, t).astype(np.int64),
             "attention_mask": np.ones((1, past_len + t), np.int64)}
        if "position_ids" in inputs:
            f["position_ids"] = np.arange(past_len, past_len + t, dtype=np.int64)[None]
        empty = np.zeros((1, kv_shape[1], 0, kv_shape[3]), kv_type)
        f.update({n: (cache[i] if cache is not None else empty) for i, n in enumerate(past)})
        return f

    def run(ids, cache, past_len):
        out = s.run(outputs, feed(ids, cache, past_len))
        return [o for n, o in zip(outputs, out, strict=True) if n.startswith("present")]

    ids = np.random.default_rng(0).integers(0, 150000, 300)
    cache = run(ids, None, 0)
    cache330 = run(np.arange(30) + 1000, cache, 300)
    return {"prefill_300": median_ms(lambda: run(ids, None, 0)),
            "chunk_30_on_300": median_ms(lambda: run(np.arange(30) * 100, cache, 300)),
            "decode_on_330": median_ms(lambda: run(np.array([5]), cache330, 330)),
            "inputs": sorted(inputs)[:4]}


def hf_eager(hf_dir: Path) -> dict:
    import torch
    import transformers

    torch.set_num_threads(2)
    model = transformers.Qwen2ForCausalLM.from_pretrained(str(hf_dir), dtype=torch.float32).eval()
    ids = torch.from_numpy(np.random.default_rng(0).integers(0, 150000, 300))[None]

    def cache_after(tokens: torch.Tensor, past=None):
        return model(input_ids=tokens, past_key_values=past, use_cache=True).past_key_values

    with torch.no_grad():
        import copy

        c300 = cache_after(ids)
        c330 = cache_after(torch.arange(30)[None] + 1000, copy.deepcopy(c300))
        return {"prefill_300": median_ms(lambda: model(input_ids=ids, use_cache=True)),
                "chunk_30_on_300": median_ms(lambda: model(input_ids=torch.arange(30)[None] * 100,
                                                           past_key_values=copy.deepcopy(c300), use_cache=True)),
                "decode_on_330": median_ms(lambda: model(input_ids=torch.tensor([[5]]),
                                                         past_key_values=copy.deepcopy(c330), use_cache=True))}


def main() -> None:
    os.sched_setaffinity(0, sorted(os.sched_getaffinity(0))[:2])
    argv = sys.argv[1:]
    hf = None
    if "--hf" in argv:
        i = argv.index("--hf")
        hf, argv = Path(argv[i + 1]), argv[:i] + argv[i + 2:]
    bundle, peers = Path(argv[0]), [Path(p) for p in argv[1:]]
    report = {"ours": ours(bundle)}
    if hf is not None:
        report["transformers_eager"] = hf_eager(hf)
        report["ratio_vs_transformers"] = {k: round(report["ours"][k] / report["transformers_eager"][k], 3)
                                           for k in report["transformers_eager"]}
    for p in peers:
        report[f"genai:{p.name}"] = genai(p)
    for p in peers:
        g, o = report[f"genai:{p.name}"], report["ours"]
        report[f"ratio_vs_{p.name}"] = {k: round(o[k] / g[k], 3) for k in ("prefill_300", "chunk_30_on_300", "decode_on_330")}
    print(json.dumps(report, indent=1))


if __name__ == "__main__":
    main()
