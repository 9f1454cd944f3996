"""What happened in the closed-loop world on a tick: what the world reports and the scores count (sim/scoring.py)."""

from __future__ import annotations

from dataclasses import dataclass, field

KINDS = ("collision_vehicle", "collision_static", "stop_run", "stop_obeyed", "order_issued", "order_done",
         "order_failed")


@dataclass(frozen=True)
class Event:
    t: float  # simulated time, s
    kind: str  # one of KINDS
    detail: dict = field(default_factory=dict)
