"""What every JSON report the toolkit writes opens with: the command, the date, the git revision and the CPU.

A timing or a score means little without the machine and the code it came from (CPUs differ in the int8 and
bf16 kernels they allow: runtime.profile_run.cpu), and the docs render their tables from committed reports, so
a report must say how to make it again.
"""

from __future__ import annotations

import datetime
import subprocess
from pathlib import Path

from .profile_run import cpu


def revision(where: Path = Path(__file__).parent) -> str:
    """The short git revision of the checkout `where` lies in, with "-dirty" where tracked files differ from it
    (the report then came from code no commit holds), or why there is none (an installed wheel)."""
    try:
        out = subprocess.run(["git", "rev-parse", "--short", "HEAD"], capture_output=True, text=True, timeout=10,
                             cwd=where)
        if out.returncode != 0:
            return "unknown (not a git checkout)"
        changed = subprocess.run(["git", "diff", "--quiet", "HEAD", "--"], capture_output=True, timeout=30, cwd=where)
    except (OSError, subprocess.TimeoutExpired) as e:
        return f"unknown ({type(e).__name__})"
    return out.stdout.strip() + ("-dirty" if changed.returncode == 1 else "")


def header(command: list[str]) -> dict:
    """{command, date (UTC, ISO 8601), revision, cpu}: the first keys of a report."""
    return {"command": list(command), "date": datetime.datetime.now(datetime.timezone.utc).isoformat(timespec="seconds"),
            "revision": revision(), "cpu": cpu()}
