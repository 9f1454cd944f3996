"""linkvla-run: plan on camera frames with a bundle, one JSON line per frame.

    linkvla-run BUNDLE --image frame.jpg --speed 6 --target 30,-4 --instruction "change to the left lane"
    linkvla-run --images frames/ --overlay out/          # no BUNDLE: the embedded default, as shipped
    linkvla-run BUNDLE --video drive.mp4 --plan ar --json plans.jsonl
    linkvla-run BUNDLE --image frame.jpg --speed 6 --target 30,-4 --explain plan.json   # caption a trajectory
    linkvla-run BUNDLE --zenoh --listen tcp/127.0.0.1:7447 --can socketcan:can0     # the service (docs/bridge.md)
    linkvla-run BUNDLE --images frames/ --record drive          # a rosbag2 MCAP recording of inputs and plans
    linkvla-run BUNDLE --replay drive --rate max                 # re-plan a recording, compared with its plans
"""

from __future__ import annotations

import argparse
import functools
import json
import math
import sys
import time
from collections.abc import Callable, Iterator
from pathlib import Path

import cv2
import numpy as np
from linkvla.bridge.config import InitialState, ServiceConfig, add_service_args, service_config
from linkvla.core.prompt import PromptError
from linkvla.profiling.profile_spec import Profile, ProfileError
from linkvla.runtime.bundle import BundleError
from linkvla.runtime.bundle_cache import default_bundle
from linkvla.runtime.emit import Emitted, Sink, plan_and_emit
from linkvla.runtime.engine import DEFAULT_TARGET, PLANS, Engine, Plan
from linkvla.runtime.openvino_vision import BACKENDS
from linkvla.runtime.overlay import draw
from linkvla.runtime.phases import DEFAULT_PREFILL_CHUNK, DEFAULT_SPIN, SPIN, prefill_chunk_setting
from linkvla.runtime.preprocess import InputError
from linkvla.runtime.sources import FrameIn, frames

FILE_ONLY = ("explain", "json", "overlay")  # flags that write files per frame; the service (--zenoh) refuses them


def replayed(args) -> Iterator[FrameIn]:
    """A recording's frames, paced at --rate times the recorded speed (max: as fast as they plan)."""
    from linkvla.bridge.recording import RecordingError, read_recording

    try:
        start = first = None
        for i, f in enumerate(read_recording(args.replay, args.camera_topic)):
            if args.rate != "max":
                start, first = (start or time.monotonic()), (first if first is not None else f.stamp_ns)
                time.sleep(max(0.0, start + (f.stamp_ns - first) / 1e9 / args.rate - time.monotonic()))
            yield FrameIn(f"{args.replay.name}#{i}", f.image, stamp_ns=f.stamp_ns, inputs=f.inputs, recorded=f.plan)
    except RecordingError as e:
        raise InputError(str(e)) from None


def read_trajectory(path: Path) -> tuple[np.ndarray, np.ndarray]:
    """(path (20, 2), speed waypoints (10, 2)) from a JSON object or the first line of a JSON-lines file."""
    try:
        text = Path(path).read_text().strip()
        try:
            obj = json.loads(text)
        except json.JSONDecodeError:  # JSON lines: the first plan
            obj = json.loads(text.splitlines()[0])
        return np.asarray(obj["path"], np.float64), np.asarray(obj["speed_waypoints"], np.float64)
    except (OSError, ValueError, KeyError, TypeError, IndexError) as e:
        raise InputError(f"{path}: expected a JSON object with 'path' (20 x 2) and 'speed_waypoints' (10 x 2) in metres, "
                         f"as linkvla-run --json writes ({type(e).__name__}: {e})") from None


def _points(text: str) -> tuple[float, float] | tuple[tuple[float, float], ...]:
    """X,Y (one point) or X1,Y1;X2,Y2 (route points nearest first: the model was trained with two, about 20 and
    36 m ahead), as the service's nav/target takes them."""
    try:
        points = tuple(tuple(float(v) for v in pair.split(",")) for pair in text.split(";"))
        if any(len(p) != 2 or not all(math.isfinite(v) for v in p) for p in points):
            raise ValueError(text)
    except ValueError:
        raise argparse.ArgumentTypeError(f"expected X,Y or X1,Y1;X2,Y2 in metres (for example 30,-4 or 20,0;36,-1), "
                                         f"got {text!r}") from None
    return points[0] if len(points) == 1 else points


