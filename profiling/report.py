"""What every JSON report the toolkit writes opens with (the command, the date, the git revision, the CPU and
the versions of the packages that set its numbers), and the markdown table its rows print as.

A timing or a score means little without the machine and the code it came from (CPUs differ in the int8 and
bf16 kernels they allow: cpu below), and the docs render their tables from committed reports, so
a report must say how to make it again. A report's table is the same whether printed when it ran or rendered
from the committed report into a page (docs/tables.py).
"""

from __future__ import annotations

import datetime
import importlib.metadata
import subprocess
from dataclasses import dataclass
from pathlib import Path

# the packages whose kernels, graphs or draws set a report's numbers; a missing one is reported as such
VERSIONED = ("numpy", "onnxruntime", "onnx", "openvino", "nncf", "torch", "tokenizers", "onnxruntime-genai", "eclipse-zenoh")


# The instruction sets that decide which int8 / bf16 kernels onnxruntime and OpenVINO can use
ISA_FLAGS = ("avx2", "avx_vnni", "avx512f", "avx512_vnni", "avx512_bf16", "amx_int8", "amx_bf16")


def cpu(info: Path = Path("/proc/cpuinfo")) -> dict:
    """The CPU a profile ran on: its model name and which of ISA_FLAGS it has (Linux /proc/cpuinfo). Timings
    from CPUs with different flags are not comparable: without VNNI or AMX, int8 GEMMs and bf16 run slower."""
    if not info.is_file():
        return {"model": "unknown (no /proc/cpuinfo)", "flags": []}
    fields = {k.strip(): v.strip() for k, v in (line.split(":", 1) for line in info.read_text().splitlines() if ":" in line)}
    flags = set(fields.get("flags", "").split())  # the last core's; the cores of one machine share them
    return {"model": fields.get("model name", "unknown"), "flags": [f for f in ISA_FLAGS if f in flags]}


def cpu_name(c: dict) -> str:
    """A CPU as reports and profiles name it: its model and the ISA flags that decide its int8 and bf16 rates."""
    return f"{c['model']} ({', '.join(c['flags']) or 'none of ' + ', '.join(ISA_FLAGS)})"


def revision(where: Path = Path(__file__).parent) -> str:
    """The short git revision of the checkout `where` lies in, with "-dirty" where tracked files outside docs/
    differ from it (the report then came from code no commit holds), or why there is none (an installed wheel)."""
    try:
        out = subprocess.run(["git", "rev-parse", "--short", "HEAD"], capture_output=True, text=True, timeout=10,
                             cwd=where)
        if out.returncode != 0:
            return "unknown (not a git checkout)"
        # docs/ left out: the reports a run writes are tracked there, and pages change nothing a report measures
        changed = subprocess.run(["git", "diff", "--quiet", "HEAD", "--", ":/", ":(exclude,top)docs"], capture_output=True,
                                 timeout=30, cwd=where)
    except (OSError, subprocess.TimeoutExpired) as e:
        return f"unknown ({type(e).__name__})"
    return out.stdout.strip() + ("-dirty" if changed.returncode == 1 else "")


def header(command: list[str]) -> dict:
    """{command, date (UTC, ISO 8601), revision, cpu, versions}: the first keys of a report."""
    return {"command": list(command), "date": datetime.datetime.now(datetime.timezone.utc).isoformat(timespec="seconds"),
            "revision": revision(), "cpu": cpu(), "versions": versions()}


def versions() -> dict[str, str]:
    """package -> installed version, or 'not installed'."""
    out = {}
    for name in VERSIONED:
        try:
            out[name] = importlib.metadata.version(name)
        except importlib.metadata.PackageNotFoundError:
            out[name] = "not installed"
    return out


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
    if isinstance(v, int) and not isinstance(v, bool):
        return f"{v:,}"
    if isinstance(v, float):
        return f"{v:,.3g}" if abs(v) < 10 else f"{v:,.0f}" if abs(v) >= 1000 else f"{v:.1f}"
    return str(v)

