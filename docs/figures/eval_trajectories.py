"""Predicted against ground-truth trajectories, one held-out scene per instruction family.

    .venv/bin/python docs/figures/eval_trajectories.py FLOAT32_BUNDLE [INT8_BUNDLE]

Top row: the camera frame the model saw (cropped as the model crops it). Bottom row: bird's-eye view with
the expert (grey) and dreamer (green) ground truth and the C2F and AR predictions of the first bundle (and
C2F of the second). The last two columns are scene-reaction scenes (no instruction; a stop line, a slow
lead car: the red line is where the plan must stay behind at 2.5 s). Writes docs/figures/eval-trajectories.png.
"""

import sys
from pathlib import Path

import cv2
import matplotlib
import numpy as np

matplotlib.use("Agg")
import matplotlib.pyplot as plt  # noqa: E402
from linkvla.runtime import Engine  # noqa: E402
from linkvla.sim.language import instruction  # noqa: E402
from linkvla.sim.metrics import GAP_MIN_M, STOP_MARGIN_M, reaction, reaction_needed, success  # noqa: E402
from linkvla.sim.render import render  # noqa: E402
from linkvla.sim.scene import MODES, Trajectory  # noqa: E402
from linkvla.sim.seeds import (  # noqa: E402
    REACTIONS,
    held_out,  # noqa: E402
    reaction_scenes,
)

OUT = Path(__file__).with_name("eval-trajectories.png")


def main(argv: list[str]) -> int:
    engines = [Engine.load(b) for b in argv[:2]]
    columns = [(m, s) for m, s in zip(MODES, held_out(3)[2::3], strict=True)]  # the third held-out scene of each mode
    columns += [(reaction_needed(s)[0], s) for s in reaction_scenes(1)]
    fig, axes = plt.subplots(2, len(columns), figsize=(3.0 * len(columns), 6.6), gridspec_kw={"height_ratios": [1, 2.2]})
    for col, (mode, scene) in enumerate(columns):
        frame = render(scene)
        said = instruction(scene, np.random.default_rng(scene.seed))
        axes[0, col].imshow(cv2.cvtColor(frame[:359], cv2.COLOR_BGR2RGB))
        axes[0, col].set_title(f"{mode.replace('_', ' ')}\n{said or '(no instruction)'}", fontsize=8)
        axes[0, col].axis("off")
        ax = axes[1, col]
        for traj, style, label in ((scene.expert, dict(color="0.6", lw=4), "expert"),
                                   (scene.dreamer, dict(color="tab:green", lw=4, alpha=0.6), "dreamer (truth)")):
            if scene.mode == "none" and label.startswith("dreamer"):
                continue
            ax.plot(traj.path[:, 1], traj.path[:, 0], **style, label=label)
            ax.plot(traj.speed[:, 1], traj.speed[:, 0], "o", color=style["color"], ms=5, alpha=0.6)
        marks = []
        for i, engine in enumerate(engines):
            for plan in ("c2f", "ar") if i == 0 else ("c2f",):
                p = engine.plan(frame, speed=scene.speed, target=scene.targets, instruction=said, plan=plan)
                pred = Trajectory(p.path, p.speed)
                if mode in REACTIONS:
                    ok = " ok" if reaction(scene, pred)[mode] else " miss"
                else:
                    ok = "" if mode == "none" else (" ok" if success(scene, pred) else " miss")
                color = {("c2f", 0): "tab:blue", ("ar", 0): "tab:orange", ("c2f", 1): "tab:purple"}[(plan, i)]
                ax.plot(p.path[:, 1], p.path[:, 0], "-", color=color, lw=1.5, label=f"{plan} {engine.bundle.manifest['quantization']['recipe']}")
                ax.plot(p.speed[:, 1], p.speed[:, 0], "x", color=color, ms=5)
                marks.append(f"{plan}/{engine.bundle.manifest['quantization']['recipe']}{ok}")
        if mode == "stop_line":
            ax.axhline(scene.stop_line + STOP_MARGIN_M, color="tab:red", lw=1)
        elif mode == "lead_car":
            ax.axhline(scene.lead[0] + scene.lead[1] * 2.5 - GAP_MIN_M, color="tab:red", lw=1)
        ax.set_xlabel("y (m, right)   " + ", ".join(marks), fontsize=7)
        ax.set_ylabel("x (m, forward)" if col == 0 else "")
        ax.set_xlim(-12, 12)
        ax.set_ylim(0, 32)
        ax.set_aspect("equal")
        ax.grid(alpha=0.3)
        ax.set_title(f"v0 {scene.speed:.1f} m/s", fontsize=8)
    axes[1, -1].legend(fontsize=6, loc="upper right")
    fig.suptitle("Held-out synthetic scenes: lines are paths (20 points, 1 m apart), markers speed waypoints (0.25 s apart)",
                 fontsize=10)
    fig.tight_layout()
    fig.savefig(OUT, dpi=110)
    print(f"wrote {OUT}")
    return 0


if __name__ == "__main__":
    raise SystemExit(main(sys.argv[1:]))
