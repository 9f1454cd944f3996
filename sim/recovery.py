"""Recovery views: a scene seen from off its lane centre and at the speeds closed loop reaches, labelled with the
expert's way back, as TransFuser++ and SimLingo augment their cameras (docs/facts.md, "Recovery views").

The scenes (sim/scene.py) put the ego on its lane's centre, aligned with it, at 1-10 m/s. Driving its own plans,
a model drifts off the centre and slows below 1 m/s (docs/drive.md), views it never saw. displace() moves the
ego of a scene to a pose (lateral offset d0, heading error psi) and, now and then, to a crawl; every ground truth
is then recomputed from that pose:

    lateral   delta(s) = delta_mode(s) + corr(s), corr a cubic Hermite from (d0, tan psi) at s = 0 to (0, 0) at
              s = B, B = max(10 m, 2 s * v0): the mode's own lateral profile (the lane, a lane change, an
              object), joined from where the car is, leaving it in the direction it points
    speed     the mode's own profile (sim.scene.distance) from the new speed; the dreamer's acceleration is drawn
              again when the speed changes (sim.scene.dream)
    frames    the road, objects, lead car and stop line stay in the lane's frame; targets and trajectories are
              moved into the ego's by the pose (Scene.to_ego), and render() places the road by it

The augmented scene's seed stays its own; its draws come from `rng`, so the ordinary scene of the seed is
unchanged. Eval and golden scenes are never displaced.
"""

from __future__ import annotations

from dataclasses import replace

import numpy as np

from .scene import (
    Scene,
    Trajectory,
    dream,
    expert_accel,
    lane_centre,
    lane_change_lateral,
    object_lateral,
    trajectory,
)

# TransFuser++ shifts its camera by up to 1 m and turns it by up to 5 degrees (docs/facts.md). The loop here drifts
# further before it leaves the road (docs/drive.md: 9.7 % of a route off it), so the views reach half as far again.
MAX_OFFSET = 1.5  # m off the lane centre: the car's edge 0.65 m over the lane line
MAX_HEADING = 0.13  # rad (7.5 degrees) off the lane's direction
CRAWL = 1.0  # m/s: the scenes' lowest speed, below which the closed loop takes the car
P_CRAWL = 0.3  # share of displaced scenes driven at 0 .. CRAWL m/s instead of their own speed
CRAWL_MODES = ("none", "faster", "target_speed", "stop", "lane_change", "objects")  # "slower" means nothing at a crawl


def blend(s: np.ndarray, d0: float, slope: float, length: float) -> np.ndarray:
    """The cubic Hermite correction: d0 with `slope` at s = 0, 0 with slope 0 from s = length on."""
    u = np.clip(np.asarray(s, float) / length, 0.0, 1.0)
    return d0 * (2 * u**3 - 3 * u**2 + 1) + length * slope * (u**3 - 2 * u**2 + u)


def mode_lateral(scene: Scene):
    """The lateral profile delta_mode(s) of the scene's ground truth, lane frame (sim.scene.sample_scene / dream)."""
    if scene.mode == "lane_change":
        return lane_change_lateral(scene.direction, scene.shift_length)
    if scene.mode == "objects":
        return object_lateral(scene.objects[scene.target_object])
    return np.zeros_like


def displace(scene: Scene, d0: float, psi: float, speed: float | None = None,
             rng: np.random.Generator | None = None) -> Scene:
    """The scene with its ego at offset d0 (m) and heading psi (rad), optionally at another speed (the dreamer's
    acceleration then drawn again from rng); every trajectory and target recomputed from that pose."""
    if scene.pose != (0.0, 0.0):
        raise ValueError(f"displace: scene {scene.seed} is displaced already (pose {scene.pose})")
    v0 = scene.speed if speed is None else round(float(speed), 1)
    if v0 != scene.speed:
        if rng is None:
            raise ValueError("displace: a new speed draws the dreamer's acceleration again; give rng")
        if scene.mode not in ("none", "objects"):  # their dreamers draw nothing: the lane, the object kept
            # only the draws are kept (direction, acceleration, target): the trajectories are made from the pose below
            _, dreamed = dream(scene.mode, rng, curvature=scene.curvature, v0=v0, n_lanes=scene.n_lanes,
                               ego_lane=scene.ego_lane, keep=scene.expert,
                               keep_law=expert_accel(v0, scene.lead, scene.stop_line, scene.free_speed))
            scene = replace(scene, **dreamed)
        scene = replace(scene, speed=v0)
    length = max(10.0, 2.0 * v0)
    slope = float(np.tan(psi))
    base = mode_lateral(scene)

    def lateral(s):
        return base(s) + blend(s, d0, slope, length)

    def keep_lane(s):
        return blend(s, d0, slope, length)

    expert = trajectory(scene.curvature, keep_lane, v0, *expert_accel(v0, scene.lead, scene.stop_line, scene.free_speed))
    if scene.mode == "none":
        dreamer = expert
    else:
        accel, limit = _speed_law(scene)
        dreamer = trajectory(scene.curvature, lateral, v0, accel, limit)
    moved = replace(scene, pose=(float(d0), float(psi)))
    targets = _route_targets(scene)
    return replace(moved, targets=moved.to_ego(targets), expert=_in_ego(moved, expert),
                   dreamer=_in_ego(moved, dreamer))


def sample_displaced(scene: Scene, rng: np.random.Generator, crawl: float = P_CRAWL) -> Scene:
    """A displacement drawn for a scene: d0 and psi uniform within MAX_OFFSET and MAX_HEADING, and with
    probability `crawl` a crawl (0 .. CRAWL m/s) where the scene's family means something at a crawl."""
    d0 = float(rng.uniform(-MAX_OFFSET, MAX_OFFSET))
    psi = float(rng.uniform(-MAX_HEADING, MAX_HEADING))
    speed = float(rng.uniform(0.0, CRAWL)) if scene.mode in CRAWL_MODES and rng.random() < crawl else None
    return displace(scene, d0, psi, speed, rng)


def _speed_law(scene: Scene) -> tuple[float, float | None]:
    """(acceleration, limit) of the scene's dreamer (sim.scene.dream): what the instruction does to the speed."""
    if scene.mode == "stop":
        return scene.accel, 0.0
    if scene.mode == "target_speed":
        return scene.accel, scene.target_speed
    if scene.mode in ("faster", "slower"):
        return scene.accel, None
    # lane_change, objects: the careful driver's speed (sim.scene.dream)
    return expert_accel(scene.speed, scene.lead, scene.stop_line, scene.free_speed)


def _route_targets(scene: Scene) -> np.ndarray:
    """The scene's two route points on its lane centre, lane frame: their arc lengths read back from the centred
    targets (sample_scene puts them on the centre line)."""
    c0 = scene.targets
    k = scene.curvature
    s = c0[:, 0] if abs(k) < 1e-9 else np.arctan2(k * c0[:, 0], 1.0 - k * c0[:, 1]) / k
    pts, _ = lane_centre(k, s)
    return pts


def _in_ego(scene: Scene, tr: Trajectory) -> Trajectory:
    return Trajectory(path=scene.to_ego(tr.path), speed=scene.to_ego(tr.speed))
