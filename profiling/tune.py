"""`linkvla-profile --tune PROFILE -o TUNED.toml`: try a deployment's settings on this CPU and keep the fastest.

Which vision backend, prefill chunk, thread count and pool setting is fastest depends on the CPU: OpenVINO's
vision was 0.4x onnxruntime's time on an AMX Xeon and 1.6x it on an AVX2-only EPYC, chunked prefill saved a
quarter of the prefill on one and 2-12 % on the other (docs/performance.md), and pools spinning during a run
saved 0-9 % of a decode step on the EPYC (docs/runtime.md). So the search runs on the user's machine:

    knob          candidates                                                   tried
    threads       1 .. the profile's threads (never more cores than it gives)  first, the other knobs as given
    vision        onnxruntime, and OpenVINO where it is installed               then, at the best threads
    prefill       one call, and chunks of 288, 256 and 192 tokens where the     then, at the best of both
                  prompt is longer than a chunk
    spin          onnxruntime's pools spinning during each run, or never        last, at the best of the three
                  (runtime.phases.SPIN)

one knob at a time, each candidate planning `frames` frames after a warm-up in this process, ranked by p50 of the
whole frame. The tuned profile is the given one with the winning settings, its budgets unchanged, a [measured]
table of the winner's p50 and p99 and of this CPU (which `linkvla-drive --latency` reads), a service deadline of
DEADLINE_MARGIN times the winner's p99, and every candidate's numbers in its comments. `linkvla-run --profile
TUNED.toml` and the service then run with its settings.
"""

from __future__ import annotations

import datetime
import importlib.util
import statistics
from dataclasses import dataclass, replace
from pathlib import Path

import numpy as np
from linkvla.runtime.engine import Engine
from linkvla.runtime.phases import DEFAULT_PREFILL_CHUNK, SPIN

from .profile_run import FRAME_INPUTS, plan_prompt_ids
from .profile_spec import Measured, Profile
from .report import cpu, cpu_name, revision

CHUNKS = (None, DEFAULT_PREFILL_CHUNK, 256, 192)  # None: the whole prompt in one call
# The tuned service deadline over the measured p99: a plan as slow as the p99 is still fresh on CAN, with a quarter
# to spare for a slower minute on the same CPU; a frame slower than that is one the deployment calls late.
DEADLINE_MARGIN = 1.25


@dataclass(frozen=True)
class Trial:
    """One candidate's settings and what it measured."""

    threads: int
    vision_backend: str
    prefill_chunk: int | None
    spin: str
    p50_ms: float
    p99_ms: float
    prompt_tokens: int  # the profiled prompt's, which decides whether a chunk splits it

    def settings(self) -> str:
        chunk = "one call" if self.prefill_chunk is None else f"{self.prefill_chunk}-token chunks"
        return f"threads {self.threads}, vision on {self.vision_backend}, prefill in {chunk}, spin {self.spin}"


@dataclass(frozen=True)
class Tuning:
    trials: tuple[Trial, ...]
    best: Trial
    left_out: tuple[str, ...]  # what could not be tried here, and why


def measure(profile: Profile, bundle: Path, frame: np.ndarray, frames: int, threads: int, vision_backend: str,
            prefill_chunk: int | None, spin: str) -> Trial:
    engine = Engine.load(bundle, threads=threads, vision_backend=vision_backend, prefill_chunk=prefill_chunk, spin=spin)
    totals = [engine.plan(frame, **FRAME_INPUTS, plan=profile.plan, cot=profile.commentary).timings_ms["total"]
              for _ in range(frames + 1)][1:]  # the first plan warms the sessions up
    prompt_tokens = len(plan_prompt_ids(engine))
    # a chunk no shorter than the prompt is one call: the same setting, recorded as that
    chunk = prefill_chunk if prefill_chunk is not None and prefill_chunk < prompt_tokens else None
    return Trial(threads, vision_backend, chunk, spin, round(statistics.median(totals), 2),
                 round(float(np.percentile(totals, 99)), 2), prompt_tokens)


