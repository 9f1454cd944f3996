"""linkvla-bench: every benchmark of the toolkit, one subcommand each (apps/bench.py).

Each subcommand module has NAME, HELP, RUNS (its default --runs), add_arguments(parser), run(args) -> results
and table(results) -> bench.common.Table. Their reports (bench.common.report) are the numbers the docs quote:
docs/tables.py renders "bench.NAME" tables from docs/reports/bench/NAME.json with table() below.
"""

from __future__ import annotations

import importlib

# subcommand -> module; the modules import their heavy dependencies (torch, OpenVINO, zenoh) only when run
SUBCOMMANDS = {
    "roofline": "linkvla.bench.roofline",
    "plans": "linkvla.bench.plans",
    "prefill": "linkvla.bench.prefill",
    "pools": "linkvla.bench.pools",
    "decode": "linkvla.bench.decode",
    "peers": "linkvla.bench.peers",
    "genai": "linkvla.bench.genai",
    "recipes": "linkvla.bench.recipes",
    "train": "linkvla.bench.train",
    "soak": "linkvla.bench.soak",
}


def subcommand(name: str):
    """The module of subcommand `name`; KeyError naming the ones there are."""
    if name not in SUBCOMMANDS:
        raise KeyError(f"linkvla-bench has no subcommand {name!r}; it has {', '.join(SUBCOMMANDS)}")
    return importlib.import_module(SUBCOMMANDS[name])


def table(report: dict) -> str:
    """The markdown table of a report written by linkvla-bench: what it printed when it ran."""
    return subcommand(report["bench"]).table(report["results"]).markdown()
