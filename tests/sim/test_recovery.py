"""Recovery views: the picture from off the lane centre against the closed-loop world's, and the way back by hand."""

from dataclasses import replace

import numpy as np
import pytest
from linkvla.core.codebook import ActionCodebook
from linkvla.sim.recovery import CRAWL, MAX_HEADING, MAX_OFFSET, blend, displace
from linkvla.sim.render import draw, render
from linkvla.sim.route import build
from linkvla.sim.scene import LANE_WIDTH, sample_scene
from linkvla.sim.seeds import HAZARD_TRAIN_SEED, RECOVERY_TRAIN_SEED, recovery_training_scenes
from linkvla.sim.world import Pose, World


def _world_and_scene(seed: int):
    sc = sample_scene(seed, "none")
    sc = replace(sc, objects=(), lead=None, stop_line=None, looks=replace(sc.looks, noise=0.0))
    route = build([(300.0, sc.curvature, sc.curvature)], n_lanes=sc.n_lanes, length=200.0)
    w = World(seed=0, route=route, looks=sc.looks, cruise=5.0, start_lane=sc.ego_lane, cars=[], props=[], stops=[],
              orders=[])
    return w, sc


def _world_view(w: World, lane: int, d0: float, psi: float) -> np.ndarray:
    (p,), (th,) = w.route.at([0.0], w.route.lane_centre(lane) + d0)
    return draw(w.view(Pose(float(p[0]), float(p[1]), float(th) + psi), 0.0, 0)).astype(int)


@pytest.mark.parametrize("seed, d0, psi", [(3, 0.9, 0.1), (25, 0.4, -0.08), (11, -1.1, -0.12), (11, 1.0, 0.06)])
def test_the_view_from_off_the_lane_centre_is_the_worlds_view_from_that_pose(seed, d0, psi):
    """The world (sim/world.py) draws any pose on its route through its own geometry (Pose.to_ego of route points):
    the same road, seen from the same offset and heading, must be the displaced scene's frame."""
    w, sc = _world_and_scene(seed)
    mine = render(displace(sc, d0, psi)).astype(int)
    diff = np.abs(_world_view(w, sc.ego_lane, d0, psi) - mine)
    if sc.curvature == 0.0:  # a straight is closed form in both: the very same pixels
        assert diff.max() == 0
    else:  # the route integrates its arc, a Scene's is closed form: no worse off the centre than on it
        on_centre = np.abs(_world_view(w, sc.ego_lane, 0.0, 0.0) - render(sc).astype(int))
        assert diff.mean() < on_centre.mean() + 0.1 and diff.mean() < 1.0
    assert np.abs(_world_view(w, sc.ego_lane, 0.0, 0.0) - mine).mean() > 4 * max(diff.mean(), 0.5)  # the pose is seen


def test_the_hermite_blend_by_hand():
    assert blend(0.0, 0.8, 0.1, 10.0) == pytest.approx(0.8)
    assert (blend(1e-4, 0.8, 0.1, 10.0) - blend(0.0, 0.8, 0.1, 10.0)) / 1e-4 == pytest.approx(0.1, abs=1e-3)
    assert blend(10.0, 0.8, 0.1, 10.0) == 0.0 and blend(25.0, 0.8, 0.1, 10.0) == 0.0
    assert blend(5.0, 0.8, 0.0, 10.0) == pytest.approx(0.4)  # h00(1/2) = 1/2


def test_the_way_back_leaves_along_the_heading_and_ends_on_the_lane_centre():
    sc = next(s for s in (sample_scene(i, "none") for i in range(100)) if s.curvature == 0.0 and s.lead is None
              and s.stop_line is None)  # a straight, nothing to brake for: the lane is y = 0
    d0, psi = 1.0, 0.1
    moved = displace(sc, d0, psi)
    path = moved.truth.path  # ego frame
    # it leaves along the car's heading and bends back at the Hermite's curvature delta''(0) = -(6 d0 / B^2 + 4 tan psi / B):
    # the chord to the point 1 m on turns by half that
    b = max(10.0, 2.0 * sc.speed)
    bend = -(6 * d0 / b**2 + 4 * np.tan(psi) / b)
    assert np.arctan2(path[0, 1], path[0, 0]) == pytest.approx(bend / 2, abs=0.008)
    # back in the lane's frame (x along it, y right of its centre): the ego at y = d0, the path at the centre from B on
    c, s = np.cos(psi), np.sin(psi)
    lane = np.stack([path[:, 0] * c - path[:, 1] * s, d0 + path[:, 0] * s + path[:, 1] * c], axis=1)
    far = lane[:, 0] > max(10.0, 2.0 * sc.speed) + 1.0
    assert np.abs(lane[far, 1]).max() < 1e-6 and lane[0, 1] == pytest.approx(d0 + np.sin(psi + bend / 2), abs=0.01)
    # the targets, on the lane centre, are seen from the pose
    t_lane = np.stack([moved.targets[:, 0] * c - moved.targets[:, 1] * s,
                       d0 + moved.targets[:, 0] * s + moved.targets[:, 1] * c], axis=1)
    np.testing.assert_allclose(t_lane, sc.targets, atol=1e-9)


