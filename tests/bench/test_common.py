"""What every benchmark shares: its timing, its report's envelope, its table."""

from __future__ import annotations

from linkvla.bench import common
from linkvla.bench.common import median_ms, report
from linkvla.runtime.report import header


def test_median_ms_is_the_median_after_the_warm_up(monkeypatch):
    # a clock that advances 1, 2, ... 9 ms a call: two warm-up calls are not timed, then 3, 5 and 4 ms
    ticks = iter([0, 3, 3, 8, 8, 12])
    monkeypatch.setattr(common.time, "perf_counter", lambda: next(ticks) / 1e3)
    calls = []
    assert median_ms(lambda: calls.append(1), runs=3, warmup=2) == 4.0
    assert len(calls) == 5


def test_the_report_says_how_to_make_it_again():
    r = report("roofline", header(["linkvla-bench", "roofline"]), {"runs": 3}, {"memory_gb_s": 1.0})
    assert list(r) == ["command", "date", "revision", "cpu", "versions", "bench", "settings", "results"]
    assert r["command"] == ["linkvla-bench", "roofline"] and r["bench"] == "roofline"
    assert r["settings"] == {"runs": 3} and r["results"] == {"memory_gb_s": 1.0}
