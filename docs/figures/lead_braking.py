"""Does a bundle brake for a car ahead in the closed-loop world's own frames? Open loop, on views the noisy expert
(sim/world_views.py) keeps on linkvla-drive's routes of --seed 9 (held out from training and from --seed 0's
judged routes); docs/notebook/2026-12-22-closed-loop-recipes.md quotes the report.

    .venv/bin/python docs/figures/lead_braking.py [BUNDLE ...] --json docs/reports/eval/lead-braking.json

A view counts when a car's centre is within 30 m ahead in the ego's lane, no instruction is in force, the ego
drives faster than 3 m/s, and the view's label slows by more than 1 m/s over its 2.5 s (the car's own speed, which
the frame does not show, decides whether the expert brakes). A plan brakes when its end speed (the last 0.25 s)
is 0.5 m/s or more below the stated speed.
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
from linkvla.sim.drive import drive
from linkvla.sim.latency import Latency
from linkvla.sim.metrics import speeds
from linkvla.sim.render import draw
from linkvla.sim.seeds import route_seeds
from linkvla.sim.world import sample_world
from linkvla.sim.world_views import NoisyExpert

FIRST_SEED = route_seeds(9, 1)[0]  # linkvla-drive --seed 9
P_VIEW = 0.15  # more views per route than training keeps: only a few frames have a car close ahead


class CarAhead(NoisyExpert):
    """Keeps, with each view, whether a car's centre is within 30 m ahead in the ego's lane."""

    def __init__(self, rng: np.random.Generator) -> None:
        super().__init__(rng, lambda points: True, p_view=P_VIEW)
        self.car_ahead: list[bool] = []

    def __call__(self, obs):
        n = len(self.views)
        out = super().__call__(obs)
        if len(self.views) > n:
            self.car_ahead.append(any(0.0 < c.s - obs.s < 30.0 and abs(c.d - obs.d) < 1.5 for c in obs.world.cars))
        return out


def braking_views(n: int) -> list:
    """The first n views that count (the module docstring), route after route from FIRST_SEED."""
    views, seed = [], FIRST_SEED
    while len(views) < n:
        world = sample_world(seed)
        if world.cars:
            planner = CarAhead(np.random.default_rng(seed))
            drive(world, planner, Latency("fixed", 0.0))
            views += [v for v, ahead in zip(planner.views, planner.car_ahead, strict=True)
                      if ahead and v.instruction is None and v.speed > 3.0 and speeds(v.truth.speed)[-1] < v.speed - 1.0]
        seed += 1
    return views[:n]


def main(argv: list[str] | None = None) -> int:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("bundles", nargs="*", type=Path)
    ap.add_argument("--views", type=int, default=120)
    ap.add_argument("--json", type=Path)
    args = ap.parse_args(argv)
    t0 = time.perf_counter()
    views = braking_views(args.views)
    results = {}
    for path in args.bundles or [default_bundle()]:
        engine = Engine.load(path, threads=2)
        brakes, error = [], []
        for v in views:
            p = engine.plan(draw(v.view), speed=v.speed, target=v.targets, plan="c2f")
            end = speeds(p.speed)[-1]
            brakes.append(end <= v.speed - 0.5)
            error.append(end - speeds(v.truth.speed)[-1])
        results[path.name] = {"views": len(views), "brakes_pct": round(100.0 * float(np.mean(brakes)), 1),
                              "end_speed_error_mps": round(float(np.mean(error)), 2)}
        print(f"{path.name}: brakes in {results[path.name]['brakes_pct']} % of {len(views)} views, end speed "
              f"{results[path.name]['end_speed_error_mps']:+.2f} m/s against the label's")
    if args.json:
        args.json.write_text(json.dumps({**header(["lead_braking.py", *(sys.argv[1:] if argv is None else argv)]),
                                         "seconds": round(time.perf_counter() - t0, 1), "first_world_seed": FIRST_SEED,
                                         "results": results}, indent=2) + "\n")
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
