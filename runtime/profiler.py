"""linkvla-profile: plan N frames under a deployment profile on 2 cores and check its latency budgets.

    linkvla-profile profiles/tiny-2core.toml                    # exits 1 when a budget is exceeded
    linkvla-profile profiles/internvl2-1b-2core.toml --frames 20 --report out/real.json

Restricts the process to `threads` cores (CPU affinity) and onnxruntime to `threads` intra-op threads,
warms up, plans the frames, and reports p50 / p90 / p99 per phase and end to end, peak RSS, and the
throughput the compute-heavy phases achieve (operations from the model's dimensions over measured time).
Writes a JSON report and a PNG chart (per-phase breakdown and latency histogram) beside it.
"""

from __future__ import annotations

import argparse
import json
import os
import resource
import sys
import tomllib
from dataclasses import dataclass, field
from pathlib import Path

import numpy as np

from .bundle import BundleError
from .engine import PLANS, Engine

RECIPES = ("float32", "int8", "int4")
PHASES = ("preprocess", "prompt", "encode_image", "prefill", "commentary", "prefill_goals", "interpolate", "refine",
          "decode", "decode_tokens", "action", "total")


# What every profiled frame asks for; the throughput estimate counts the tokens of this same prompt.
FRAME_INPUTS = {"speed": 6.0, "target": (30.0, -2.0), "instruction": "go faster"}


class ProfileError(ValueError):
    """A profile file that does not say what a profile must; the message names the field."""


@dataclass(frozen=True)
class Profile:
    name: str
    threads: int
    model: str
    quantization: str
    tiles_per_frame: int
    plan: str
    commentary: bool
    bundle: str | None = None
    p50_ms: dict[str, float] = field(default_factory=dict)
    p99_ms: dict[str, float] = field(default_factory=dict)
    peak_rss_mb: float | None = None
    peak_rss_vs_bundle: float | None = None

    def __post_init__(self) -> None:
        if self.threads < 1:
            raise ProfileError(f"{self.name}: deployment.threads must be >= 1, got {self.threads}")
        if self.quantization not in RECIPES:
            raise ProfileError(f"{self.name}: deployment.quantization must be one of {RECIPES}, got {self.quantization!r}")
        if self.plan not in PLANS:
            raise ProfileError(f"{self.name}: deployment.plan must be one of {PLANS}, got {self.plan!r}")
        if self.tiles_per_frame < 1:
            raise ProfileError(f"{self.name}: deployment.tiles_per_frame must be >= 1")
        for table in (self.p50_ms, self.p99_ms):
            for phase, ms in table.items():
                if phase not in PHASES:
                    raise ProfileError(f"{self.name}: budget for unknown phase {phase!r}; phases are {PHASES}")
                if not (isinstance(ms, (int, float)) and ms > 0):
                    raise ProfileError(f"{self.name}: budget {phase} must be a positive number of ms, got {ms!r}")

    @classmethod
    def load(cls, path: str | Path) -> "Profile":
        path = Path(path)
        try:
            d = tomllib.loads(path.read_text())
        except (OSError, tomllib.TOMLDecodeError) as e:
            raise ProfileError(f"cannot read profile {path}: {e}") from None
        try:
            dep, budget = d["deployment"], d.get("budget", {})
            memory = budget.get("memory", {})
            return cls(name=d["name"], threads=int(dep["threads"]), model=dep.get("model", "default"),
                       quantization=dep["quantization"], tiles_per_frame=int(dep["tiles_per_frame"]), plan=dep["plan"],
                       commentary=bool(dep["commentary"]), bundle=dep.get("bundle"),
                       p50_ms=dict(budget.get("p50_ms", {})), p99_ms=dict(budget.get("p99_ms", {})),
                       peak_rss_mb=memory.get("peak_rss_mb"), peak_rss_vs_bundle=memory.get("peak_rss_vs_bundle"))
        except KeyError as e:
            raise ProfileError(f"profile {path} lacks {e}; see profiles/tiny-2core.toml for the layout") from None


def restrict_cores(n: int) -> list[int]:
    """Pin this process to n of the cores it may use; returns them."""
    allowed = sorted(os.sched_getaffinity(0))
    if len(allowed) < n:
        raise ProfileError(f"the profile wants {n} cores, this process may use {len(allowed)}")
    os.sched_setaffinity(0, allowed[:n])
    return allowed[:n]