def _parser() -> argparse.ArgumentParser:
    p = argparse.ArgumentParser(prog="linkvla-run", description=__doc__.splitlines()[0],
                                formatter_class=argparse.RawDescriptionHelpFormatter, epilog=__doc__.split("\n", 2)[2])
    p.add_argument("bundle", nargs="?", type=Path, help="bundle directory (default: the embedded default model)")
    src = p.add_mutually_exclusive_group()
    src.add_argument("--image", type=Path, help="one image file")
    src.add_argument("--images", type=Path, help="a directory of image files, in name order")
    src.add_argument("--video", type=Path, help="a video file")
    src.add_argument("--replay", type=Path, metavar="BAG",
                     help="re-plan the frames of a rosbag2 recording (this toolkit's --record, or any with a "
                          "sensor_msgs/CompressedImage topic), compared with the plans it recorded")
    p.add_argument("--speed", type=float, default=0.0, help="ego speed in m/s (default 0)")
    nav = p.add_mutually_exclusive_group()
    nav.add_argument("--target", type=_points, help="navigation target X,Y in metres, ego frame (x forward, y right), "
                                                     "or the route points X1,Y1;X2,Y2 nearest first")
    nav.add_argument("--command", help="navigation command text instead of a target (for example 'turn left')")
    p.add_argument("--instruction", help="optional driving instruction")
    p.add_argument("--plan", choices=PLANS, default="c2f", help="c2f (default) or the autoregressive baseline")
    p.add_argument("--cot", action="store_true", help="write a commentary first, then plan")
    p.add_argument("--explain", type=Path, metavar="TRAJECTORY_JSON",
                   help="instead of planning, caption this trajectory: a JSON object (or the first line of a JSON-lines "
                        "file, as --json writes) with 'path' (20 x 2) and 'speed_waypoints' (10 x 2) in metres")
    p.add_argument("--json", type=Path, help="also write the JSON lines to this file")
    p.add_argument("--record", type=Path, metavar="DIR",
                   help="record every frame, its inputs and its plan (and with --zenoh the CAN frames sent) as a "
                        "rosbag2 bag in MCAP storage: DIR/metadata.yaml + DIR/DIR.mcap (docs/bridge.md, Recording and replay)")
    p.add_argument("--rate", type=_rate, default=None, metavar="R|max",
                   help="--replay at R times the recorded speed (default 1.0), or max: as fast as it plans")
    p.add_argument("--camera-topic", default=None, metavar="TOPIC",
                   help="--replay: the camera topic, CompressedImage or Image (default: the recording's one camera topic)")
    p.add_argument("--overlay", type=Path, help="write overlay PNGs into this directory")
    # the deployment's settings: each flag as given, else the --profile's (linkvla-profile --tune writes one), else
    # the runtime's default (deployment() below)
    p.add_argument("--threads", type=int, default=None, help="onnxruntime intra-op threads (default: the --profile's, else 2)")
    p.add_argument("--vision-backend", choices=BACKENDS, default=None,
                   help="run the vision graph on onnxruntime or openvino (pip install 'linkvla-edge[openvino]'; "
                        "default: the --profile's, else onnxruntime)")
    p.add_argument("--prefill-chunk", type=_prefill_chunk, default=argparse.SUPPRESS, metavar="TOKENS",
                   help=f"prefill a longer prompt in causal chunks of at most this many tokens, 0 for one call "
                        f"(default: the --profile's, else {DEFAULT_PREFILL_CHUNK}; faster at real size, docs/runtime.md)")
    p.add_argument("--spin", choices=sorted(SPIN), default=None,
                   help="how onnxruntime's thread pools wait for work: spin during each run, or never (default: the "
                        "--profile's, else during-run; docs/runtime.md, Session options)")
    add_service_args(p)
    return p


def deployment(args: argparse.Namespace) -> tuple[int, str, int | None, str]:
    """(threads, vision backend, prefill chunk, spin): each flag as given, else the --profile's, else the
    runtime's default. ProfileError for a profile that does not load."""
    profile = Profile.load(args.profile) if getattr(args, "profile", None) is not None else None
    threads = args.threads if args.threads is not None else profile.threads if profile else 2
    backend = args.vision_backend or (profile.vision_backend if profile else "onnxruntime")
    if hasattr(args, "prefill_chunk"):
        chunk = args.prefill_chunk
    else:
        chunk = profile.prefill_chunk if profile else DEFAULT_PREFILL_CHUNK
    spin = args.spin or (profile.spin if profile else DEFAULT_SPIN)
    return threads, backend, chunk, spin


def _rate(text: str) -> float | str:
    if text == "max":
        return text
    try:
        value = float(text)
    except ValueError:
        value = 0.0
    if not value > 0:
        raise argparse.ArgumentTypeError(f"expected a positive factor (1.0: the recorded speed) or max, got {text!r}")
    return value


def _prefill_chunk(text: str) -> int | None:
    try:
        value = int(text)
    except ValueError:
        raise argparse.ArgumentTypeError(f"expected a number of tokens, got {text!r}") from None
    try:
        return prefill_chunk_setting(value)
    except ValueError as e:
        raise argparse.ArgumentTypeError(f"expected {e}") from None


