"""linkvla-drive: closed-loop routes in the synthetic world, with the planner's latency in simulated time.

    linkvla-drive                                       # the shipped default, 50 routes, measured latency
    linkvla-drive BUNDLE --routes 20 --plan ar --latency 200
    linkvla-drive --latency profiles/internvl2-1b-2core.toml --json drive.json --videos 3
    linkvla-drive --fault camera:8:1 --fault stall:15:2

Each route (sim/world.py) is driven by the model and, in the same run, by the privileged expert (the
upper bound) and by lane keeping at constant speed (the lower bound), each through SimLingo's controller
(sim/controller.py). --latency: "measured" (each plan applies after the wall time it took), a number of
milliseconds, a profile TOML with a [measured] table, or a linkvla-profile JSON report (p50 / p99 of the
whole frame); docs/drive.md says what each score means and how the world decides.
"""

from __future__ import annotations

import argparse
import datetime
import json
import subprocess
import sys
import time
import tomllib
from pathlib import Path

from linkvla.runtime.bundle import BundleError
from linkvla.runtime.cache import default_bundle
from linkvla.runtime.engine import PLANS, Engine
from linkvla.runtime.openvino_vision import BACKENDS
from linkvla.runtime.profile_run import cpu, restrict_cores

from .latency import Fault, Latency

ROUTE_SEED = 2_000_000  # route i of --seed S is world seed ROUTE_SEED + S * 10_000 + i: apart from every scene seed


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
    try:
        if path.suffix == ".toml":
            m = tomllib.loads(path.read_text())["measured"]
            return Latency("profile", p50_ms=float(m["total_p50_ms"]), p99_ms=float(m["total_p99_ms"]),
                           source=path.stem)
        total = json.loads(path.read_text())["phases_ms"]["total"]
        return Latency("profile", p50_ms=float(total["p50"]), p99_ms=float(total["p99"]), source=path.stem)
    except (KeyError, TypeError, ValueError, tomllib.TOMLDecodeError) as e:
        raise UsageError(f"--latency {text}: a profile needs a [measured] table with total_p50_ms and total_p99_ms, "
                         f"a report its phases_ms.total p50 and p99 ({type(e).__name__}: {e})") from None


def parse_fault(text: str) -> Fault:
    try:
        kind, start, seconds = text.split(":")
        fault = Fault(kind, float(start), float(seconds))
    except ValueError:
        raise UsageError(f"--fault {text}: expected KIND:START:SECONDS, e.g. camera:8:1 or stall:15:2") from None
    if kind not in ("camera", "stall") or fault.seconds <= 0 or fault.start < 0:
        raise UsageError(f"--fault {text}: KIND is camera or stall, START >= 0 and SECONDS > 0")
    return fault


def _revision() -> str:
    try:
        out = subprocess.run(["git", "rev-parse", "--short", "HEAD"], capture_output=True, text=True, timeout=10,
                             cwd=Path(__file__).parent)
    except (OSError, subprocess.TimeoutExpired) as e:
        return f"unknown ({type(e).__name__})"
    return out.stdout.strip() if out.returncode == 0 else "unknown (not a git checkout)"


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
    p.add_argument("--fault", action="append", default=[], help="KIND:START:SECONDS, camera or stall; repeatable")
    p.add_argument("--no-baselines", action="store_true", help="drive the model only")
    p.add_argument("--json", type=Path, help="write the report (settings, summaries, every route) to this file")
    p.add_argument("--videos", type=int, default=0, help="MP4s of the model's N lowest-scoring routes")
    p.add_argument("--video-dir", type=Path, default=Path("drive-videos"), help="where the videos go")
    p.add_argument("--threads", type=int, default=2, help="cores and onnxruntime threads (default 2)")
    p.add_argument("--vision-backend", choices=BACKENDS, default="onnxruntime")
    return p