def operations(manifest: dict, prompt_tokens: int) -> dict[str, float]:
    """Multiply-accumulate operations x 2 of the compute-heavy phases, from the model's dimensions."""
    m = manifest["model"]
    v, lang = m["vision"], m["language"]
    tiles = manifest["image"]["tiles_per_frame"]
    t_vis = 1 + (v["image_size"] // v["patch_size"]) ** 2
    d, f = v["hidden"], v["mlp"]
    vision = tiles * v["layers"] * (2 * t_vis * (4 * d * d + 2 * d * f) + 4 * t_vis * t_vis * d)
    a, kv = lang["hidden"], lang["hidden"] // lang["heads"] * lang["kv_heads"]
    per_token = lang["layers"] * 2 * (a * a * 2 + 2 * a * kv + 3 * a * lang["intermediate"])
    k = manifest["layout"]["n_action"] + 2
    prefill = prompt_tokens * per_token + 2 * 2 * a * k + lang["layers"] * 4 * prompt_tokens**2 * a / 2
    refine = 30 * per_token + 30 * 2 * a * k + lang["layers"] * 4 * 30 * (prompt_tokens + 30) * a
    return {"encode_image": float(vision), "prefill": float(prefill), "refine": float(refine)}


def plan_prompt_ids(engine: Engine) -> np.ndarray:
    """The prompt the profile plans with, for counting its tokens."""
    from .prompt import build_prompt

    return build_prompt(engine.tokenizer, engine.layout, engine.codebook, n_image_tokens=engine.n_image_tokens,
                        speed=FRAME_INPUTS["speed"], target=np.array([FRAME_INPUTS["target"]]),
                        instruction=FRAME_INPUTS["instruction"], template=engine.template).ids


def _frame() -> np.ndarray:
    from .demo import road_frame

    return road_frame(0.002)


def run(profile: Profile, bundle_dir: Path, frames: int, warmup: int) -> dict:
    cores = restrict_cores(profile.threads)
    engine = Engine.load(bundle_dir, threads=profile.threads)
    if engine.image_spec.tiles != profile.tiles_per_frame:
        raise ProfileError(f"{profile.name}: wants {profile.tiles_per_frame} tiles, the bundle has {engine.image_spec.tiles}")
    frame = _frame()
    samples: dict[str, list[float]] = {}
    for i in range(warmup + frames):
        plan = engine.plan(frame, **FRAME_INPUTS, plan=profile.plan, cot=profile.commentary)
        if i < warmup:
            continue
        t = dict(plan.timings_ms)
        if profile.plan == "c2f":
            t["action"] = t["interpolate"] + t["refine"] + t["decode_tokens"]
        for k, v in t.items():
            samples.setdefault(k, []).append(v)
    stats = {k: {q: round(float(np.percentile(v, p)), 3) for q, p in (("p50", 50), ("p90", 90), ("p99", 99))}
             for k, v in samples.items()}
    manifest = engine.bundle.manifest
    prompt_tokens = len(plan_prompt_ids(engine))
    ops = operations(manifest, prompt_tokens)
    throughput = {k: round(ops[k] / (stats[k]["p50"] / 1e3) / 1e9, 2) for k in ops if k in stats}
    bundle_mb = sum(e["bytes"] for e in manifest["files"].values()) / 1e6
    peak_mb = resource.getrusage(resource.RUSAGE_SELF).ru_maxrss / 1024
    return {"profile": profile.name, "bundle": str(bundle_dir), "model": manifest["model"]["name"],
            "quantization": manifest["quantization"]["recipe"], "plan": profile.plan, "cores": cores,
            "threads": profile.threads, "frames": frames, "warmup": warmup, "phases_ms": stats,
            "samples_ms": {k: [round(x, 3) for x in v] for k, v in samples.items()},
            "throughput_gops": throughput, "peak_rss_mb": round(peak_mb, 1), "bundle_mb": round(bundle_mb, 1)}


def check(profile: Profile, report: dict) -> list[str]:
    """Every exceeded budget, naming the phase."""
    failures = []
    for q, table in (("p50", profile.p50_ms), ("p99", profile.p99_ms)):
        for phase, budget in table.items():
            if phase not in report["phases_ms"]:
                failures.append(f"{phase}: budgeted but not measured in a {profile.plan} plan")
            elif (got := report["phases_ms"][phase][q]) > budget:
                failures.append(f"{phase} {q} {got:.2f} ms > budget {budget:g} ms ({got / budget:.1f}x)")
    if profile.peak_rss_mb is not None and report["peak_rss_mb"] > profile.peak_rss_mb:
        failures.append(f"peak RSS {report['peak_rss_mb']:.0f} MB > budget {profile.peak_rss_mb:g} MB")
    if profile.peak_rss_vs_bundle is not None and report["peak_rss_mb"] > profile.peak_rss_vs_bundle * report["bundle_mb"]:
        failures.append(f"peak RSS {report['peak_rss_mb']:.0f} MB > {profile.peak_rss_vs_bundle:g} x bundle "
                        f"({report['bundle_mb']:.0f} MB)")
    return failures


def chart(report: dict, path: Path) -> None:
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    phases = [p for p in PHASES if p in report["phases_ms"] and p not in ("total", "action")]
    fig, (a, b) = plt.subplots(1, 2, figsize=(11, 3.4))
    p50 = [report["phases_ms"][p]["p50"] for p in phases]
    p99 = [report["phases_ms"][p]["p99"] for p in phases]
    a.barh(phases, p99, color="0.85", label="p99")
    a.barh(phases, p50, color="C0", label="p50")
    a.invert_yaxis()
    a.set(xlabel="ms", title="per phase")
    a.legend()
    b.hist(report["samples_ms"]["total"], bins=30, color="C1")
    b.set(xlabel="ms", ylabel="plans", title=f"end to end, {report['frames']} plans")
    fig.suptitle(f"{report['profile']}: {report['model']} {report['quantization']} {report['plan']}, "
                 f"{report['threads']} threads", fontsize=10)
    fig.tight_layout()
    fig.savefig(path, dpi=100)
    plt.close(fig)


def cached_bundle(profile: Profile) -> Path:
    """The profile's model from the cache, exported first if needed in a child process: an export peaks at
    several GB at real size, which must not count as this process's peak memory."""
    import subprocess

    from .cli import default_bundle_dir

    path = default_bundle_dir(profile.quantization, profile.model)
    if not (path / "bundle.json").is_file():
        code = ("from linkvla.runtime.cli import ensure_default_bundle; "
                f"ensure_default_bundle({profile.quantization!r}, {profile.model!r})")
        if subprocess.run([sys.executable, "-c", code]).returncode != 0:
            raise BundleError(f"exporting the {profile.model} model for {profile.name} failed (see above)")
    return path


def main(argv: list[str] | None = None) -> int:
    p = argparse.ArgumentParser(prog="linkvla-profile", description=__doc__.splitlines()[0],
                                formatter_class=argparse.RawDescriptionHelpFormatter, epilog=__doc__.split("\n", 2)[2])
    p.add_argument("profile", type=Path, help="a profiles/*.toml file")
    p.add_argument("--bundle", type=Path, help="bundle to profile (default: the profile's bundle or model)")
    p.add_argument("--frames", type=int, default=100, help="plans to measure (default 100)")
    p.add_argument("--warmup", type=int, default=5, help="plans before measuring (default 5)")
    p.add_argument("--report", type=Path, help="JSON report path (default profile-<name>.json); the PNG goes beside it")
    args = p.parse_args(argv)
    try:
        profile = Profile.load(args.profile)
        bundle = args.bundle or (Path(profile.bundle) if profile.bundle else cached_bundle(profile))
        report = run(profile, bundle, args.frames, args.warmup)
    except (ProfileError, BundleError) as e:
        print(f"linkvla-profile: {e}", file=sys.stderr)
        return 2
    failures = check(profile, report)
    report["budget_failures"] = failures
    out = args.report or Path(f"profile-{profile.name}.json")
    out.parent.mkdir(parents=True, exist_ok=True)
    out.write_text(json.dumps(report, indent=1) + "\n")
    chart(report, out.with_suffix(".png"))
    for phase in PHASES:
        if phase in report["phases_ms"]:
            s = report["phases_ms"][phase]
            print(f"  {phase:<14} p50 {s['p50']:9.2f}  p90 {s['p90']:9.2f}  p99 {s['p99']:9.2f} ms")
    print(f"  peak RSS {report['peak_rss_mb']:.0f} MB (bundle {report['bundle_mb']:.0f} MB); throughput GOPS "
          f"{report['throughput_gops']}")
    print(f"report: {out} and {out.with_suffix('.png')}")
    if failures:
        for f in failures:
            print(f"linkvla-profile: over budget: {f}", file=sys.stderr)
        return 1
    print(f"{profile.name}: within budget")
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
