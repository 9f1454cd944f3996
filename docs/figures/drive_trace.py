"""A closed-loop route plan by plan: the speed, the target speed SimLingo's controller reads from each plan, the
lateral offset and the instruction in force. docs/drive.md's findings quote it.

    .venv/bin/python docs/figures/drive_trace.py WORLD_SEED [FROM_S] [TO_S]

The shipped default, C2F int8, at a fixed 0 ms (the same on every machine); a world seed as sim.world.sample_world
takes it (linkvla-drive's route i of --seed 0 is 2,000,000 + i).
"""

import sys

from linkvla.runtime import Engine
from linkvla.runtime.cache import default_bundle
from linkvla.sim.controller import Controller
from linkvla.sim.drive import drive
from linkvla.sim.latency import Latency
from linkvla.sim.planners import ModelPlanner
from linkvla.sim.world import sample_world

if __name__ == "__main__":
    seed = int(sys.argv[1])
    lo, hi = (float(a) for a in (sys.argv[2:4] if len(sys.argv) > 3 else (0.0, 10.0)))
    world = sample_world(seed)
    trace = drive(world, ModelPlanner(Engine.load(default_bundle())), Latency("fixed", 0.0), record=True)
    print(f"route {seed}: cruise {world.cruise} m/s, {trace.end} after {trace.t[-1]:.1f} s")
    for t, _, wp, said in trace.frames:
        if lo <= t <= hi:
            k = min(int(round(t / 0.05)), len(trace.v) - 1)
            print(f"t {t:5.1f} s  v {trace.v[k]:5.2f} m/s  target {Controller.target_speed(wp.speed):5.2f} m/s  "
                  f"d {trace.d[k]:5.2f} m  {said or ''}")
