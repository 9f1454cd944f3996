"""The closed loop: world, camera, planner, controller and vehicle, with the planner's latency in simulated time.

One route, tick by tick (TICK_S, SimLingo's 20 Hz CARLA ticks):
    camera      every 1 / camera_hz s it captures the ego's view and inputs (world.py); the planner takes the
                newest frame only (linkvla-run --zenoh's semantics): a frame that arrives while it works
                replaces any frame still waiting
    planner     starts on a frame when it is free; its plan applies `latency` after it started
                (Latency: the wall time it took, a fixed time, or a draw from a profile's p50 / p99)
    controller  follows the newest plan it has (controller.py). With shift on, it first moves the plan
                into the ego's present frame and time: the path by the pose change since the frame, the
                speed waypoints by the time since it; with shift off it reads the plan as if made now
    fallback    no plan yet, a plan older than max_age or one the runtime marked invalid: a comfortable
                stop (FALLBACK_BRAKE, steering held), never the stale plan
    vehicle     the bicycle model (vehicle.py); a collision stops it where it is
The route ends when the ego's centre crosses the finish, at the world's time limit (a timeout), or when it
leaves the road by more than DEVIATION_M. Faults are scheduled per route: the camera drops out (no frames in
its window), or the planner stalls (a plan started in its window finishes only its latency after the window).
"""

from __future__ import annotations

import math
import time
from dataclasses import dataclass, field, replace

import cv2
import numpy as np
from linkvla.core.schedule import N_SPEED, SPEED_INTERVAL_S

from .controller import Controller
from .latency import Fault, Latency
from .planners import Observation, Waypoints
from .render import View, draw
from .vehicle import BRAKE_DECEL, Vehicle
from .world import Pose, World

TICK_S = 0.05
FALLBACK_BRAKE = 2.5 / BRAKE_DECEL  # 2.5 m/s^2: inside nuPlan's comfortable deceleration (4.05)
DEVIATION_M = 10.0  # m off the road edge that ends a route
PLAN_HORIZON_S = N_SPEED * SPEED_INTERVAL_S


@dataclass
class Trace:
    """What happened on one route, per tick."""

    t: list[float] = field(default_factory=list)
    x: list[float] = field(default_factory=list)
    y: list[float] = field(default_factory=list)
    yaw: list[float] = field(default_factory=list)
    v: list[float] = field(default_factory=list)
    accel: list[float] = field(default_factory=list)
    s: list[float] = field(default_factory=list)
    d: list[float] = field(default_factory=list)
    fallback: list[bool] = field(default_factory=list)
    plans: int = 0
    invalid: int = 0
    planner_ms: list[float] = field(default_factory=list)  # wall time of each plan
    latency_s: list[float] = field(default_factory=list)  # simulated time each plan took
    plan_age_s: list[float] = field(default_factory=list)  # age of the plan the controller followed, per tick
    end: str = ""  # "finished", "timeout", "deviation"
    frames: list = field(default_factory=list)  # (t, half-size frame, Waypoints, instruction) when recorded

    def array(self, name: str) -> np.ndarray:
        return np.asarray(getattr(self, name), float)


@dataclass
class _Capture:
    obs: Observation
    view: View | None  # drawn only if the planner takes this frame: a newer one may replace it first


def shift_plan(wp: Waypoints, then: Pose, now: Pose, age: float) -> tuple[np.ndarray, np.ndarray]:
    """A plan made at pose `then`, `age` s ago, in the ego frame and time of `now`: the path moved by the
    pose change (points now behind the car dropped), the speed waypoints resampled at age + 0.25 .. age + 2.5 s
    (held at the last one past the horizon) and moved the same way."""
    c, s = math.cos(then.yaw), math.sin(then.yaw)

    def to_world(p: np.ndarray) -> np.ndarray:
        return np.stack([then.x + p[:, 0] * c - p[:, 1] * s, then.y + p[:, 0] * s + p[:, 1] * c], axis=1)

    path = now.to_ego(to_world(wp.path))
    ahead = path[:, 0] > 0.5
    path = path[ahead] if ahead.sum() >= 2 else path[-2:]
    t_wp = SPEED_INTERVAL_S * np.arange(0, N_SPEED + 1)
    pts = np.vstack([np.zeros((1, 2)), wp.speed])  # (11, 2): the frame's origin at 0 s
    t_new = np.minimum(age + SPEED_INTERVAL_S * np.arange(1, N_SPEED + 1), t_wp[-1])
    speed = np.stack([np.interp(t_new, t_wp, pts[:, 0]), np.interp(t_new, t_wp, pts[:, 1])], axis=1)
    return path, now.to_ego(to_world(speed))


def observe(world: World, veh: Vehicle, t: float, s: float, d: float, frame_no: int, sees: bool) -> _Capture:
    pose = Pose(veh.x, veh.y, veh.yaw)
    inputs = world.inputs(pose, s)
    obs = Observation(t=t, pose=pose, s=s, d=d, speed=veh.v, target=inputs["target"],
                      instruction=inputs["instruction"], world=world)
    return _Capture(obs, world.view(pose, s, frame_no) if sees else None)