@pytest.mark.parametrize("mode", ["none", "faster", "slower", "target_speed", "lane_change", "stop", "objects"])
def test_displaced_by_nothing_every_family_has_the_ground_truth_sample_scene_drew(mode):
    """displace() rebuilds each family's lateral and speed law from the scene's fields: at pose (0, 0) that must be
    the trajectories sample_scene made (sim/scene.py's own draws)."""
    for seed in range(8):
        sc = sample_scene(seed, mode)
        again = displace(sc, 0.0, 0.0)
        for a, b in ((again.expert, sc.expert), (again.dreamer, sc.dreamer)):
            np.testing.assert_allclose(a.points(), b.points(), atol=1e-9, err_msg=f"{mode} {seed}")
        np.testing.assert_allclose(again.targets, sc.targets, atol=1e-9)


def test_a_lane_change_from_off_centre_ends_on_the_new_lanes_centre():
    # a straight: the lane frame's y is the offset from the centre
    sc = next(s for s in (sample_scene(i, "lane_change") for i in range(200)) if s.speed < 9.0 and s.curvature == 0.0)
    d0, psi = -0.7, 0.05
    end = displace(sc, d0, psi).dreamer.path[-1]
    c, s = np.cos(psi), np.sin(psi)
    y_lane = d0 + end[0] * s + end[1] * c
    assert y_lane == pytest.approx((-1 if sc.direction == "left" else 1) * LANE_WIDTH, abs=1e-6)


def test_a_crawl_draws_the_dreamer_again_and_a_scene_is_displaced_once():
    sc = sample_scene(5, "stop")
    slow = displace(sc, 0.3, 0.0, speed=0.4, rng=np.random.default_rng(0))
    assert slow.speed == 0.4 and slow.accel == pytest.approx(-1.5)  # dream's stop: -max(v0 / 1.5, 1.5)
    assert np.linalg.norm(slow.truth.speed[-1]) < 0.4 * 2.5  # a crawl that stops
    with pytest.raises(ValueError, match="give rng"):
        displace(sc, 0.3, 0.0, speed=0.4)
    with pytest.raises(ValueError, match="displaced already"):
        displace(slow, 0.1, 0.0)


def test_the_recovery_scenes_are_training_scenes_on_the_action_grid():
    scenes = recovery_training_scenes(200)
    assert [s.seed for s in scenes] == list(range(RECOVERY_TRAIN_SEED, RECOVERY_TRAIN_SEED + 200))
    assert RECOVERY_TRAIN_SEED + 200 < HAZARD_TRAIN_SEED
    poses = np.array([s.pose for s in scenes])
    assert np.abs(poses[:, 0]).max() <= MAX_OFFSET and np.abs(poses[:, 1]).max() <= MAX_HEADING
    assert 0.1 < np.mean([s.speed < CRAWL for s in scenes]) < 0.4
    cb = ActionCodebook()
    for s in scenes:  # make_sequence refuses a ground truth off the grid
        assert cb.encode(s.truth.points(), report=True).n_clamped == 0, s.seed
    assert recovery_training_scenes(3)[2].pose == scenes[2].pose  # its own draws: the same scene every time
    assert min(s.speed for s in recovery_training_scenes(100, crawl=0.0)) >= CRAWL  # none at a crawl when asked
    assert sample_scene(RECOVERY_TRAIN_SEED).pose == (0.0, 0.0)  # and the seed's ordinary scene untouched
    with pytest.raises(ValueError, match="hazard scenes"):
        recovery_training_scenes(HAZARD_TRAIN_SEED)
    assert LANE_WIDTH > 2 * MAX_OFFSET  # the ego's centre stays in its lane