def _service_config(parser: argparse.ArgumentParser, args: argparse.Namespace, target) -> ServiceConfig:
    """--zenoh: the frame-mode inputs (--speed, --target, --command, --instruction, --plan, --cot) become the
    service's initial state and plan settings; flags that write files per frame are refused."""
    given = [f"--{name}" for name in FILE_ONLY if getattr(args, name)]
    if given:
        parser.error(f"{', '.join(given)} write files per frame; the service (--zenoh) publishes its plans instead: "
                     "drop them, or plan on --image/--images/--video")
    try:
        initial = InitialState(speed=args.speed, target=None if args.command else target, command=args.command,
                               instruction=args.instruction)
        return service_config(args, plan=args.plan, cot=args.cot, initial=initial)
    except ValueError as e:
        parser.error(str(e))


def _serve(engine: Engine, config: ServiceConfig) -> int:
    try:
        from linkvla.bridge.service import serve
    except ImportError as e:
        print(f"linkvla-run: --zenoh needs the bridge extra ({e}); pip install 'linkvla-edge[bridge]'", file=sys.stderr)
        return 2
    return serve(engine, config)


def main(argv: list[str] | None = None) -> int:
    parser = _parser()
    args = parser.parse_args(argv)
    if args.zenoh == bool(args.image or args.images or args.video or args.replay):
        parser.error("give one of --image, --images, --video, --replay, or --zenoh to run as a service")
    misplaced = [flag for flag, given, needs in (("--rate", args.rate is not None, args.replay),
                                                 ("--camera-topic", args.camera_topic, args.replay),
                                                 ("--ros2", args.ros2, args.zenoh)) if given and not needs]
    if misplaced:
        parser.error(f"{', '.join(misplaced)}: --rate and --camera-topic apply to --replay, --ros2 to the service "
                     "(--zenoh)")
    args.rate = 1.0 if args.rate is None else args.rate
    target = args.target if args.target or args.command else DEFAULT_TARGET
    service = _service_config(parser, args, target) if args.zenoh else None
    try:
        threads, vision_backend, prefill_chunk, spin = deployment(args)
        # default_bundle() hands back a bundle it has just verified: hash its files only once
        engine = Engine.load(args.bundle or default_bundle(), threads=threads, vision_backend=vision_backend,
                             prefill_chunk=prefill_chunk, spin=spin, verify=args.bundle is not None)
    except (BundleError, ProfileError) as e:
        print(f"linkvla-run: {e}", file=sys.stderr)
        return 2
    if service is not None:
        return _serve(engine, service)
    trajectory = None
    if args.explain:
        try:
            trajectory = read_trajectory(args.explain)
        except InputError as e:
            print(f"linkvla-run: {e}", file=sys.stderr)
            return 2
    if args.overlay:
        args.overlay.mkdir(parents=True, exist_ok=True)
    try:
        recorder = _recorder(args.record)
    except ValueError as e:
        print(f"linkvla-run: {e}", file=sys.stderr)
        return 2
    lines = open(args.json, "w") if args.json else None
    try:
        return _frame_loop(args, engine, target, trajectory, recorder, lines)
    except InputError as e:
        print(f"linkvla-run: {e}", file=sys.stderr)
        return 2
    finally:
        if lines:
            lines.close()
        if recorder is not None:
            recorder.close()
            print(f"linkvla-run: recorded {args.record} ({recorder.counts.get('camera', 0)} frames)", file=sys.stderr)


def _frame_loop(args, engine: Engine, target, trajectory, recorder, lines) -> int:
    """Every frame of the source planned (or, with --explain, captioned) and written out: 1 if any failed."""
    failed: list[str] = []
    compared: list[dict] = []
    started, count = time.monotonic(), 0

    def json_line(out: Emitted, name: str) -> None:  # the last sink: stdout, --json and the progress line
        if out.error is not None:
            failed.append(name)
            print(f"linkvla-run: {name}: {out.error}", file=sys.stderr)
        line = json.dumps(out.record)
        print(line, flush=True)
        if lines:
            lines.write(line + "\n")
        if not args.image and "timings_ms" in out.record:
            print(f"\rlinkvla-run: frame {out.record['frame'] + 1} ({name}) {out.record['timings_ms']['total']:.0f} ms",
                  end="", file=sys.stderr, flush=True)

    source = replayed(args) if args.replay else frames(image=args.image, images=args.images, video=args.video,
                                                        keep_bytes=args.record is not None)
    for i, f in enumerate(source):
        count = i + 1
        stamp = f.stamp_ns if f.stamp_ns is not None else time.time_ns()
        inputs = _inputs(args, target, f.inputs)
        if trajectory is not None:
            json_line(_explained(engine, f, i, inputs, trajectory, stamp), f.name)
            continue
        line = functools.partial(json_line, name=f.name)
        plan_and_emit(engine, f.image, inputs, plan=args.plan, cot=args.cot,
                      sinks=[*_sinks(args, engine, recorder, f, compared), line], refused=line, stamp_ns=stamp,
                      fields=_fields(i, f.name, stamp, stamped=recorder is not None or args.replay is not None),
                      encoded=f.encoded)
    if not args.image:
        print(file=sys.stderr)
    if args.replay:
        _replay_summary(count, time.monotonic() - started, compared, args.rate)
    return 1 if failed else 0


