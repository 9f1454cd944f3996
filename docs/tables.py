"""Every table in docs/ that quotes a report, rendered from the committed reports into the page.

    .venv/bin/python docs/tables.py           # rewrite each marked table from its report (`make docs`)
    .venv/bin/python docs/tables.py --check   # exit 1 naming each table that differs (tests/test_docs_tables.py)

A page marks a rendered table with the name of what renders it, and this script owns what lies between:

    <!-- table: drive.main -->
    | planner | routes | DS | ...
    <!-- /table -->

so a number typed by hand into such a block, or a report changed without its page, shows as a difference. The
renderers are the closed-loop tables of docs/figures/drive_figures.py ("drive.NAME": NAME_table, one of its
PAGE_TABLES or NOTEBOOK_TABLES), and the table each tool prints of its own committed report: linkvla-eval's
("eval.NAME" for docs/reports/eval/NAME.json), linkvla-bench's ("bench.NAME", docs/reports/bench/NAME.json)
and linkvla-profile's ("profile.NAME", docs/reports/profile/NAME.json). A "cli.PROG" block (or "cli.PROG.SUBCOMMAND")
is that entry point's --help as argparse prints it at 100 columns, so the CLI reference (docs/reference/cli.md)
is the parsers' own text. A "contract.PRESET" table is core/contract.py's graph table at that preset's
dimensions, the table every bundle of that preset carries in bundle.json. A "can.NAME" table lists every message
and signal of bridge/assets/NAME.dbc as cantools reads it, the file the bus encodes and decodes with.
"""

from __future__ import annotations

import contextlib
import functools
import importlib
import importlib.util
import io
import json
import os
import re
import sys
import tomllib
from collections.abc import Callable
from pathlib import Path

DOCS = Path(__file__).resolve().parent
# a body never holds another marker, so an opening without its closing is found (blocks) instead of swallowing the
# tables after it; an empty body is a table not rendered yet
BLOCK = re.compile(r"(<!-- table: (?P<name>[\w.-]+) -->\n)(?P<body>(?:(?!<!-- /?table)[^\n]*\n)*?)(<!-- /table -->)")
OPENING = re.compile(r"<!-- table: [\w.-]+ -->")
SCRIPTS = tomllib.loads((DOCS.parent / "pyproject.toml").read_text())["project"]["scripts"]  # entry point -> module:main
HELP_COLUMNS = 100
DBC_DIR = DOCS.parent / "bridge" / "assets"
PRESETS = ("tiny", "internvl2-1b")  # the presets whose contract tables the reference shows


@functools.cache  # one module for every table a run renders, not one per table
def _drive_figures():
    spec = importlib.util.spec_from_file_location("drive_figures", DOCS / "figures" / "drive_figures.py")
    mod = importlib.util.module_from_spec(spec)
    spec.loader.exec_module(mod)
    return mod


def renderer(name: str) -> Callable[[], str]:
    """What renders the table `name` (module docstring); a clear error for a name nothing renders."""
    kind, _, what = name.partition(".")
    if kind == "drive":
        figures = _drive_figures()
        if f"{what}_table" in (*figures.PAGE_TABLES, *figures.NOTEBOOK_TABLES):
            return getattr(figures, f"{what}_table")
    elif kind == "contract" and what in PRESETS:
        return lambda: contract_table(what)
    elif kind == "contract" and what.startswith("simlingo-") and what.removeprefix("simlingo-") in PRESETS:
        return lambda: mlp_contract_table(what.removeprefix("simlingo-"))
    elif kind == "can" and (DBC_DIR / f"{what}.dbc").is_file():
        return lambda: can_table(DBC_DIR / f"{what}.dbc")
    elif kind == "cli" and what.partition(".")[0] in SCRIPTS:
        return lambda: cli_help(what)
    elif kind in REPORT_TABLES and (path := DOCS / "reports" / kind / f"{what}.json").is_file():
        return lambda: REPORT_TABLES[kind](json.loads(path.read_text()))
    raise KeyError(f"docs/tables.py: no renderer for table {name!r}; expected drive.NAME (NAME_table among "
                   "docs/figures/drive_figures.py's PAGE_TABLES and NOTEBOOK_TABLES), or eval.NAME, bench.NAME or "
                   "profile.NAME for a report docs/reports/KIND/NAME.json, or cli.PROG for an entry point of pyproject.toml, "
                   f"or contract.PRESET (contract.simlingo-PRESET: the MLP head) for one of {PRESETS}")


def _eval_table(report: dict) -> str:
    from linkvla.sim.evaluate import table

    return table(report["results"])


def _bench_table(report: dict) -> str:
    from linkvla.bench import table

    return table(report)


def _profile_table(report: dict) -> str:
    from linkvla.profiling.profile_run import table

    return table(report).markdown()


def contract_table(preset_name: str) -> str:
    """The ONNX contract at a preset's dimensions: each graph's inputs and outputs, the KV cache as one row."""
    from linkvla.core.contract import graph_table
    from linkvla.export.config import preset

    return contract_markdown(graph_table(preset(preset_name).graph_dims()))


