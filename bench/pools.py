"""How onnxruntime's thread pools wait for work: spinning during each run against never spinning, rounds interleaved.

    linkvla-bench pools [BUNDLE] [--steps 16] [--runs 6]

Default bundle: the embedded default (tiny). One Phases per setting of runtime.phases.SPIN, all on the same bundle
in one process. Each round runs, for every setting in turn, one C2F plan of the bundle's first golden case
(vision, prefill, refinement), then a prefill of its prompt and --steps decode steps on that cache, so a drifting
machine slows the settings alike. Rows: medians over --runs rounds after one warm-up round (a decode step: the
median of a round's steps, then over rounds), and each against "never". The settings must plan the same tokens:
the pool's waiting changes when an operator starts, not what it computes.
"""

from __future__ import annotations

import argparse
import statistics
import time
from pathlib import Path

import numpy as np
from linkvla.core.shipped import DEFAULT_BUNDLE_DIR
from linkvla.export.bundle import load_golden
from linkvla.profiling.report import Table
from linkvla.profiling.roofline import median_ms
from linkvla.runtime.bundle import Bundle
from linkvla.runtime.phases import SPIN, Phases

from .common import progress

NAME = "pools"
HELP = "onnxruntime's pools spinning during each run against never spinning: the C2F plan and a decode step"
RUNS = 6
BASELINE = "never"


def compare(bundle: Bundle, rounds: int, steps: int, threads: int) -> dict:
    case = load_golden(bundle.path / "golden.npz")[0]
    pixels, ids, image_positions = case["pixel_values"], case["input_ids"], case["image_positions"]
    phases = {spin: Phases(bundle, threads=threads, spin=spin) for spin in SPIN}
    samples = {spin: {"c2f_plan_ms": [], "decode_step_ms": []} for spin in SPIN}
    tokens = {}
    image = phases[BASELINE].encode_image(pixels)  # the decode steps' prompt: the plan times its own vision
    for i in progress(range(rounds + 1), "pools"):
        for spin, ph in phases.items():
            t0 = time.perf_counter()
            plan = ph.plan_c2f(pixels, ids, image_positions)
            plan_ms = (time.perf_counter() - t0) * 1e3
            tokens[spin] = plan.tokens
            _, _, cache = ph.prefill(ids, image, image_positions, 0, ph.empty_cache())
            # always on the prompt's cache: every step costs the same
            step_ms = median_ms(lambda ph=ph, cache=cache: ph.decode_step(5, len(ids), cache), steps, warmup=0)
            if i:
                samples[spin]["c2f_plan_ms"].append(plan_ms)
                samples[spin]["decode_step_ms"].append(step_ms)
    med = {spin: {k: round(statistics.median(v), 3) for k, v in s.items()} for spin, s in samples.items()}
    base = med[BASELINE]
    return {"prompt_tokens": len(ids), "steps": steps,
            "same_tokens": all(np.array_equal(t, tokens[BASELINE]) for t in tokens.values()),
            "rows": {spin: {**m, **{f"{k}_vs_{BASELINE}": round(m[k] / base[k], 3) for k in m}} for spin, m in med.items()}}


def add_arguments(p: argparse.ArgumentParser) -> None:
    p.add_argument("bundle", nargs="?", type=Path, help="a bundle (default: the embedded default's)")
    p.add_argument("--steps", type=int, default=16, help="decode steps a round (default 16)")


def run(args: argparse.Namespace) -> dict:
    path = args.bundle or DEFAULT_BUNDLE_DIR
    return {"bundle": str(path), **compare(Bundle.open(path, verify=False), args.runs, args.steps, args.threads)}


def table(results: dict) -> Table:
    rows = []
    for spin, r in results["rows"].items():
        rows.append((f"C2F plan, pools spinning: {spin}", r["c2f_plan_ms"], r[f"c2f_plan_ms_vs_{BASELINE}"]))
        rows.append((f"decode step ({results['prompt_tokens']}-token cache), pools spinning: {spin}", r["decode_step_ms"],
                     r[f"decode_step_ms_vs_{BASELINE}"]))
    rows.append(("the settings plan the same tokens", "yes" if results["same_tokens"] else "NO", ""))
    return Table(("measure", "ms", f"vs {BASELINE}"), tuple(rows))
