"""linkvla-can-dump: read LinkVLA CAN frames from a bus or a log, check them, reassemble trajectories.

    linkvla-can-dump --log plans.log            # candump .log, .asc or .blf (python-can's LogReader)
    linkvla-can-dump --bus udp_multicast:239.74.163.2 --fd --seconds 10

Prints one JSON line per trajectory (and per INVALID_DEADLINE header), then a summary line with the
frame counts and every error found: CRC failures, counter jumps (frames lost or repeated), points of
an unknown trajectory, trajectories cut short. Exits 1 when there were errors.
"""

from __future__ import annotations

import argparse
import json
import sys
import time
from collections import Counter

import can
from linkvla.core.can_layout import FD_POINTS, HEADER, PLAN_FD, POINT, STATE_NAMES, STATUS

from .canbus import load_dbc, parse_bus, verify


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


def _messages(args):
    if args.log:
        yield from can.LogReader(str(args.log))
        return
    bus = parse_bus(args.bus, fd=args.fd)
    end = time.monotonic() + args.seconds
    try:
        while time.monotonic() < end:
            msg = bus.recv(timeout=0.1)
            if msg is not None:
                yield msg
    finally:
        bus.shutdown()


def main(argv: list[str] | None = None) -> int:
    p = argparse.ArgumentParser(prog="linkvla-can-dump", description=__doc__.splitlines()[0],
                                formatter_class=argparse.RawDescriptionHelpFormatter, epilog=__doc__.split("\n", 2)[2])
    src = p.add_mutually_exclusive_group(required=True)
    src.add_argument("--log", help="a candump .log, .asc or .blf file")
    src.add_argument("--bus", help="INTERFACE:CHANNEL to listen on")
    p.add_argument("--fd", action="store_true", help="open the bus as CAN FD")
    p.add_argument("--seconds", type=float, default=10.0, help="how long to listen on a bus (default 10)")
    args = p.parse_args(argv)
    checker = Checker()
    try:
        for msg in _messages(args):
            for traj in checker.feed(msg):
                print(json.dumps(traj), flush=True)
    except (OSError, ValueError, can.CanError) as e:
        print(f"linkvla-can-dump: {e}", file=sys.stderr)
        return 2
    checker.finish()
    print(json.dumps({"summary": {"frames": dict(checker.frames), "errors": len(checker.errors),
                                  "last_status": checker.last_status}}))
    for e in checker.errors:
        print(f"linkvla-can-dump: {e}", file=sys.stderr)
    return 1 if checker.errors else 0


if __name__ == "__main__":
    raise SystemExit(main())
