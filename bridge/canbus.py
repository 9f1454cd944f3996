"""CAN out: a plan encoded with cantools from bridge/assets/linkvla.dbc, sent on any python-can bus.

Protection (AUTOSAR E2E profile 2, cantools.autosar helpers): byte 0 is a CRC-8 (polynomial 0x2F) over
bytes 1..n-1 plus a data ID; byte 1's low nibble is a rolling counter per message. The data ID is
DATA_IDS[frame_id][counter] (linkvla.core.can_layout, with the message ids and plan states).

CanSender runs on its own thread: a heartbeat (LINKVLA_STATUS) at a fixed rate whatever the model is
doing; each plan as soon as it is submitted; and when no fresh plan has come within the deadline, an
explicit INVALID_DEADLINE header instead of stale waypoints, once per elapsed deadline.
"""

from __future__ import annotations

import queue
import sys
import threading
import time
from dataclasses import dataclass
from pathlib import Path

import can
import cantools
from cantools.autosar.end_to_end import check_profile2_crc, compute_profile2_crc
from linkvla.core.can_layout import (
    DATA_IDS,
    DEADLINE_MS,
    FD_POINTS,
    HEADER,
    HEARTBEAT_MS,
    INVALID_DEADLINE,
    PATH_POINT,
    PLAN_FD,
    POINT,
    SPEED_POINT,
    STARTING,
    STATUS,
    STOPPING,
)

DBC_FILE = Path(__file__).parent / "assets" / "linkvla.dbc"
LOG_ONLY_CHANNEL = "linkvla"  # the channel name a --can-log without --can writes (no bus is named)


def load_dbc() -> cantools.database.can.Database:
    return cantools.database.load_file(str(DBC_FILE))


def bus_channel(spec: str) -> str:
    """The channel of 'INTERFACE:CHANNEL' (socketcan:can0 -> can0), or ValueError saying what was expected."""
    interface, sep, channel = spec.partition(":")
    if not sep or not interface or not channel:
        raise ValueError(f"--can expects INTERFACE:CHANNEL, for example socketcan:can0 or virtual:vcan0; got {spec!r}")
    return channel


def parse_bus(spec: str, fd: bool = False) -> can.BusABC:
    """'INTERFACE:CHANNEL' (socketcan:can0, virtual:test, udp_multicast:239.74.163.2) -> an open python-can bus."""
    channel = bus_channel(spec)
    return can.Bus(interface=spec.partition(":")[0], channel=channel, fd=fd)


def protect(frame_id: int, data: bytearray, counter: int) -> bytes:
    """Set counter and CRC of an encoded frame (profile 2 layout)."""
    data[1] = (data[1] & 0xF0) | (counter & 0x0F)
    data[0] = compute_profile2_crc(bytes(data), DATA_IDS[frame_id][counter & 0x0F])
    return bytes(data)


def verify(frame_id: int, data: bytes) -> bool:
    return bool(check_profile2_crc(data, DATA_IDS[frame_id][data[1] & 0x0F]))


@dataclass(frozen=True)
class PlanFrameInput:
    """What goes on the bus for one plan (metres, ego frame x forward, y right)."""

    trajectory_id: int
    status: int  # VALID or INVALID_PLAN
    points: list[tuple[float, float]]  # 20 path, then 10 speed waypoints
    n_path: int
    desired_speed: float
    frame_time: float  # time.monotonic() when the source camera frame arrived


class Encoder:
    """Plans and status -> python-can messages; keeps one rolling counter per message id."""

    def __init__(self, fd: bool = False):
        self.db = load_dbc()
        self.fd = fd
        self.counters = {fid: 0 for fid in DATA_IDS}

    def _frame(self, frame_id: int, signals: dict) -> can.Message:
        msg = self.db.get_message_by_frame_id(frame_id)
        data = bytearray(msg.encode({"CRC": 0, "Counter": 0, **signals}, strict=True))
        c = self.counters[frame_id]
        self.counters[frame_id] = (c + 1) % 16
        return can.Message(arbitration_id=frame_id, data=protect(frame_id, data, c), is_extended_id=False,
                           is_fd=msg.is_fd, bitrate_switch=msg.is_fd)

    @staticmethod
    def _cm(v: float) -> float:
        return max(-327.68, min(327.67, round(v, 2)))

    def plan(self, p: PlanFrameInput, now: float) -> list[can.Message]:
        age = min(65535, int((now - p.frame_time) * 1000))
        speed = max(0.0, min(655.35, round(p.desired_speed, 2)))
        if not self.fd:
            out = [self._frame(HEADER, {"Status": p.status, "TrajectoryId": p.trajectory_id, "NumPoints": len(p.points),
                                        "PlanAge": age, "DesiredSpeed": speed})]
            for i, (x, y) in enumerate(p.points):
                out.append(self._frame(POINT, {"Kind": PATH_POINT if i < p.n_path else SPEED_POINT, "TrajectoryId": p.trajectory_id,
                                               "PointIndex": i, "X": self._cm(x), "Y": self._cm(y)}))
            return out
        chunks = [p.points[i : i + FD_POINTS] for i in range(0, len(p.points), FD_POINTS)]
        out = []
        for k, chunk in enumerate(chunks):
            sig = {"Status": p.status, "TrajectoryId": p.trajectory_id, "FrameIndex": k, "NumFrames": len(chunks),
                   "NumPoints": len(p.points), "PlanAge": age, "DesiredSpeed": speed}
            for j in range(FD_POINTS):
                x, y = chunk[j] if j < len(chunk) else (0.0, 0.0)
                sig[f"P{j:02d}_X"], sig[f"P{j:02d}_Y"] = self._cm(x), self._cm(y)
            out.append(self._frame(PLAN_FD, sig))
        return out

    def invalid(self, trajectory_id: int, age_s: float) -> can.Message:
        signals = {"Status": INVALID_DEADLINE, "TrajectoryId": trajectory_id, "NumPoints": 0,
                   "PlanAge": min(65535, int(age_s * 1000)), "DesiredSpeed": 0.0}
        if self.fd:
            signals.update({"FrameIndex": 0, "NumFrames": 1, **{f"P{j:02d}_{a}": 0.0 for j in range(FD_POINTS) for a in "XY"}})
            return self._frame(PLAN_FD, signals)
        return self._frame(HEADER, signals)

    def status(self, state: int, last_id: int, age_s: float, dropped: int, malformed: int) -> can.Message:
        return self._frame(STATUS, {"State": state, "LastTrajectoryId": last_id, "PlanAge": min(65535, int(age_s * 1000)),
                                    "FramesDropped": dropped % 65536, "FramesMalformed": malformed % 256})


