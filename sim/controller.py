"""SimLingo's controller: a plan's waypoints -> steer, throttle and brake, each tick (docs/facts.md).

Ego frame, x forward, y right; speed waypoints at 0.25 s spacing (the 4 Hz of SimLingo's 20 Hz CARLA
ticks at data_save_freq 5), path points about 1 m apart. From team_code/agent_simlingo.py (control_pid),
config_simlingo.py and nav_planner.py:
    target    v* = 2 |wp_0 - wp_2|                       (the distance covered between 0.25 and 0.75 s)
    brake     v* < 0.4 m/s, or v / v* > 1.1
    throttle  PID(kp 1.75, ki 1.0, kd 2.0, window 20) on clip(v* - v, 0, 1), clipped to [0, 1]; 0 on brake
    steer     PID(kp 3.1184, kd 1.3783, ki 0.6406, window 6) on the heading error, in units of 90 degrees,
              of the path (origin prepended, PCHIP-resampled every 0.1 m) at index
              clip(0.9755 v_kmh + 1.9153, 24, 105), clipped to [-1, 1] and rounded to 3 decimals
The PIDs' integral is the window's mean and the derivative its last difference, as upstream.
"""

from __future__ import annotations

import math
from collections import deque

import numpy as np
from scipy.interpolate import PchipInterpolator

from .scene import arc_lengths

BRAKE_SPEED, BRAKE_RATIO, CLIP_DELTA = 0.4, 1.1, 1.0
SPEED_PID = (1.75, 1.0, 2.0, 20)  # kp, ki, kd, window
TURN_PID = (3.118357247806046, 0.6406067986034124, 1.3782508892109167, 6)  # kp, ki, kd, window
LOOKAHEAD = (0.9755321901954155, 1.9152884533402488, 24, 105)  # per km/h, offset, min, max (0.1 m points)


def resample(path: np.ndarray, step: float = 0.1) -> np.ndarray:
    """(N, 2) -> (M, 2): the ego origin prepended, a monotone cubic (PCHIP) in arc length sampled every `step`."""
    pts = np.vstack([np.zeros((1, 2)), np.asarray(path, float)])
    arc = arc_lengths(pts) + np.arange(len(pts)) * 1e-4  # strictly increasing for the interpolator, as upstream
    out = PchipInterpolator(arc, pts, axis=0)(np.arange(step, arc[-1], step))
    return out if len(out) else pts[-1:]


class Controller:
    def __init__(self) -> None:
        self.speed_window: deque[float] = deque([0.0] * SPEED_PID[3], maxlen=SPEED_PID[3])
        self.turn_window: list[float] = []

    @staticmethod
    def target_speed(speed_wps: np.ndarray) -> float:
        return float(np.linalg.norm(speed_wps[0] - speed_wps[2]) * 2.0)

    def _speed_pid(self, error: float) -> float:
        kp, ki, kd, _ = SPEED_PID
        self.speed_window.append(error)
        w = self.speed_window
        return kp * error + ki * sum(w) / len(w) + kd * (w[-1] - w[-2])

    def steer(self, path: np.ndarray, speed: float) -> float:
        kp, ki, kd, n = TURN_PID
        scale, offset, lo, hi = LOOKAHEAD
        route = resample(path)
        i = int(min(np.clip(scale * speed * 3.6 + offset, lo, hi), len(route) - 1))
        heading = math.atan2(route[i, 1], route[i, 0])
        error = heading * 180.0 / math.pi / 90.0
        self.turn_window = (self.turn_window + [error])[-n:]
        w = self.turn_window
        derivative = 0.0 if len(w) == 1 else w[-1] - w[-2]
        return round(float(np.clip(kp * error + kd * derivative + ki * float(np.mean(w)), -1.0, 1.0)), 3)

    def step(self, path: np.ndarray, speed_wps: np.ndarray, speed: float) -> tuple[float, float, bool]:
        """(steer, throttle, brake) for one tick."""
        desired = self.target_speed(speed_wps)
        brake = desired < BRAKE_SPEED or speed / desired > BRAKE_RATIO
        throttle = float(np.clip(self._speed_pid(float(np.clip(desired - speed, 0.0, CLIP_DELTA))), 0.0, 1.0))
        return self.steer(path, speed), 0.0 if brake else throttle, bool(brake)
