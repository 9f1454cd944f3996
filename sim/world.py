"""The closed-loop world: a route with traffic, stop lines, roadside objects and instructions, evolving in time.

Everything stands on road coordinates (s, d) of a Route (sim/route.py); the ego is the loop's
(sim/drive.py), and the world sees it as a pose. Per tick the world moves its cars, applies its rules and
reports what happened as Events:
    cars        drive their lane at a cruise speed; a car may brake hard once (to a set speed, held, then back),
                and a cut-in car leaves its lane for the ego's when the ego comes within a gap behind it
    stop lines  the ego must stand still (below STOP_SPEED) with its front within STOP_ZONE of the line; after
                DWELL the line is cleared (no longer drawn) and the navigation says to drive on ("drive at
                N m/s"), as a vehicle's navigation would; crossing it first is a stop infraction
    orders      instructions issued when the ego passes their position, through the same instruction text a
                vehicle's stack gives the planner, each judged in closed loop (orders.py)
    collisions  the ego's footprint against each car's and object's, once per thing; a hit car leaves the road
and what the ego's camera and navigation see from a pose (view, inputs).
"""

from __future__ import annotations

import math
from dataclasses import dataclass, field

import numpy as np

from .events import Event
from .orders import Order, sample_orders
from .render import CAR_COLORS, CAR_WIDTH, OBJECT_SIZE, Thing, View
from .route import Route, sample_route
from .scene import OBJECT_COLORS, OBJECT_KINDS, Looks, smoothstep

EGO_LENGTH, EGO_WIDTH = 4.5, CAR_WIDTH  # m: the ego's footprint, and every car's
STOP_SPEED = 0.1  # m/s: standing still (the CARLA leaderboard's stop-sign test)
STOP_ZONE = 6.0  # m before the line where the ego's front must stand
DWELL = 1.0  # s standing still before a stop line lets the car go
TARGET_AHEAD = (20.0, 36.0)  # m along the route lane: the two navigation targets (inside training's range)
VIEW_RANGE = 90.0  # m of road drawn ahead, as a Scene's frame


@dataclass(frozen=True)
class Pose:
    x: float
    y: float
    yaw: float  # rad, from the world's x towards y

    def to_ego(self, p: np.ndarray) -> np.ndarray:
        """World points (N, 2) -> ego frame (x forward, y right)."""
        c, s = math.cos(self.yaw), math.sin(self.yaw)
        rel = np.asarray(p, float) - (self.x, self.y)
        return np.stack([rel[:, 0] * c + rel[:, 1] * s, -rel[:, 0] * s + rel[:, 1] * c], axis=1)

    def rotate_to_ego(self, v: np.ndarray) -> np.ndarray:
        c, s = math.cos(self.yaw), math.sin(self.yaw)
        return np.stack([v[:, 0] * c + v[:, 1] * s, -v[:, 0] * s + v[:, 1] * c], axis=1)


@dataclass
class Car:
    s: float
    d: float
    cruise: float  # m/s
    color: tuple[int, int, int]
    v: float = 0.0
    brake_at: float | None = None  # s of simulated time when it brakes
    brake_to: float = 0.0  # m/s it brakes to, at BRAKE_DECEL
    hold: float = 2.0  # s it stays at brake_to
    cut_gap: float | None = None  # m: a cut-in car moves into the ego's lane when the ego is this close behind
    cut: tuple[float, float, float] | None = None  # (start time, d from, d to) once it has begun

    BRAKE_DECEL, ACCEL, CUT_S = 3.5, 1.5, 3.0

    def step(self, t: float, dt: float, ego_s: float, ego_lane_d: float) -> None:
        target = self.cruise
        if self.brake_at is not None and t >= self.brake_at:
            braking = (self.cruise - self.brake_to) / self.BRAKE_DECEL + self.hold
            target = self.brake_to if t < self.brake_at + braking else self.cruise
        rate = self.BRAKE_DECEL if target < self.v else self.ACCEL
        self.v = float(np.clip(target, self.v - rate * dt, self.v + rate * dt))
        self.s += self.v * dt
        if self.cut_gap is not None and self.cut is None and 0.0 < self.s - ego_s < self.cut_gap:
            self.cut = (t, self.d, ego_lane_d)
        if self.cut is not None:
            t0, d0, d1 = self.cut
            self.d = d0 + (d1 - d0) * float(smoothstep(np.array((t - t0) / self.CUT_S)))


@dataclass(frozen=True)
class Prop:
    kind: str  # OBJECT_KINDS
    color: str  # OBJECT_COLORS
    s: float
    d: float


@dataclass
class StopLine:
    s: float
    stood: float = 0.0  # s the ego has stood in its zone
    cleared: bool = False


def _box(centre: np.ndarray, heading: float, length: float, width: float) -> np.ndarray:
    """(4, 2) corners of a footprint."""
    t = np.array([math.cos(heading), math.sin(heading)])
    n = np.array([-t[1], t[0]])
    return np.array([centre + a * length / 2 * t + b * width / 2 * n for a, b in ((1, 1), (1, -1), (-1, -1), (-1, 1))])


