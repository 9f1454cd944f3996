"""Writes bridge/assets/linkvla.dbc, the CAN layout of the plan (docs/bridge.md explains it).

    python -m linkvla.bridge.make_dbc      # only when the layout changes; the file is committed

Every message starts with AUTOSAR E2E profile 2 protection: CRC-8 (0x2F) in byte 0, a 4-bit rolling
counter in the low nibble of byte 1. Intel byte order; x and y in centimetres as int16.
"""

from __future__ import annotations

from pathlib import Path

from linkvla.core.can_layout import (
    FD_POINTS,
    HEADER,
    HEARTBEAT_MS,
    MESSAGE_NAMES,
    PATH_POINT,
    PLAN_FD,
    PLAN_STATES,
    POINT,
    POINT_SCALE_M,
    SPEED_POINT,
    STATE_NAMES,
    STATUS,
)
from linkvla.core.schedule import N_PATH, N_SPEED, PATH_SPACING_M, SPEED_INTERVAL_S

OUT = Path(__file__).parent / "assets" / "linkvla.dbc"


def _sig(name, start, length, signed=False, scale=1, offset=0, lo=0, hi=None, unit=""):
    hi = hi if hi is not None else (2 ** (length - 1) - 1 if signed else 2**length - 1) * scale
    return f' SG_ {name} : {start}|{length}@1{"-" if signed else "+"} ({scale:g},{offset:g}) [{lo:g}|{hi:g}] "{unit}" CONTROLLER'


def _e2e():
    return [_sig("CRC", 0, 8), _sig("Counter", 8, 4)]


def _message(fid: int, size: int) -> str:
    return f"BO_ {fid} {MESSAGE_NAMES[fid]}: {size} LINKVLA"


def _values(states) -> str:
    return " ".join(f'{s} "{STATE_NAMES[s]}"' for s in states)


def build() -> str:
    xy = dict(signed=True, scale=POINT_SCALE_M, lo=-32768 * POINT_SCALE_M, hi=32767 * POINT_SCALE_M, unit="m")
    header = [_message(HEADER, 8), *_e2e(), _sig("Status", 12, 4), _sig("TrajectoryId", 16, 8),
              _sig("NumPoints", 24, 8), _sig("PlanAge", 32, 16, unit="ms"),
              _sig("DesiredSpeed", 48, 16, scale=0.01, hi=655.35, unit="m/s")]
    point = [_message(POINT, 8), *_e2e(), _sig("Kind", 12, 4), _sig("TrajectoryId", 16, 8),
             _sig("PointIndex", 24, 8), _sig("X", 32, 16, **xy), _sig("Y", 48, 16, **xy)]
    status = [_message(STATUS, 8), *_e2e(), _sig("State", 12, 4), _sig("LastTrajectoryId", 16, 8),
              _sig("PlanAge", 24, 16, unit="ms"), _sig("FramesDropped", 40, 16), _sig("FramesMalformed", 56, 8)]
    fd = [_message(PLAN_FD, 64), *_e2e(), _sig("Status", 12, 4), _sig("TrajectoryId", 16, 8),
          _sig("FrameIndex", 24, 4), _sig("NumFrames", 28, 4), _sig("NumPoints", 32, 8), _sig("PlanAge", 40, 16, unit="ms"),
          _sig("DesiredSpeed", 56, 16, scale=0.01, hi=655.35, unit="m/s")]
    for k in range(FD_POINTS):
        fd += [_sig(f"P{k:02d}_X", 72 + 32 * k, 16, **xy), _sig(f"P{k:02d}_Y", 88 + 32 * k, 16, **xy)]
    status_values = _values(PLAN_STATES)
    n = N_PATH + N_SPEED
    lines = [
        'VERSION "linkvla-edge 1"', "", "NS_ :", "", "BS_:", "", "BU_: LINKVLA CONTROLLER", "",
        *header, "", *point, "", *status, "", *fd, "",
        f'CM_ BO_ {HEADER} "Starts a trajectory: status, id, point count (0 when INVALID_DEADLINE), age since the camera frame, SimLingo desired speed.";',
        f'CM_ BO_ {POINT} "One waypoint: Kind {PATH_POINT} = path ({PATH_SPACING_M:g} m spacing, index 0..{N_PATH - 1}), {SPEED_POINT} = speed waypoint ({SPEED_INTERVAL_S:g} s spacing, index {N_PATH}..{n - 1}). Ego frame, x forward, y right.";',
        f'CM_ BO_ {STATUS} "Heartbeat at a fixed rate, sent also while the model computes; State says whether the last plan is still fresh.";',
        f'CM_ BO_ {PLAN_FD} "CAN FD: {FD_POINTS} waypoints per frame, frame FrameIndex of NumFrames, points in the order of {MESSAGE_NAMES[POINT]}.";',
        'BA_DEF_ BO_ "VFrameFormat" ENUM "StandardCAN","ExtendedCAN","reserved","reserved","reserved","reserved","reserved","reserved","reserved","reserved","reserved","reserved","reserved","reserved","StandardCAN_FD","ExtendedCAN_FD";',
        # BusType "CAN FD": the network may carry FD frames (LINKVLA_PLAN_FD); the classic messages keep
        # VFrameFormat StandardCAN and go out unchanged on a classic bus. GenMsgCycleTime: the heartbeat's period.
        'BA_DEF_ "BusType" STRING ;',
        'BA_DEF_ BO_ "GenMsgCycleTime" INT 0 65535;',
        'BA_DEF_DEF_ "VFrameFormat" "StandardCAN";',
        'BA_DEF_DEF_ "BusType" "CAN";',
        'BA_DEF_DEF_ "GenMsgCycleTime" 0;',
        'BA_ "BusType" "CAN FD";',
        f'BA_ "VFrameFormat" BO_ {PLAN_FD} 14;',
        f'BA_ "GenMsgCycleTime" BO_ {STATUS} {HEARTBEAT_MS};',
        f"VAL_ {HEADER} Status {status_values} ;",
        f"VAL_ {PLAN_FD} Status {status_values} ;",
        f'VAL_ {POINT} Kind {PATH_POINT} "PATH" {SPEED_POINT} "SPEED" ;',
        f"VAL_ {STATUS} State {_values(STATE_NAMES)} ;",
        "",
    ]
    return "\n".join(lines)


if __name__ == "__main__":
    OUT.write_text(build())
    print(f"wrote {OUT}")
