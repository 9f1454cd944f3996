"""Measures the plan's phases on a bundle and draws docs/figures/plan-timeline.png (C2F against AR).

    .venv/bin/python docs/figures/plan_timeline.py [BUNDLE]     # default: the embedded default, int8

Median of 30 runs per phase after 5 warm-up runs, 2 threads; prints the table docs/runtime.md quotes.
"""

import sys
from pathlib import Path

import matplotlib

matplotlib.use("Agg")
import matplotlib.pyplot as plt  # noqa: E402
import numpy as np  # noqa: E402
from linkvla.runtime import Engine  # noqa: E402
from linkvla.runtime.bundle_cache import default_bundle  # noqa: E402
from linkvla.sim.render import road_frame  # noqa: E402

OUT = Path(__file__).with_name("plan-timeline.png")
ORDER = ("preprocess", "prompt", "encode_image", "prefill", "commentary", "prefill_goals", "interpolate", "refine",
         "decode", "decode_tokens")
COLORS = dict(zip(ORDER, plt.cm.tab10.colors, strict=False))


def measure(engine: Engine, plan: str, runs: int = 30, warmup: int = 5) -> dict[str, float]:
    frame = road_frame(0.002)
    samples: dict[str, list[float]] = {}
    for i in range(warmup + runs):
        t = engine.plan(frame, speed=6.0, target=(30.0, -2.0), instruction="go faster", plan=plan).timings_ms
        if i >= warmup:
            for k, v in t.items():
                samples.setdefault(k, []).append(v)
    return {k: float(np.median(v)) for k, v in samples.items()}


def main() -> None:
    bundle = Path(sys.argv[1]) if len(sys.argv) > 1 else default_bundle()
    engine = Engine.load(bundle, threads=2)
    fig, ax = plt.subplots(figsize=(11, 2.8))
    for row, plan in enumerate(("c2f", "ar")):
        ms = measure(engine, plan)
        start = 0.0
        print(f"{plan}: " + ", ".join(f"{k} {ms[k]:.2f}" for k in ORDER if k in ms) + f"; total {ms['total']:.2f} ms")
        for phase in ORDER:
            if phase in ms:
                ax.barh(row, ms[phase], left=start, color=COLORS[phase], edgecolor="white", label=phase if row == 1 or plan == "c2f" else None)
                start += ms[phase]
        ax.text(start + 0.3, row, f"{ms['total']:.1f} ms", va="center", fontsize=9)
    handles, labels = ax.get_legend_handles_labels()
    uniq = dict(zip(labels, handles, strict=True))
    ax.legend(uniq.values(), uniq.keys(), ncol=5, fontsize=8, loc="upper center", bbox_to_anchor=(0.5, -0.35))
    ax.set(yticks=[0, 1], yticklabels=["C2F", "AR"], xlabel="milliseconds (median of 30 plans, 2 threads)")
    ax.invert_yaxis()
    ax.set_title(f"one plan, phase by phase: {engine.bundle.manifest['model']['name']}, "
                 f"{engine.bundle.manifest['quantization']['recipe']}", fontsize=10)
    fig.tight_layout()
    fig.savefig(OUT, dpi=110)
    print(f"wrote {OUT}")


if __name__ == "__main__":
    main()
