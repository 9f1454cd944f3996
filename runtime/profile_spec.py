"""A deployment profile (profiles/*.toml): what it deploys and the latency and memory budgets it sets.

    name = "tiny-2core"
    [deployment]  threads, model ("default" or a preset), quantization, tiles_per_frame, plan, commentary, bundle,
                  vision_backend ("onnxruntime", the default, or "openvino"),
                  prefill_chunk (tokens a prefill call takes at most; 0: the whole prompt in one call; default
                  the runtime's DEFAULT_PREFILL_CHUNK), spin (how onnxruntime's pools wait for work, a key of
                  runtime.phases.SPIN; default "during-run")
    [budget.p50_ms] / [budget.p99_ms]  per phase (PHASES), ms      [budget.memory]  peak_rss_mb, peak_rss_vs_bundle
    [budget.vs_floor]  per phase (FLOOR_PHASES), the most its p50 may be as a multiple of its floor on the CPU it
                  runs on (runtime/floors.py): a budget that carries across CPUs, where milliseconds do not
    [service]  deadline_ms (optional): how long `linkvla-run --zenoh --profile` lets a plan stay fresh on CAN
"""

from __future__ import annotations

import tomllib
from dataclasses import dataclass, field
from pathlib import Path

from linkvla.core.bundle_format import RECIPES

from .engine import PLANS
from .openvino_vision import BACKENDS
from .phases import DEFAULT_PREFILL_CHUNK, DEFAULT_SPIN, SPIN, prefill_chunk_setting

PHASES = ("preprocess", "prompt", "encode_image", "prefill", "commentary", "prefill_goals", "interpolate", "refine",
          "decode", "decode_tokens", "action", "total")


FLOOR_PHASES = ("encode_image", "prefill", "refine", "action", "total")  # the phases runtime/floors.py bounds


class ProfileError(ValueError):
    """A profile file that does not say what a profile must; the message names the field."""


def _chunk(name: str, value) -> int | None:
    """TOML has no null: 0 says "the whole prompt in one call"."""
    try:
        return prefill_chunk_setting(value)
    except ValueError as e:
        raise ProfileError(f"{name}: deployment.prefill_chunk must be {e}") from None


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
    vs_floor: dict[str, float] = field(default_factory=dict)
    service_deadline_ms: float | None = None
    vision_backend: str = "onnxruntime"
    prefill_chunk: int | None = DEFAULT_PREFILL_CHUNK
    spin: str = DEFAULT_SPIN

    def __post_init__(self) -> None:
        if self.threads < 1:
            raise ProfileError(f"{self.name}: deployment.threads must be >= 1, got {self.threads}")
        if self.quantization not in RECIPES:
            raise ProfileError(f"{self.name}: deployment.quantization must be one of {RECIPES}, got {self.quantization!r}")
        if self.plan not in PLANS:
            raise ProfileError(f"{self.name}: deployment.plan must be one of {PLANS}, got {self.plan!r}")
        if self.vision_backend not in BACKENDS:
            raise ProfileError(f"{self.name}: deployment.vision_backend must be one of {BACKENDS}, got {self.vision_backend!r}")
        if self.prefill_chunk is not None:
            _chunk(self.name, self.prefill_chunk)
        if self.spin not in SPIN:
            raise ProfileError(f"{self.name}: deployment.spin must be one of {sorted(SPIN)}, got {self.spin!r}")
        if self.tiles_per_frame < 1:
            raise ProfileError(f"{self.name}: deployment.tiles_per_frame must be >= 1")
        for table in (self.p50_ms, self.p99_ms):
            for phase, ms in table.items():
                if phase not in PHASES:
                    raise ProfileError(f"{self.name}: budget for unknown phase {phase!r}; phases are {PHASES}")
                if not (isinstance(ms, (int, float)) and ms > 0):
                    raise ProfileError(f"{self.name}: budget {phase} must be a positive number of ms, got {ms!r}")
        for phase, ratio in self.vs_floor.items():
            if phase not in FLOOR_PHASES:
                raise ProfileError(f"{self.name}: budget.vs_floor for {phase!r}, which has no floor; phases with a "
                                   f"floor are {FLOOR_PHASES}")
            if not (isinstance(ratio, (int, float)) and ratio >= 1):
                raise ProfileError(f"{self.name}: budget.vs_floor {phase} must be a number >= 1 (a multiple of the "
                                   f"floor, which no run can beat), got {ratio!r}")
        if self.service_deadline_ms is not None and not self.service_deadline_ms > 0:
            raise ProfileError(f"{self.name}: service.deadline_ms must be > 0, got {self.service_deadline_ms!r}")

    @property
    def deadline_ms(self) -> float:
        """The service deadline this deployment implies: [service] deadline_ms, else the p99 end-to-end budget
        (a plan later than that is one the profile already calls a failure)."""
        if self.service_deadline_ms is not None:
            return float(self.service_deadline_ms)
        if "total" in self.p99_ms:
            return float(self.p99_ms["total"])
        raise ProfileError(f"{self.name}: sets neither [service] deadline_ms nor a p99 total budget, so it implies no "
                           "service deadline; add one of them or pass --deadline-ms")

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
                       peak_rss_mb=memory.get("peak_rss_mb"), peak_rss_vs_bundle=memory.get("peak_rss_vs_bundle"),
                       vs_floor=dict(budget.get("vs_floor", {})),
                       service_deadline_ms=d.get("service", {}).get("deadline_ms"),
                       vision_backend=dep.get("vision_backend", "onnxruntime"),
                       prefill_chunk=_chunk(d["name"], dep.get("prefill_chunk", DEFAULT_PREFILL_CHUNK)),
                       spin=dep.get("spin", DEFAULT_SPIN))
        except KeyError as e:
            raise ProfileError(f"profile {path} lacks {e}; see profiles/tiny-2core.toml for the layout") from None
