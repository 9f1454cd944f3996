"""linkvla-demo: the main job on the embedded default model.

Plans with the default model's shipped int8 bundle: draws three held-out scenes of the synthetic world
it was trained on (linkvla.sim; docs/model-card.md), plans on each with the C2F plan under an instruction,
says whether the plan follows it (the Action Dreaming criterion), captions the plan back through the
action-understanding path, prints the waypoints and writes overlay pictures into ./demo-output/.
"""

from __future__ import annotations

import argparse
import json
from pathlib import Path

import cv2
import numpy as np
from linkvla.runtime.bundle_cache import default_bundle
from linkvla.runtime.engine import Engine
from linkvla.runtime.overlay import draw
from linkvla.sim.language import instruction
from linkvla.sim.metrics import success
from linkvla.sim.render import render
from linkvla.sim.scene import Trajectory
from linkvla.sim.seeds import demo_scenes

DEMO_MODES = ("lane_change", "stop", "objects")


def main(argv: list[str] | None = None) -> int:
    parser = argparse.ArgumentParser(prog="linkvla-demo", description=__doc__.splitlines()[0])
    parser.add_argument("--out", type=Path, default=Path("demo-output"), help="where to write the overlay PNGs")
    args = parser.parse_args(argv)
    bundle = default_bundle()
    engine = Engine.load(bundle)
    args.out.mkdir(parents=True, exist_ok=True)
    print(f"bundle: {bundle} ({engine.bundle.manifest['quantization']['recipe']}, "
          f"{engine.bundle.manifest['parameters']:,} parameters)")
    for scene in demo_scenes(DEMO_MODES):
        mode = scene.mode
        frame, said = render(scene), instruction(scene)
        plan = engine.plan(frame, speed=scene.speed, target=scene.targets, instruction=said)
        followed = success(scene, Trajectory(plan.path, plan.speed))
        caption = engine.explain(frame, speed=scene.speed, target=scene.targets, path=plan.path,
                                 speed_waypoints=plan.speed).text
        out = args.out / f"{mode}.png"
        cv2.imwrite(str(out), draw(frame, plan, engine.bundle.image["camera"]))
        print(f"\n{mode}: speed {scene.speed:.1f} m/s, instruction {said!r}")
        print("  path (m):  " + " ".join(f"({x:.1f},{y:+.1f})" for x, y in plan.path[[0, 4, 9, 19]]))
        print("  speed (m): " + " ".join(f"({x:.1f},{y:+.1f})" for x, y in plan.speed[[0, 4, 9]]))
        print(f"  follows the instruction: {'yes' if followed else 'no'}; the model reads its plan back as {caption!r}")
        print(f"  desired speed {plan.controls.desired_speed:.1f} m/s, heading {np.degrees(plan.controls.heading):+.1f} deg, "
              f"valid={plan.valid} ({plan.reason})")
        print("  ms: " + json.dumps({k: round(v, 1) for k, v in plan.timings_ms.items()}))
        print(f"  overlay: {out}")
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
