"""Every relative link in the README and docs/ resolves to a file of the repository: pages move (the lab
notebook takes what was measured and dropped), and a reader who follows a link must land on something."""

from __future__ import annotations

import re
from pathlib import Path

import pytest

ROOT = Path(__file__).resolve().parents[1]
PAGES = [ROOT / "README.md", *sorted(p for p in (ROOT / "docs").rglob("*.md"))]
LINK = re.compile(r"\]\(([^)\s]+)\)")  # [text](target) and ![alt](target)
FENCE = re.compile(r"```.*?```", re.S)


def relative_links(text: str) -> list[str]:
    """The link targets of a markdown page outside code blocks, less web addresses and in-page anchors."""
    return [t for t in LINK.findall(FENCE.sub("", text)) if not re.match(r"[a-z]+:", t) and not t.startswith("#")]


@pytest.mark.parametrize("page", PAGES, ids=lambda p: str(p.relative_to(ROOT)))
def test_every_relative_link_lands_on_a_file(page):
    missing = [t for t in relative_links(page.read_text()) if not (page.parent / t.split("#")[0]).exists()]
    assert not missing, f"{page.relative_to(ROOT)} links to what is not there: {missing}"


def test_the_link_finder_skips_code_web_addresses_and_anchors():
    text = "[a](x.md) ![b](fig/y.png#z) [c](https://e.org) [d](#here)\n```\n[e](not-a-link.md)\n```\n"
    assert relative_links(text) == ["x.md", "fig/y.png#z"]
