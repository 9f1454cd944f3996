"""C2F against AR on one bundle, and the runtime against PyTorch eager on the same weights, per phase.

    linkvla-bench plans                         # the embedded default (tiny)
    linkvla-bench plans --model internvl2-1b    # real size, random weights (exported into the cache once)

Rows: the whole plan and the action part alone (C2F: interpolation, the refinement pass and token decoding;
AR: the token-by-token decode), with the paper's GPU ratio beside (48 ms against 361 ms, docs/facts.md); then
SimLingo's MLP heads on the same backbone (an int8 bundle of the model with random weights, "simlingo-" +
the model): its action part is the answer SimLingo's checkpoint gives without commentary, "Waypoints:" and
<|im_end|>, one decode step a token, then the driving queries (the paper's 34 ms beside); then the vision
encoder, prefill and the C2F plan of the runtime (int8 bundle, onnxruntime) against the reference model in
PyTorch eager (float32, the bundle's source weights), both on the same threads. Needs torch.
"""

from __future__ import annotations

import argparse
import statistics

import numpy as np
from linkvla.profiling.report import Table
from linkvla.profiling.roofline import median_ms

from .common import progress

NAME = "plans"
HELP = "C2F against AR, and the runtime against PyTorch eager, per phase"
RUNS = 30
FRAME = {"speed": 6.0, "target": (30.0, -2.0), "instruction": "go faster"}
PAPER_C2F_MS, PAPER_AR_MS, PAPER_MLP_MS = 48.0, 361.0, 34.0  # the paper's latency table (docs/facts.md)
# SimLingo's two route targets for FRAME's target: one halfway, then the target
SIMLINGO_TARGETS = ((FRAME["target"][0] / 2, FRAME["target"][1] / 2), FRAME["target"])
SIMLINGO_ANSWER = "Waypoints:"  # its answer without commentary (docs/facts.md, "SimLingo's model")


def add_arguments(p: argparse.ArgumentParser) -> None:
    p.add_argument("--model", default="default", help="'default' or a preset with random weights (internvl2-1b)")


def _source_model(model: str):
    if model == "default":
        from linkvla.export.default_model import default_model

        return default_model()[0]
    from linkvla.export import LinkVLA, init_weights, preset

    return init_weights(LinkVLA(preset(model)), seed=0).eval()


def torch_phases(model, pixels: np.ndarray, prompt, runs: int) -> dict:
    import torch
    from linkvla.export.generate import generate_c2f, prefill

    px = torch.from_numpy(pixels)
    with torch.no_grad():
        vision = median_ms(lambda: model.vision(px), runs)
        pre = median_ms(lambda: prefill(model, px, prompt), runs)
        total = median_ms(lambda: generate_c2f(model, px, prompt), runs)
    return {"encode_image": vision, "prefill_incl_vision": pre, "c2f_plan": total}


def run(args: argparse.Namespace) -> dict:
    import torch
    from linkvla.core.prompt import build_prompt
    from linkvla.export.cache_export import ensure_default_bundle
    from linkvla.runtime import Engine
    from linkvla.runtime.preprocess import preprocess
    from linkvla.sim.render import road_frame

    torch.set_num_threads(args.threads)
    engine = Engine.load(ensure_default_bundle("int8", args.model), threads=args.threads)
    frame = road_frame(0.002)
    c2f = [engine.plan(frame, **FRAME) for _ in progress(range(args.runs + 2), "plans: C2F")][2:]
    ar = [engine.plan(frame, plan="ar", **FRAME) for _ in progress(range(args.runs + 2), "plans: AR")][2:]

    def med(plans, key):
        return statistics.median(p.timings_ms[key] for p in plans)

    action = statistics.median(p.timings_ms["interpolate"] + p.timings_ms["refine"] + p.timings_ms["decode_tokens"]
                               for p in c2f)
    out = {"c2f_vs_ar": {"c2f_total_ms": round(med(c2f, "total"), 2), "ar_total_ms": round(med(ar, "total"), 2),
                         "c2f_action_ms": round(action, 2), "ar_decode_ms": round(med(ar, "decode"), 2)}}
    model = _source_model(args.model)
    pixels = preprocess(frame, engine.image_spec)
    prompt = build_prompt(engine.tokenizer, engine.layout, engine.codebook, n_image_tokens=engine.n_image_tokens,
                          speed=FRAME["speed"], target=np.array([FRAME["target"]]), instruction=FRAME["instruction"],
                          template=engine.template)
    eager = torch_phases(model, pixels, prompt, max(3, min(args.runs, 10)))
    ours = {"encode_image": med(c2f, "encode_image"),
            "prefill_incl_vision": med(c2f, "encode_image") + med(c2f, "prefill"), "c2f_plan": med(c2f, "total")}
    out["runtime_vs_torch_eager"] = {k: {"runtime_ms": round(ours[k], 2), "torch_ms": round(eager[k], 2)} for k in ours}
    out["prompt_tokens"] = len(prompt.ids)
    out["mlp_heads"] = mlp_heads(args, frame)
    return out


