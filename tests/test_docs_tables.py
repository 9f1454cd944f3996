"""The docs' tables are what the committed reports render (docs/tables.py): a number typed by hand into a marked
table, or a report changed without its page, fails here; and the pages keep the markers of the tables they quote,
so a table cannot leave the check by losing its marker."""

from __future__ import annotations

import importlib.util
import json
import os
from pathlib import Path

import pytest

ROOT = Path(__file__).resolve().parents[1]


def _load(name: str, path: Path):
    spec = importlib.util.spec_from_file_location(name, path)
    mod = importlib.util.module_from_spec(spec)
    spec.loader.exec_module(mod)
    return mod


tables = _load("docs_tables", ROOT / "docs" / "tables.py")


@pytest.mark.parametrize("page", tables.pages(), ids=lambda p: str(p.relative_to(ROOT)))
def test_every_marked_table_is_what_its_report_renders(page):
    text = page.read_text()
    for (name, body), (_, fresh) in zip(tables.blocks(text), tables.blocks(tables.render(text)), strict=True):
        assert body == fresh, f"{page.relative_to(ROOT)}: table {name} differs from its report (run `make docs`)"


def test_the_pages_mark_every_table_they_quote():
    figures = tables._drive_figures()
    marked = {p.relative_to(ROOT).as_posix(): {n for n, _ in tables.blocks(p.read_text())} for p in tables.pages()}
    assert {f"drive.{n.removesuffix('_table')}" for n in figures.PAGE_TABLES} <= marked["docs/drive.md"]
    assert {f"drive.{n.removesuffix('_table')}" for n in figures.NOTEBOOK_TABLES} <= marked[
        "docs/notebook/2026-12-22-closed-loop-recipes.md"]
    assert "eval.default" in marked["docs/model-card.md"]
    # the reference pages are rendered from the code and files they describe
    assert "can.linkvla" in marked["docs/reference/can.md"] and "contract.internvl2-1b" in marked["docs/export.md"]
    # performance.md quotes a roofline and a profile of each CPU class it names, from reports
    perf = marked["docs/performance.md"]
    assert any(n.startswith("bench.roofline-") for n in perf) and any(n.startswith("profile.internvl2-1b") for n in perf)
    from linkvla.bench import SUBCOMMANDS

    # the CLI reference shows every entry point's parser and every benchmark's
    assert {f"cli.{prog}" for prog in tables.SCRIPTS} | {f"cli.linkvla-bench.{s}" for s in SUBCOMMANDS} <= marked[
        "docs/reference/cli.md"]


def test_a_number_typed_into_a_table_is_found_and_rendered_over(tmp_path, monkeypatch):
    real = tables.renderer("eval.default")()
    typed = real.replace("**", "**9", 1)  # a hand edit of the first mean
    page = tmp_path / "page.md"
    page.write_text(f"# A page\n\n<!-- table: eval.default -->\n{typed}\n<!-- /table -->\n\nprose\n")
    monkeypatch.setattr(tables, "pages", lambda: [page])
    monkeypatch.setattr(tables, "DOCS", tmp_path)
    monkeypatch.setattr(tables, "renderer", lambda name: lambda: real)
    assert tables.main(["--check"]) == 1 and typed in page.read_text()
    assert tables.main([]) == 0
    assert page.read_text() == f"# A page\n\n<!-- table: eval.default -->\n{real}\n<!-- /table -->\n\nprose\n"
    assert tables.main(["--check"]) == 0


def test_the_cli_reference_is_the_parsers_help():
    block = tables.renderer("cli.linkvla-bench.roofline")()
    assert block.startswith("```text\nusage: linkvla-bench roofline [-h] [--runs RUNS]") and block.endswith("```")
    assert "--gemm M K N" in block and len(block.splitlines()[1]) <= tables.HELP_COLUMNS  # argparse wrapped it


def test_the_contract_reference_is_the_table_bundles_carry():
    # the shipped bundle's bundle.json holds the table export wrote: the page's rendering of the code's table
    # at the tiny preset must be the same, and the real-size page names every cache tensor of 24 layers
    manifest = json.loads((ROOT / "core" / "assets" / "default-bundle" / "bundle.json").read_text())
    assert tables.contract_markdown(manifest["graphs"]) == tables.renderer("contract.tiny")()
    real = tables.renderer("contract.internvl2-1b")()
    assert "`past_key.i`, `past_value.i` float32 [1, 2, past, 64] for i < 24" in real and "[1, 157313]" in real


def test_a_table_nothing_renders_is_refused_by_name():
    with pytest.raises(KeyError, match="no renderer for table 'drive.nonesuch'"):
        tables.renderer("drive.nonesuch")
    for kind in ("eval", "bench", "profile"):
        with pytest.raises(KeyError, match="docs/reports/KIND/NAME.json"):
            tables.renderer(f"{kind}.no-such-report")


@pytest.mark.parametrize("kind", ["bench", "profile"])
def test_a_tools_report_renders_as_the_tool_printed_it(kind, tmp_path, monkeypatch, capsys):
    # the tool's own run, its report committed under reports/KIND/: the page's table is what the tool printed
    out = tmp_path / "reports" / kind / "run.json"
    out.parent.mkdir(parents=True)
    if kind == "bench":
        from linkvla.apps.bench import main

        argv = ["roofline", "--runs", "1", "--gemm", "32", "64", "64", "--copy-mb", "4", "--threads", "1"]
    else:
        from linkvla.apps.profile import main

        argv = [str(ROOT / "profiles" / "tiny-2core.toml"), "--frames", "2", "--warmup", "1"]
    cores = os.sched_getaffinity(0)
    try:
        main([*argv, "--report", str(out)])
    finally:
        os.sched_setaffinity(0, cores)
    printed = capsys.readouterr().out
    monkeypatch.setattr(tables, "DOCS", tmp_path)
    rendered = tables.renderer(f"{kind}.run")()
    assert rendered.startswith("| ") and f"{rendered}\n" in printed


def test_an_empty_block_is_rendered_and_an_unclosed_one_refused_without_touching_the_next(monkeypatch):
    monkeypatch.setattr(tables, "renderer", lambda name: lambda: f"| {name} |\n|---|")
    two = "<!-- table: eval.a -->\n<!-- /table -->\n\ntext\n<!-- table: eval.b -->\n| old |\n<!-- /table -->\n"
    assert tables.render(two) == ("<!-- table: eval.a -->\n| eval.a |\n|---|\n<!-- /table -->\n\ntext\n"
                                  "<!-- table: eval.b -->\n| eval.b |\n|---|\n<!-- /table -->\n")
    unclosed = "<!-- table: eval.a -->\n| typed |\n\n<!-- table: eval.b -->\n| old |\n<!-- /table -->\n"
    with pytest.raises(ValueError, match="2 '<!-- table: NAME -->' markers but 1 whole blocks"):
        tables.render(unclosed)
