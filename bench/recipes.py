"""float32 against int8 against int4 for one model: latency, bundle size, peak memory, waypoint deviation.

    .venv/bin/python profiles/compare_recipes.py [--model internvl2-1b] [--frames 8]

Each recipe's bundle comes from the cache (exported once if missing) and is profiled by linkvla-profile
in a fresh process, so each peak RSS is that recipe's alone; the deviation from PyTorch float32 is the
golden check the export recorded in bundle.json. Prints a JSON report; docs/performance.md quotes it.
"""

from __future__ import annotations

import argparse
import json
import subprocess
import sys
import tempfile
from pathlib import Path

from linkvla.core.bundle_format import RECIPES
from linkvla.export.default import ensure_default_bundle
from linkvla.runtime.bundle import Bundle

PROFILE = Path(__file__).with_name("internvl2-1b-2core.toml")


def main() -> None:
    p = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    p.add_argument("--model", default="internvl2-1b")
    p.add_argument("--frames", type=int, default=8)
    args = p.parse_args()
    out = {}
    for recipe in RECIPES:
        bundle = ensure_default_bundle(recipe, args.model)
        with tempfile.TemporaryDirectory() as tmp:
            report = Path(tmp) / "r.json"
            subprocess.run([sys.executable, "-m", "linkvla.runtime.profiler", str(PROFILE), "--bundle", str(bundle),
                            "--frames", str(args.frames), "--warmup", "2", "--report", str(report)],
                           capture_output=True, text=True, check=False)  # budgets may fail; the report is what we need
            r = json.loads(report.read_text())
        q = Bundle.open(bundle, verify=False).manifest["quantization"]
        out[recipe] = {"total_p50_ms": r["phases_ms"]["total"]["p50"], "encode_image_p50_ms": r["phases_ms"]["encode_image"]["p50"],
                       "prefill_p50_ms": r["phases_ms"]["prefill"]["p50"], "action_p50_ms": r["phases_ms"]["action"]["p50"],
                       "bundle_mb": r["bundle_mb"], "peak_rss_mb": r["peak_rss_mb"],
                       "deviation_m": q.get("golden_deviation_m"), "min_logit_r": q.get("golden_min_logit_r")}
    print(json.dumps(out, indent=1))


if __name__ == "__main__":
    main()
