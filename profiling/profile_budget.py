"""Does a profile's report meet its budgets (ms, multiples of the floor, memory)? Every exceeded budget, named by
phase."""

from __future__ import annotations

from .profile_spec import Profile


def check(profile: Profile, report: dict) -> list[str]:
    """Every exceeded budget, naming the phase."""
    failures = []
    for q, table in (("p50", profile.p50_ms), ("p99", profile.p99_ms)):
        for phase, budget in table.items():
            if phase not in report["phases_ms"]:
                failures.append(f"{phase}: budgeted but not measured in a {profile.plan} plan")
            elif (got := report["phases_ms"][phase][q]) > budget:
                failures.append(f"{phase} {q} {got:.2f} ms > budget {budget:g} ms ({got / budget:.1f}x)")
    for phase, ratio in profile.vs_floor.items():
        if not report.get("floors_ms"):
            failures.append(f"{phase}: budgeted against its floor, but this run has no floors ({report.get('no_floors')})")
        elif phase not in report["vs_floor"]:
            failures.append(f"{phase}: budgeted against its floor but not measured in a {profile.plan} plan")
        elif (got := report["vs_floor"][phase]) > ratio:
            failures.append(f"{phase} p50 {report['phases_ms'][phase]['p50']:.2f} ms = {got:.2f}x its floor "
                            f"{report['floors_ms'][phase]:.2f} ms > budget {ratio:g}x ({got / ratio:.2f}x over)")
    if profile.peak_rss_mb is not None and report["peak_rss_mb"] > profile.peak_rss_mb:
        failures.append(f"peak RSS {report['peak_rss_mb']:.0f} MB > budget {profile.peak_rss_mb:g} MB")
    if profile.peak_rss_vs_bundle is not None and report["peak_rss_mb"] > profile.peak_rss_vs_bundle * report["bundle_mb"]:
        failures.append(f"peak RSS {report['peak_rss_mb']:.0f} MB > {profile.peak_rss_vs_bundle:g} x bundle "
                        f"({report['bundle_mb']:.0f} MB)")
    return failures
