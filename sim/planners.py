"""Who plans in the closed loop: the model through the runtime, and the two baselines that bound it.

Each planner maps an Observation (what the loop hands it at a camera frame) to Waypoints in the ego frame
of that frame, the model's output format: 20 path points about 1 m apart and 10 speed waypoints at 0.25 s.
    ModelPlanner     a bundle through linkvla.runtime.Engine: the frame, the speed, the two navigation
                     targets and the instruction text, as a vehicle gives them
    ExpertPlanner    privileged: reads the world (lanes, cars, stop lines, the active order) and drives it
                     as the scenes' expert does: keep the lane, brake for a slower car and for a stop line,
                     do what the instruction says. The upper bound: through the same controller it must
                     score DS >= 95 and SR >= 90, else the world or the controller is wrong
    LaneKeepPlanner  privileged lane geometry, blind to everything else: its lane's centre at the route's
                     cruise speed. The lower bound
"""

from __future__ import annotations

from dataclasses import dataclass, field

import numpy as np
from linkvla.core.prompt import PromptError
from linkvla.core.schedule import N_PATH, N_SPEED, SPEED_INTERVAL_S

from .scene import PASS_CLEARANCE, STAND_OFF, along, arc_lengths
from .world import EGO_LENGTH, Pose, World

EXPERT_V_MAX = 14.0  # m/s the expert drives at most
STOP_LINE_REACH_M = 40.0  # m of room before a stop line within which the expert brakes for it
BRAKE, ACCEL = 3.0, 1.5  # m/s^2 the expert plans with


@dataclass(frozen=True)
class Observation:
    t: float  # simulated time of the frame, s
    pose: Pose
    s: float  # the ego's route position, m
    d: float  # its lateral offset, m
    speed: float  # m/s
    target: np.ndarray  # (2, 2) navigation targets, ego frame
    instruction: str | None
    world: World  # privileged planners read it; the model does not
    frame: np.ndarray | None = None  # (H, W, 3) BGR camera frame, for planners that see


@dataclass(frozen=True)
class Waypoints:
    path: np.ndarray  # (20, 2) ego frame of the observation, m
    speed: np.ndarray  # (10, 2)
    valid: bool = True
    reason: str = "ok"
    extra: dict = field(default_factory=dict)


JOIN_STEP = 0.1  # m between the points of the curve lane_path interpolates along


def lane_path(obs: Observation, d_target: float, blend: float, distances: np.ndarray) -> np.ndarray:
    """Ego-frame points at arc lengths `distances` driven along the curve that joins d_target from the ego's
    offset over `blend` m of the route, along (1 - u / blend)^2: it leaves at a slope (a smoothstep starts
    flat, and a controller aiming a few metres ahead would then creep towards the lane for ever).

    The distances are measured along that curve, not along the reference line: off it, on an arc, a metre of
    the route is 1 - kappa d metres of the lane (up to 17 % on the third lane of the tightest arc), and the
    plan's speed is distance over time, as the scenes' trajectories and the controller take it."""
    a = np.asarray(distances, float)
    # route metres ahead that surely hold the farthest distance: the lane is at most 1 / (1 - |kappa d|_max) longer
    reach = float(a.max(initial=0.0)) * 1.5 + 1.0
    u = np.arange(0.0, reach + JOIN_STEP, JOIN_STEP)  # (M,) route metres ahead
    d = d_target + (obs.d - d_target) * (1.0 - np.clip(u / blend, 0.0, 1.0)) ** 2
    pts, _ = obs.world.route.at(obs.s + u, d)  # (M, 2) world frame
    return obs.pose.to_ego(along(pts, arc_lengths(pts), a))


def speed_profile(v0: float, v_target: float) -> np.ndarray:
    """(10,) distances at 0.25 .. 2.5 s, moving from v0 to v_target at ACCEL / BRAKE."""
    t = SPEED_INTERVAL_S * np.arange(1, N_SPEED + 1)
    rate = ACCEL if v_target >= v0 else -BRAKE
    t_hit = (v_target - v0) / rate
    before = v0 * t + 0.5 * rate * t**2
    after = v0 * t_hit + 0.5 * rate * t_hit**2 + v_target * (t - t_hit)
    return np.where(t < t_hit, before, after)


def lane_waypoints(obs: Observation, d_target: float, blend: float, dist: np.ndarray) -> Waypoints:
    """Along lane_path: the path points 1 m apart, the speed waypoints at the distances `dist` (10,) travelled."""
    path_at = 1.0 * np.arange(1, N_PATH + 1)
    pts = lane_path(obs, d_target, blend, np.concatenate([path_at, np.maximum(dist, 1e-3)]))
    return Waypoints(path=pts[:N_PATH], speed=pts[N_PATH:])


def _waypoints(obs: Observation, d_target: float, blend: float, v_target: float) -> Waypoints:
    return lane_waypoints(obs, d_target, blend, speed_profile(obs.speed, v_target))


