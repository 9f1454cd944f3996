"""Action Dreaming success criteria (SimLingo's evaluator, docs/facts.md; paper, appendix) and ADE / FDE.

Speeds come from the speed waypoints: successive distances (from the ego origin) over 0.25 s. The slope is
a least-squares line through those speeds over time. "End speed" is the paper's "speed inferred from the
last two waypoints", taken here over the last second instead: |s_10 - s_6| / 1 s. On the log grid the cells
at 20-30 m are 2-3 m long, as long as a whole 0.25 s step, so two waypoints give the speed only to within a
cell: tokenised ground truth passes the target-speed test 53 % of the time that way, 97 % over one second.
"""

from __future__ import annotations

import numpy as np

from .scene import DT, Scene, Trajectory


def speeds(speed_wps: np.ndarray) -> np.ndarray:
    """(10, 2) positions at 0.25 .. 2.5 s -> (10,) m/s over each 0.25 s interval."""
    pts = np.vstack([np.zeros((1, 2)), np.asarray(speed_wps, np.float64)])
    return np.linalg.norm(np.diff(pts, axis=0), axis=1) / DT


def speed_slope(speed_wps: np.ndarray) -> float:
    """m/s^2: slope of the line fitted to speeds() over the interval end times."""
    v = speeds(speed_wps)
    t = DT * np.arange(1, len(v) + 1)
    return float(np.polyfit(t, v, 1)[0])


END_SPEED_INTERVALS = 4  # see the module docstring


def end_speed(speed_wps: np.ndarray, n: int = END_SPEED_INTERVALS) -> float:
    return float(np.linalg.norm(speed_wps[-1] - speed_wps[-1 - n]) / (n * DT))


def ade(a: np.ndarray, b: np.ndarray) -> float:
    return float(np.linalg.norm(np.asarray(a) - np.asarray(b), axis=-1).mean())


def fde(a: np.ndarray, b: np.ndarray) -> float:
    return float(np.linalg.norm(np.asarray(a)[-1] - np.asarray(b)[-1]))


def success(scene: Scene, pred: Trajectory) -> bool:
    """Did a predicted trajectory follow the scene's instruction? (scene.mode must be a dream mode)"""
    v0, mode = scene.speed, scene.mode
    expert, dreamer = scene.expert, scene.dreamer
    if mode == "stop":
        return bool(speeds(pred.speed).min() < 0.1)
    if mode == "slower":
        return speed_slope(pred.speed) < -0.05 * v0
    if mode == "faster":
        return speed_slope(pred.speed) > 0.05 * v0
    if mode == "target_speed":
        end = end_speed(pred.speed)
        return abs(end - scene.target_speed) <= 0.2 * scene.target_speed or \
            abs(end - end_speed(dreamer.speed)) <= 0.2 * end_speed(dreamer.speed)
    if mode == "lane_change":
        return bool(np.linalg.norm(pred.path[-1] - dreamer.path[-1]) < np.linalg.norm(pred.path[-1] - expert.path[-1]))
    if mode == "objects":
        if ade(expert.path, dreamer.path) > 1.0:
            return ade(pred.path, dreamer.path) < ade(pred.path, expert.path)
        mean_pred, mean_dream = speeds(pred.speed).mean(), speeds(dreamer.speed).mean()
        return ade(pred.path, dreamer.path) < 1.0 and abs(mean_pred - mean_dream) <= 0.3 * mean_dream
    raise ValueError(f"success: scene mode {mode!r} has no Action Dreaming criterion (expected one of the dream modes)")
