"""Running a profile: pin the cores, plan the frames, take percentiles, peak memory, achieved throughput, and each
phase against its floor on this CPU (profiling/floors.py)."""

from __future__ import annotations

import os
import resource
import sys
from collections.abc import Callable
from pathlib import Path

import numpy as np
from linkvla.core.contract import MLP
from linkvla.core.prompt import build_prompt
from linkvla.core.simlingo_prompt import build_simlingo_prompt
from linkvla.runtime.engine import MLP_PLAN, PLANS, Engine

from .floors import Roofline, bracket, floors, phase_work
from .profile_spec import PHASES, Profile, ProfileError
from .report import Table, cpu

# What every profiled frame asks for; the throughput estimate counts the tokens of this same prompt.
FRAME_INPUTS = {"speed": 6.0, "target": (30.0, -2.0), "instruction": "go faster"}
# An MLP-head (SimLingo) bundle's prompt takes its two route targets and no instruction: halfway, then the target.
MLP_FRAME_INPUTS = {"speed": 6.0, "target": ((15.0, -1.0), (30.0, -2.0))}


def restrict_cores(n: int) -> list[int]:
    """Pin this process to n of the cores it may use; returns them."""
    allowed = sorted(os.sched_getaffinity(0))
    if len(allowed) < n:
        raise ProfileError(f"the profile wants {n} cores, this process may use {len(allowed)}")
    os.sched_setaffinity(0, allowed[:n])
    return allowed[:n]


def peak_rss_mb() -> float:
    """This process's peak resident memory. Linux: VmHWM, which starts afresh at exec (ru_maxrss carries a
    parent's peak into a child started with fork and exec); elsewhere ru_maxrss (kB on Linux, bytes on macOS)."""
    status = Path("/proc/self/status")
    if status.is_file():
        for line in status.read_text().splitlines():
            if line.startswith("VmHWM:"):
                return int(line.split()[1]) / 1024
    rss = resource.getrusage(resource.RUSAGE_SELF).ru_maxrss
    return rss / 2**20 if sys.platform == "darwin" else rss / 1024


def frame_inputs(engine: Engine) -> dict:
    return MLP_FRAME_INPUTS if engine.head == MLP else FRAME_INPUTS


def plan_prompt_ids(engine: Engine) -> np.ndarray:
    """The prompt the profile plans with, for counting its tokens."""
    if engine.head == MLP:
        return build_simlingo_prompt(engine.tokenizer, engine.template, n_image_tokens=engine.n_image_tokens,
                                     **MLP_FRAME_INPUTS).ids
    return build_prompt(engine.tokenizer, engine.layout, engine.codebook, n_image_tokens=engine.n_image_tokens,
                        speed=FRAME_INPUTS["speed"], target=np.array([FRAME_INPUTS["target"]]),
                        instruction=FRAME_INPUTS["instruction"], template=engine.template).ids


