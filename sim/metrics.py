"""Action Dreaming success criteria (SimLingo's evaluator, docs/facts.md; paper, appendix), the scene-reaction
criteria and ADE / FDE.

Speeds come from the speed waypoints: successive distances (from the ego origin) over 0.25 s. The slope is
a least-squares line through those speeds over time. "End speed" is the paper's "speed inferred from the
last two waypoints", taken here over the last second instead: |s_10 - s_6| / 1 s. On the log grid the cells
at 20-30 m are 2-3 m long, as long as a whole 0.25 s step, so two waypoints give the speed only to within a
cell: tokenised ground truth passes the target-speed test 53 % of the time that way, 97 % over one second.

Scene reaction (no instruction, so the picture alone must change the plan). Distances are along the
plan: the arc length travelled by each speed waypoint, against arc lengths along the ego lane.
    stop line   the plan does not cross it within the 2.5 s horizon: travelled(2.5 s) <= line + STOP_MARGIN_M
    lead car    at every speed waypoint the plan stays GAP_MIN_M behind the lead's rear, which keeps its
                speed: s_lead + v_lead t - travelled(t) >= GAP_MIN_M
A scene tests a reaction only where driving on at constant speed would fail the criterion
(`reaction_needed`): elsewhere "ignore the scene" passes too. The margins are a grid cell's length at
10-25 m (1-2.5 m on the log grid) so that the tokenised expert passes.
"""

from __future__ import annotations

import numpy as np

from .scene import DT, Scene, Trajectory, trajectory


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


def travelled(speed_wps: np.ndarray) -> np.ndarray:
    """(10, 2) positions at 0.25 .. 2.5 s -> (10,) arc length driven by each, m."""
    return DT * np.cumsum(speeds(speed_wps))


STOP_MARGIN_M = 0.5  # the painted line's own width is 0.6 m (sim/render.py)
GAP_MIN_M = 2.0


def _lead_gaps(scene: Scene, speed_wps: np.ndarray) -> np.ndarray:
    s_lead, v_lead = scene.lead
    return s_lead + v_lead * DT * np.arange(1, len(speed_wps) + 1) - travelled(speed_wps)


def reaction(scene: Scene, pred: Trajectory) -> dict[str, bool]:
    """Scene-reaction verdicts of a plan, one per hazard the scene holds ({} if none)."""
    out = {}
    if scene.stop_line is not None:
        out["stop_line"] = bool(travelled(pred.speed)[-1] <= scene.stop_line + STOP_MARGIN_M)
    if scene.lead is not None:
        out["lead_car"] = bool(_lead_gaps(scene, pred.speed).min() >= GAP_MIN_M)
    return out


def constant_speed(scene: Scene) -> Trajectory:
    """Keep the lane at v0: what a plan that ignores the picture does without instruction."""
    return trajectory(scene.curvature, lambda s: np.zeros_like(s), scene.speed, 0.0)


def reaction_needed(scene: Scene) -> tuple[str, ...]:
    """The hazards of a scene without instruction that constant speed would fail: what it can test."""
    if scene.mode != "none":
        return ()
    return tuple(h for h, ok in reaction(scene, constant_speed(scene)).items() if not ok)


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