def overlap(a: np.ndarray, b: np.ndarray) -> bool:
    """Do two convex quads (4, 2) overlap? The separating-axis test over both quads' edge normals."""
    for quad in (a, b):
        for i in range(4):
            e = quad[(i + 1) % 4] - quad[i]
            axis = np.array([-e[1], e[0]])
            pa, pb = a @ axis, b @ axis
            if pa.max() < pb.min() or pb.max() < pa.min():
                return False
    return True


@dataclass
class World:
    seed: int
    route: Route
    looks: Looks
    cruise: float  # m/s: the speed the route is meant to be driven at
    start_lane: int
    cars: list[Car]
    props: list[Prop]
    stops: list[StopLine]
    orders: list[Order]
    lane: int = -1  # the lane the navigation targets lie on (changes when a lane change is done)
    hit: set = field(default_factory=set)  # ids of the things the ego has hit
    events: list[Event] = field(default_factory=list)

    def __post_init__(self) -> None:
        if self.lane < 0:
            self.lane = self.start_lane

    @property
    def time_limit(self) -> float:
        """s: the route's timeout, a third of the cruise speed plus time for each stop."""
        stops = len(self.stops) + sum(o.mode == "stop" for o in self.orders)
        return self.route.length / (0.33 * self.cruise) + 10.0 * stops

    def start_pose(self) -> Pose:
        (p,), (th,) = self.route.at([0.0], self.route.lane_centre(self.start_lane))
        return Pose(float(p[0]), float(p[1]), float(th))

    def active_order(self) -> Order | None:
        return next((o for o in self.orders if o.active), None)

    def instruction(self) -> str | None:
        o = self.active_order()
        return None if o is None else o.text(self)

    # ---- what the ego sees ------------------------------------------------------------------------------
    def inputs(self, pose: Pose, s_ego: float) -> dict:
        """The planner's navigation inputs from a pose: the two route targets (ego frame) and the instruction."""
        pts, _ = self.route.at(np.add(s_ego, TARGET_AHEAD), self.route.lane_centre(self.lane))
        return {"target": pose.to_ego(pts), "instruction": self.instruction()}

    def view(self, pose: Pose, s_ego: float, frame: int) -> View:
        """What the front camera sees from a pose (sim.render.draw draws it); `frame` varies the sensor noise."""
        _, (ahead,) = self.route.at([s_ego])
        s = np.linspace(s_ego + 0.3, s_ego + VIEW_RANGE, 240)
        c, th = self.route.at(s)
        keep = np.abs(th - ahead) < 0.45 * math.pi  # a quarter turn at most, as a Scene's frame
        s, c, th = s[keep], c[keep], th[keep]
        normal = np.stack([-np.sin(th), np.cos(th)], axis=1)
        edges = self.route.edges()
        quads = []
        for line in self.stops:
            if not line.cleared and -2.0 < line.s - s_ego < VIEW_RANGE:
                a, _ = self.route.at([line.s, line.s + 0.6], edges[0])
                b, _ = self.route.at([line.s, line.s + 0.6], edges[-1])
                quads.append(pose.to_ego(np.vstack([a, b[::-1]])))
        things = []
        for i, car in enumerate(self.cars):
            if ("car", i) not in self.hit and -5.0 < car.s - s_ego < VIEW_RANGE:
                p, _ = self.route.at([car.s], car.d)
                things.append(Thing("car", pose.to_ego(p)[0], car.color))
        for prop in self.props:
            if -5.0 < prop.s - s_ego < VIEW_RANGE:
                p, _ = self.route.at([prop.s], prop.d)
                things.append(Thing(prop.kind, pose.to_ego(p)[0], OBJECT_COLORS[prop.color]))
        things.sort(key=lambda t: -t.ground[0])
        return View(looks=self.looks, seed=self.seed * 10_000 + frame, centre=pose.to_ego(c),
                    normal=pose.rotate_to_ego(normal), arc=s, edges=edges, stop_quads=tuple(quads), things=tuple(things))

    # ---- one tick -----------------------------------------------------------------------------------------
    def step(self, t: float, dt: float, pose: Pose, s_ego: float, d_ego: float, speed: float) -> list[Event]:
        """Advance the world by dt with the ego at this pose and speed; returns the tick's events."""
        out: list[Event] = []
        ego_lane_d = self.route.lane_centre(self.route.lane_of(d_ego))
        for car in self.cars:
            car.step(t, dt, s_ego, ego_lane_d)
        ego = _box(np.array([pose.x, pose.y]), pose.yaw, EGO_LENGTH, EGO_WIDTH)
        for i, car in enumerate(self.cars):
            if ("car", i) not in self.hit and abs(car.s - s_ego) < EGO_LENGTH + 1.0:
                (p,), (th,) = self.route.at([car.s], car.d)
                if overlap(ego, _box(p, th, EGO_LENGTH, EGO_WIDTH)):
                    self.hit.add(("car", i))
                    out.append(Event(t, "collision_vehicle", {"car": i, "speed": round(speed, 2)}))
        for i, prop in enumerate(self.props):
            if ("prop", i) not in self.hit and abs(prop.s - s_ego) < EGO_LENGTH:
                (p,), (th,) = self.route.at([prop.s], prop.d)
                w = OBJECT_SIZE[prop.kind][0]
                if overlap(ego, _box(p, th, w, w)):
                    self.hit.add(("prop", i))
                    out.append(Event(t, "collision_static", {"object": f"{prop.color} {prop.kind}"}))
        front = s_ego + EGO_LENGTH / 2
        for i, line in enumerate(self.stops):
            if line.cleared:
                continue
            if front > line.s + 0.3:  # across the painted band without having stood
                line.cleared = True
                out.append(Event(t, "stop_run", {"line": i, "speed": round(speed, 2)}))
            elif line.s - STOP_ZONE <= front and speed < STOP_SPEED:
                line.stood += dt
                if line.stood >= DWELL:
                    line.cleared = True
                    out.append(Event(t, "stop_obeyed", {"line": i}))
                    self.orders.insert(0, Order.resume_at(s_ego, self.cruise))
        for order in self.orders:
            out += order.advance(self, t, dt, s_ego, d_ego, speed)
        self.events += out
        return out


