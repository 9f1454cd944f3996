"""The GIF of docs/drive.md and the README: the shipped default driving one closed-loop route.

    .venv/bin/python docs/figures/drive_route.py [ROUTE_SEED]      # default: the first route of linkvla-drive --seed 0

The default C2F int8 bundle at a fixed 0 ms (so the picture is the same on every machine), the first 20 s
of the route, every third plan, 320 px wide. Writes docs/figures/drive-route.gif.
"""

import sys
from pathlib import Path

from linkvla.runtime import Engine
from linkvla.runtime.bundle_cache import default_bundle
from linkvla.sim.drive import drive
from linkvla.sim.latency import Latency
from linkvla.sim.planners import ModelPlanner
from linkvla.sim.seeds import ROUTE_SEED
from linkvla.sim.video import write_video
from linkvla.sim.world import sample_world

OUT = Path(__file__).with_name("drive-route.gif")

if __name__ == "__main__":
    seed = int(sys.argv[1]) if len(sys.argv) > 1 else ROUTE_SEED
    world = sample_world(seed)
    trace = drive(world, ModelPlanner(Engine.load(default_bundle())), Latency("fixed", 0.0), record=True)
    write_video(OUT, world, trace, every=3, width=320, seconds=20.0)
    print(f"wrote {OUT} (route {seed}: {trace.end} after {trace.t[-1]:.0f} s)")