def mlp_contract_table(preset_name: str) -> str:
    """The MLP head's (SimLingo's) ONNX contract on a preset's backbone."""
    from linkvla.core.contract import mlp_graph_table
    from linkvla.export.simlingo import simlingo_preset

    return contract_markdown(mlp_graph_table(simlingo_preset(preset_name).graph_dims()))


def contract_markdown(table: dict) -> str:
    """A graph table (core/contract.py's, or a bundle.json's "graphs") as markdown, the cache as one row."""
    from linkvla.core.contract import is_cache

    def cell(ios: list[dict]) -> str:
        plain = [f"`{io['name']}` {io['dtype']} {io['shape']}" for io in ios if not is_cache(io["name"])]
        cache = [io for io in ios if is_cache(io["name"])]
        if cache:  # key.0, value.0, key.1, ... : one shape for all
            kind = cache[0]["name"].split("_")[0]
            plain.append(f"`{kind}_key.i`, `{kind}_value.i` {cache[0]['dtype']} {cache[0]['shape']} for i < {len(cache) // 2}")
        return " · ".join(plain).replace("'", "")

    lines = ["| graph | inputs | outputs |", "|---|---|---|"]
    lines += [f"| {name} | {cell(g['inputs'])} | {cell(g['outputs'])} |" for name, g in table.items()]
    return "\n".join(lines)


def can_table(dbc: Path) -> str:
    """Every message of a DBC file and each of its signals: bits, type, scale and unit, named values."""
    import cantools

    lines = ["| message | id | bytes | signal | start bit, length | type | scale, unit | values |",
             "|---|---|---|---|---|---|---|---|"]
    for m in cantools.database.load_file(str(dbc)).messages:
        head = f"`{m.name}`" + (f" (every {m.cycle_time} ms)" if m.cycle_time else "")
        for i, sig in enumerate(m.signals):
            order = "Intel" if sig.byte_order == "little_endian" else "Motorola"
            kind = f"{'signed' if sig.is_signed else 'unsigned'}, {order}"
            unit = f"{sig.scale:g}" + (f" {sig.unit}" if sig.unit else "")
            values = ", ".join(f"{k} {v}" for k, v in sig.choices.items()) if sig.choices else ""
            lines.append(f"| {head if i == 0 else ''} | {f'0x{m.frame_id:03X}' if i == 0 else ''} | "
                         f"{m.length if i == 0 else ''} | `{sig.name}` | {sig.start}, {sig.length} | {kind} | {unit} | {values} |")
    return "\n".join(lines)


def cli_help(what: str) -> str:
    """`PROG [SUBCOMMAND] --help` of an entry point, in a text block, at a fixed width."""
    prog, _, sub = what.partition(".")
    module, _, func = SCRIPTS[prog].partition(":")
    main = getattr(importlib.import_module(module), func)
    out, width = io.StringIO(), os.environ.get("COLUMNS")
    os.environ["COLUMNS"] = str(HELP_COLUMNS)  # argparse wraps to the terminal's width
    try:
        with contextlib.redirect_stdout(out), contextlib.suppress(SystemExit):
            main([sub, "--help"] if sub else ["--help"])
    finally:
        if width is None:
            del os.environ["COLUMNS"]
        else:
            os.environ["COLUMNS"] = width
    return "```text\n" + out.getvalue() + "```"


# the report kinds under docs/reports/ -> the table their tool prints of one
REPORT_TABLES = {"eval": _eval_table, "bench": _bench_table, "profile": _profile_table}


def pages() -> list[Path]:
    return sorted(p for p in DOCS.rglob("*.md") if "reports" not in p.parts)


def blocks(text: str) -> list[tuple[str, str]]:
    """(name, body) of every marked table in a page, in order; ValueError for an opening marker without its
    closing."""
    found = [(m["name"], m["body"]) for m in BLOCK.finditer(text)]
    if len(found) != len(OPENING.findall(text)):
        raise ValueError(f"docs/tables.py: {len(OPENING.findall(text))} '<!-- table: NAME -->' markers but {len(found)} "
                         "whole blocks; close each table with '<!-- /table -->' on its own line")
    return found


def render(text: str) -> str:
    """The page with every marked table rendered afresh."""
    cache: dict[str, str] = {}

    def fill(m: re.Match) -> str:
        if m["name"] not in cache:
            cache[m["name"]] = renderer(m["name"])()
        return m.group(1) + cache[m["name"]] + "\n" + m.group(4)

    blocks(text)
    return BLOCK.sub(fill, text)


def main(argv: list[str] | None = None) -> int:
    check = "--check" in (sys.argv[1:] if argv is None else argv)
    stale, total = [], 0
    for page in pages():
        text = page.read_text()
        fresh = render(text)
        total += len(blocks(fresh))
        if fresh != text:
            stale += [f"{page.relative_to(DOCS.parent)}: {name}" for (name, old), (_, new)
                      in zip(blocks(text), blocks(fresh), strict=True) if old != new]
            if not check:
                page.write_text(fresh)
    if check and stale:
        print("tables that differ from what their reports render (run `make docs`):\n  " + "\n  ".join(stale))
        return 1
    if not check:
        print(f"rendered {total} tables"
              + (f", rewrote {len(stale)}" if stale else ", every one as it was"))
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