def drive(world: World, planner, latency: Latency, *, camera_hz: float = 10.0, shift: bool = True,
          max_age: float = PLAN_HORIZON_S, faults: tuple[Fault, ...] = (), record: bool = False,
          seed: int = 0) -> Trace:
    """Drive one route; returns its Trace (the world keeps its events)."""
    rng = np.random.default_rng(seed)
    start = world.start_pose()
    veh = Vehicle(start.x, start.y, start.yaw, v=world.cruise)
    ctl, tr = Controller(), Trace()
    t, next_frame, frame_no, s, d = 0.0, 0.0, 0, 0.0, world.route.lane_centre(world.start_lane)
    waiting: _Capture | None = None  # the newest frame the planner has not taken
    busy: tuple[float, _Capture, Waypoints] | None = None  # (ready at, its frame, its plan)
    current: tuple[_Capture, Waypoints] | None = None
    steer = 0.0

    def start_plan(cap: _Capture, now: float) -> tuple[float, _Capture, Waypoints]:
        if cap.view is not None:
            cap.obs = replace(cap.obs, frame=draw(cap.view))
        t0 = time.perf_counter()
        wp = planner(cap.obs)
        wall = time.perf_counter() - t0
        stalled = [f.start + f.seconds - now for f in faults if f.kind == "stall" and f.start <= now < f.start + f.seconds]
        took = latency.seconds(wall, rng) + max(stalled, default=0.0)
        tr.plans += 1
        tr.invalid += not wp.valid
        tr.planner_ms.append(1e3 * wall)
        tr.latency_s.append(took)
        return now + took, cap, wp

    def keep(plan: tuple[_Capture, Waypoints]) -> None:
        if record and plan[0].obs.frame is not None:  # half size: 400 frames of a route stay under 100 MB
            small = cv2.resize(plan[0].obs.frame, None, fx=0.5, fy=0.5, interpolation=cv2.INTER_AREA)
            tr.frames.append((t, small, plan[1], plan[0].obs.instruction))

    while True:
        if t + 1e-9 >= next_frame:
            next_frame += 1.0 / camera_hz
            dark = any(f.kind == "camera" and f.start <= t < f.start + f.seconds for f in faults)
            if not dark:
                waiting = observe(world, veh, t, s, d, frame_no, planner.sees)
                frame_no += 1
        if busy is not None and t + 1e-9 >= busy[0]:
            current, busy = (busy[1], busy[2]), None
            keep(current)
        if busy is None and waiting is not None:
            busy, waiting = start_plan(waiting, t), None
            if busy[0] <= t + 1e-9:  # no latency: the plan applies on this tick
                current, busy = (busy[1], busy[2]), None
                keep(current)
        pose = Pose(veh.x, veh.y, veh.yaw)
        age = t - current[0].obs.t if current is not None else math.inf
        fallback = current is None or age > max_age or not current[1].valid
        if fallback:
            throttle, brake = 0.0, FALLBACK_BRAKE
        else:
            cap, wp = current
            path, speed_wps = shift_plan(wp, cap.obs.pose, pose, age) if shift else (wp.path, wp.speed)
            steer, throttle, braking = ctl.step(path, speed_wps, veh.v)
            brake = 1.0 if braking else 0.0
        t, s, d, accel = tick(world, veh, t, s, steer, throttle, brake)
        for name, value in (("t", t), ("x", veh.x), ("y", veh.y), ("yaw", veh.yaw), ("v", veh.v), ("accel", accel),
                            ("s", s), ("d", d), ("fallback", fallback), ("plan_age_s", age)):
            getattr(tr, name).append(value)
        tr.end = route_end(world, t, s, d)
        if tr.end:
            return tr


def tick(world: World, veh: Vehicle, t: float, s: float, steer: float, throttle: float,
         brake: float) -> tuple[float, float, float, float]:
    """One TICK_S of vehicle and world under a command: (t, s, d, longitudinal acceleration) after it."""
    accel = veh.step(TICK_S, steer, throttle, brake)
    t += TICK_S
    s, d = world.route.frenet(np.array([veh.x, veh.y]), hint=s)
    events = world.step(t, TICK_S, Pose(veh.x, veh.y, veh.yaw), s, d, veh.v)
    if any(e.kind.startswith("collision") for e in events):
        veh.v = 0.0
    return t, s, d, accel


def route_end(world: World, t: float, s: float, d: float) -> str:
    """"finished", "timeout", "deviation", or "" while the route goes on."""
    edges = world.route.edges()
    if s >= world.route.length:
        return "finished"
    if t >= world.time_limit:
        return "timeout"
    if d < edges[0] - DEVIATION_M or d > edges[-1] + DEVIATION_M:
        return "deviation"
    return ""
