"""Instructions in closed loop: where each is issued, what it says, and when it counts as followed.

An order is issued when the ego passes its route position, and says its paraphrase of the Action Dreaming
family (sim/language.py) through the planner's instruction input until it is judged:
    lane_change    followed when the ego's centre comes within LANE_DONE_M of the new lane's centre within
                   12 s; the navigation targets then move to that lane
    target_speed   followed when |v - target| <= 20 % of the target (linkvla-eval's tolerance) within 10 s
    faster/slower  followed when the speed has risen / fallen by max(1 m/s, 15 %) from its value at issue within 5 s
    stop           followed when the ego stands still within 8 s; after standing DWELL the navigation says
                   "drive at N m/s" (a resume order, judged as target_speed and reported on its own)
    objects        withdrawn 8 m before the object; judged as the ego's front passes it: followed when the
                   ego is at least 0.5 m off its lane's centre towards the object's side and has not hit it
An order that times out is not followed; either way it ends there and the next one can come.
"""

from __future__ import annotations

from dataclasses import dataclass
from typing import TYPE_CHECKING

import numpy as np

from .events import Event
from .language import phrase
from .scene import LANE_WIDTH

if TYPE_CHECKING:
    from .route import Route
    from .world import World

LANE_DONE_M = 0.8
TIMEOUT_S = {"lane_change": 12.0, "target_speed": 10.0, "faster": 5.0, "slower": 5.0, "stop": 8.0}
MIX = {"lane_change": 0.25, "target_speed": 0.15, "faster": 0.1, "slower": 0.1, "stop": 0.15, "objects": 0.25}
WITHDRAW_M = 8.0  # objects: how far before the object the instruction stops
PASS_OFFSET_M = 0.5
STAND_S = 1.0  # stop: how long the car stands before the navigation says to drive on


@dataclass
class Order:
    s: float  # route position where it is issued, m
    mode: str  # a sim.scene.DREAM_MODES family
    variant: int  # which paraphrase
    direction: str | None = None  # lane_change: the side planned (the other if the ego's lane has no such side)
    target_speed: float | None = None  # target_speed, m/s
    prop: int | None = None  # objects: index into World.props
    resume: bool = False  # a "drive at" the world issues after a stop
    issued: float | None = None  # simulated time it was issued
    v0: float = 0.0  # speed at issue
    lane_to: int | None = None
    withdrawn: bool = False
    done: bool | None = None  # followed / not followed, once judged
    stood: float = 0.0

    @classmethod
    def resume_at(cls, s: float, speed: float) -> Order:
        return cls(s=s, mode="target_speed", variant=0, target_speed=speed, resume=True)

    @property
    def family(self) -> str:
        return "resume" if self.resume else self.mode

    @property
    def active(self) -> bool:
        """Saying its instruction now."""
        return self.issued is not None and self.done is None and not self.withdrawn

    def text(self, world: World) -> str:
        obj = None
        if self.prop is not None:
            p = world.props[self.prop]
            obj = (p.color, p.kind)
        return phrase(self.mode, self.variant, side=self.direction, target_speed=self.target_speed, obj=obj)

    def _judge(self, t: float, followed: bool, **detail) -> list[Event]:
        self.done = followed
        return [Event(t, "order_done" if followed else "order_failed", {"family": self.family, **detail})]

    def advance(self, world: World, t: float, dt: float, s_ego: float, d_ego: float, speed: float) -> list[Event]:
        if self.issued is None:
            if s_ego < self.s or world.active_order() is not None:
                return []
            self.issued, self.v0 = t, speed
            if self.mode == "lane_change":
                sides = {"left": world.lane - 1, "right": world.lane + 1}
                if not 0 <= sides[self.direction] < world.route.n_lanes:
                    self.direction = "left" if self.direction == "right" else "right"
                self.lane_to = sides[self.direction]
            return [Event(t, "order_issued", {"family": self.family, "text": self.text(world)})]
        if self.done is not None:
            if self.mode == "stop" and self.done and self.stood < STAND_S:
                self.stood += 0.0 if speed > 0.1 else dt
                if self.stood >= STAND_S:
                    world.orders.append(Order.resume_at(s_ego, world.cruise))
            return []
        age = t - self.issued
        if self.mode == "objects":
            prop = world.props[self.prop]
            if prop.s - s_ego < WITHDRAW_M:
                self.withdrawn = True
            if s_ego + 2.25 >= prop.s:
                lane_d = world.route.lane_centre(world.lane)
                toward = (d_ego - lane_d) * np.sign(prop.d - lane_d)
                return self._judge(t, bool(toward >= PASS_OFFSET_M and ("prop", self.prop) not in world.hit),
                                   offset=round(float(toward), 2))
            return []
        ok = {
            "lane_change": lambda: abs(d_ego - self.lane_to * LANE_WIDTH) < LANE_DONE_M,
            "target_speed": lambda: abs(speed - self.target_speed) <= 0.2 * self.target_speed,
            "faster": lambda: speed >= self.v0 + max(1.0, 0.15 * self.v0),
            "slower": lambda: speed <= self.v0 - max(1.0, 0.15 * self.v0),
            "stop": lambda: speed < 0.1,
        }[self.mode]()
        if ok:
            if self.mode == "lane_change":
                world.lane = self.lane_to
            return self._judge(t, True, after_s=round(age, 2))
        if age > TIMEOUT_S[self.mode]:
            return self._judge(t, False, after_s=round(age, 2))
        return []


def sample_orders(rng: np.random.Generator, route: Route, start_lane: int, cruise: float) -> tuple[list[Order], dict]:
    """A route's orders, 60-80 m apart, and the lane the ego should be on at each (after the lane changes
    before it)."""
    orders, lanes, lane = [], {}, start_lane
    s = float(rng.uniform(35.0, 55.0))
    while s < route.length - 45.0:
        if rng.random() < 0.75:
            mode = str(rng.choice(list(MIX), p=list(MIX.values())))
            o = Order(s=round(s, 1), mode=mode, variant=int(rng.integers(0, 3)))
            if mode == "lane_change":
                sides = [d for d, ok in (("left", lane > 0), ("right", lane < route.n_lanes - 1)) if ok]
                o.direction = str(rng.choice(sides))
            elif mode == "target_speed":
                o.target_speed = float(rng.choice([x for x in range(3, 13) if abs(x - cruise) >= 2.0]))
            lanes[o.s] = lane
            if mode == "lane_change":
                lane += -1 if o.direction == "left" else 1
            orders.append(o)
        s += float(rng.uniform(60.0, 80.0))
    return orders, lanes
