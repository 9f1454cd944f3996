"""What every benchmark shares: its report's envelope."""

from __future__ import annotations

from linkvla.bench.common import report
from linkvla.profiling.report import header


def test_the_report_says_how_to_make_it_again():
    r = report("roofline", header(["linkvla-bench", "roofline"]), {"runs": 3}, {"memory_gb_s": 1.0})
    assert list(r) == ["command", "date", "revision", "cpu", "versions", "bench", "settings", "results"]
    assert r["command"] == ["linkvla-bench", "roofline"] and r["bench"] == "roofline"
    assert r["settings"] == {"runs": 3} and r["results"] == {"memory_gb_s": 1.0}
