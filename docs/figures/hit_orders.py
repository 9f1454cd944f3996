"""What the planner was told before it hit a car: the routes of a linkvla-drive report whose model collided with a
car, re-driven in process at a fixed 0 ms (the same on every machine), with the instructions in force in the 3 s
before the first such collision; docs/notebook/2026-12-22-closed-loop-recipes.md quotes the report.

    .venv/bin/python docs/figures/hit_orders.py DRIVE_REPORT.json BUNDLE --json docs/reports/drive/hit-orders.json

A route re-driven at 0 ms need not hit the car again (the report's latency was measured): those count apart.
"""

from __future__ import annotations

import argparse
import json
import sys
from pathlib import Path

from linkvla.profiling.report import header
from linkvla.runtime import Engine
from linkvla.sim.drive import drive
from linkvla.sim.language import family_of
from linkvla.sim.latency import Latency
from linkvla.sim.planners import ModelPlanner
from linkvla.sim.world import sample_world

BEFORE_S = 3.0


class Told:
    """A ModelPlanner that keeps (time, instruction) of every plan it makes."""

    def __init__(self, planner: ModelPlanner) -> None:
        self.planner, self.name, self.sees = planner, planner.name, True
        self.said: list[tuple[float, str | None]] = []

    def __call__(self, obs):
        self.said.append((obs.t, obs.instruction))
        return self.planner(obs)


def main(argv: list[str] | None = None) -> int:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("report", type=Path)
    ap.add_argument("bundle", type=Path)
    ap.add_argument("--json", type=Path)
    args = ap.parse_args(argv)
    report = json.loads(args.report.read_text())
    model = next(k for k in report["routes"] if k not in ("expert", "lane keeping"))
    seeds = [r["seed"] for r in report["routes"][model] if r["infractions"]["collision_vehicle"]]
    engine = Engine.load(args.bundle, threads=2)
    routes = []
    for seed in seeds:
        world, told = sample_world(seed), Told(ModelPlanner(engine))
        drive(world, told, Latency("fixed", 0.0))
        hits = [e.t for e in world.events if e.kind == "collision_vehicle"]
        said = sorted({family_of(text) or "none" if text else "none" for t, text in told.said
                       if hits and hits[0] - BEFORE_S <= t <= hits[0]})
        routes.append({"seed": seed, "hit_at_s": round(hits[0], 1) if hits else None, "told": said})
        print(seed, routes[-1]["hit_at_s"], said)
    hit = [r for r in routes if r["hit_at_s"] is not None]
    told = sum(any(f != "none" for f in r["told"]) for r in hit)
    print(f"{len(hit)} of {len(routes)} routes hit a car again at 0 ms; {told} of them with an order in force "
          f"in the {BEFORE_S:g} s before")
    if args.json:
        args.json.write_text(json.dumps({**header(["hit_orders.py", *(sys.argv[1:] if argv is None else argv)]),
                                         "before_s": BEFORE_S, "routes": routes, "hit_again": len(hit),
                                         "with_an_order": told}, indent=2) + "\n")
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
