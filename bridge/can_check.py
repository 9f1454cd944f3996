"""CAN frames in: each checked (E2E CRC, rolling counter) and decoded with the DBC, reassembled into trajectories.

What a vehicle's side does with the service's frames; linkvla-can-dump (apps/can_dump.py) prints what it
finds, and the vehicle's link (bridge/vehicle_link.py) drives with it.
"""

from __future__ import annotations

from collections import Counter

import can
from linkvla.core.can_layout import FD_POINTS, HEADER, PLAN_FD, POINT, STATE_NAMES, STATUS

from .canbus import load_dbc, verify


def _status_name(v) -> str:
    return v if isinstance(v, str) else STATE_NAMES.get(int(v), str(v))


class Checker:
    def __init__(self):
        self.db = load_dbc()
        self.last_counter: dict[int, int] = {}
        self.frames: Counter = Counter()
        self.errors: list[str] = []
        self._open: dict[int, dict] = {}
        self.last_status: dict | None = None

    def feed(self, msg: can.Message) -> list[dict]:
        """One frame in; the trajectories it completes out."""
        fid, data = msg.arbitration_id, bytes(msg.data)
        if fid not in (HEADER, POINT, STATUS, PLAN_FD):
            return []
        self.frames[hex(fid)] += 1
        if not verify(fid, data):
            self.errors.append(f"{hex(fid)}: CRC mismatch (counter {data[1] & 0x0F}); frame dropped")
            return []
        counter = data[1] & 0x0F
        if fid in self.last_counter and counter != (self.last_counter[fid] + 1) % 16:
            lost = (counter - self.last_counter[fid] - 1) % 16
            self.errors.append(f"{hex(fid)}: counter jumped {self.last_counter[fid]} -> {counter} ({lost} frames lost or repeated)")
        self.last_counter[fid] = counter
        sig = self.db.decode_message(fid, data, decode_choices=False)
        if fid == STATUS:
            self.last_status = {"state": _status_name(sig["State"]), "last_trajectory": sig["LastTrajectoryId"],
                                "plan_age_ms": sig["PlanAge"]}
            return []
        if fid in (HEADER, PLAN_FD) and (fid == HEADER or sig["FrameIndex"] == 0):
            tid = sig["TrajectoryId"]
            if tid in self._open:
                self.errors.append(f"trajectory {tid}: restarted before all {self._open[tid]['num_points']} points arrived")
            self._open[tid] = {"trajectory_id": tid, "status": _status_name(sig["Status"]), "num_points": sig["NumPoints"],
                               "plan_age_ms": sig["PlanAge"], "desired_speed": round(sig["DesiredSpeed"], 2),
                               "points": {}, "time": msg.timestamp}
        tid = sig["TrajectoryId"]
        traj = self._open.get(tid)
        if traj is None:
            self.errors.append(f"{hex(fid)}: frame of trajectory {tid} without its header")
            return []
        if fid == POINT:
            traj["points"][sig["PointIndex"]] = (round(sig["X"], 2), round(sig["Y"], 2))
        elif fid == PLAN_FD:
            base = sig["FrameIndex"] * FD_POINTS
            for j in range(FD_POINTS):
                if base + j < traj["num_points"]:
                    traj["points"][base + j] = (round(sig[f"P{j:02d}_X"], 2), round(sig[f"P{j:02d}_Y"], 2))
        if len(traj["points"]) < traj["num_points"]:
            return []
        del self._open[tid]
        points = traj.pop("points")
        return [{**traj, "points": [points[i] for i in range(traj["num_points"])]}]

    def finish(self) -> None:
        for tid, traj in self._open.items():
            self.errors.append(f"trajectory {tid}: {len(traj['points'])} of {traj['num_points']} points at the end")
        self._open.clear()
