"""The vehicle's side of `linkvla-run --zenoh`: frames and inputs out over zenoh, plans back off CAN with the DBC.

What a vehicle integration does, in one object, so that the closed loop (`linkvla-drive --through-service`)
and the tests drive the service as a car would:
    out   ego/speed, nav/target (the route points, 'x1,y1;x2,y2') and instruction (empty clears it), each
          when it changes, then the camera frame as raw LVRW: lossless, so the service plans on the very
          pixels an in-process planner would see
    back  the CAN frames on a python-can bus, checked and decoded with the DBC (can_check.Checker: E2E CRC and
          counter), reassembled into the 20 path and 10 speed waypoints at the layout's 1 cm
The service applies inputs in the order they arrive (one subscriber on <prefix>/**), so the inputs put
before a frame are the ones that frame is planned with.

A frame's plan is the next complete VALID or INVALID_PLAN trajectory after the frame went out. Waiting ends
early when the bus has been silent, not even a heartbeat, for `silence_s`: the planner or its bus is down,
and the vehicle falls back at once rather than after the whole timeout. INVALID_DEADLINE headers are counted
and passed over: they say that no plan came within the service's wall-clock deadline, while the caller
judges a plan's age in its own (possibly simulated) time.

loopback() wires a service to a link on one machine: two zenoh peers on 127.0.0.1 and a python-can virtual
bus whose sending side can be switched off (SwitchableBus) to inject CAN send errors.
"""

from __future__ import annotations

import contextlib
import itertools
import os
import socket
import time
from collections.abc import Iterator
from dataclasses import dataclass, field

import can
import numpy as np
from linkvla.core.can_layout import INVALID_DEADLINE, INVALID_PLAN, STATE_NAMES, VALID
from linkvla.core.schedule import N_PATH, N_SPEED
from linkvla.runtime.engine import Engine

from . import payloads
from .can_check import Checker
from .canbus import CanSender
from .config import InitialState
from .link_options import ZenohOptions
from .service import Keys, PlanService

PLAN_STATUS = (STATE_NAMES[VALID], STATE_NAMES[INVALID_PLAN])  # what a planned frame sends
_CHANNELS = itertools.count()  # virtual-bus channel names, one per loopback() in this process


@dataclass(frozen=True)
class LinkPlan:
    """A plan as the vehicle read it off the bus (metres, ego frame of its frame, x forward, y right)."""

    valid: bool
    path: np.ndarray  # (N_PATH, 2)
    speed: np.ndarray  # (N_SPEED, 2)
    desired_speed: float = 0.0
    reason: str = "ok"
    timings_ms: dict = field(default_factory=dict)  # "total": from the frame's put to its plan off the bus


@dataclass
class LinkCounters:
    frames_out: int = 0
    plans: int = 0
    invalid_plans: int = 0  # INVALID_PLAN trajectories: the runtime rejected its own output
    no_plan: int = 0  # frames whose plan never came (bus silent or the timeout)
    deadline_headers: int = 0  # INVALID_DEADLINE headers passed over while waiting
    can_errors: list[str] = field(default_factory=list)  # CRC failures and counter jumps the checker saw


