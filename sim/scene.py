"""A synthetic driving scene and its ground truth, deterministic per seed.

Ego frame as everywhere in the toolkit: x forward, y to the right (CARLA / SimLingo), metres. The road is
a circular arc of curvature kappa (1/m, positive bends right) with 2 or 3 lanes of LANE_WIDTH; the ego car
sits on its lane's centre, aligned with it. A scene may hold a lead vehicle, a stop line and roadside
objects (cone, barrel, box), and carries one instruction family (MODES) or none.

Ground truth follows SimLingo's Action Dreaming: the *expert* trajectory is what a careful driver does
(follow the lane; keep the speed, or brake for a slower lead car or a stop line; with a free-road speed, speed
up towards it where nothing is in the way); the *dreamer* trajectory does what the instruction says: a speed
instruction whatever the scene, a lane change or a drive towards an object (passing it) at the careful driver's
speed. Both come from one kinematic model:
    geometry   p(s) = c(s) + delta(s) n(s): the lane centre c, its right normal n, a lateral offset delta
    speed      v(t) = clip(v0 + a t) towards a limit, integrated to the distance d(t) along p
    path       20 points at 1 m arc length; speed waypoints p(d(t)) at t = 0.25 .. 2.5 s
"""

from __future__ import annotations

from dataclasses import dataclass, field, replace

import numpy as np
from linkvla.core.schedule import N_PATH, N_SPEED, PATH_SPACING_M
from linkvla.core.schedule import SPEED_INTERVAL_S as DT

LANE_WIDTH = 3.5  # m
V_MAX = 15.0  # m/s; keeps the last speed waypoint inside the 50 m action grid
# How fast the careful driver speeds up towards a free-road speed: the closed-loop expert's ACCEL (sim/planners.py)
FREE_ACCEL = 1.5  # m/s^2
STAND_OFF = 4.0  # m the careful driver keeps behind a lead car, besides a one-second gap at the lead's speed
# The ego's speed v0 is drawn from START_SPEEDS; with a free-road speed from standstill on, since the careful
# driver then drives off and a crawl is no longer kept (a crawl that is kept teaches crawling: docs/drive.md)
START_SPEEDS, START_SPEEDS_FREE = (1.0, 10.0), (0.0, 10.0)  # m/s
MODES = ("none", "faster", "slower", "target_speed", "lane_change", "stop", "objects")
DREAM_MODES = MODES[1:]  # the six Action Dreaming classes
# Share of each family among sampled scenes. Objects get more: they are the one family whose instruction
# cannot be followed from the text and the route alone (the object's side is in the picture only).
MODE_SHARE = {"none": 0.2, "faster": 0.12, "slower": 0.12, "target_speed": 0.12, "lane_change": 0.12, "stop": 0.12,
              "objects": 0.2}
OBJECT_KINDS = ("cone", "barrel", "box")
OBJECT_COLORS = {"red": (40, 40, 220), "blue": (220, 90, 30), "yellow": (30, 210, 240), "green": (60, 180, 60)}  # BGR


@dataclass(frozen=True)
class Trajectory:
    path: np.ndarray  # (20, 2) metres, 1 m arc-length spacing
    speed: np.ndarray  # (10, 2) metres, positions at 0.25 .. 2.5 s

    def points(self) -> np.ndarray:
        """(30, 2): path then speed waypoints, the order of the model's 30 action tokens."""
        return np.concatenate([self.path, self.speed])


@dataclass(frozen=True)
class RoadObject:
    kind: str  # OBJECT_KINDS
    color: str  # OBJECT_COLORS
    s: float  # arc length along the ego lane, m
    offset: float  # lateral offset from the ego lane centre, m (positive right)


@dataclass(frozen=True)
class Looks:
    """Appearance only: nothing here changes the ground truth."""

    sky: tuple[int, int, int]
    grass: tuple[int, int, int]
    asphalt: int
    marking: tuple[int, int, int]
    noise: float


