"""What every `linkvla-export --check` step shares: the float32 tolerance, the error it raises and its report."""

from __future__ import annotations

from dataclasses import dataclass, field

import numpy as np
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


def torch_missing(report: CheckReport) -> bool:
    """True, and said in the report, when torch is not installed: the source's PyTorch re-run is then skipped."""
    try:
        import torch  # noqa: F401
    except ImportError:
        report.add("source: torch not installed, PyTorch re-run skipped (golden outputs were checked)")
        return True
    return False


def check_fresh_golden(cases: list[dict], fresh: list[dict]) -> None:
    """The stored golden outputs against a fresh PyTorch run of the source model, so a bundle cannot pass with
    golden data of another model."""
    for i, (case, outputs) in enumerate(zip(cases, fresh, strict=True)):
        for key, value in outputs.items():
            if value.shape != case[key].shape or not np.allclose(value, case[key], atol=1e-5, rtol=0):
                raise CheckError(f"golden case {i}: stored {key} is not what the source model computes; the bundle "
                                 "was exported from other weights than bundle.json names")
