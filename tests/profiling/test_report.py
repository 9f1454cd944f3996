"""A report's header: the command as given, a UTC date, the checkout's revision as git names it (marked dirty\nwhere tracked files changed), the CPU."""

import datetime
import importlib.metadata
import subprocess
from pathlib import Path

import numpy as np
import onnxruntime
import pytest
from linkvla.profiling.report import Table, cpu, header, revision

ROOT = Path(__file__).resolve().parents[2]


def test_the_header_names_the_command_date_revision_and_cpu():
    h = header(["linkvla-eval", "b", "--json", "x.json"])
    assert list(h) == ["command", "date", "revision", "cpu", "versions"] and h["command"] == ["linkvla-eval", "b", "--json", "x.json"]
    when = datetime.datetime.fromisoformat(h["date"])
    assert when.utcoffset() == datetime.timedelta(0)
    assert abs((datetime.datetime.now(datetime.timezone.utc) - when).total_seconds()) < 60
    assert h["cpu"] == cpu()
    git = subprocess.run(["git", "rev-parse", "--short", "HEAD"], capture_output=True, text=True, cwd=ROOT)
    if git.returncode:
        pytest.skip(f"the tests run outside a git checkout: {git.stderr.strip()}")
    dirty = [line for line in subprocess.run(["git", "status", "--porcelain", "--untracked-files=no"], capture_output=True,
                                             text=True, cwd=ROOT).stdout.splitlines() if not line[3:].startswith("docs/")]
    assert h["revision"] == git.stdout.strip() + ("-dirty" if dirty else "")


def test_a_change_to_a_tracked_file_marks_the_revision_dirty(tmp_path):
    def git(*args):
        subprocess.run(["git", "-c", "user.name=t", "-c", "user.email=t@t", *args], cwd=tmp_path, check=True,
                       capture_output=True)

    git("init", "-q")
    (tmp_path / "a.txt").write_text("one\n")
    git("add", "a.txt")
    git("commit", "-q", "-m", "one")
    head = subprocess.run(["git", "rev-parse", "--short", "HEAD"], cwd=tmp_path, capture_output=True, text=True).stdout.strip()
    (tmp_path / "untracked.txt").write_text("not the code of any commit, nor of this one\n")
    assert revision(tmp_path) == head
    (tmp_path / "docs").mkdir()
    (tmp_path / "docs" / "report.json").write_text("{}\n")
    git("add", "docs/report.json")
    git("commit", "-q", "-m", "a report")
    head = subprocess.run(["git", "rev-parse", "--short", "HEAD"], cwd=tmp_path, capture_output=True, text=True).stdout.strip()
    (tmp_path / "docs" / "report.json").write_text('{"a report": "written by a run"}\n')
    assert revision(tmp_path) == head  # a report a run writes into docs/ is not code
    (tmp_path / "a.txt").write_text("two\n")
    assert revision(tmp_path) == f"{head}-dirty"


def test_outside_a_checkout_the_revision_says_why(tmp_path):
    assert revision(tmp_path) == "unknown (not a git checkout)"


def test_the_versions_are_the_installed_packages_and_say_which_are_missing():
    v = header([])["versions"]
    assert v["numpy"] == np.__version__ and v["onnxruntime"] == onnxruntime.__version__
    try:
        genai = importlib.metadata.version("onnxruntime-genai")
    except importlib.metadata.PackageNotFoundError:
        genai = "not installed"
    assert v["onnxruntime-genai"] == genai


def test_a_table_is_markdown_with_numbers_at_their_precision():
    t = Table(("measure", "ms", "ratio"), (("prefill", 567.4, 1.6349), ("frame", 3372.0, None), ("x", 0.01234, "n/a"), ("rss", 1248, 3)))
    assert t.markdown() == ("| measure | ms | ratio |\n"
                            "|---|---|---|\n"
                            "| prefill | 567.4 | 1.63 |\n"
                            "| frame | 3,372 |  |\n"
                            "| x | 0.0123 | n/a |\n"
                            "| rss | 1,248 | 3 |")
