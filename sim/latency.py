"""How long a plan takes in simulated time, and the faults a route may be driven with (sim/drive.py).

    Latency("measured")                       each plan applies after the wall time it took
    Latency("fixed", ms=200)                  after a fixed time
    Latency("profile", p50_ms=, p99_ms=)      after a draw from the log-normal through a deployment's measured
                                              p50 and p99 of the whole frame
    Fault("camera", start, seconds)           no camera frames in the window
    Fault("stall", start, seconds)            a plan started in the window finishes its latency after the window
    Fault("can", start, seconds)              the service's CAN bus refuses every frame in the window: only
                                              a planner through the service acts on it (linkvla-drive --through-service)
"""

from __future__ import annotations

import math
from dataclasses import dataclass

import numpy as np


@dataclass(frozen=True)
class Latency:
    """How long a plan takes in simulated time: "measured" (its wall time), "fixed" (ms), or "profile" (a
    log-normal through a deployment's measured p50 and p99)."""

    kind: str
    ms: float = 0.0
    p50_ms: float = 0.0
    p99_ms: float = 0.0
    source: str = ""
    cpu: str = ""  # the CPU a profile's numbers were measured on, where it says

    def seconds(self, wall_s: float, rng: np.random.Generator) -> float:
        if self.kind == "measured":
            return wall_s
        if self.kind == "fixed":
            return self.ms / 1e3
        sigma = math.log(max(self.p99_ms / self.p50_ms, 1.0)) / 2.3263  # the 99th percentile's z
        return float(self.p50_ms * math.exp(sigma * rng.standard_normal())) / 1e3

    def label(self) -> str:
        on = f", measured on {self.cpu}" if self.cpu else ""
        return {"measured": "measured", "fixed": f"{self.ms:g} ms"}.get(
            self.kind, f"{self.source} (p50 {self.p50_ms:g}, p99 {self.p99_ms:g} ms{on})")


@dataclass(frozen=True)
class Fault:
    kind: str  # "camera": no frames in the window; "stall": a plan started in it ends its latency after the
    # window; "can": the service's bus is down in it (read by the planner that goes through the service)
    start: float  # s of simulated time
    seconds: float
