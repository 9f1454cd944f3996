"""A report's header: the command as given, a UTC date, the checkout's revision as git names it (marked dirty\nwhere tracked files changed), the CPU."""

import datetime
import subprocess
from pathlib import Path

import pytest
from linkvla.runtime.profile_run import cpu
from linkvla.runtime.report import header, revision

ROOT = Path(__file__).resolve().parents[2]


def test_the_header_names_the_command_date_revision_and_cpu():
    h = header(["linkvla-eval", "b", "--json", "x.json"])
    assert list(h) == ["command", "date", "revision", "cpu"] and h["command"] == ["linkvla-eval", "b", "--json", "x.json"]
    when = datetime.datetime.fromisoformat(h["date"])
    assert when.utcoffset() == datetime.timedelta(0)
    assert abs((datetime.datetime.now(datetime.timezone.utc) - when).total_seconds()) < 60
    assert h["cpu"] == cpu()
    git = subprocess.run(["git", "rev-parse", "--short", "HEAD"], capture_output=True, text=True, cwd=ROOT)
    if git.returncode:
        pytest.skip(f"the tests run outside a git checkout: {git.stderr.strip()}")
    dirty = subprocess.run(["git", "status", "--porcelain", "--untracked-files=no"], capture_output=True, text=True,
                           cwd=ROOT).stdout.strip()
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
    (tmp_path / "a.txt").write_text("two\n")
    assert revision(tmp_path) == f"{head}-dirty"


def test_outside_a_checkout_the_revision_says_why(tmp_path):
    assert revision(tmp_path) == "unknown (not a git checkout)"
