"""The profile report as a PNG: per-phase p50 / p99 bars and the end-to-end histogram (needs matplotlib)."""

from __future__ import annotations

from pathlib import Path

import matplotlib

matplotlib.use("Agg")  # files only, never a window
import matplotlib.pyplot as plt  # noqa: E402  (after the backend is chosen)

from .profile_spec import PHASES  # noqa: E402


def chart(report: dict, path: Path) -> None:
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
