"""linkvla-eval: instruction following on held-out synthetic scenes, through the onnxruntime runtime.

    linkvla-eval BUNDLE [BUNDLE ...]                 # every bundle x C2F and AR, 50 scenes per mode
    linkvla-eval BUNDLE --per-mode 100 --json eval.json --explain
    linkvla-eval BUNDLE --per-hazard 0               # instruction families only, no scene reaction

Scenes come from the held-out evaluation block of linkvla.sim.seeds (training stays below it). For each Action Dreaming mode the
instruction is a paraphrase drawn per scene; success follows sim.metrics; ADE / FDE (metres) compare the
path and the speed waypoints with the ground truth, over the dream modes and over "none" (the expert).
Scene reaction is its own column, outside the mean: scenes without instruction whose stop line or slow
lead car constant speed would fail (seeds.reaction_scenes), scored by sim.metrics.reaction.
--explain also captions each held-out dreamer trajectory through the understanding path
(Engine.explain) and counts how often the caption names the instruction's family (and, for lane
changes, the side), and what each family's missed captions name instead. Torch-free: it runs where the
runtime runs.
"""

from __future__ import annotations

import argparse
import json
import sys
import time
from pathlib import Path

from linkvla.profiling.report import header
from linkvla.runtime.bundle import BundleError
from linkvla.runtime.engine import PLANS, Engine
from linkvla.runtime.openvino_vision import BACKENDS
from linkvla.sim.evaluate import evaluate, explain_accuracy, table
from linkvla.sim.render import render
from linkvla.sim.seeds import HELD_OUT_SEED, held_out, reaction_scenes


def _parser() -> argparse.ArgumentParser:
    p = argparse.ArgumentParser(prog="linkvla-eval", description=__doc__.splitlines()[0],
                                formatter_class=argparse.RawDescriptionHelpFormatter, epilog=__doc__.split("\n", 2)[2])
    p.add_argument("bundles", nargs="+", type=Path, help="bundle directories (linkvla-export -o)")
    p.add_argument("--per-mode", type=int, default=50, help="held-out scenes per mode (default 50)")
    p.add_argument("--per-hazard", type=int, default=50,
                   help="scenes per scene-reaction hazard, stop line and lead car (default 50; 0: none)")
    p.add_argument("--plans", nargs="+", choices=PLANS, default=list(PLANS), help="plans to run (default: c2f ar)")
    p.add_argument("--explain", action="store_true", help="also score captions of the dreamer trajectories")
    p.add_argument("--json", type=Path, help="write all numbers to this JSON file")
    p.add_argument("--threads", type=int, default=2, help="onnxruntime threads (default 2)")
    p.add_argument("--vision-backend", choices=BACKENDS, default="onnxruntime",
                   help="run the vision graph on onnxruntime (default) or openvino (the openvino extra)")
    return p


def main(argv: list[str] | None = None) -> int:
    args = _parser().parse_args(argv)
    if args.per_mode < 1 or args.per_hazard < 0:
        print("linkvla-eval: --per-mode must be >= 1 and --per-hazard >= 0", file=sys.stderr)
        return 2
    t0 = time.perf_counter()
    try:
        scenes = held_out(args.per_mode)
        hazard_scenes = reaction_scenes(args.per_hazard) if args.per_hazard else []
    except ValueError as e:
        print(f"linkvla-eval: {e}", file=sys.stderr)
        return 2
    frames = [render(s) for s in scenes]
    hazards = (hazard_scenes, [render(s) for s in hazard_scenes])
    results: dict = {}
    for path in args.bundles:
        try:
            engine = Engine.load(path, threads=args.threads, vision_backend=args.vision_backend)
        except BundleError as e:
            print(f"linkvla-eval: {e}", file=sys.stderr)
            return 2
        vision = "" if args.vision_backend == "onnxruntime" else f", vision on {engine.phases.backends['vision']}"
        name = f"{path.name} ({engine.bundle.manifest['quantization']['recipe']}{vision})"
        results[name] = {plan: evaluate(engine, scenes, frames, plan, hazards).summary() for plan in args.plans}
        if args.explain:
            results[name]["explain"] = explain_accuracy(engine, scenes, frames)
        print(f"linkvla-eval: {name} done ({time.perf_counter() - t0:.0f} s)", file=sys.stderr)
    print(table(results))
    for name, plans in results.items():
        if "explain" in plans:
            ex = plans["explain"]
            print(f"\n{name} explain: mean {ex['mean_accuracy']:.1f} % "
                  + ", ".join(f"{m} {v:.0f}" for m, v in ex["accuracy"].items()))
            for mode, called in ex["missed"].items():
                print(f"  {mode} missed as: " + ", ".join(f"{what} {n}" for what, n in called.items()))
    if args.json:
        args.json.write_text(json.dumps({**header(["linkvla-eval", *(sys.argv[1:] if argv is None else argv)]),
                                         "seconds": round(time.perf_counter() - t0, 1),
                                         "per_mode": args.per_mode, "per_hazard": args.per_hazard,
                                         "held_out_seed": HELD_OUT_SEED, "results": results}, indent=2) + "\n")
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