def tune(profile: Profile, bundle: Path, frame: np.ndarray, frames: int = 5) -> Tuning:
    """The search of the module docstring, on this process's cores (pinned by the caller)."""
    left_out = []
    backends = ["onnxruntime"]
    if importlib.util.find_spec("openvino") is not None:
        backends.append("openvino")
    else:
        left_out.append("the OpenVINO vision backend: openvino is not installed (pip install 'linkvla-edge[openvino]')")
    trials: list[Trial] = []

    def best_of(candidates: list[dict]) -> Trial:
        found = []
        for c in candidates:
            done = next((t for t in trials if (t.threads, t.vision_backend, t.prefill_chunk, t.spin)
                         == (c["threads"], c["vision_backend"], c["prefill_chunk"], c["spin"])), None)
            if done is None:
                done = measure(profile, bundle, frame, frames, **c)
                trials.append(done)
            found.append(done)
        return min(found, key=lambda t: t.p50_ms)

    backend = profile.vision_backend if profile.vision_backend in backends else "onnxruntime"
    best = best_of([{"threads": n, "vision_backend": backend, "prefill_chunk": profile.prefill_chunk, "spin": profile.spin}
                    for n in range(1, profile.threads + 1)])
    # from here on the chunk as the trials recorded it: one call where the profile's does not split the prompt
    best = best_of([{"threads": best.threads, "vision_backend": b, "prefill_chunk": best.prefill_chunk, "spin": best.spin}
                    for b in backends])
    prompt_tokens = best.prompt_tokens
    chunks = [c for c in CHUNKS if c is None or c < prompt_tokens]
    if len(chunks) == 1:
        left_out.append(f"prefill chunks: the {prompt_tokens}-token prompt is shorter than every chunk tried")
    best = best_of([{"threads": best.threads, "vision_backend": best.vision_backend, "prefill_chunk": c, "spin": best.spin}
                    for c in dict.fromkeys([*chunks, best.prefill_chunk])])
    best = best_of([{"threads": best.threads, "vision_backend": best.vision_backend, "prefill_chunk": best.prefill_chunk,
                     "spin": s} for s in SPIN])
    return Tuning(tuple(trials), best, tuple(left_out))


def tuned_profile(profile: Profile, tuning: Tuning) -> Profile:
    """The profile with the winner's settings, what it measured on this CPU, and the deadline that implies; its
    budgets unchanged."""
    b = tuning.best
    return replace(profile, name=f"{profile.name}-tuned", threads=b.threads, vision_backend=b.vision_backend,
                   prefill_chunk=b.prefill_chunk, spin=b.spin, service_deadline_ms=round(b.p99_ms * DEADLINE_MARGIN, 1),
                   measured=Measured(b.p50_ms, b.p99_ms, cpu_name(cpu())))


def profile_toml(profile: Profile, tuning: Tuning, source: Path) -> str:
    """The tuned profile as TOML, with what was measured in its comments."""
    comments = [f"Tuned by `linkvla-profile --tune {source}` on {cpu_name(cpu())},",
                f"{datetime.datetime.now(datetime.timezone.utc).isoformat(timespec='seconds')}, revision {revision()}: "
                "the settings below are the fastest of these",
                "(whole-frame ms, one knob at a time; profiling/tune.py):"]
    comments += [f"  {t.settings():<84} p50 {t.p50_ms:>10.2f}  p99 {t.p99_ms:>10.2f}" for t in tuning.trials]
    comments += [f"Not tried: {why}" for why in tuning.left_out]
    comments += ["The budgets are the source profile's; [measured] is the fastest's, which linkvla-drive --latency reads;",
                 f"[service] deadline_ms is {DEADLINE_MARGIN:g} x its p99 (profiling/tune.py, DEADLINE_MARGIN)."]
    return profile.to_toml(comments)