def run(profile: Profile, bundle_dir: Path, frames: int, warmup: int, frame: np.ndarray,
        roofline: Callable[[], Roofline | str]) -> dict:
    """Plan `frame` warmup + frames times under the profile -> the report (JSON-ready). roofline: this CPU's
    roofline on the profile's cores, or why there is none (the report then has no floors and says why); asked
    before the engine loads and again after the frames, the floors count the mean of the two (floors.bracket)
    and the report keeps both and their spread."""
    cores = restrict_cores(profile.threads)
    before = roofline()
    engine = Engine.load(bundle_dir, threads=profile.threads, vision_backend=profile.vision_backend,
                         prefill_chunk=profile.prefill_chunk, spin=profile.spin)
    if engine.image_spec.tiles != profile.tiles_per_frame:
        raise ProfileError(f"{profile.name}: wants {profile.tiles_per_frame} tiles, the bundle has {engine.image_spec.tiles}")
    if (engine.head == MLP) != (profile.plan == MLP_PLAN):
        raise ProfileError(f"{profile.name}: deployment.plan {profile.plan!r} does not fit the bundle's {engine.head} head; "
                           f"an MLP-head bundle's plan is {MLP_PLAN!r}, an action-token bundle's one of {PLANS}")
    samples: dict[str, list[float]] = {}
    answers = []
    for i in range(warmup + frames):
        plan = engine.plan(frame, **frame_inputs(engine), plan=profile.plan, cot=profile.commentary)
        if i < warmup:
            continue
        t = dict(plan.timings_ms)
        if profile.plan == "c2f":
            t["action"] = t["interpolate"] + t["refine"] + t["decode_tokens"]
        elif profile.plan == MLP_PLAN:
            t["action"] = t["answer"] + t["drive"] + t["decode_tokens"]
            answers.append(plan.extra["answer_tokens"])
        for k, v in t.items():
            samples.setdefault(k, []).append(v)
    stats = {k: {q: round(float(np.percentile(v, p)), 3) for q, p in (("p50", 50), ("p90", 90), ("p99", 99))}
             for k, v in samples.items()}
    after = roofline() if isinstance(before, Roofline) else before
    manifest = engine.bundle.manifest
    prompt_tokens = len(plan_prompt_ids(engine))
    answer_tokens = int(np.median(answers)) if answers else 0
    work = phase_work(manifest, prompt_tokens, profile.prefill_chunk, answer_tokens)
    throughput = {k: round((w.linear_flops + w.attn_flops) / (stats[k]["p50"] / 1e3) / 1e9, 2)
                  for k, w in work.items() if k in stats}
    if isinstance(after, Roofline):
        roof, spread = bracket(before, after)
        quantized = manifest["quantization"]["recipe"] != "float32"
        floor = {k: round(v, 3) for k, v in floors(work, roof, quantized, profile.vision_backend).items() if k in stats}
        against = {"roofline": vars(roof), "roofline_probes": [vars(before), vars(after)],
                   "roofline_spread": round(spread, 3), "floors_ms": floor,
                   "vs_floor": {k: round(stats[k]["p50"] / v, 3) for k, v in floor.items()}}
    else:
        against = {"roofline": None, "floors_ms": {}, "vs_floor": {}, "no_floors": after}
    bundle_mb = sum(e["bytes"] for e in manifest["files"].values()) / 1e6
    peak_mb = peak_rss_mb()
    return {"profile": profile.name, "bundle": str(bundle_dir), "model": manifest["model"]["name"],
            "quantization": manifest["quantization"]["recipe"], "plan": profile.plan, "cores": cores,
            "threads": profile.threads, "cpu": cpu(), "backends": engine.phases.backends,
            "prefill_chunk": profile.prefill_chunk, "spin": profile.spin, "prompt_tokens": prompt_tokens,
            **({"answer_tokens": answer_tokens} if answers else {}), "frames": frames, "warmup": warmup,
            "phases_ms": stats,
            "samples_ms": {k: [round(x, 3) for x in v] for k, v in samples.items()},
            "throughput_gops": throughput, **against, "peak_rss_mb": round(peak_mb, 1), "bundle_mb": round(bundle_mb, 1)}


def table(report: dict) -> Table:
    """A profile report's rows, as linkvla-profile prints them and docs/tables.py renders them ("profile.NAME"):
    each phase's percentiles, then the frame's memory against the bundle."""
    phases, floor = report["phases_ms"], report.get("floors_ms", {})
    rows = [(phase, phases[phase]["p50"], phases[phase]["p90"], phases[phase]["p99"], floor.get(phase),
             f"{phases[phase]['p50'] / floor[phase]:.2f}x" if phase in floor else None)
            for phase in PHASES if phase in phases]
    rows.append((f"peak RSS, MB (bundle {report['bundle_mb']:.0f} MB)", report["peak_rss_mb"],
                 f"{report['peak_rss_mb'] / report['bundle_mb']:.2f}x the bundle", "", None, None))
    return Table((f"{report['profile']}: {report['prompt_tokens']}-token prompt, vision on {report['backends']['vision']}",
                  "p50 ms", "p90 ms", "p99 ms", "floor ms", "p50 / floor"), tuple(rows))