class LaneKeepPlanner:
    name, sees = "lane-keep", False

    def __call__(self, obs: Observation) -> Waypoints:
        w = obs.world
        return _waypoints(obs, w.route.lane_centre(w.lane), max(10.0, 2.0 * obs.speed), w.cruise)


class ExpertPlanner:
    name, sees = "expert", False

    def __init__(self) -> None:
        self.cruise: float | None = None
        self.seen: set[int] = set()

    def _follow_orders(self, w: World) -> None:
        if self.cruise is None:
            self.cruise = w.cruise
        o = w.active_order()
        if o is None or id(o) in self.seen:
            return
        self.seen.add(id(o))
        if o.mode == "target_speed":
            self.cruise = o.target_speed
        elif o.mode == "faster":
            self.cruise = min(EXPERT_V_MAX, self.cruise + 3.0)
        elif o.mode == "slower":
            self.cruise = max(2.0, self.cruise - 3.0)
        elif o.mode == "stop":
            self.cruise = 0.0

    def aim(self, obs: Observation) -> tuple[float, float]:
        """(d_target, blend): the offset the plan joins and over how many metres; follows the orders first."""
        w = obs.world
        self._follow_orders(w)
        o = w.active_order()
        d_target, blend = w.route.lane_centre(w.lane), max(10.0, 2.0 * obs.speed)
        if o is not None and o.mode == "lane_change":
            d_target, blend = w.route.lane_centre(o.lane_to), max(15.0, 2.5 * obs.speed)
        for order in w.orders:  # drive towards a named object until it is passed, with room to spare
            if order.mode == "objects" and order.issued is not None and obs.s < w.props[order.prop].s + 6.0:
                prop = w.props[order.prop]
                side = np.sign(prop.d - d_target)
                d_target += side * (abs(prop.d - d_target) - PASS_CLEARANCE)
        return d_target, blend

    @staticmethod
    def ahead(obs: Observation, d_target: float) -> list:
        """The cars the plan must mind: within 60 m ahead, in the ego's lane or the one it joins, or cutting in."""
        lanes = (obs.d, d_target)
        return [car for car in obs.world.cars if -EGO_LENGTH < car.s - obs.s - EGO_LENGTH < 60.0
                and (car.cut is not None or min(abs(car.d - x) for x in lanes) < 2.6)]

    def __call__(self, obs: Observation) -> Waypoints:
        return self.plan(obs, *self.aim(obs))

    def plan(self, obs: Observation, d_target: float, blend: float) -> Waypoints:
        """The plan towards what aim() returned: the cruise speed, or less for a car ahead or a stop line."""
        w = obs.world
        v = self.cruise
        for car in self.ahead(obs, d_target):
            gap = float(w.route.length_along(obs.s, car.s, obs.d)) - EGO_LENGTH  # in the metres the plan drives
            g0 = STAND_OFF + 1.0 * car.v
            v = min(v, float(np.sqrt(max(0.0, car.v**2 + 2 * BRAKE * (gap - g0)))) if gap > g0 else 0.0)
        for line in w.stops:
            if not line.cleared:
                room = float(w.route.length_along(obs.s, line.s, obs.d)) - EGO_LENGTH / 2 - 1.0
                if room < STOP_LINE_REACH_M:
                    v = min(v, float(np.sqrt(max(0.0, 2 * BRAKE * room))) if room > 0.3 else 0.0)
        return _waypoints(obs, d_target, blend, v)


def round_to(points: np.ndarray, step: float) -> np.ndarray:
    """Points rounded to a multiple of `step` m, each the float nearest k * step, as a CAN reader decodes them
    (k / (1 / step): k * step would be off by an ulp, and the closed loop amplifies any difference)."""
    return np.rint(np.asarray(points, float) / step) / round(1.0 / step)


class ModelPlanner:
    """A bundle through the runtime: what a vehicle runs. resolution: round each plan to it (m), as a plan
    read off CAN is rounded to the layout's POINT_SCALE_M, so that the loop in process drives as through the bus."""

    sees = True

    def __init__(self, engine, plan: str = "c2f", name: str | None = None, resolution: float | None = None) -> None:
        self.engine, self.plan, self.resolution = engine, plan, resolution
        self.name = name or f"model {plan}"

    def __call__(self, obs: Observation) -> Waypoints:
        try:
            p = self.engine.plan(obs.frame, speed=round(obs.speed, 1), target=obs.target,
                                 instruction=obs.instruction, plan=self.plan)
        except PromptError as e:  # a target off the action grid, once the car is far off its route: no plan
            return Waypoints(path=np.zeros((N_PATH, 2)), speed=np.zeros((N_SPEED, 2)), valid=False, reason=str(e))
        path, speed = (p.path, p.speed) if self.resolution is None else (
            round_to(p.path, self.resolution), round_to(p.speed, self.resolution))
        return Waypoints(path=path, speed=speed, valid=p.valid, reason=p.reason,
                         extra={"planner_ms": p.timings_ms.get("total", 0.0)})
