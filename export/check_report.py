"""What every `linkvla-export --check` step shares: the float32 tolerance, the error it raises and its report."""

from __future__ import annotations

from dataclasses import dataclass, field

from linkvla.runtime.bundle import BundleError

FLOAT_TOLERANCE = 1e-4  # float32 graphs against PyTorch, on every golden output


class CheckError(BundleError):
    """The bundle is readable but wrong: contract, numerics or provenance."""


@dataclass
class CheckReport:
    lines: list[str] = field(default_factory=list)
    deviation_m: dict[str, dict[str, float]] = field(default_factory=dict)
    min_logit_r: float = 1.0
    backend_deviation_m: dict[str, dict] = field(default_factory=dict)  # another backend's golden deviations

    def add(self, line: str) -> None:
        self.lines.append(line)