@dataclass(frozen=True)
class Scene:
    seed: int
    mode: str  # MODES
    curvature: float  # 1/m
    n_lanes: int
    ego_lane: int  # 0 = leftmost
    speed: float  # ego speed v0, m/s, rounded to 0.1 as the prompt writes it
    targets: np.ndarray  # (2, 2) route points on the ego lane, m
    lead: tuple[float, float] | None  # (arc length m, speed m/s) of a car ahead in the ego lane
    stop_line: float | None  # arc length of a stop line across the road, m
    objects: tuple[RoadObject, ...]
    looks: Looks
    direction: str | None = None  # lane_change: "left" / "right"
    target_speed: float | None = None  # target_speed: instructed m/s
    target_object: int | None = None  # objects: index into objects
    accel: float = 0.0  # dreamer's acceleration for the speed modes, m/s^2
    shift_length: float | None = None  # lane_change: metres the dreamer's shift takes, from 2 m ahead
    # The ego's pose on its lane: lateral offset from the lane centre (m, right positive) and heading from the lane's
    # direction (rad, right positive). (0, 0) but for sim/recovery.py's views; everything else stays in the lane's
    # frame (lane centre, lead, objects, stop line), while targets and trajectories are in the ego's, as the model
    # gets them, and render() places the road by the pose.
    pose: tuple[float, float] = (0.0, 0.0)
    # The speed on a free road (m/s) of the careful driver and of the lane change and object dreamers (free_road),
    # or None: they keep the speed they have
    free_speed: float | None = None
    expert: Trajectory = field(default=None, compare=False)  # type: ignore[assignment]
    dreamer: Trajectory = field(default=None, compare=False)  # type: ignore[assignment]

    def to_ego(self, points: np.ndarray, direction: bool = False) -> np.ndarray:
        """Lane-frame points (..., 2) in the ego's frame by its pose (the same array at pose (0, 0)); direction:
        vectors (normals), rotated only."""
        d0, psi = self.pose
        if d0 == 0.0 and psi == 0.0:
            return points
        q = np.asarray(points, float) - (0.0 if direction else np.array([0.0, d0]))
        c, s = np.cos(psi), np.sin(psi)
        return np.stack([q[..., 0] * c + q[..., 1] * s, q[..., 1] * c - q[..., 0] * s], axis=-1)

    @property
    def truth(self) -> Trajectory:
        """What the model should output: the dreamer under an instruction, else the expert."""
        return self.expert if self.mode == "none" else self.dreamer


