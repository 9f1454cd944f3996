"""A closed-loop route plan by plan: the speed, the target speed SimLingo's controller reads from each plan, the
lateral offset and the instruction in force. docs/drive.md's findings quote it.

    .venv/bin/python docs/figures/drive_trace.py WORLD_SEED [FROM_S] [TO_S] [--bundle DIR] [--frame T PNG]

The shipped default (or --bundle), C2F int8, at a fixed 0 ms (the same on every machine); a world seed as
sim.world.sample_world takes it (linkvla-drive's route i of --seed 0 is 2,000,000 + i). --frame writes the camera
frame the plan at T s was made from.
"""

import argparse
from pathlib import Path

import cv2
from linkvla.runtime import Engine
from linkvla.runtime.bundle_cache import default_bundle
from linkvla.sim.controller import Controller
from linkvla.sim.drive import drive
from linkvla.sim.latency import Latency
from linkvla.sim.planners import ModelPlanner
from linkvla.sim.world import sample_world

if __name__ == "__main__":
    ap = argparse.ArgumentParser()
    ap.add_argument("seed", type=int)
    ap.add_argument("lo", type=float, nargs="?", default=0.0)
    ap.add_argument("hi", type=float, nargs="?", default=10.0)
    ap.add_argument("--bundle", type=Path)
    ap.add_argument("--frame", nargs=2, metavar=("T", "PNG"))
    args = ap.parse_args()
    world = sample_world(args.seed)
    engine = Engine.load(args.bundle or default_bundle())
    trace = drive(world, ModelPlanner(engine), Latency("fixed", 0.0), record=True)
    print(f"route {args.seed}: cruise {world.cruise} m/s, {trace.end} after {trace.t[-1]:.1f} s")
    for t, frame, wp, said in trace.frames:
        if args.frame and abs(t - float(args.frame[0])) < 0.05:
            cv2.imwrite(args.frame[1], frame)
        if args.lo <= t <= args.hi:
            k = min(int(round(t / 0.05)), len(trace.v) - 1)
            print(f"t {t:5.1f} s  v {trace.v[k]:5.2f} m/s  target {Controller.target_speed(wp.speed):5.2f} m/s  "
                  f"d {trace.d[k]:5.2f} m  {said or ''}")
