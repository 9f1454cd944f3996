"""What every benchmark shares: what its report holds, its progress bars and its errors.

A benchmark's numbers mean little without the machine, the code and the library versions they came from, and
these machines drift within an hour: so a benchmark times with medians after a warm-up (runtime.roofline's
median_ms, the profiler's too), interleaves what it compares, and writes a report that says how to make it again (profiling/report.py's header, plus the versions of
the packages that set the speed). Its rows (runtime.report.Table) are what `linkvla-bench` prints and what
docs/tables.py renders into the docs from the committed report, one markdown table for both.
"""

from __future__ import annotations

import sys
from collections.abc import Iterable, Iterator
from pathlib import Path
from typing import TypeVar

T = TypeVar("T")


class BenchError(RuntimeError):
    """A benchmark cannot run as asked; the message says what it expected and what to do."""


def progress(items: Iterable[T], desc: str, total: int | None = None) -> Iterator[T]:
    """items, with a progress bar on stderr for the long benchmarks (tqdm: the drive and train extras have it)."""
    from tqdm import tqdm

    return iter(tqdm(items, desc=desc, total=total, file=sys.stderr, leave=False, dynamic_ncols=True))


def progress_bar(total: int, desc: str, unit: str = "it"):
    """A progress bar on stderr to update by hand, for a benchmark that runs for a time rather than a count."""
    from tqdm import tqdm

    return tqdm(total=total, desc=desc, unit=unit, file=sys.stderr, leave=False, dynamic_ncols=True)


def report(bench: str, head: dict, settings: dict, results: dict) -> dict:
    """The report of one run: how to make it again (runtime.report.header, taken as the run started, so its date
    and revision are those of the code that ran; the settings), then its results."""
    return {**head, "bench": bench, "settings": settings, "results": results}


def profiled_session(graph: Path, threads: int, prefix: Path):
    """An onnxruntime CPU session of `graph` with the runtime's options (runtime.phases.session_options) and its
    profiler on, writing under `prefix`; read each run back with kernel_ms."""
    import onnxruntime as ort
    from linkvla.runtime.phases import session_options

    so = session_options(threads)
    so.enable_profiling = True
    so.profile_file_prefix = str(prefix)
    return ort.InferenceSession(str(graph), so, providers=["CPUExecutionProvider"])


def kernel_ms(trace: list[dict], run: int) -> dict[str, float]:
    """Kernel milliseconds per operator type in the `run`-th model run (in time order) of an onnxruntime
    session's profile (`SessionOptions.enable_profiling`), the graph as onnxruntime optimised it."""
    runs = sorted((e for e in trace if e.get("cat") == "Session" and e.get("name") == "model_run"), key=lambda e: e["ts"])
    lo, hi = runs[run]["ts"], runs[run]["ts"] + runs[run]["dur"]
    by_op: dict[str, float] = {}
    for e in trace:
        if e.get("cat") == "Node" and e["name"].endswith("_kernel_time") and lo <= e["ts"] <= hi:
            op = e["args"]["op_name"]
            by_op[op] = by_op.get(op, 0.0) + e["dur"] / 1e3
    return by_op