# ---- kinematics -------------------------------------------------------------------------------------------
def lane_centre(curvature: float, s: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
    """Arc lengths (N,) -> centre points (N, 2) and right normals (N, 2) of the ego lane."""
    th = curvature * s
    if abs(curvature) < 1e-9:
        c = np.stack([s, np.zeros_like(s)], axis=1)
    else:
        c = np.stack([np.sin(th) / curvature, (1.0 - np.cos(th)) / curvature], axis=1)
    return c, np.stack([-np.sin(th), np.cos(th)], axis=1)


def smoothstep(u: np.ndarray) -> np.ndarray:
    u = np.clip(u, 0.0, 1.0)
    return u * u * (3.0 - 2.0 * u)


def curve(curvature: float, delta, length: float = 60.0, step: float = 0.05) -> tuple[np.ndarray, np.ndarray]:
    """The driven curve p(s) = c(s) + delta(s) n(s): dense points (N, 2) and their arc lengths (N,)."""
    s = np.arange(0.0, length + step, step)
    c, n = lane_centre(curvature, s)
    p = c + delta(s)[:, None] * n
    return p, arc_lengths(p)


def arc_lengths(p: np.ndarray) -> np.ndarray:
    """Points (N, 2) of a polyline -> (N,) metres along it from its first point."""
    return np.concatenate([[0.0], np.cumsum(np.linalg.norm(np.diff(p, axis=0), axis=1))])


def along(p: np.ndarray, arc: np.ndarray, d: np.ndarray) -> np.ndarray:
    """Points at arc lengths d (M,) of a dense curve -> (M, 2)."""
    return np.stack([np.interp(d, arc, p[:, 0]), np.interp(d, arc, p[:, 1])], axis=1)


def distance(v0: float, accel: float, limit: float | None) -> np.ndarray:
    """Distance travelled at t = 0.25 .. 2.5 s under constant acceleration, speed held at `limit` once
    reached (and never below 0): exact piecewise integration, (10,)."""
    t = DT * np.arange(1, N_SPEED + 1)
    lim = (V_MAX if accel >= 0 else 0.0) if limit is None else limit
    if accel == 0.0 or (accel > 0) == (v0 >= lim):
        return v0 * t
    t_hit = (lim - v0) / accel
    before = v0 * t + 0.5 * accel * t**2
    after = v0 * t_hit + 0.5 * accel * t_hit**2 + lim * (t - t_hit)
    return np.where(t < t_hit, before, after)


def trajectory(curvature: float, delta, v0: float, accel: float, limit: float | None = None) -> Trajectory:
    p, arc = curve(curvature, delta)
    return Trajectory(path=along(p, arc, PATH_SPACING_M * np.arange(1.0, N_PATH + 1.0)), speed=along(p, arc, distance(v0, accel, limit)))


def _keep_lane(s: np.ndarray) -> np.ndarray:
    return np.zeros_like(s)


def free_road(v0: float, free_speed: float | None, limit: float | None = None) -> tuple[float, float | None]:
    """(acceleration, speed limit) with nothing in the way: keep the speed (free_speed None), else below
    min(free_speed, limit) speed up towards it at FREE_ACCEL."""
    if free_speed is None:
        return 0.0, None
    top = free_speed if limit is None else min(free_speed, limit)
    return (FREE_ACCEL, top) if v0 < top else (0.0, None)


def expert_accel(v0: float, lead: tuple[float, float] | None, stop_line: float | None,
                 free_speed: float | None = None) -> tuple[float, float | None]:
    """(acceleration, speed limit) of the careful driver: the harder of braking for the lead car and for
    the stop line, otherwise keep the speed; with a free_speed, below it speed up towards it at FREE_ACCEL,
    never past a lead car's speed.

    Why the free-road speed: a driver that only keeps its speed has nothing that brings a lost speed back, and
    in closed loop every brake, every plan a little slow and the drag lose some (docs/drive.md). CARLA's own
    behaviour agent drives at the road's speed limit when nothing is in the way, and no faster than a car it
    follows (docs/facts.md, "A free-road speed")."""
    options = [free_road(v0, free_speed, None if lead is None else lead[1])]
    if lead is not None:
        s_lead, v_lead = lead
        gap = s_lead - (STAND_OFF + 1.0 * v_lead)  # the stand-off plus a one-second gap at the lead's speed
        if v_lead < v0 and gap < 3.0 * v0:
            options.append((max(-6.0, (v_lead**2 - v0**2) / (2.0 * max(gap, 1.0))), v_lead))
    if stop_line is not None:
        options.append((max(-8.0, -(v0**2) / (2.0 * max(stop_line - 1.5, 0.5))), 0.0))
    return min(options, key=lambda o: o[0])


LANE_CHANGE_START = 2.0  # m ahead where a lane change's shift begins


def lane_change_lateral(direction: str, length: float):
    """delta(s) of a lane change to `direction` ("left" / "right") over `length` m from LANE_CHANGE_START on."""
    sign = -1.0 if direction == "left" else 1.0
    return lambda s: sign * LANE_WIDTH * smoothstep((s - LANE_CHANGE_START) / length)


# m between the ego's and a named object's centres as it passes the object (footprints 1.8 m and at most 2.5 m wide,
# sim/render.py's OBJECT_SIZE): the closed-loop expert keeps it too (sim/planners.py)
PASS_CLEARANCE = 2.6


def object_lateral(obj: RoadObject):
    """delta(s) of a drive towards a roadside object: beside it, PASS_CLEARANCE from its centre (or still on the
    lane centre if that is as close), by the time the ego reaches it.

    Why not onto it, as SimLingo's dreamer may drive ("towards or crashing into", the paper's appendix): the closed
    loop asks the same words of a car that must pass the object on its side without a collision (sim/orders.py),
    and one set of words cannot mean both (docs/training.md)."""
    toward = np.sign(obj.offset) * max(abs(obj.offset) - PASS_CLEARANCE, 0.0)
    return lambda s: toward * smoothstep(s / obj.s)


SPEED_LAW_MODES = ("faster", "slower", "stop", "target_speed")  # the families whose dreamer is a speed law alone


def speed_law(mode: str, v0: float, rng: np.random.Generator, target_speed: float | None = None) -> tuple[float, float | None]:
    """(acceleration, speed limit) of a speed instruction's dreamer from v0, its draws from rng: faster and slower
    at 1-2.5 and 1-2 m/s^2 (slower ends at >= 30 % of v0: slower, not stopped), stop standing from 1.5 s at the
    latest, target_speed reaching `target_speed` within 1-1.5 s. The world's views label by the same law
    (sim/world_views.py)."""
    if mode == "faster":
        return float(rng.uniform(1.0, 2.5)), None
    if mode == "slower":
        return -min(float(rng.uniform(1.0, 2.0)), 0.7 * v0 / 2.5), None
    if mode == "stop":
        return -max(v0 / 1.5, 1.5), 0.0
    if mode == "target_speed":
        if target_speed is None:
            raise ValueError("speed_law: target_speed needs the instructed speed")
        return (target_speed - v0) / float(rng.uniform(1.0, 1.5)), target_speed
    raise ValueError(f"speed_law: {mode!r} is not one of {SPEED_LAW_MODES}")


def target_speeds(v0: float) -> list[int]:
    """The speeds a target_speed instruction may name from v0: a whole 2 .. 14 m/s, at least 2 m/s from v0 (up or down)."""
    return [x for x in range(2, 15) if abs(x - v0) >= 2.0]


# ---- sampling -----------------------------------------------------------------------------------------------
def dream(mode: str, rng: np.random.Generator, *, curvature: float, v0: float, n_lanes: int, ego_lane: int,
          keep: Trajectory, keep_law: tuple[float, float | None]) -> tuple[Trajectory, dict]:
    """The dreamer's trajectory for an instruction family whose path does not depend on what the road shows
    (every mode but objects; "none" is the careful driver's `keep`), and the Scene fields it sets. A lane change
    leaves the speed to the careful driver: keep_law, its (acceleration, limit) from expert_accel for this scene.

    Why a lane change still brakes for the car ahead and the stop line: a speed instruction is about the speed and
    overrides the road's, but "change lanes" says nothing of it, and the closed loop gives it while a car ahead
    brakes (docs/drive.md); a dreamer that drove on taught the model to ignore that car whenever it was told
    something."""
    if mode == "lane_change":
        sides = [d for d, ok in (("left", ego_lane > 0), ("right", ego_lane < n_lanes - 1)) if ok]
        direction = str(rng.choice(sides))
        length = float(rng.uniform(10.0, 16.0))
        shift = trajectory(curvature, lane_change_lateral(direction, length), v0, *keep_law)
        return shift, {"direction": direction, "shift_length": length}
    if mode in SPEED_LAW_MODES:
        target = None
        if mode == "target_speed":
            target = float(rng.choice(target_speeds(v0)))
        accel, limit = speed_law(mode, v0, rng, target)
        fields = {"accel": accel} if target is None else {"target_speed": target, "accel": accel}
        return trajectory(curvature, _keep_lane, v0, accel, limit), fields
    if mode == "none":
        return keep, {}
    raise ValueError(f"dream: {mode!r} is not a family the dreamer draws without looking at the road; one of "
                     f"{tuple(m for m in MODES if m != 'objects')}")


def redream(scene: Scene, mode: str, rng: np.random.Generator) -> Scene:
    """The same road, picture and ego speed under another instruction family (not objects): the dreamer does
    what the instruction says, whatever the scene, so its trajectory needs nothing the picture shows."""
    dreamer, dreamed = dream(mode, rng, curvature=scene.curvature, v0=scene.speed, n_lanes=scene.n_lanes,
                             ego_lane=scene.ego_lane, keep=scene.expert,
                             keep_law=expert_accel(scene.speed, scene.lead, scene.stop_line, scene.free_speed))
    cleared = {"direction": None, "target_speed": None, "target_object": None, "accel": 0.0, "shift_length": None}
    return replace(scene, mode=mode, dreamer=dreamer, **{**cleared, **dreamed})


def sample_scene(seed: int, mode: str | None = None, free_speed: float | None = None) -> Scene:
    """One scene from a seed; `mode` forces the instruction family (else drawn with MODE_SHARE); free_speed:
    the speed on a free road (free_road; None keeps the speed), and then v0 from 0 m/s.
    The same seed draws the same road, picture, hazards and instruction either way."""
    rng = np.random.default_rng(seed)
    if mode is None:
        mode = str(rng.choice(MODES, p=[MODE_SHARE[m] for m in MODES]))
    if mode not in MODES:
        raise ValueError(f"sample_scene: mode must be one of {MODES}, got {mode!r}")
    curvature = float(rng.choice([0.0, rng.uniform(-0.025, 0.025)], p=[0.25, 0.75]))
    n_lanes = int(rng.integers(2, 4))
    ego_lane = int(rng.integers(0, n_lanes))
    if free_speed is not None and not 0.0 < free_speed <= V_MAX:
        raise ValueError(f"sample_scene: free_speed must be in (0, {V_MAX}] m/s or None, got {free_speed}")
    v0 = round(float(rng.uniform(*(START_SPEEDS if free_speed is None else START_SPEEDS_FREE))), 1)
    s1 = rng.uniform(15.0, 25.0)
    targets, _ = lane_centre(curvature, np.array([s1, s1 + rng.uniform(12.0, 20.0)]))
    lead = (float(rng.uniform(8.0, 35.0)), float(rng.uniform(0.0, 0.8) * v0)) if rng.random() < 0.2 else None
    stop_line = float(rng.uniform(6.0, 25.0)) if lead is None and rng.random() < 0.2 else None
    looks = Looks(
        sky=tuple(int(c) for c in rng.integers([200, 170, 120], [255, 230, 200])),
        grass=tuple(int(c) for c in rng.integers([40, 90, 40], [90, 150, 100])),
        asphalt=int(rng.integers(70, 120)),
        marking=(235, 235, 235) if rng.random() < 0.8 else (60, 200, 230),
        noise=float(rng.uniform(0.0, 6.0)),
    )
    objects: list[RoadObject] = []

    def new_object(sides: tuple[int, ...]) -> RoadObject:
        side = int(rng.choice(sides))
        return RoadObject(kind=str(rng.choice(OBJECT_KINDS)), color=str(rng.choice(list(OBJECT_COLORS))),
                          s=float(rng.uniform(10.0, 20.0)), offset=side * float(rng.uniform(2.5, 6.0)))

    kw: dict = {}
    law = expert_accel(v0, lead, stop_line, free_speed)
    keep = trajectory(curvature, _keep_lane, v0, *law)
    if mode == "objects":  # towards the object at the careful driver's speed, as a lane change (dream)
        objects.append(new_object((-1, 1)))
        obj = objects[0]
        kw.update(target_object=0)
        dreamer = trajectory(curvature, object_lateral(obj), v0, *law)
    else:
        if rng.random() < 0.3:  # a distractor: objects do not mean "drive there" without the instruction
            objects.append(new_object((-1, 1)))
        dreamer, dreamed = dream(mode, rng, curvature=curvature, v0=v0, n_lanes=n_lanes, ego_lane=ego_lane, keep=keep,
                                 keep_law=law)
        kw.update(dreamed)
    return Scene(seed=seed, mode=mode, curvature=curvature, n_lanes=n_lanes, ego_lane=ego_lane, speed=v0,
                 targets=targets, lead=lead, stop_line=stop_line, objects=tuple(objects), looks=looks,
                 free_speed=free_speed, expert=keep, dreamer=dreamer, **kw)
