"""Side-by-side benchmarks, each measured in one run and reported as ratios (these machines drift).

    .venv/bin/python profiles/benchmarks.py                 # the embedded default (tiny)
    .venv/bin/python profiles/benchmarks.py --model internvl2-1b --frames 5

1. roofline probe: onnxruntime float32 and dynamic-int8 GEMM throughput and memory bandwidth, 2 threads
2. C2F against AR on the same bundle (end to end, and the action part alone)
3. the runtime against PyTorch eager (the reference model, same weights, same 2 threads) per phase
Needs the export extra (torch). Prints a JSON report; docs/performance.md quotes it.
"""

from __future__ import annotations

import argparse
import json
import os
import statistics
import tempfile
import time
from pathlib import Path

import numpy as np
import onnx
import onnxruntime as ort
from linkvla.core.prompt import Prompt, build_prompt
from linkvla.export.default import ensure_default_bundle
from linkvla.runtime import Engine
from linkvla.runtime.phases import session_options
from linkvla.runtime.preprocess import preprocess
from linkvla.sim.render import road_frame
from onnx import TensorProto, helper


def median_ms(fn, runs: int, warmup: int = 2) -> float:
    for _ in range(warmup):
        fn()
    times = []
    for _ in range(runs):
        t0 = time.perf_counter()
        fn()
        times.append((time.perf_counter() - t0) * 1e3)
    return statistics.median(times)


def roofline(threads: int, m: int = 512, k: int = 2048, n: int = 2048) -> dict:
    from onnxruntime.quantization import QuantType, quantize_dynamic

    rng = np.random.default_rng(0)
    w = helper.make_tensor("w", TensorProto.FLOAT, [k, n], rng.standard_normal((k, n)).astype(np.float32).ravel())
    graph = helper.make_graph([helper.make_node("MatMul", ["x", "w"], ["y"])], "gemm",
                              [helper.make_tensor_value_info("x", TensorProto.FLOAT, [m, k])],
                              [helper.make_tensor_value_info("y", TensorProto.FLOAT, [m, n])], [w])
    x = rng.standard_normal((m, k)).astype(np.float32)
    out = {}
    with tempfile.TemporaryDirectory() as tmp:
        f32 = Path(tmp) / "f32.onnx"
        onnx.save(helper.make_model(graph, opset_imports=[helper.make_opsetid("", 18)]), str(f32))
        q8 = Path(tmp) / "q8.onnx"
        quantize_dynamic(str(f32), str(q8), weight_type=QuantType.QInt8)
        for name, path in (("fp32", f32), ("int8", q8)):
            s = ort.InferenceSession(str(path), session_options(threads), providers=["CPUExecutionProvider"])
            ms = median_ms(lambda s=s: s.run(None, {"x": x}), runs=20)
            out[f"gemm_{name}_tops"] = round(2 * m * k * n / (ms / 1e3) / 1e12, 3)
    a = np.ones(256 * 2**20 // 4, np.float32)
    b = np.empty_like(a)
    ms = median_ms(lambda: np.copyto(b, a), runs=10)
    out["memory_gb_s"] = round(2 * a.nbytes / (ms / 1e3) / 1e9, 1)  # read + write
    return out


def torch_phases(model, pixels: np.ndarray, prompt: Prompt, runs: int) -> dict:
    import torch
    from linkvla.export.generate import generate_c2f, prefill

    px = torch.from_numpy(pixels)
    with torch.no_grad():
        vision = median_ms(lambda: model.vision(px), runs)
        pre = median_ms(lambda: prefill(model, px, prompt), runs)
        total = median_ms(lambda: generate_c2f(model, px, prompt), runs)
    return {"encode_image": vision, "prefill_incl_vision": pre, "c2f_plan": total}


def main() -> None:
    p = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    p.add_argument("--model", default="default", help="'default' or a preset with random weights (internvl2-1b)")
    p.add_argument("--frames", type=int, default=30)
    p.add_argument("--threads", type=int, default=2)
    args = p.parse_args()
    os.sched_setaffinity(0, sorted(os.sched_getaffinity(0))[: args.threads])
    import torch

    torch.set_num_threads(args.threads)
    report = {"machine_cores": args.threads, "roofline": roofline(args.threads)}
    bundle = ensure_default_bundle("int8", args.model)
    engine = Engine.load(bundle, threads=args.threads)
    frame = road_frame(0.002)
    kw = dict(speed=6.0, target=(30.0, -2.0), instruction="go faster")
    c2f = [engine.plan(frame, **kw) for _ in range(args.frames + 2)][2:]
    ar = [engine.plan(frame, plan="ar", **kw) for _ in range(args.frames + 2)][2:]

    def med(plans, key):
        return statistics.median(p.timings_ms[key] for p in plans)

    action = statistics.median(p.timings_ms["interpolate"] + p.timings_ms["refine"] + p.timings_ms["decode_tokens"] for p in c2f)
    report["c2f_vs_ar"] = {"c2f_total_ms": round(med(c2f, "total"), 2), "ar_total_ms": round(med(ar, "total"), 2),
                           "ratio_total": round(med(c2f, "total") / med(ar, "total"), 3),
                           "c2f_action_ms": round(action, 2), "ar_decode_ms": round(med(ar, "decode"), 2),
                           "ratio_action": round(action / med(ar, "decode"), 3), "paper_gpu_ratio": round(48 / 361, 3)}
    # PyTorch eager on the same weights: the int8 bundle's source model, in float32
    if args.model == "default":
        from linkvla.export.default_checkpoint import default_model

        model = default_model()[0]
    else:
        from linkvla.export import LinkVLA, init_weights, preset

        model = init_weights(LinkVLA(preset(args.model)), seed=0).eval()
    pixels = preprocess(frame, engine.image_spec)
    prompt = build_prompt(engine.tokenizer, engine.layout, engine.codebook, n_image_tokens=engine.n_image_tokens,
                          speed=6.0, target=np.array([[30.0, -2.0]]), instruction="go faster", template=engine.template)
    runs = max(3, min(args.frames, 10))
    eager = torch_phases(model, pixels, prompt, runs)
    ours = {"encode_image": med(c2f, "encode_image"), "prefill_incl_vision": med(c2f, "encode_image") + med(c2f, "prefill"),
            "c2f_plan": med(c2f, "total")}
    report["runtime_vs_torch_eager"] = {k: {"runtime_ms": round(ours[k], 2), "torch_ms": round(eager[k], 2),
                                            "ratio": round(ours[k] / eager[k], 3)} for k in ours}
    print(json.dumps(report, indent=1))


if __name__ == "__main__":
    main()