def _fields(i: int, name: str, stamp: int, stamped: bool) -> Callable[[Plan | None], dict]:
    """A frame's leading JSON fields; its stamp where the run records or replays, and the frame was planned."""
    return lambda plan: {"frame": i, "source": name, **({"stamp_ns": stamp} if stamped and plan is not None else {})}


def _sinks(args, engine: Engine, recorder, f: FrameIn, compared: list[dict]) -> list[Sink]:
    """Where a planned frame goes before its JSON line, in this order: the replay's comparison (which the record
    then carries), the recording, the overlay picture. A refused frame goes to its JSON line alone."""
    sinks: list[Sink] = []
    if f.recorded is not None:
        sinks.append(lambda out: _compare(out, f.recorded, compared))
    if recorder is not None:
        sinks.append(lambda out: _record(out, recorder))
    if args.overlay:
        sinks.append(lambda out: _overlay(out, args.overlay, f.name, engine.bundle.image["camera"]))
    return sinks


def _explained(engine: Engine, f: FrameIn, i: int, inputs: dict, trajectory, stamp: int) -> Emitted:
    """--explain: the frame's caption of the given trajectory, as the record the JSON lines write."""
    try:
        if isinstance(f.image, Exception):
            raise f.image
        explained = engine.explain(f.image, speed=inputs["speed"], target=inputs["target"], command=inputs["command"],
                                   path=trajectory[0], speed_waypoints=trajectory[1])
        record = {"frame": i, "source": f.name, **explained.to_dict()}
    except (InputError, PromptError) as e:
        record = {"frame": i, "source": f.name, "valid": False, "error": str(e)}
    return Emitted(record, None, None, inputs, stamp)


def _compare(out: Emitted, recorded: dict, compared: list[dict]) -> None:
    """--replay: the plan against the one the recording holds, into the record for the sinks after it."""
    out.record["replay"] = compare_plans(out.record, recorded)
    compared.append(out.record["replay"])


def _record(out: Emitted, recorder) -> None:
    recorder.frame(out.stamp_ns, out.image, out.encoded, out.inputs)
    recorder.plan(out.stamp_ns, out.record, out.inputs)


def _overlay(out: Emitted, folder: Path, name: str, camera: dict) -> None:
    cv2.imwrite(str(folder / f"{Path(name).stem.replace('#', '_')}.png"), draw(out.image, out.plan, camera))


def _inputs(args, target, recorded: dict | None) -> dict:
    """What a frame is planned with: a replayed frame's recorded inputs where the recording has them, else the flags."""
    flags = {"speed": args.speed, "target": target if not args.command else None, "command": args.command,
             "instruction": args.instruction}
    if recorded is None:
        return flags
    if recorded["target"] is None and recorded["command"] is None:  # no navigation recorded: the flags'
        recorded = {**recorded, "target": flags["target"], "command": flags["command"]}
    return {k: recorded[k] if recorded.get(k) is not None else (flags[k] if k in ("speed", "instruction") else None)
            for k in flags}


def _recorder(path: Path | None):
    if path is None:
        return None
    try:
        from linkvla.bridge.recording import Recorder
    except ImportError as e:
        raise ValueError(f"--record needs the bridge extra ({e}); pip install 'linkvla-edge[bridge]'") from None
    return Recorder(path)


def compare_plans(plan: dict, recorded: dict) -> dict:
    from linkvla.bridge.recording import compare

    return compare(plan, recorded)


def _replay_summary(frames: int, seconds: float, compared: list[dict], rate) -> None:
    same = sum(c["tokens_equal"] for c in compared)
    text = f"linkvla-run: replayed {frames} frames in {seconds:.1f} s"
    if rate == "max" and seconds > 0:
        text += f" ({frames / seconds:.2f} frames/s)"
    if compared:
        text += (f"; against the recorded plans: {same} of {len(compared)} with identical tokens, token agreement "
                 f"{np.mean([c['token_agreement'] for c in compared]):.3f}, mean waypoint deviation "
                 f"{np.mean([c['deviation_m']['mean'] for c in compared]):.3f} m")
    print(text, file=sys.stderr)


if __name__ == "__main__":
    raise SystemExit(main())
