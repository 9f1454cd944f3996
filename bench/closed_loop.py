"""Closed-loop routes driven by a bundle: the model through the runtime, or through the service as a vehicle
plans, beside the expert and lane keeping, on one process or on several (`linkvla-drive`, apps/drive.py).

It wires the runtime (the engine), the bridge (the service and the vehicle's side of CAN, for
--through-service) and the synthetic world (linkvla.sim), so it sits on the top floor with the benchmarks:
each route's Bench2Drive scores are what docs/drive.md's tables quote.
"""

from __future__ import annotations

import contextlib
import time
from dataclasses import asdict, dataclass, field
from pathlib import Path

from linkvla.core.can_layout import POINT_SCALE_M
from linkvla.runtime.engine import Engine
from linkvla.sim.latency import Fault, Latency


@dataclass(frozen=True)
class Run:
    """How every route of a run is driven: all a worker process needs to set itself up (it loads its own engine)."""

    bundle: str
    plan: str
    threads: int  # onnxruntime threads of each engine
    vision_backend: str
    latency: Latency
    faults: tuple[Fault, ...]
    camera_hz: float
    shift: bool
    max_age: float
    baselines: bool
    videos: int
    video_dir: str
    through_service: bool
    can_resolution: bool


@dataclass
class Driven:
    """What drive_routes returns: per planner the routes in the order of its seeds, the videos of the model's
    lowest routes (DS, seed, path), and under --through-service the vehicle's and the service's counters."""

    results: dict[str, list]
    videos: list[tuple[float, int, str]] = field(default_factory=list)
    through: list[dict] = field(default_factory=list)


def model_name(engine: Engine, run: Run) -> str:
    name = f"{Path(run.bundle).name} {run.plan} ({engine.bundle.manifest['quantization']['recipe']})"
    return name + (f" at {POINT_SCALE_M:g} m" if run.can_resolution else "") + (" via service" if run.through_service else "")


def drive_routes(run: Run, seeds: list[int], progress=None, engine: Engine | None = None) -> Driven:
    """Every planner on every seed in this process; progress(planner, DS) after each route."""
    from linkvla.sim.drive import drive  # the drive extra, which main() has found installed
    from linkvla.sim.planners import ExpertPlanner, LaneKeepPlanner, ModelPlanner
    from linkvla.sim.scoring import score
    from linkvla.sim.video import write_video
    from linkvla.sim.world import sample_world

    engine = engine or Engine.load(run.bundle, threads=run.threads, vision_backend=run.vision_backend)
    model = model_name(engine, run)
    out = Driven(results={})
    worst: list[tuple[float, int, object, object]] = []  # (DS, seed, world, trace) of the model's lowest routes
    with contextlib.ExitStack() as stack:
        planners = {model: lambda: ModelPlanner(engine, run.plan, model,
                                                resolution=POINT_SCALE_M if run.can_resolution else None)}
        if run.through_service:
            from linkvla.bridge.vehicle_link import loopback

            link, service, bus = stack.enter_context(loopback(engine, plan=run.plan))
            planners = {model: lambda: service_planner(engine, link, bus, run.plan, model, run.faults)}
        if run.baselines:
            planners.update({"expert": ExpertPlanner, "lane keeping": LaneKeepPlanner})
        out.results = {name: [] for name in planners}
        for seed in seeds:
            for name, make in planners.items():
                world, t1 = sample_world(seed), time.perf_counter()
                record = run.videos > 0 and name == model
                trace = drive(world, make(), run.latency, camera_hz=run.camera_hz, shift=run.shift,
                              max_age=run.max_age, faults=run.faults, record=record, seed=seed)
                r = score(world, trace, name, time.perf_counter() - t1)
                out.results[name].append(r)
                if record:
                    worst = sorted(worst + [(r.driving_score, seed, world, trace)], key=lambda w: w[:2])[:run.videos]
                if progress is not None:
                    progress((name, r.driving_score))
        if run.through_service:
            out.through.append({"vehicle": {**asdict(link.counters), "can_errors": len(link.counters.can_errors),
                                            "first_can_errors": link.counters.can_errors[:5]},
                                "service": service.status()})
    out.videos = [(ds, seed, str(write_video(Path(run.video_dir) / f"route-{seed}.mp4", world, trace)))
                  for ds, seed, world, trace in worst]
    return out


def drive_parallel(run: Run, seeds: list[int], jobs: int, progress) -> Driven:
    """drive_routes on `jobs` worker processes, each with every jobs-th seed; their routes merged back into seed
    order, and of their videos the `run.videos` lowest kept (the others deleted)."""
    import multiprocessing
    import queue
    from concurrent.futures import ProcessPoolExecutor

    ctx = multiprocessing.get_context("spawn")  # not fork: this process already runs onnxruntime's threads
    with ctx.Manager() as manager, ProcessPoolExecutor(jobs, mp_context=ctx) as pool:
        updates = manager.Queue()
        futures = [pool.submit(drive_routes, run, seeds[i::jobs], updates.put) for i in range(jobs)]
        while not all(f.done() for f in futures) or not updates.empty():
            try:
                progress(updates.get(timeout=0.5))
            except queue.Empty:
                continue
        parts = [f.result() for f in futures]  # a worker's exception is raised here
    order = {seed: i for i, seed in enumerate(seeds)}
    results = {name: sorted((r for p in parts for r in p.results[name]), key=lambda r: order[r.seed])
               for name in parts[0].results}
    videos = sorted((v for p in parts for v in p.videos), key=lambda v: v[:2])
    for _, _, path in videos[run.videos:]:
        Path(path).unlink()
    return Driven(results=results, videos=videos[:run.videos], through=[t for p in parts for t in p.through])


class _ServiceEngine:
    """The engine a ModelPlanner calls, answered by the service through a VehicleLink; inputs the runtime would
    refuse raise PromptError here too, so an off-grid target is an invalid plan either way (the service itself
    keeps its previous input instead and the vehicle would never learn of it)."""

    def __init__(self, engine: Engine, link, plan: str) -> None:
        self.engine, self.link, self.kind, self.seq = engine, link, plan, 0

    def plan(self, image, *, speed: float, target, instruction: str | None, plan: str):
        if plan != self.kind:
            raise ValueError(f"the service plans {self.kind}, not {plan}")
        self.engine.check_inputs(speed=speed, target=target, instruction=instruction)
        self.seq += 1
        return self.link.plan(image, seq=self.seq, stamp_ns=0, speed=speed, target=target, instruction=instruction)


def service_planner(engine: Engine, link, bus, plan: str, name: str, faults: tuple[Fault, ...]):
    """A ModelPlanner whose frames go through the service; a can fault takes the service's bus down in its window."""
    from linkvla.sim.planners import ModelPlanner

    class ServicePlanner(ModelPlanner):
        def __call__(self, obs):
            bus.down = any(f.kind == "can" and f.start <= obs.t < f.start + f.seconds for f in faults)
            return super().__call__(obs)

    return ServicePlanner(_ServiceEngine(engine, link, plan), plan, name)
