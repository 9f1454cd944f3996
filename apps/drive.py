"""linkvla-drive: closed-loop routes in the synthetic world, with the planner's latency in simulated time.

    linkvla-drive                                       # the shipped default, 50 routes, measured latency
    linkvla-drive --jobs 1                              # one process planning on both cores, not a route per core
    linkvla-drive BUNDLE --routes 20 --plan ar --latency 200
    linkvla-drive --latency profiles/internvl2-1b-2core.toml --json drive.json --videos 3
    linkvla-drive --fault camera:8:1 --fault stall:15:2
    linkvla-drive --through-service --latency 100 --fault can:12:1

Each route (sim/world.py) is driven by the model and, in the same run, by the privileged expert (the
upper bound) and by lane keeping at constant speed (the lower bound), each through SimLingo's controller
(sim/controller.py). --latency: "measured" (each plan applies after the wall time it took), a number of
milliseconds, a profile TOML with a [measured] table, or a linkvla-profile JSON report (p50 / p99 of the
whole frame); docs/drive.md says what each score means and how the world decides.

--through-service plans each frame as a vehicle does, through `linkvla-run --zenoh`'s service: the frame and
its inputs over zenoh (two peers on 127.0.0.1), the plan back off a python-can virtual bus, decoded with the
DBC (bridge/vehicle_link.py). A can fault takes that bus down: the service's sends fail and the car falls back.
"""

from __future__ import annotations

import argparse
import json
import sys
import time
from pathlib import Path

from linkvla.bench.closed_loop import Run, drive_parallel, drive_routes
from linkvla.core.can_layout import POINT_SCALE_M
from linkvla.core.contract import MLP
from linkvla.profiling.profile_run import restrict_cores
from linkvla.profiling.profile_spec import Profile, ProfileError
from linkvla.profiling.report import cpu_name, header
from linkvla.runtime.bundle import BundleError
from linkvla.runtime.bundle_cache import default_bundle
from linkvla.runtime.engine import PLANS, Engine
from linkvla.runtime.openvino_vision import BACKENDS
from linkvla.sim.latency import Fault, Latency
from linkvla.sim.seeds import route_seeds


class UsageError(ValueError):
    """A flag that does not say what it must; the message says what was expected."""


def parse_latency(text: str) -> Latency:
    if text == "measured":
        return Latency("measured")
    try:
        ms = float(text)
    except ValueError:
        ms = None
    if ms is not None:
        if ms < 0:
            raise UsageError(f"--latency {text}: a fixed latency must be >= 0 ms")
        return Latency("fixed", ms=ms)
    path = Path(text)
    if not path.is_file():
        raise UsageError(f"--latency {text}: expected 'measured', milliseconds, a profile .toml or a "
                         "linkvla-profile .json report")
    if path.suffix == ".toml":
        try:
            m = Profile.load_measured(path)
        except ProfileError as e:
            raise UsageError(f"--latency {text}: {e}") from None
        return Latency("profile", p50_ms=m.total_p50_ms, p99_ms=m.total_p99_ms, source=path.stem, cpu=m.cpu or "")
    try:
        report = json.loads(path.read_text())
        total = report["phases_ms"]["total"]
        return Latency("profile", p50_ms=float(total["p50"]), p99_ms=float(total["p99"]), source=path.stem,
                       cpu=cpu_name(report["cpu"]) if "cpu" in report else "")
    except (KeyError, TypeError, ValueError) as e:
        raise UsageError(f"--latency {text}: a linkvla-profile report needs its phases_ms.total p50 and p99 "
                         f"({type(e).__name__}: {e})") from None


def parse_fault(text: str) -> Fault:
    try:
        kind, start, seconds = text.split(":")
        fault = Fault(kind, float(start), float(seconds))
    except ValueError:
        raise UsageError(f"--fault {text}: expected KIND:START:SECONDS, e.g. camera:8:1 or stall:15:2") from None
    if kind not in ("camera", "stall", "can") or fault.seconds <= 0 or fault.start < 0:
        raise UsageError(f"--fault {text}: KIND is camera, stall or can, START >= 0 and SECONDS > 0")
    return fault


