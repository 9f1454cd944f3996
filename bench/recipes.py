"""float32 against int8 against int4 for one model: latency, bundle size, peak memory, waypoint deviation.

    linkvla-bench recipes                          # the embedded default, profiles/tiny-2core.toml
    linkvla-bench recipes --model internvl2-1b     # real size, profiles/internvl2-1b-2core.toml

Each recipe's bundle comes from the cache (exported once if missing) and is profiled by linkvla-profile in a
fresh process (--runs frames after 2 warm-up frames), so each peak RSS is that recipe's alone; the deviation
from PyTorch float32 is the golden check the export recorded in bundle.json.
"""

from __future__ import annotations

import argparse
import json
import subprocess
import sys
import tempfile
from pathlib import Path

from linkvla.profiling.report import Table

from .common import BenchError, progress

NAME = "recipes"
HELP = "float32, int8 and int4 bundles of one model: latency, size, memory, deviation from PyTorch"
RUNS = 8
PROFILES = Path(__file__).resolve().parents[1] / "profiles"
PROFILE_OF = {"default": "tiny-2core.toml", "internvl2-1b": "internvl2-1b-2core.toml"}


def add_arguments(p: argparse.ArgumentParser) -> None:
    p.add_argument("--model", default="default", choices=sorted(PROFILE_OF),
                   help="the embedded default or the real-size preset with random weights")


def profile_once(profile: Path, bundle: Path, frames: int) -> dict:
    """linkvla-profile's report of `bundle`; budgets may fail, the report is what is wanted."""
    with tempfile.TemporaryDirectory() as tmp:
        out = Path(tmp) / "r.json"
        done = subprocess.run([sys.executable, "-m", "linkvla.apps.profile", str(profile), "--bundle", str(bundle),
                               "--frames", str(frames), "--warmup", "2", "--report", str(out)],
                              capture_output=True, text=True, check=False)
        if not out.is_file():
            raise BenchError(f"linkvla-profile wrote no report for {bundle}: {done.stderr.strip()[-2000:]}")
        return json.loads(out.read_text())


def run(args: argparse.Namespace) -> dict:
    from linkvla.core.bundle_format import RECIPES
    from linkvla.export.cache_export import ensure_default_bundle
    from linkvla.runtime.bundle import Bundle

    profile = PROFILES / PROFILE_OF[args.model]
    if not profile.is_file():
        raise BenchError(f"the profile {profile} is not here: run linkvla-bench from a checkout of linkvla-edge")
    out = {}
    for recipe in progress(RECIPES, "recipes"):
        bundle = ensure_default_bundle(recipe, args.model)
        r = profile_once(profile, bundle, args.runs)
        q = Bundle.open(bundle, verify=False).manifest["quantization"]
        out[recipe] = {"total_p50_ms": r["phases_ms"]["total"]["p50"],
                       "encode_image_p50_ms": r["phases_ms"]["encode_image"]["p50"],
                       "prefill_p50_ms": r["phases_ms"]["prefill"]["p50"], "action_p50_ms": r["phases_ms"]["action"]["p50"],
                       "bundle_mb": r["bundle_mb"], "peak_rss_mb": r["peak_rss_mb"],
                       "deviation_m": q.get("golden_deviation_m"), "min_logit_r": q.get("golden_min_logit_r")}
    return out


def table(results: dict) -> Table:
    return Table(("recipe", "frame p50 ms", "vision", "prefill", "action", "bundle MB", "peak RSS MB",
                  "C2F max deviation from PyTorch, m", "AR max deviation, m", "min logit r"),
                 tuple((name, r["total_p50_ms"], r["encode_image_p50_ms"], r["prefill_p50_ms"], r["action_p50_ms"],
                        r["bundle_mb"], r["peak_rss_mb"], r["deviation_m"]["c2f"]["max"], r["deviation_m"]["ar"]["max"],
                        r["min_logit_r"]) for name, r in results.items()))
