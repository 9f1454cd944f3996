"""Does a bundle's plan keep the speed its prompt states? Open loop, on the held-out scenes and on the closed-loop
world's own views; docs/notebook/2026-12-22-closed-loop-recipes.md quotes the report.

    .venv/bin/python docs/figures/speed_bias.py [BUNDLE ...] --json docs/reports/drive/speed-bias.json

The speed read is SimLingo's target speed, 2 |wp0 - wp2| (sim.controller.Controller.target_speed), against the
speed the careful driver of the default's recipe plans there (it keeps the speed): the held-out "none" scenes
without a lead car or stop line, and linkvla-drive's routes of --seed 0 with the other cars taken off, the ego on
its start lane's centre at 0, 40, 80 and 120 m, told 4 and then 8 m/s. Below the controller's brake line, 1 / 1.1 of
the speed (-9 %), SimLingo's controller brakes in full. The same scenes and views told 0 m/s: the share of plans
the controller would drive off on (a target speed of at least 0.4 m/s).
"""

from __future__ import annotations

import argparse
import datetime
import json
import sys
from pathlib import Path

import numpy as np
from linkvla.profiling.report import cpu
from linkvla.runtime import Engine
from linkvla.runtime.bundle_cache import default_bundle
from linkvla.sim.controller import Controller
from linkvla.sim.render import draw, render
from linkvla.sim.seeds import held_out
from linkvla.sim.world import Pose, sample_world

WORLD_SEED0 = 2_000_000  # linkvla-drive's route i of --seed 0
BRAKE_LINE = 1.0 / 1.1 - 1.0
DRIVE_OFF = 0.4  # m/s: below it SimLingo's controller brakes (sim/controller.py)


def _summary(errors: list[float]) -> dict:
    e = np.asarray(errors)
    return {"n": len(e), "bias_pct": round(100 * float(e.mean()), 2), "sd_pct": round(100 * float(e.std()), 2),
            "below_brake_line_pct": round(100 * float((e < BRAKE_LINE).mean()), 1)}


def scene_errors(engine: Engine, per_mode: int) -> tuple[dict[str, list[float]], list[bool]]:
    """Relative target-speed error on held-out scenes without a hazard, by the stated speed (below / above 5 m/s),
    and whether the same frame told 0 m/s gives a plan the controller would drive off on."""
    out: dict[str, list[float]] = {"scenes, under 5 m/s": [], "scenes, 5 m/s and over": []}
    off: list[bool] = []
    for s in held_out(per_mode, ("none",)):
        if s.lead is not None or s.stop_line is not None:
            continue
        frame = render(s)
        off.append(Controller.target_speed(engine.plan(frame, speed=0.0, target=s.targets).speed) >= DRIVE_OFF)
        p = engine.plan(frame, speed=s.speed, target=s.targets)
        want = Controller.target_speed(s.truth.speed)
        out["scenes, under 5 m/s" if s.speed < 5.0 else "scenes, 5 m/s and over"].append(
            Controller.target_speed(p.speed) / want - 1.0)
    return out, off


def world_errors(engine: Engine, routes: int) -> tuple[dict[str, list[float]], list[bool]]:
    """Relative target-speed errors on the world's views told 4 and 8 m/s, and whether each view told 0 m/s
    gives a plan the controller would drive off on (a target speed of at least its 0.4 m/s brake bound)."""
    out: dict[str, list[float]] = {"world views, told 4 m/s": [], "world views, told 8 m/s": []}
    off: list[bool] = []
    for seed in range(WORLD_SEED0, WORLD_SEED0 + routes):
        w = sample_world(seed)
        w.cars = []  # a free road: the careful driver keeps its speed
        d = w.route.lane_centre(w.start_lane)
        for s in (0.0, 40.0, 80.0, 120.0):
            (p,), (th,) = w.route.at([s], d)
            pose = Pose(p[0], p[1], th)
            frame, target = draw(w.view(pose, s, 0)), w.inputs(pose, s)["target"]
            for v in (0.0, 4.0, 8.0):
                plan = engine.plan(frame, speed=v, target=target)
                if v == 0.0:
                    off.append(Controller.target_speed(plan.speed) >= DRIVE_OFF)
                else:
                    out[f"world views, told {v:g} m/s"].append(Controller.target_speed(plan.speed) / v - 1.0)
    return out, off


def main(argv: list[str] | None = None) -> int:
    ap = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    ap.add_argument("bundles", nargs="*", type=Path, help="bundle directories (default: the shipped default)")
    ap.add_argument("--per-mode", type=int, default=500, help="held-out 'none' scenes to draw (default 500)")
    ap.add_argument("--routes", type=int, default=40, help="routes whose views are planned (default 40)")
    ap.add_argument("--json", type=Path, help="write the report here")
    args = ap.parse_args(argv)
    results = {}
    for path in args.bundles or [default_bundle()]:
        engine = Engine.load(path)
        scenes, scenes_off = scene_errors(engine, args.per_mode)
        world, world_off = world_errors(engine, args.routes)
        results[Path(path).name] = {k: _summary(v) for k, v in {**scenes, **world}.items()}
        for views, off in (("scenes, told 0 m/s", scenes_off), ("world views, told 0 m/s", world_off)):
            results[Path(path).name][views] = {"n": len(off), "drive_off_pct": round(100 * sum(off) / len(off), 1)}
        for k, v in results[Path(path).name].items():
            print(f"{Path(path).name}: {k}: {v}")
    if args.json:
        args.json.write_text(json.dumps({
            "command": ["docs/figures/speed_bias.py", *(argv if argv is not None else sys.argv[1:])],
            "date": datetime.datetime.now(datetime.timezone.utc).isoformat(timespec="seconds"), "cpu": cpu(),
            "results": results}, indent=2) + "\n")
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
