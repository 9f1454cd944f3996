"""linkvla-demo: the main job on the embedded default model.

Exports the default model (int8) once into the cache, draws three road frames from SimLingo's camera,
plans on each with the C2F plan, prints the waypoints and writes overlay pictures into ./demo-output/.
The default's weights are random until the trained default model lands: the plan mechanics, latency and
pictures are real, the waypoints are not driving decisions (the validity flag says so).
"""

from __future__ import annotations

import argparse
import json
from pathlib import Path

import cv2
import numpy as np

from .cli import ensure_default_bundle
from .engine import Engine
from .overlay import draw, project

CAMERA = {"fov_deg": 110.0, "mount_x_m": -1.5, "mount_z_m": 2.0}


def road_frame(curvature: float, width: int = 1024, height: int = 512) -> np.ndarray:
    """A two-lane road seen from the front camera; lane centre y(x) = curvature * x^2 (y right)."""
    img = np.zeros((height, width, 3), np.uint8)
    sky = np.linspace(235, 170, height // 2)[:, None]
    img[: height // 2] = np.stack([sky + 10, sky, sky - 40], axis=-1).clip(0, 255).astype(np.uint8)
    img[height // 2 :] = (60, 120, 70)
    x = np.linspace(0.5, 80, 200)

    def line(offset: float) -> np.ndarray:
        return project(np.stack([x, curvature * x**2 + offset], axis=1), CAMERA, width, height)

    left, right = line(-5.25), line(1.75)
    cv2.fillPoly(img, [np.vstack([left, right[::-1]]).round().astype(np.int32)], (90, 90, 90))
    for edge in (left, right):
        cv2.polylines(img, [edge.round().astype(np.int32)], False, (235, 235, 235), 3, cv2.LINE_AA)
    mid = line(-1.75).round().astype(np.int32)
    for a, b in zip(mid[:-1:8], mid[4::8], strict=False):  # dashed lane divider
        cv2.line(img, tuple(int(v) for v in a), tuple(int(v) for v in b), (235, 235, 235), 2, cv2.LINE_AA)
    return img


def main(argv: list[str] | None = None) -> int:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--out", type=Path, default=Path("demo-output"), help="where to write the overlay PNGs")
    parser.add_argument("--speed", type=float, default=6.0, help="ego speed in m/s")
    args = parser.parse_args(argv)
    bundle = ensure_default_bundle()
    engine = Engine.load(bundle)
    args.out.mkdir(parents=True, exist_ok=True)
    print(f"bundle: {bundle} ({engine.bundle.manifest['quantization']['recipe']}, "
          f"{engine.bundle.manifest['parameters']:,} parameters)")
    scenes = (("straight", 0.0, (30.0, 0.0), None), ("left bend", -0.004, (30.0, -3.6), "change to the left lane"),
              ("right bend", 0.003, (25.0, 2.0), "slow down"))
    for name, curvature, target, instruction in scenes:
        frame = road_frame(curvature)
        plan = engine.plan(frame, speed=args.speed, target=target, instruction=instruction)
        out = args.out / f"{name.replace(' ', '-')}.png"
        cv2.imwrite(str(out), draw(frame, plan, engine.bundle.image["camera"]))
        t = plan.timings_ms
        print(f"\n{name}: target {target}, instruction {instruction!r}")
        print("  path (m):  " + " ".join(f"({x:.1f},{y:+.1f})" for x, y in plan.path[[0, 4, 9, 19]]))
        print("  speed (m): " + " ".join(f"({x:.1f},{y:+.1f})" for x, y in plan.speed[[0, 4, 9]]))
        print(f"  desired speed {plan.controls.desired_speed:.1f} m/s, heading {np.degrees(plan.controls.heading):+.1f} deg, "
              f"valid={plan.valid} ({plan.reason})")
        print("  ms: " + json.dumps({k: round(v, 1) for k, v in t.items()}))
        print(f"  overlay: {out}")
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
