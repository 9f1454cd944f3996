"""The CAN layout's constants: message ids, plan states, the CAN FD packing. bridge/make_dbc.py writes them
into bridge/assets/linkvla.dbc, the sender encodes with that file, and linkvla-can-dump reads it back.

docs/bridge.md draws the layout; every message carries AUTOSAR E2E profile 2 protection (CRC in byte 0,
counter in the low nibble of byte 1) with one data ID per message and counter value (DATA_IDS).
"""

from __future__ import annotations

# message ids (standard 11-bit) and names
HEADER, POINT, STATUS, PLAN_FD = 0x300, 0x301, 0x302, 0x310
MESSAGE_NAMES = {HEADER: "LINKVLA_PLAN_HEADER", POINT: "LINKVLA_PLAN_POINT", STATUS: "LINKVLA_STATUS",
                 PLAN_FD: "LINKVLA_PLAN_FD"}
# AUTOSAR E2E profile 2 picks one of 16 data IDs per counter value, so a frame replayed with another counter
# or read as another message fails its CRC
DATA_IDS = {fid: tuple((fid & 0xFF) ^ (0x11 * c) ^ (fid >> 8) for c in range(16)) for fid in MESSAGE_NAMES}

# plan states (Status of a plan, State of the heartbeat); a plan carries the first three
VALID, INVALID_DEADLINE, INVALID_PLAN, STARTING, STOPPING = 0, 1, 2, 3, 4
STATE_NAMES = {VALID: "VALID", INVALID_DEADLINE: "INVALID_DEADLINE", INVALID_PLAN: "INVALID_PLAN",
               STARTING: "STARTING", STOPPING: "STOPPING"}
PLAN_STATES = (VALID, INVALID_DEADLINE, INVALID_PLAN)

# metres per raw step of a waypoint's X and Y (16-bit signed signals: +-327.67 m): a plan read off the bus
# is the plan rounded to this
POINT_SCALE_M = 0.01

# waypoint kinds of LINKVLA_PLAN_POINT
PATH_POINT, SPEED_POINT = 0, 1

# timing: the heartbeat period, and how long a plan stays fresh before INVALID_DEADLINE replaces it
HEARTBEAT_MS = 50.0
DEADLINE_MS = 250.0

FD_POINTS = 13  # waypoints per 64-byte CAN FD frame after its 72-bit header: 72 + 13 * 32 = 488 <= 512 bits