def main(argv: list[str] | None = None) -> int:
    args = _parser().parse_args(argv)
    try:  # the drive extra: scipy (controller, comfort) and tqdm; the vehicle runtime installs neither
        from tqdm import tqdm

        from .drive import drive
        from .planners import ExpertPlanner, LaneKeepPlanner, ModelPlanner
        from .scoring import score, summary
        from .video import write_video
        from .world import sample_world
    except ModuleNotFoundError as e:
        print(f"linkvla-drive: {e.name} is missing: install the drive extra, pip install 'linkvla-edge[drive]'",
              file=sys.stderr)
        return 2
    try:
        if args.routes < 1 or args.camera_hz <= 0 or args.max_age <= 0 or args.videos < 0:
            raise UsageError("--routes >= 1, --camera-hz > 0, --max-age > 0 and --videos >= 0")
        latency = parse_latency(args.latency)
        faults = tuple(parse_fault(f) for f in args.fault)
        restrict_cores(args.threads)
        bundle = args.bundle if args.bundle is not None else default_bundle()
        engine = Engine.load(bundle, threads=args.threads, vision_backend=args.vision_backend)
    except (UsageError, BundleError) as e:
        print(f"linkvla-drive: {e}", file=sys.stderr)
        return 2
    model = f"{Path(bundle).name} {args.plan} ({engine.bundle.manifest['quantization']['recipe']})"
    planners = {model: lambda: ModelPlanner(engine, args.plan, model)}
    if not args.no_baselines:
        planners.update({"expert": ExpertPlanner, "lane keeping": LaneKeepPlanner})
    seeds = [ROUTE_SEED + args.seed * 10_000 + i for i in range(args.routes)]
    results: dict[str, list] = {name: [] for name in planners}
    worst: list[tuple[float, int, object, object]] = []  # (DS, seed, world, trace) of the model's lowest routes
    t0 = time.perf_counter()
    with tqdm(total=len(seeds) * len(planners), desc="linkvla-drive", unit="route", file=sys.stderr) as bar:
        for seed in seeds:
            for name, make in planners.items():
                world, t1 = sample_world(seed), time.perf_counter()
                record = args.videos > 0 and name == model
                trace = drive(world, make(), latency, camera_hz=args.camera_hz, shift=not args.no_shift,
                              max_age=args.max_age, faults=faults, record=record, seed=seed)
                r = score(world, trace, name, time.perf_counter() - t1)
                results[name].append(r)
                if record:
                    worst = sorted(worst + [(r.driving_score, seed, world, trace)], key=lambda w: w[:2])[:args.videos]
                bar.set_postfix_str(f"{name}: DS {r.driving_score:.0f}")
                bar.update()
    summaries = {name: summary(rs) for name, rs in results.items()}
    print(f"linkvla-drive: {args.routes} routes (seed {args.seed}), {args.plan}, latency {latency.label()}, camera "
          f"{args.camera_hz:g} Hz, plans {'as made' if args.no_shift else 'shifted to the present'}"
          f"{', faults ' + ' '.join(args.fault) if faults else ''}; {time.perf_counter() - t0:.0f} s")
    print(table(summaries))
    videos = [str(write_video(args.video_dir / f"route-{seed}.mp4", world, trace)) for _, seed, world, trace in worst]
    for v in videos:
        print(f"  video: {v}")
    if args.json:
        report = {"command": ["linkvla-drive", *(sys.argv[1:] if argv is None else argv)],
                  "date": datetime.datetime.now(datetime.timezone.utc).isoformat(timespec="seconds"),
                  "revision": _revision(), "cpu": cpu(),
                  "settings": {"bundle": str(bundle), "plan": args.plan, "latency": latency.label(),
                               "camera_hz": args.camera_hz, "shift": not args.no_shift, "max_age_s": args.max_age,
                               "faults": args.fault, "routes": args.routes, "seed": args.seed, "threads": args.threads,
                               "vision_backend": engine.phases.backends.get("vision")},
                  "seconds": round(time.perf_counter() - t0, 1), "summary": summaries,
                  "routes": {name: [r.to_dict() for r in rs] for name, rs in results.items()}, "videos": videos}
        args.json.parent.mkdir(parents=True, exist_ok=True)
        args.json.write_text(json.dumps(report, indent=1) + "\n")
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
