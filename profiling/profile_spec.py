"""A deployment profile (profiles/*.toml): what it deploys and the latency and memory budgets it sets.

    name = "tiny-2core"
    [deployment]  threads, model ("default" or a preset), quantization, tiles_per_frame, plan, commentary, bundle,
                  vision_backend ("onnxruntime", the default, or "openvino"),
                  prefill_chunk (tokens a prefill call takes at most; 0: the whole prompt in one call; default
                  the runtime's DEFAULT_PREFILL_CHUNK), spin (how onnxruntime's pools wait for work, a key of
                  runtime.phases.SPIN; default "during-run")
    [budget.p50_ms] / [budget.p99_ms]  per phase (PHASES), ms      [budget.memory]  peak_rss_mb, peak_rss_vs_bundle
    [budget.vs_floor]  per phase (FLOOR_PHASES), the most its p50 may be as a multiple of its floor on the CPU it
                  runs on (profiling/floors.py): a budget that carries across CPUs, where milliseconds do not
    [service]  deadline_ms (optional): how long `linkvla-run --zenoh --profile` lets a plan stay fresh on CAN
    [measured]  total_p50_ms, total_p99_ms (optional): what the whole frame took where the deployment was
                measured, and cpu: the CPU it was measured on, since another CPU class takes several times as
                long (`linkvla-profile --tune` writes it; `linkvla-drive --latency PROFILE.toml` reads it)

Profile.load reads a file and Profile.to_toml writes one: the one place that knows the layout.
"""

from __future__ import annotations

import json
import tomllib
from dataclasses import dataclass, field
from pathlib import Path

from linkvla.core.bundle_format import RECIPES
from linkvla.runtime.engine import MLP_PLAN, PLANS
from linkvla.runtime.openvino_vision import BACKENDS
from linkvla.runtime.phases import DEFAULT_PREFILL_CHUNK, DEFAULT_SPIN, SPIN, prefill_chunk_setting

# answer and drive: an MLP-head (SimLingo) bundle's, runtime/mlp_phases.py
PHASES = ("preprocess", "prompt", "encode_image", "prefill", "commentary", "prefill_goals", "interpolate", "refine",
          "decode", "answer", "drive", "decode_tokens", "action", "total")


FLOOR_PHASES = ("encode_image", "prefill", "refine", "answer", "drive", "action", "total")  # what profiling/floors.py bounds


class ProfileError(ValueError):
    """A profile file that does not say what a profile must; the message names the field."""


def _chunk(name: str, value) -> int | None:
    """TOML has no null: 0 says "the whole prompt in one call"."""
    try:
        return prefill_chunk_setting(value)
    except ValueError as e:
        raise ProfileError(f"{name}: deployment.prefill_chunk must be {e}") from None


@dataclass(frozen=True)
class Measured:
    """[measured]: the whole frame's p50 and p99 where this deployment ran, in ms, and the CPU it ran on."""

    total_p50_ms: float
    total_p99_ms: float
    cpu: str | None = None  # as profiling.report.cpu_name names it; a hand-written profile may say it in words

    def __post_init__(self) -> None:
        if not 0 < self.total_p50_ms <= self.total_p99_ms:
            raise ProfileError(f"[measured] needs 0 < total_p50_ms <= total_p99_ms, got {self.total_p50_ms!r} and "
                               f"{self.total_p99_ms!r}")

    @classmethod
    def from_table(cls, table: dict) -> "Measured":
        try:
            return cls(float(table["total_p50_ms"]), float(table["total_p99_ms"]), table.get("cpu"))
        except (KeyError, TypeError, ValueError) as e:
            raise ProfileError(f"a profile needs a [measured] table with total_p50_ms and total_p99_ms "
                               f"({type(e).__name__}: {e})") from None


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
    measured: Measured | None = None

    def __post_init__(self) -> None:
        if self.threads < 1:
            raise ProfileError(f"{self.name}: deployment.threads must be >= 1, got {self.threads}")
        if self.quantization not in RECIPES:
            raise ProfileError(f"{self.name}: deployment.quantization must be one of {RECIPES}, got {self.quantization!r}")
        if self.plan not in (*PLANS, MLP_PLAN):
            raise ProfileError(f"{self.name}: deployment.plan must be one of {(*PLANS, MLP_PLAN)}, got {self.plan!r}")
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

    @staticmethod
    def _read(path: str | Path) -> dict:
        path = Path(path)
        try:
            return tomllib.loads(path.read_text())
        except (OSError, tomllib.TOMLDecodeError) as e:
            raise ProfileError(f"cannot read profile {path}: {e}") from None

    @classmethod
    def load(cls, path: str | Path) -> "Profile":
        d = cls._read(path)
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
                       spin=dep.get("spin", DEFAULT_SPIN),
                       measured=Measured.from_table(d["measured"]) if "measured" in d else None)
        except KeyError as e:
            raise ProfileError(f"profile {path} lacks {e}; see profiles/tiny-2core.toml for the layout") from None

    @classmethod
    def load_measured(cls, path: str | Path) -> Measured:
        """The [measured] table alone: a file that records where a deployment ran need not say what it deploys."""
        d = cls._read(path)
        if "measured" not in d:
            raise ProfileError(f"{path}: a profile needs a [measured] table with total_p50_ms and total_p99_ms")
        return Measured.from_table(d["measured"])

    def to_toml(self, comments: list[str] = ()) -> str:
        """The profile as Profile.load reads it back, each comment line first as `# line`."""
        lines = [f"# {c}" for c in comments]
        lines += [f"name = {_value(self.name)}", "", "[deployment]",
                  *_pairs({"threads": self.threads, "model": self.model, "quantization": self.quantization,
                           "tiles_per_frame": self.tiles_per_frame, "plan": self.plan, "commentary": self.commentary,
                           "vision_backend": self.vision_backend, "prefill_chunk": self.prefill_chunk or 0,
                           "spin": self.spin, "bundle": self.bundle})]
        memory = {"peak_rss_mb": self.peak_rss_mb, "peak_rss_vs_bundle": self.peak_rss_vs_bundle}
        tables = {"budget.p50_ms": self.p50_ms, "budget.p99_ms": self.p99_ms, "budget.vs_floor": self.vs_floor,
                  "budget.memory": memory, "service": {"deadline_ms": self.service_deadline_ms},
                  "measured": vars(self.measured) if self.measured is not None else {}}
        for table, values in tables.items():
            if any(v is not None for v in values.values()):
                lines += ["", f"[{table}]", *_pairs(values)]
        return "\n".join(lines) + "\n"


def _value(v) -> str:
    """A TOML value: the profile's strings, integers, floats and booleans (a JSON string is a TOML basic string)."""
    if isinstance(v, bool):
        return str(v).lower()
    if isinstance(v, str):
        return json.dumps(v)
    if isinstance(v, int):
        return str(v)
    return repr(float(v))


def _pairs(values: dict) -> list[str]:
    """`key = value` lines, None left out (TOML has no null)."""
    return [f"{k} = {_value(v)}" for k, v in values.items() if v is not None]