def mlp_heads(args: argparse.Namespace, frame: np.ndarray) -> dict:
    """SimLingo's plan on its int8 bundle, phase by phase, with its checkpoint's answer (random weights would
    answer with 100 tokens of noise)."""
    from linkvla.core.simlingo_prompt import build_simlingo_prompt
    from linkvla.export.cache_export import ensure_default_bundle
    from linkvla.runtime import Engine
    from linkvla.runtime.phases import Timer
    from linkvla.runtime.preprocess import preprocess

    engine = Engine.load(ensure_default_bundle("int8", f"simlingo-{'tiny' if args.model == 'default' else args.model}"),
                         threads=args.threads)
    phases = engine.phases
    answer = [*engine.tokenizer.encode(SIMLINGO_ANSWER, add_special_tokens=False).ids, engine.special.im_end]
    timers = []
    for _ in progress(range(args.runs + 2), "plans: MLP heads"):
        t = Timer()
        with t("preprocess"):
            pixels = preprocess(frame, engine.image_spec)
        with t("prompt"):
            prompt = build_simlingo_prompt(engine.tokenizer, engine.template, n_image_tokens=engine.n_image_tokens,
                                           speed=FRAME["speed"], target=SIMLINGO_TARGETS)
        with t("encode_image"):
            image = phases.encode_image(pixels)
        with t("prefill"):
            _, cache = phases.language(prompt.ids, 0, phases.empty_cache(), image, prompt.image_positions,
                                       prompt.target_points, prompt.target_positions)
        with t("answer"):
            for i, token in enumerate(answer):
                _, cache = phases.language(np.array([token]), len(prompt.ids) + i, cache)
        with t("drive"):
            phases.drive(len(prompt.ids) + len(answer), cache)
        timers.append(t.with_total())
    timers = timers[2:]
    return {"total_ms": round(statistics.median(t["total"] for t in timers), 2),
            "action_ms": round(statistics.median(t["answer"] + t["drive"] for t in timers), 2),
            "answer_tokens": len(answer), "prompt_tokens": len(prompt.ids)}


def table(results: dict) -> Table:
    c = results["c2f_vs_ar"]
    rows = [("whole plan, C2F / AR", c["c2f_total_ms"], c["ar_total_ms"], round(c["c2f_total_ms"] / c["ar_total_ms"], 3), ""),
            ("action part, C2F / AR decode", c["c2f_action_ms"], c["ar_decode_ms"],
             round(c["c2f_action_ms"] / c["ar_decode_ms"], 3), round(PAPER_C2F_MS / PAPER_AR_MS, 3))]
    if "mlp_heads" in results:  # reports from before the MLP head have no such rows
        m = results["mlp_heads"]
        rows += [("whole plan, MLP heads / C2F", m["total_ms"], c["c2f_total_ms"], round(m["total_ms"] / c["c2f_total_ms"], 3), ""),
                 ("action part, MLP heads / C2F", m["action_ms"], c["c2f_action_ms"], round(m["action_ms"] / c["c2f_action_ms"], 3),
                  round(PAPER_MLP_MS / PAPER_C2F_MS, 3)),
                 ("action part, MLP heads / AR decode", m["action_ms"], c["ar_decode_ms"],
                  round(m["action_ms"] / c["ar_decode_ms"], 3), round(PAPER_MLP_MS / PAPER_AR_MS, 3))]
    rows += [(f"{phase}, runtime / PyTorch eager", r["runtime_ms"], r["torch_ms"], round(r["runtime_ms"] / r["torch_ms"], 3), "")
             for phase, r in results["runtime_vs_torch_eager"].items()]
    return Table(("measure", "ms", "against, ms", "ratio", "paper (GPU)"), tuple(rows))
