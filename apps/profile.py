"""linkvla-profile: plan N frames under a deployment profile on 2 cores and check its latency budgets.

    linkvla-profile profiles/tiny-2core.toml                    # exits 1 when a budget is exceeded
    linkvla-profile profiles/internvl2-1b-2core.toml --frames 20 --report out/real.json

Restricts the process to `threads` cores (CPU affinity) and onnxruntime to `threads` intra-op threads,
measures this CPU's roofline on those cores (profiling/roofline.py), warms up, plans the frames, measures the
roofline again, and reports p50 / p90 / p99 per phase and end to end, each phase's floor (at the mean of the two
rooflines) and its p50 as a multiple of it (profiling/floors.py), peak RSS, and the throughput the compute-heavy
phases achieve.
Writes a JSON report and, where matplotlib is installed, a PNG chart (per-phase breakdown and latency
histogram) beside it. The pieces: profile_spec.py (the TOML schema), profile_run.py (the runner),
profile_budget.py (the budget check), profile_chart.py (the chart).
"""

from __future__ import annotations

import argparse
import json
import sys
from dataclasses import replace
from pathlib import Path

from linkvla.profiling.profile_budget import check
from linkvla.profiling.profile_run import restrict_cores, run, table
from linkvla.profiling.profile_spec import Profile, ProfileError
from linkvla.profiling.profiler import measured_roofline, profile_bundle, roofline_from_report, write_chart
from linkvla.profiling.report import cpu_name, header
from linkvla.profiling.tune import profile_toml, tune, tuned_profile
from linkvla.runtime.bundle import BundleError
from linkvla.runtime.openvino_vision import BACKENDS
from linkvla.sim.render import road_frame

PROFILE_FRAME_CURVATURE = 0.002  # the road every profile plans on: a gentle right bend
SPREAD_WARNING = 0.1  # a roofline that moves more than this during a run is said to (profiling/floors.py, bracket)


def tune_profile(args: argparse.Namespace, profile: Profile, bundle: Path) -> int:
    """--tune: the search of profiling/tune.py on the profile's cores, its trials printed, the winner written."""
    restrict_cores(profile.threads)
    tuning = tune(profile, bundle, road_frame(PROFILE_FRAME_CURVATURE), frames=args.frames or 5)
    args.output.parent.mkdir(parents=True, exist_ok=True)
    args.output.write_text(profile_toml(tuned_profile(profile, tuning), tuning, args.profile))
    for t in tuning.trials:
        print(f"  {t.settings():<64} p50 {t.p50_ms:10.2f} ms  p99 {t.p99_ms:10.2f} ms" + ("  <- fastest" if t == tuning.best else ""))
    for why in tuning.left_out:
        print(f"linkvla-profile: not tried: {why}", file=sys.stderr)
    print(f"tuned profile: {args.output} (linkvla-run --profile {args.output} runs with it)")
    return 0


def main(argv: list[str] | None = None) -> int:
    p = argparse.ArgumentParser(prog="linkvla-profile", description=__doc__.splitlines()[0],
                                formatter_class=argparse.RawDescriptionHelpFormatter, epilog=__doc__.split("\n", 2)[2])
    p.add_argument("profile", type=Path, help="a profiles/*.toml file")
    p.add_argument("--bundle", type=Path, help="bundle to profile (default: the profile's bundle or model)")
    p.add_argument("--frames", type=int, default=None, help="plans to measure (default 100; with --tune, 5 a candidate)")
    p.add_argument("--warmup", type=int, default=5, help="plans before measuring (default 5)")
    p.add_argument("--vision-backend", choices=BACKENDS, help="override the profile's deployment.vision_backend")
    p.add_argument("--report", type=Path, help="JSON report path (default profile-<name>.json); the PNG goes beside it")
    p.add_argument("--tune", action="store_true",
                   help="try the profile's threads, vision backends, prefill chunks and pool spinning on this CPU instead, "
                        "and write the fastest as a profile to -o (profiling/tune.py)")
    p.add_argument("-o", "--output", type=Path, metavar="TUNED_TOML", help="with --tune: where to write the tuned profile")
    p.add_argument("--roofline", type=Path, metavar="REPORT",
                   help="take this CPU's roofline from a `linkvla-bench roofline` report instead of measuring it here "
                        "(a runtime-only install has no onnx to build the probe with)")
    args = p.parse_args(argv)
    try:
        if args.tune and args.output is None:  # before a bundle that may take minutes to export
            raise ProfileError("--tune writes the tuned profile to -o TUNED_TOML; give that path")
        profile = Profile.load(args.profile)
        if args.vision_backend:
            profile = replace(profile, vision_backend=args.vision_backend)
        bundle = args.bundle or (Path(profile.bundle) if profile.bundle else profile_bundle(profile))
        if args.tune:
            return tune_profile(args, profile, bundle)
        head = header(["linkvla-profile", *(sys.argv[1:] if argv is None else argv)])
        restrict_cores(profile.threads)  # the roofline on the cores and threads the frames will run on
        openvino = profile.vision_backend == "openvino"
        if args.roofline:
            given = roofline_from_report(args.roofline, head["cpu"], openvino)
            roofline = lambda: given  # noqa: E731  (a report's roofline is the same before and after)
        else:
            roofline = lambda: measured_roofline(profile.threads, openvino)  # noqa: E731
        report = {**head, **run(profile, bundle, args.frames or 100, args.warmup, road_frame(PROFILE_FRAME_CURVATURE),
                                roofline)}
    except (ProfileError, BundleError) as e:
        print(f"linkvla-profile: {e}", file=sys.stderr)
        return 2
    failures = check(profile, report)
    report["budget_failures"] = failures
    out = args.report or Path(f"profile-{profile.name}.json")
    out.parent.mkdir(parents=True, exist_ok=True)
    out.write_text(json.dumps(report, indent=1) + "\n")
    png = write_chart(report, out.with_suffix(".png"))
    print(table(report).markdown())
    print(f"  cpu {cpu_name(report['cpu'])}")
    print(f"  prompt {report['prompt_tokens']} tokens; peak RSS {report['peak_rss_mb']:.0f} MB (bundle "
          f"{report['bundle_mb']:.0f} MB); throughput GOPS {report['throughput_gops']}")
    print(f"report: {out}" + (f" and {png}" if png else ""))
    if report.get("roofline_spread", 0.0) > SPREAD_WARNING:
        print(f"linkvla-profile: the roofline moved {report['roofline_spread']:.0%} between its probes before and after "
              "the frames: this machine's speed changed during the run, and its ratios to the floor are uncertain by "
              "about that much; run it again on a quiet machine", file=sys.stderr)
    if failures:
        for f in failures:
            print(f"linkvla-profile: over budget: {f}", file=sys.stderr)
        return 1
    print(f"{profile.name}: within budget")
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
