"""Prefill in one call against causal chunks, on the same bundle in one process, rounds interleaved.

    .venv/bin/python profiles/bench_prefill_chunks.py [BUNDLE] [--chunks 288 256 187] [--rounds 6]

Default bundle: the cached internvl2-1b int8. Rows (2 pinned cores, 2 threads, medians over the rounds
after one warm-up round; each round runs every setting once, so a drifting machine slows them alike):
  prefill alone   Phases.prefill of the bundle's golden prompt (its image rows spliced in), one call and
                  each --chunks size; with the golden logits' correlation with PyTorch for each
  in the frame    Engine.plan (C2F) with the vision graph on each backend given in --backends, one call
                  against the runtime's default chunk
Prints a JSON report; docs/performance.md quotes it.
"""

from __future__ import annotations

import argparse
import json
import statistics
import time
from pathlib import Path

import numpy as np
from linkvla.export.bundle import load_golden
from linkvla.runtime import Engine
from linkvla.runtime.bundle import Bundle
from linkvla.runtime.phases import DEFAULT_PREFILL_CHUNK, Phases
from linkvla.runtime.profile_run import restrict_cores
from linkvla.sim.render import road_frame

FRAME = {"speed": 6.0, "target": (30.0, -2.0), "instruction": "go faster"}


def _label(chunk: int | None) -> str:
    return "one call" if chunk is None else f"{chunk}-token chunks"


def prefill_alone(bundle: Bundle, chunks: list[int | None], rounds: int, threads: int) -> dict:
    case = load_golden(bundle.path / "golden.npz")[0]
    ph = Phases(bundle, threads=threads)
    image = ph.encode_image(case["pixel_values"])
    times: dict[int | None, list[float]] = {c: [] for c in chunks}
    r: dict[int | None, float] = {}
    for i in range(rounds + 1):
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
    for i in range(rounds + 1):
        for c in settings:
            engine.phases.prefill_chunk = c
            plan = engine.plan(frame, **FRAME)
            if i:
                for k in ("encode_image", "prefill", "refine", "total"):
                    samples[c].setdefault(k, []).append(plan.timings_ms[k])
    rows = {_label(c): {k: round(statistics.median(v), 1) for k, v in s.items()} for c, s in samples.items()}
    rows["prefill_ratio"] = round(rows[_label(DEFAULT_PREFILL_CHUNK)]["prefill"] / rows[_label(None)]["prefill"], 3)
    return {"backends": engine.phases.backends, "rows": rows}


def main() -> None:
    p = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    p.add_argument("bundle", nargs="?", type=Path, help="a real-size bundle (default: the cached internvl2-1b int8)")
    p.add_argument("--chunks", type=int, nargs="*", default=[DEFAULT_PREFILL_CHUNK, 256, 187])
    p.add_argument("--rounds", type=int, default=6)
    p.add_argument("--threads", type=int, default=2)
    p.add_argument("--backends", nargs="*", default=["onnxruntime", "openvino"])
    args = p.parse_args()
    restrict_cores(args.threads)
    if args.bundle is None:
        from linkvla.export.default import ensure_default_bundle

        args.bundle = ensure_default_bundle("int8", "internvl2-1b")
    bundle = Bundle.open(args.bundle, verify=False)
    report = {"bundle": str(args.bundle), "threads": args.threads, "rounds": args.rounds,
              "prefill_alone": prefill_alone(bundle, [None, *args.chunks], args.rounds, args.threads),
              "in_frame": {b: in_frame(args.bundle, b, args.rounds, args.threads) for b in args.backends}}
    print(json.dumps(report, indent=1))


if __name__ == "__main__":
    main()