def table(summaries: dict[str, dict]) -> str:
    rows = ["| planner | DS | SR % | RC % | comfort % | efficiency % | instructions % | collisions / route | "
            "stop runs / route | timeouts / route | off road % | plan p50 ms | latency p50 ms |",
            "|---" * 13 + "|"]
    for name, s in summaries.items():
        inf = s["infractions_per_route"]
        col = inf["collision_vehicle"] + inf["collision_static"]
        instr = "-" if s["instruction_success"] is None else f"{s['instruction_success']:.1f}"
        rows.append(f"| {name} | **{s['driving_score']:.1f}** | {s['success_rate']:.0f} | {s['route_completion']:.1f} | "
                    f"{s['comfort']:.0f} | {s['efficiency']:.0f} | {instr} | {col:.2f} | {inf['stop_run']:.2f} | "
                    f"{inf['timeout']:.2f} | {100 * s['off_road_share']:.1f} | {s['planner_ms_p50']:.1f} | "
                    f"{s['latency_ms_p50']:.0f} |")
    return "\n".join(rows)


def _parser() -> argparse.ArgumentParser:
    p = argparse.ArgumentParser(prog="linkvla-drive", description=__doc__.splitlines()[0],
                                formatter_class=argparse.RawDescriptionHelpFormatter, epilog=__doc__.split("\n", 2)[2])
    p.add_argument("bundle", nargs="?", type=Path, help="bundle directory (default: the shipped int8 default)")
    p.add_argument("--routes", type=int, default=50, help="routes to drive (default 50)")
    p.add_argument("--seed", type=int, default=0, help="which set of routes (default 0)")
    p.add_argument("--plan", choices=PLANS, default="c2f", help="C2F (default) or AR decoding")
    p.add_argument("--latency", default="measured", help="measured (default), MS, PROFILE.toml or REPORT.json")
    p.add_argument("--camera-hz", type=float, default=10.0, help="camera frame rate (default 10)")
    p.add_argument("--no-shift", action="store_true",
                   help="follow each plan as if it were made now (default: move it by the motion since its frame)")
    p.add_argument("--max-age", type=float, default=2.5, help="s a plan may be followed after its frame (default 2.5)")
    p.add_argument("--fault", action="append", default=[],
                   help="KIND:START:SECONDS, camera, stall or can (with --through-service); repeatable")
    p.add_argument("--through-service", action="store_true",
                   help="plan through linkvla-run --zenoh's service, reading plans back off CAN (loopback zenoh, virtual bus)")
    p.add_argument("--can-resolution", action="store_true",
                   help=f"round each in-process plan to the CAN layout's {POINT_SCALE_M:g} m, as --through-service reads it")
    p.add_argument("--no-baselines", action="store_true", help="drive the model only")
    p.add_argument("--json", type=Path, help="write the report (settings, summaries, every route) to this file")
    p.add_argument("--videos", type=int, default=0, help="MP4s of the model's N lowest-scoring routes")
    p.add_argument("--video-dir", type=Path, default=Path("drive-videos"), help="where the videos go")
    p.add_argument("--threads", type=int, default=2, help="cores and onnxruntime threads (default 2)")
    p.add_argument("--jobs", type=int, help="routes driven by this many processes at once, the --threads cores shared "
                   "out among them (default: one per core; --jobs 1 plans on all of them, as a vehicle would)")
    p.add_argument("--vision-backend", choices=BACKENDS, default="onnxruntime")
    return p


