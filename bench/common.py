"""What every benchmark shares: how it times, what its report holds, and how its rows print.

A benchmark's numbers mean little without the machine, the code and the library versions they came from, and
these machines drift within an hour: so a benchmark times with medians after a warm-up, interleaves what it
compares, and writes a report that says how to make it again (runtime/report.py's header, plus the versions of
the packages that set the speed). Its rows are what `linkvla-bench` prints and what docs/tables.py renders into
the docs from the committed report, one markdown table for both.
"""

from __future__ import annotations

import importlib.metadata
import statistics
import sys
import time
from collections.abc import Callable, Iterable, Iterator
from dataclasses import dataclass
from typing import TypeVar

from linkvla.runtime.report import header

# the packages whose kernels or graphs set a benchmark's speed; a missing one is reported as such
VERSIONED = ("numpy", "onnxruntime", "onnx", "openvino", "nncf", "torch", "tokenizers", "onnxruntime-genai", "eclipse-zenoh")
T = TypeVar("T")


class BenchError(RuntimeError):
    """A benchmark cannot run as asked; the message says what it expected and what to do."""


def median_ms(fn: Callable[[], object], runs: int, warmup: int = 2) -> float:
    """The median wall time of fn() over `runs` calls after `warmup` calls, in milliseconds."""
    for _ in range(warmup):
        fn()
    times = []
    for _ in range(runs):
        t0 = time.perf_counter()
        fn()
        times.append((time.perf_counter() - t0) * 1e3)
    return statistics.median(times)


def versions() -> dict[str, str]:
    """package -> installed version, or 'not installed'."""
    out = {}
    for name in VERSIONED:
        try:
            out[name] = importlib.metadata.version(name)
        except importlib.metadata.PackageNotFoundError:
            out[name] = "not installed"
    return out


def progress(items: Iterable[T], desc: str, total: int | None = None) -> Iterator[T]:
    """items, with a progress bar on stderr for the long benchmarks (tqdm: the drive and train extras have it)."""
    from tqdm import tqdm

    return iter(tqdm(items, desc=desc, total=total, file=sys.stderr, leave=False, dynamic_ncols=True))


def report(bench: str, argv: list[str], settings: dict, results: dict) -> dict:
    """The report of one run: how to make it again (header, versions, settings), then its results."""
    return {**header(argv), "bench": bench, "versions": versions(), "settings": settings, "results": results}


@dataclass(frozen=True)
class Table:
    """A benchmark's rows as printed and as the docs render them."""

    columns: tuple[str, ...]
    rows: tuple[tuple[object, ...], ...]

    def markdown(self) -> str:
        lines = ["| " + " | ".join(self.columns) + " |", "|" + "---|" * len(self.columns)]
        lines += ["| " + " | ".join(_cell(v) for v in row) + " |" for row in self.rows]
        return "\n".join(lines)


def _cell(v: object) -> str:
    if v is None:
        return ""
    if isinstance(v, float):
        return f"{v:,.3g}" if abs(v) < 10 else f"{v:,.0f}" if abs(v) >= 1000 else f"{v:.1f}"
    return str(v)
