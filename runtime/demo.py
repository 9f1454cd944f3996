"""linkvla-demo: the main job on the embedded default model.

Exports the default model (int8) once into the cache, draws three held-out scenes of the synthetic world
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
from linkvla.sim.language import instruction
from linkvla.sim.metrics import success
from linkvla.sim.render import render
from linkvla.sim.scene import HELD_OUT_SEED, Trajectory, sample_scene

from .cli import ensure_default_bundle
from .engine import Engine
from .overlay import SIMLINGO_CAMERA, draw, project


def road_frame(curvature: float, width: int = 1024, height: int = 512) -> np.ndarray:
    """A plain two-lane road seen from the front camera, lane centre y(x) = curvature * x^2 (y right): a
    fixed frame for tests, benchmarks and the bridge (the demo plans on linkvla.sim scenes instead)."""
    img = np.zeros((height, width, 3), np.uint8)
    sky = np.linspace(235, 170, height // 2)[:, None]
    img[: height // 2] = np.stack([sky + 10, sky, sky - 40], axis=-1).clip(0, 255).astype(np.uint8)
    img[height // 2 :] = (60, 120, 70)
    x = np.linspace(0.5, 80, 200)

    def line(offset: float) -> np.ndarray:
        return project(np.stack([x, curvature * x**2 + offset], axis=1), SIMLINGO_CAMERA, width, height)

    left, right = line(-5.25), line(1.75)
    cv2.fillPoly(img, [np.vstack([left, right[::-1]]).round().astype(np.int32)], (90, 90, 90))
    for edge in (left, right):
        cv2.polylines(img, [edge.round().astype(np.int32)], False, (235, 235, 235), 3, cv2.LINE_AA)
    mid = line(-1.75).round().astype(np.int32)
    for a, b in zip(mid[:-1:8], mid[4::8], strict=False):  # dashed lane divider
        cv2.line(img, tuple(int(v) for v in a), tuple(int(v) for v in b), (235, 235, 235), 2, cv2.LINE_AA)
    return img


DEMO_SCENES = ((HELD_OUT_SEED + 950_000, "lane_change"), (HELD_OUT_SEED + 950_001, "stop"),
               (HELD_OUT_SEED + 950_002, "objects"))


def main(argv: list[str] | None = None) -> int:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--out", type=Path, default=Path("demo-output"), help="where to write the overlay PNGs")
    args = parser.parse_args(argv)
    bundle = ensure_default_bundle()
    engine = Engine.load(bundle)
    args.out.mkdir(parents=True, exist_ok=True)
    print(f"bundle: {bundle} ({engine.bundle.manifest['quantization']['recipe']}, "
          f"{engine.bundle.manifest['parameters']:,} parameters)")
    for seed, mode in DEMO_SCENES:
        scene = sample_scene(seed, mode)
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