def sample_world(seed: int, length: float = 250.0) -> World:
    """One closed-loop route from a seed: road, traffic, stop line, objects and instructions."""
    rng = np.random.default_rng(seed)
    route = sample_route(rng, length)
    start_lane = int(rng.integers(0, route.n_lanes))
    cruise = round(float(rng.uniform(5.0, 10.0)), 1)
    looks = Looks(sky=tuple(int(c) for c in rng.integers([200, 170, 120], [255, 230, 200])),
                  grass=tuple(int(c) for c in rng.integers([40, 90, 40], [90, 150, 100])),
                  asphalt=int(rng.integers(70, 120)), marking=(235, 235, 235) if rng.random() < 0.8 else (60, 200, 230),
                  noise=float(rng.uniform(0.0, 6.0)))
    orders, lanes = sample_orders(rng, route, start_lane, cruise)
    cars: list[Car] = []

    def color() -> tuple[int, int, int]:
        return CAR_COLORS[int(rng.integers(len(CAR_COLORS)))]

    if rng.random() < 0.5:  # a slower car ahead in the start lane, which may brake hard once
        lead = Car(s=float(rng.uniform(35.0, 70.0)), d=route.lane_centre(start_lane),
                   cruise=round(float(rng.uniform(0.5, 0.85)) * cruise, 1), color=color())
        if rng.random() < 0.6:
            lead.brake_at, lead.brake_to = float(rng.uniform(4.0, 12.0)), float(rng.choice([0.0, 0.3 * lead.cruise]))
        lead.v = lead.cruise
        cars.append(lead)
        for o in orders:  # behind a slower car "faster" cannot be followed: ask for the other
            if o.mode == "faster":
                o.mode = "slower"
    elif rng.random() < 0.5:  # a cut-in from a neighbouring lane
        sides = [j for j in (start_lane - 1, start_lane + 1) if 0 <= j < route.n_lanes]
        car = Car(s=float(rng.uniform(50.0, 80.0)), d=route.lane_centre(int(rng.choice(sides))),
                  cruise=round(float(rng.uniform(0.5, 0.75)) * cruise, 1), color=color(),
                  cut_gap=float(rng.uniform(14.0, 20.0)))
        car.v = car.cruise
        cars.append(car)
    props: list[Prop] = []
    for order in orders:
        if order.mode == "objects":  # the named object, beside the lane the ego should be on by then
            lane = lanes[order.s]
            side = -1 if lane == 0 else 1 if lane == route.n_lanes - 1 else int(rng.choice([-1, 1]))
            order.prop = len(props)
            props.append(Prop(kind=str(rng.choice(OBJECT_KINDS)), color=str(rng.choice(list(OBJECT_COLORS))),
                              s=order.s + float(rng.uniform(28.0, 34.0)),
                              d=route.lane_centre(lane) + side * float(rng.uniform(3.5, 4.0))))
    for _ in range(int(rng.integers(0, 3))):  # distractors off the road
        side = int(rng.choice([-1, 1]))
        edge = route.edges()[0 if side < 0 else -1]
        props.append(Prop(kind=str(rng.choice(OBJECT_KINDS)), color=str(rng.choice(list(OBJECT_COLORS))),
                          s=float(rng.uniform(30.0, route.length)), d=edge + side * float(rng.uniform(2.0, 4.0))))
    stops = []
    free = [s for s in np.arange(60.0, route.length - 20.0, 10.0)
            if all(abs(s - o.s) > 45.0 and abs(s - o.s - 30.0) > 30.0 for o in orders)]
    if free and rng.random() < 0.4 and not cars:
        stops.append(StopLine(s=float(rng.choice(free))))
    return World(seed=seed, route=route, looks=looks, cruise=cruise, start_lane=start_lane, cars=cars, props=props,
                 stops=stops, orders=orders)