def main(argv: list[str] | None = None) -> int:
    args = _parser().parse_args(argv)
    try:  # the drive extra: scipy (controller, comfort) and tqdm; the vehicle runtime installs neither
        from linkvla.sim.scoring import summary
        from tqdm import tqdm
    except ModuleNotFoundError as e:
        print(f"linkvla-drive: {e.name} is missing: install the drive extra, pip install 'linkvla-edge[drive]'",
              file=sys.stderr)
        return 2
    try:
        run, jobs = _run(args)
        restrict_cores(args.threads)
        # default_bundle() hands back a bundle it has just verified: hash its files only once, as linkvla-run does
        engine = Engine.load(run.bundle, threads=args.threads, vision_backend=args.vision_backend,
                             verify=args.bundle is not None)
    except (UsageError, BundleError) as e:
        print(f"linkvla-drive: {e}", file=sys.stderr)
        return 2
    if engine.head == MLP:  # refused here rather than as a PromptError on every frame, which would drive nowhere
        print(f"linkvla-drive: {run.bundle} has SimLingo's MLP heads, whose prompt takes no instruction; the routes "
              "give the car instructions, so closed loop drives action-token (LinkVLA) bundles only", file=sys.stderr)
        return 2
    seeds = route_seeds(args.seed, args.routes)
    t0 = time.perf_counter()
    with tqdm(total=len(seeds) * (1 + 2 * run.baselines), desc="linkvla-drive", unit="route", file=sys.stderr) as bar:
        def progress(update: tuple[str, float]) -> None:
            bar.set_postfix_str(f"{update[0]}: DS {update[1]:.0f}")
            bar.update()

        if jobs == 1:
            driven = drive_routes(run, seeds, progress, engine=engine)
        else:
            driven = drive_parallel(run, seeds, jobs, progress)
    summaries = {name: summary(rs) for name, rs in driven.results.items()}
    print(f"linkvla-drive: {args.routes} routes (seed {args.seed}), {args.plan}, latency {run.latency.label()}, camera "
          f"{args.camera_hz:g} Hz, plans {'as made' if args.no_shift else 'shifted to the present'}"
          f"{', faults ' + ' '.join(args.fault) if run.faults else ''}"
          f"{', through the service (zenoh + CAN)' if args.through_service else ''}; {time.perf_counter() - t0:.0f} s")
    print(table(summaries))
    for _, _, path in driven.videos:
        print(f"  video: {path}")
    if args.json:
        command = ["linkvla-drive", *(sys.argv[1:] if argv is None else argv)]
        report = _report(command, args, run, jobs, engine, summaries, driven, time.perf_counter() - t0)
        args.json.parent.mkdir(parents=True, exist_ok=True)
        args.json.write_text(json.dumps(report, indent=1) + "\n")
    return 0


def _run(args: argparse.Namespace) -> tuple[Run, int]:
    """(how every route is driven, how many processes drive them) from the flags; UsageError for flags that
    contradict each other or need an extra that is not installed."""
    if args.routes < 1 or args.camera_hz <= 0 or args.max_age <= 0 or args.videos < 0:
        raise UsageError("--routes >= 1, --camera-hz > 0, --max-age > 0 and --videos >= 0")
    latency = parse_latency(args.latency)
    faults = tuple(parse_fault(f) for f in args.fault)
    if any(f.kind == "can" for f in faults) and not args.through_service:
        raise UsageError("a can fault takes the service's CAN bus down: it needs --through-service")
    if args.can_resolution and args.through_service:
        raise UsageError("--can-resolution rounds plans made in process; --through-service reads them off the "
                         "bus, rounded already")
    jobs = args.threads if args.jobs is None else args.jobs
    if not 1 <= jobs <= args.threads:
        raise UsageError(f"--jobs {jobs}: each job takes a core of --threads {args.threads}; give 1 to {args.threads}")
    if args.through_service:
        try:
            import linkvla.bridge.vehicle_link  # noqa: F401
        except ModuleNotFoundError as e:
            raise UsageError(f"{e.name} is missing: --through-service needs the bridge extra, "
                             "pip install 'linkvla-edge[bridge]'") from None
    bundle = args.bundle if args.bundle is not None else default_bundle()
    run = Run(bundle=str(bundle), plan=args.plan, threads=max(1, args.threads // jobs),
              vision_backend=args.vision_backend, latency=latency, faults=faults, camera_hz=args.camera_hz,
              shift=not args.no_shift, max_age=args.max_age, baselines=not args.no_baselines, videos=args.videos,
              video_dir=str(args.video_dir), through_service=args.through_service, can_resolution=args.can_resolution)
    return run, jobs


def _report(command: list[str], args: argparse.Namespace, run: Run, jobs: int, engine: Engine, summaries: dict,
            driven, seconds: float) -> dict:
    """The --json report: the settings, the summaries, every route, the videos, and under --through-service the
    vehicle's and the service's counters."""
    report = {**header(command),
              "settings": {"bundle": run.bundle, "plan": args.plan, "latency": run.latency.label(),
                           "camera_hz": args.camera_hz, "shift": not args.no_shift, "max_age_s": args.max_age,
                           "faults": args.fault, "routes": args.routes, "seed": args.seed, "threads": args.threads,
                           "vision_backend": engine.phases.backends.get("vision"),
                           "through_service": args.through_service, "can_resolution": args.can_resolution,
                           "jobs": jobs, "threads_per_job": run.threads},
              "seconds": round(seconds, 1), "summary": summaries,
              "routes": {name: [r.to_dict() for r in rs] for name, rs in driven.results.items()},
              "videos": [path for _, _, path in driven.videos]}
    if driven.through:
        report["through_service"] = driven.through
    return report


if __name__ == "__main__":
    raise SystemExit(main())
