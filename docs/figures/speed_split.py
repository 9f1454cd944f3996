"""Where a bundle misses the speed families open loop: linkvla-eval's held-out slower and target-speed scenes, the
target-speed ones split by whether the named speed lies above or below the car's (the scenes name both, at least
2 m/s away); docs/notebook/2026-12-22-closed-loop-recipes.md quotes the report.

    .venv/bin/python docs/figures/speed_split.py [BUNDLE ...] --json docs/reports/eval/speed-split.json

Success is linkvla-eval's (sim.metrics.success), each scene under the paraphrase linkvla-eval draws for it.
"""

from __future__ import annotations

import argparse
import json
import sys
import time
from pathlib import Path

import numpy as np
from linkvla.profiling.report import header
from linkvla.runtime import Engine
from linkvla.runtime.bundle_cache import default_bundle
from linkvla.sim.language import instruction
from linkvla.sim.metrics import success
from linkvla.sim.render import render
from linkvla.sim.scene import Trajectory
from linkvla.sim.seeds import held_out

GROUPS = ("slower", "target speed, above", "target speed, below")


def _group(scene) -> str:
    if scene.mode == "slower":
        return "slower"
    return "target speed, above" if scene.target_speed > scene.speed else "target speed, below"


def main(argv: list[str] | None = None) -> int:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("bundles", nargs="*", type=Path)
    ap.add_argument("--per-mode", type=int, default=100, help="held-out scenes per family, as linkvla-eval's")
    ap.add_argument("--json", type=Path)
    args = ap.parse_args(argv)
    t0 = time.perf_counter()
    scenes = held_out(args.per_mode, ("slower", "target_speed"))
    frames = [render(s) for s in scenes]
    results = {}
    for path in args.bundles or [default_bundle()]:
        engine = Engine.load(path, threads=2)
        wins: dict[str, list[bool]] = {g: [] for g in GROUPS}
        for scene, frame in zip(scenes, frames, strict=True):
            said = instruction(scene, np.random.default_rng(scene.seed))  # as linkvla-eval says it
            p = engine.plan(frame, speed=scene.speed, target=scene.targets, instruction=said, plan="c2f")
            wins[_group(scene)].append(success(scene, Trajectory(path=p.path, speed=p.speed)))
        results[path.name] = {g: {"n": len(w), "success_pct": round(100.0 * float(np.mean(w)), 1)} for g, w in wins.items()}
        print(f"{path.name}: " + ", ".join(f"{g} {v['success_pct']} % of {v['n']}" for g, v in results[path.name].items()))
    if args.json:
        args.json.write_text(json.dumps({**header(["speed_split.py", *(sys.argv[1:] if argv is None else argv)]),
                                         "seconds": round(time.perf_counter() - t0, 1), "results": results}, indent=2) + "\n")
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