class CanSender:
    """Owns the bus: heartbeat, plans and INVALID_DEADLINE frames from one thread, so frames never interleave."""

    def __init__(self, bus: can.BusABC, *, fd: bool = False, heartbeat_s: float = HEARTBEAT_MS / 1000,
                 deadline_s: float = DEADLINE_MS / 1000,
                 counters=None, logger: can.Listener | None = None, channel: str | None = None,
                 recorder: can.Listener | None = None):
        self.bus, self.encoder = bus, Encoder(fd=fd)
        self.channel = channel  # the bus's channel name (can0), written into the log with each frame
        self.heartbeat_s, self.deadline_s = heartbeat_s, deadline_s
        self.counters = counters  # the service's counters: dropped / malformed for the heartbeat
        self.logger = logger
        self._queue: queue.Queue[PlanFrameInput] = queue.Queue()
        self._stop = threading.Event()
        self._thread = threading.Thread(target=self._run, name="linkvla-can", daemon=True)
        self.started = time.monotonic()
        self.last_plan_time: float | None = None
        self.last_id = 0
        self.state = STARTING
        self.deadline_misses = 0
        self.frames_sent = 0
        self.send_errors = 0  # frames the bus refused (buffer full, interface down): lost, not retried
        self.last_send_error: str | None = None
        self.log_error: str | None = None  # set when the log stopped (a full disk): the bus goes on without it
        self.recorder = recorder  # bridge/recording.Recorder: the frames sent, into the drive's recording

    def start(self) -> "CanSender":
        self._thread.start()
        return self

    def submit(self, plan: PlanFrameInput) -> None:
        self._queue.put(plan)

    def _send(self, msg: can.Message) -> None:
        """One frame on the bus, then in the log. A frame the bus refuses is counted and lost: sent later it
        would carry a stale plan, and the receiver's E2E counter check sees the gap. The next heartbeat
        goes out on time whether or not the bus has come back."""
        msg.timestamp = time.time()  # epoch seconds: log readers (log2asc, candump -r) take 0 for "no time"
        msg.is_rx = False  # python-can's default is received; a log of what this node sent must say transmitted
        msg.channel = self.channel
        try:
            self.bus.send(msg)
        except (can.CanError, OSError) as e:
            self.send_errors += 1
            self.last_send_error = f"{type(e).__name__}: {e}"
            return
        self.frames_sent += 1
        if self.logger is not None:
            try:
                self.logger.on_message_received(msg)
            except OSError as e:  # a full disk, a removed medium: stop logging, keep driving the bus
                self.log_error = f"CAN log stopped after {self.frames_sent - 1} frames: {e}"
                self.logger = None
                print(f"linkvla-run: {self.log_error}; plans still go out on CAN and zenoh", file=sys.stderr)
        if self.recorder is not None:
            try:
                self.recorder.on_message_received(msg)
            except OSError as e:  # as for the log: the bus goes on without the recording
                self.log_error = f"recording of CAN frames stopped after {self.frames_sent - 1} frames: {e}"
                self.recorder = None
                print(f"linkvla-run: {self.log_error}; plans still go out on CAN and zenoh", file=sys.stderr)

    def _heartbeat(self, now: float) -> None:
        age = now - (self.last_plan_time or self.started)
        dropped = self.counters.frames_dropped if self.counters else 0
        malformed = self.counters.malformed if self.counters else 0
        self._send(self.encoder.status(self.state, self.last_id, age, dropped, malformed))

    def _run(self) -> None:
        next_beat = time.monotonic()
        next_deadline = self.started + self.deadline_s
        while not self._stop.is_set():
            timeout = max(0.0, min(next_beat, next_deadline) - time.monotonic())
            try:
                plan = self._queue.get(timeout=timeout)
            except queue.Empty:
                plan = None
            now = time.monotonic()
            if plan is not None:
                for msg in self.encoder.plan(plan, now):
                    self._send(msg)
                self.last_plan_time, self.last_id = now, plan.trajectory_id
                self.state = plan.status
                next_deadline = now + self.deadline_s
            if now >= next_deadline:  # no fresh plan within the deadline: say so, do not repeat old waypoints
                self.state = INVALID_DEADLINE
                self.deadline_misses += 1
                self._send(self.encoder.invalid(self.last_id, now - (self.last_plan_time or self.started)))
                next_deadline = now + self.deadline_s
            if now >= next_beat:
                self._heartbeat(now)
                next_beat += self.heartbeat_s * max(1, int((now - next_beat) / self.heartbeat_s) + 1)

    def stop(self) -> None:
        """Send a last STOPPING heartbeat, stop the thread; the caller shuts the bus down."""
        self._stop.set()
        self._thread.join(timeout=2.0)
        self.state = STOPPING
        self._heartbeat(time.monotonic())