class VehicleLink:
    """Put frames and inputs to a service under `keys`, read its plans from `bus` (see the module docstring)."""

    def __init__(self, session, keys: Keys, bus: can.BusABC, *, timeout_s: float = 30.0, silence_s: float = 0.25):
        import zenoh

        self.session, self.keys, self.bus = session, keys, bus
        self.timeout_s, self.silence_s = timeout_s, silence_s
        self.checker = Checker()
        self.counters = LinkCounters()
        self._sent: dict[str, object] = {}
        # one priority for every key (put's default, reliable): zenoh keeps the order of samples sent so, and the
        # service relies on the inputs arriving before their frame; BLOCK: a frame is never dropped here
        self._put = dict(congestion_control=zenoh.CongestionControl.BLOCK)

    def _input(self, key: str, value, payload: bytes) -> None:
        if self._sent.get(key, object()) != value:
            self.session.put(key, payload, **self._put)
            self._sent[key] = value

    def plan(self, image: np.ndarray, *, seq: int, stamp_ns: int, speed: float, target: np.ndarray,
             instruction: str | None) -> LinkPlan:
        """One frame through the service: its inputs, the frame, then the plan off CAN (or an invalid LinkPlan
        saying why none came)."""
        points = np.asarray(target, float).reshape(-1, 2)
        k = self.keys
        # repr: the shortest text that reads back as the same float, so the service tokenises what we hold
        self._input(k.speed, float(speed), repr(float(speed)).encode())
        self._input(k.target, points.tolist(), ";".join(f"{x!r},{y!r}" for x, y in points.tolist()).encode())
        self._input(k.instruction, instruction, (instruction or "").encode())
        self._drain()
        t0 = time.perf_counter()
        self.session.put(k.camera, payloads.encode_raw(image, seq & 0xFFFFFFFF, stamp_ns), **self._put)
        self.counters.frames_out += 1
        plan = self._await_plan()
        plan.timings_ms["total"] = 1e3 * (time.perf_counter() - t0)
        return plan

    def _feed(self, msg: can.Message) -> list[dict]:
        """One frame into the checker: the plans it completes; deadline headers counted, not returned."""
        before = len(self.checker.errors)
        done = self.checker.feed(msg)
        self.counters.can_errors.extend(self.checker.errors[before:])
        deadline = [t for t in done if t["status"] == STATE_NAMES[INVALID_DEADLINE]]
        self.counters.deadline_headers += len(deadline)
        return [t for t in done if t["status"] in PLAN_STATUS]

    def _drain(self) -> None:
        """Frames already on the bus belong to earlier plans (heartbeats, a plan that came after its wait)."""
        while (msg := self.bus.recv(timeout=0.0)) is not None:
            self._feed(msg)

    def _await_plan(self) -> LinkPlan:
        start = last_heard = time.monotonic()
        while True:
            now = time.monotonic()
            if now - start > self.timeout_s:
                return self._none(f"no plan on CAN within {self.timeout_s:g} s")
            if now - last_heard > self.silence_s:
                return self._none(f"CAN silent for {self.silence_s:g} s: no heartbeat, no plan")
            msg = self.bus.recv(timeout=min(self.silence_s, 0.05))
            if msg is None:
                continue
            last_heard = time.monotonic()
            for traj in self._feed(msg):
                return self._plan(traj)

    def _plan(self, traj: dict) -> LinkPlan:
        pts = np.asarray(traj["points"], float).reshape(-1, 2)
        if len(pts) != N_PATH + N_SPEED:
            return self._none(f"a trajectory of {len(pts)} points; expected {N_PATH} path and {N_SPEED} speed waypoints")
        valid = traj["status"] == PLAN_STATUS[0]
        self.counters.plans += 1
        self.counters.invalid_plans += not valid
        return LinkPlan(valid=valid, path=pts[:N_PATH], speed=pts[N_PATH:], desired_speed=traj["desired_speed"],
                        reason="ok" if valid else "the service sent INVALID_PLAN")

    def _none(self, reason: str) -> LinkPlan:
        self.counters.no_plan += 1
        return LinkPlan(valid=False, path=np.zeros((N_PATH, 2)), speed=np.zeros((N_SPEED, 2)), reason=reason)


class SwitchableBus:
    """A bus whose send fails while `down` is set, as a bus-off controller or an unplugged cable fails:
    python-can's CanOperationError, which CanSender counts as a send error and drops."""

    def __init__(self, bus: can.BusABC):
        self.bus, self.down = bus, False

    def send(self, msg: can.Message, timeout: float | None = None) -> None:
        if self.down:
            raise can.CanOperationError("bus is down (fault injected)")
        self.bus.send(msg, timeout)

    def shutdown(self) -> None:
        self.bus.shutdown()


def _free_port() -> int:
    with socket.socket() as s:
        s.bind(("127.0.0.1", 0))
        return s.getsockname()[1]


@contextlib.contextmanager
def loopback(engine: Engine, *, plan: str = "c2f", fd: bool = False, connect_timeout_s: float = 15.0
             ) -> Iterator[tuple[VehicleLink, PlanService, SwitchableBus]]:
    """A PlanService and a VehicleLink on this machine: zenoh peers on 127.0.0.1 (no scouting), CAN on a private
    python-can virtual bus. Yields (link, service, the service's side of the bus); closes everything after."""
    import zenoh

    endpoint = f"tcp/127.0.0.1:{_free_port()}"
    channel = f"linkvla-loopback-{os.getpid()}-{next(_CHANNELS)}"
    keys = Keys.under("linkvla/loopback")
    with contextlib.ExitStack() as stack:
        service_bus = SwitchableBus(can.Bus(interface="virtual", channel=channel, fd=fd))
        stack.callback(service_bus.shutdown)
        vehicle_bus = can.Bus(interface="virtual", channel=channel, fd=fd)
        stack.callback(vehicle_bus.shutdown)
        service_session = zenoh.open(ZenohOptions(listen=(endpoint,), multicast_scouting=False).config())
        stack.callback(service_session.close)
        sender = CanSender(service_bus, fd=fd, channel=channel)
        service = PlanService(engine, service_session, keys, sender=sender, plan=plan,
                              initial=InitialState()).start()
        stack.callback(service.stop)
        sender.start()
        vehicle_session = zenoh.open(ZenohOptions(connect=(endpoint,), multicast_scouting=False).config())
        stack.callback(vehicle_session.close)
        end = time.monotonic() + connect_timeout_s
        while not list(vehicle_session.get(keys.status, timeout=1.0)):  # connected once the status answers
            if time.monotonic() > end:
                raise ConnectionError(f"the vehicle's zenoh peer did not reach the service at {endpoint} "
                                      f"within {connect_timeout_s:g} s")
        yield VehicleLink(vehicle_session, keys, vehicle_bus), service, service_bus
