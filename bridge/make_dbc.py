"""Writes bridge/assets/linkvla.dbc, the CAN layout of the plan (docs/can.md explains it).

    python -m linkvla.bridge.make_dbc      # only when the layout changes; the file is committed

Every message starts with AUTOSAR E2E profile 2 protection: CRC-8 (0x2F) in byte 0, a 4-bit rolling
counter in the low nibble of byte 1. Intel byte order; x and y in centimetres as int16.
"""

from __future__ import annotations

from pathlib import Path

OUT = Path(__file__).parent / "assets" / "linkvla.dbc"
FD_POINTS = 13  # per 64-byte CAN FD frame after a 72-bit header


def _sig(name, start, length, signed=False, scale=1, offset=0, lo=0, hi=None, unit=""):
    hi = hi if hi is not None else (2 ** (length - 1) - 1 if signed else 2**length - 1) * scale
    return f' SG_ {name} : {start}|{length}@1{"-" if signed else "+"} ({scale:g},{offset:g}) [{lo:g}|{hi:g}] "{unit}" CONTROLLER'


def _e2e():
    return [_sig("CRC", 0, 8), _sig("Counter", 8, 4)]


def build() -> str:
    xy = dict(signed=True, scale=0.01, lo=-327.68, hi=327.67, unit="m")
    header = ["BO_ 768 LINKVLA_PLAN_HEADER: 8 LINKVLA", *_e2e(), _sig("Status", 12, 4), _sig("TrajectoryId", 16, 8),
              _sig("NumPoints", 24, 8), _sig("PlanAge", 32, 16, unit="ms"),
              _sig("DesiredSpeed", 48, 16, scale=0.01, hi=655.35, unit="m/s")]
    point = ["BO_ 769 LINKVLA_PLAN_POINT: 8 LINKVLA", *_e2e(), _sig("Kind", 12, 4), _sig("TrajectoryId", 16, 8),
             _sig("PointIndex", 24, 8), _sig("X", 32, 16, **xy), _sig("Y", 48, 16, **xy)]
    status = ["BO_ 770 LINKVLA_STATUS: 8 LINKVLA", *_e2e(), _sig("State", 12, 4), _sig("LastTrajectoryId", 16, 8),
              _sig("PlanAge", 24, 16, unit="ms"), _sig("FramesDropped", 40, 16), _sig("FramesMalformed", 56, 8)]
    fd = ["BO_ 784 LINKVLA_PLAN_FD: 64 LINKVLA", *_e2e(), _sig("Status", 12, 4), _sig("TrajectoryId", 16, 8),
          _sig("FrameIndex", 24, 4), _sig("NumFrames", 28, 4), _sig("NumPoints", 32, 8), _sig("PlanAge", 40, 16, unit="ms"),
          _sig("DesiredSpeed", 56, 16, scale=0.01, hi=655.35, unit="m/s")]
    for k in range(FD_POINTS):
        fd += [_sig(f"P{k:02d}_X", 72 + 32 * k, 16, **xy), _sig(f"P{k:02d}_Y", 88 + 32 * k, 16, **xy)]
    status_values = '0 "VALID" 1 "INVALID_DEADLINE" 2 "INVALID_PLAN"'
    lines = [
        'VERSION "linkvla-edge 1"', "", "NS_ :", "", "BS_:", "", "BU_: LINKVLA CONTROLLER", "",
        *header, "", *point, "", *status, "", *fd, "",
        'CM_ BO_ 768 "Starts a trajectory: status, id, point count (0 when INVALID_DEADLINE), age since the camera frame, SimLingo desired speed.";',
        'CM_ BO_ 769 "One waypoint: Kind 0 = path (1 m spacing, index 0..19), 1 = speed waypoint (0.25 s spacing, index 20..29). Ego frame, x forward, y right.";',
        'CM_ BO_ 770 "Heartbeat at a fixed rate, sent also while the model computes; State says whether the last plan is still fresh.";',
        f'CM_ BO_ 784 "CAN FD: {FD_POINTS} waypoints per frame, frame FrameIndex of NumFrames, points in the order of LINKVLA_PLAN_POINT.";',
        'BA_DEF_ BO_ "VFrameFormat" ENUM "StandardCAN","ExtendedCAN","reserved","reserved","reserved","reserved","reserved","reserved","reserved","reserved","reserved","reserved","reserved","reserved","StandardCAN_FD","ExtendedCAN_FD";',
        'BA_DEF_DEF_ "VFrameFormat" "StandardCAN";',
        'BA_ "VFrameFormat" BO_ 784 14;',
        f"VAL_ 768 Status {status_values} ;",
        f"VAL_ 784 Status {status_values} ;",
        "VAL_ 769 Kind 0 \"PATH\" 1 \"SPEED\" ;",
        f"VAL_ 770 State {status_values} 3 \"STARTING\" 4 \"STOPPING\" ;",
        "",
    ]
    return "\n".join(lines)


if __name__ == "__main__":
    OUT.write_text(build())
    print(f"wrote {OUT}")
