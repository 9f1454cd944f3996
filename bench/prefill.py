"""Prefill in one call against causal chunks, on the same bundle in one process, rounds interleaved.

    linkvla-bench prefill [BUNDLE] [--chunks 288 256 187] [--runs 6]

Default bundle: the cached internvl2-1b int8 (exported once). Rows (medians over --runs rounds after one
warm-up round; each round runs every setting once, so a drifting machine slows them alike):
  prefill alone   Phases.prefill of the bundle's golden prompt (its image rows spliced in), one call and
                  each --chunks size; with the golden logits' correlation with PyTorch for each
  in the frame    Engine.plan (C2F) with the vision graph on each backend given in --backends, one call
                  against the runtime's default chunk
"""

from __future__ import annotations

import argparse
import statistics
import time
from pathlib import Path

import numpy as np
from linkvla.export.bundle import load_golden
from linkvla.profiling.report import Table
from linkvla.runtime import Engine
from linkvla.runtime.bundle import Bundle
from linkvla.runtime.phases import DEFAULT_PREFILL_CHUNK, Phases
from linkvla.sim.render import road_frame

from .common import progress

NAME = "prefill"
HELP = "prefill in one call against causal chunks, alone and in the frame"
RUNS = 6
FRAME = {"speed": 6.0, "target": (30.0, -2.0), "instruction": "go faster"}


def _label(chunk: int | None) -> str:
    return "one call" if chunk is None else f"{chunk}-token chunks"


def prefill_alone(bundle: Bundle, chunks: list[int | None], rounds: int, threads: int) -> dict:
    case = load_golden(bundle.path / "golden.npz")[0]
    ph = Phases(bundle, threads=threads)
    image = ph.encode_image(case["pixel_values"])
    times: dict[int | None, list[float]] = {c: [] for c in chunks}
    r: dict[int | None, float] = {}
    for i in progress(range(rounds + 1), "prefill: alone"):
        for c in chunks:
            ph.prefill_chunk = c
            t0 = time.perf_counter()
            goal, last, _ = ph.prefill(case["input_ids"], image, case["image_positions"], 0, ph.empty_cache())
            if i:
                times[c].append((time.perf_counter() - t0) * 1e3)
            r[c] = min([float(np.corrcoef(last, case["last_logits"])[0, 1])]
                       + [float(np.corrcoef(goal[k], case["goal_logits"][k])[0, 1]) for k in range(2)])
    one = statistics.median(times[None])
    return {"prompt_tokens": len(case["input_ids"]),
            "rows": {_label(c): {"ms": round(statistics.median(v), 1), "vs_one_call": round(statistics.median(v) / one, 3),
                                 "golden_min_logit_r": round(r[c], 5)} for c, v in times.items()}}


def in_frame(bundle_dir: Path, backend: str, rounds: int, threads: int) -> dict:
    engine = Engine.load(bundle_dir, threads=threads, verify=False, vision_backend=backend)
    frame = road_frame(0.002)
    settings = (None, DEFAULT_PREFILL_CHUNK)
    samples: dict[int | None, dict[str, list[float]]] = {c: {} for c in settings}
    for i in progress(range(rounds + 1), f"prefill: in the frame, {backend}"):
        for c in settings:
            engine.phases.prefill_chunk = c
            plan = engine.plan(frame, **FRAME)
            if i:
                for k in ("encode_image", "prefill", "refine", "total"):
                    samples[c].setdefault(k, []).append(plan.timings_ms[k])
    rows = {_label(c): {k: round(statistics.median(v), 1) for k, v in s.items()} for c, s in samples.items()}
    return {"backends": engine.phases.backends, "rows": rows}


def add_arguments(p: argparse.ArgumentParser) -> None:
    p.add_argument("bundle", nargs="?", type=Path, help="a bundle (default: the cached internvl2-1b int8)")
    p.add_argument("--chunks", type=int, nargs="*", default=[DEFAULT_PREFILL_CHUNK, 256, 187])
    p.add_argument("--backends", nargs="*", default=["onnxruntime", "openvino"])


def run(args: argparse.Namespace) -> dict:
    if args.bundle is None:
        from linkvla.export.cache_export import ensure_default_bundle

        args.bundle = ensure_default_bundle("int8", "internvl2-1b")
    bundle = Bundle.open(args.bundle, verify=False)
    return {"bundle": str(args.bundle),
            "prefill_alone": prefill_alone(bundle, [None, *args.chunks], args.runs, args.threads),
            "in_frame": {b: in_frame(args.bundle, b, args.runs, args.threads) for b in args.backends}}


def table(results: dict) -> Table:
    alone = results["prefill_alone"]
    rows = [(f"prefill alone ({alone['prompt_tokens']} tokens), {name}", r["ms"], r["vs_one_call"], r["golden_min_logit_r"])
            for name, r in alone["rows"].items()]
    for backend, f in results["in_frame"].items():
        one = f["rows"][_label(None)]
        rows += [(f"in the frame, vision on {backend}, prefill in {name} (total {r['total']:.0f} ms)", r["prefill"],
                  round(r["prefill"] / one["prefill"], 3), "")
                 for name, r in f["rows"].items()]
    return Table(("setting", "ms", "vs one call", "golden logit r (min)"), tuple(rows))
