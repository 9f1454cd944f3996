"""The synthetic world's ground truth: determinism, spacing, the kinematics of each instruction family."""

import numpy as np
import pytest
from linkvla.core.codebook import ActionCodebook
from linkvla.sim.language import caption, family_of, lane_side
from linkvla.sim.metrics import speeds, success
from linkvla.sim.scene import (
    FREE_ACCEL,
    LANE_WIDTH,
    MODE_SHARE,
    MODES,
    PASS_CLEARANCE,
    distance,
    expert_accel,
    lane_centre,
    redream,
    sample_scene,
)


def test_same_seed_same_scene_and_seeds_differ():
    a, b, c = sample_scene(5), sample_scene(5), sample_scene(6)
    assert (a.mode, a.speed, a.objects, a.looks) == (b.mode, b.speed, b.objects, b.looks)
    assert np.array_equal(a.truth.points(), b.truth.points()) and np.array_equal(a.targets, b.targets)
    assert not np.array_equal(a.truth.points(), c.truth.points())


@pytest.mark.parametrize("mode", MODES)
def test_path_is_one_metre_apart_and_everything_lies_on_the_action_grid(mode):
    cb = ActionCodebook()
    for seed in range(40):
        s = sample_scene(seed, mode)
        steps = np.linalg.norm(np.diff(np.vstack([[0, 0], s.truth.path]), axis=0), axis=1)
        np.testing.assert_allclose(steps, 1.0, atol=0.02)  # resampled at 1 m arc length
        assert cb.encode(np.vstack([s.truth.points(), s.expert.points(), s.targets]), report=True).n_clamped == 0


def test_lane_centre_is_a_circle_of_the_curvature():
    k = 0.02
    c, n = lane_centre(k, np.linspace(0, 40, 50))
    np.testing.assert_allclose(np.linalg.norm(c - [0.0, 1 / k], axis=1), 1 / k)  # centre of the circle at y = 1/k
    np.testing.assert_allclose(np.linalg.norm(n, axis=1), 1.0)
    assert c[-1, 1] > 0  # positive curvature bends right (y right)


def test_distance_integrates_constant_acceleration_up_to_the_limit():
    t = 0.25 * np.arange(1, 11)
    np.testing.assert_allclose(distance(4.0, 0.0, None), 4.0 * t)
    # 4 m/s braking at 2 m/s^2 stops at t = 2 s after 4 m, then stands
    np.testing.assert_allclose(distance(4.0, -2.0, 0.0), np.where(t < 2, 4 * t - t**2, 4.0))
    # 2 m/s to a 6 m/s limit at 2 m/s^2: 2 s, 8 m, then 6 m/s
    np.testing.assert_allclose(distance(2.0, 2.0, 6.0), np.where(t < 2, 2 * t + t**2, 8 + 6 * (t - 2)))


def test_each_family_does_what_it_says():
    for seed in range(30):
        v = {m: speeds(sample_scene(seed, m).truth.speed) for m in ("faster", "slower", "stop", "none")}
        s = sample_scene(seed, "none")
        assert v["faster"][-1] > v["faster"][0] and v["slower"][-1] < v["slower"][0]
        assert v["stop"].min() < 0.1
        if s.lead is None and s.stop_line is None:
            np.testing.assert_allclose(v["none"], s.speed, atol=0.05)  # the expert keeps its speed
        lc = sample_scene(seed, "lane_change")
        lateral = (lc.dreamer.path[-1] - lc.expert.path[-1]) @ lane_centre(lc.curvature, np.array([20.0]))[1][0]
        assert lateral == pytest.approx(LANE_WIDTH if lc.direction == "right" else -LANE_WIDTH, abs=0.3)
        assert lc.direction == "left" and lc.ego_lane > 0 or lc.direction == "right" and lc.ego_lane < lc.n_lanes - 1
        ob = sample_scene(seed, "objects")
        target = ob.objects[ob.target_object]
        c, n = lane_centre(ob.curvature, np.array([target.s]))
        at = c[0] + target.offset * n[0]
        near = {k: np.linalg.norm(t.path - at, axis=1).min() for k, t in (("dreamer", ob.dreamer), ("expert", ob.expert))}
        # by hand: it heads for the object and passes it PASS_CLEARANCE from its centre (the expert, on the lane
        # centre, |offset| from it), so that as close as the lane centre already is it stays there; between the
        # path's points 1 m apart the nearest is at most 0.5 m along from the object, sqrt(2.6^2 + 0.5^2) = 2.65
        # (an object 18-20 m out, beside the outside of a bend, lies past the 20 m path's last point: never closer)
        beside = min(abs(target.offset), PASS_CLEARANCE)
        assert near["dreamer"] >= beside - 1e-6
        if target.s < 18.0:
            assert near["dreamer"] <= beside + 0.05
        assert near["expert"] == pytest.approx(abs(target.offset), abs=0.05)


def test_the_careful_driver_speeds_up_to_its_free_road_speed_unless_something_is_in_the_way():
    assert expert_accel(4.0, None, None) == (0.0, None)  # without one it keeps its speed
    assert expert_accel(4.0, None, None, free_speed=8.0) == (FREE_ACCEL, 8.0)
    assert expert_accel(9.0, None, None, free_speed=8.0) == (0.0, None)  # above it: no brake, the speed kept
    assert expert_accel(4.0, (40.0, 6.0), None, free_speed=8.0) == (FREE_ACCEL, 6.0)  # never past the lead's speed
    # a slower lead 10 m ahead: 10 - (4 + 2) = 4 m of gap to go from 4 to 2 m/s: (4 - 16) / 8 = -1.5 m/s^2
    assert expert_accel(4.0, (10.0, 2.0), None, free_speed=8.0) == (-1.5, 2.0)
    # a stop line 9.5 m ahead: stop 1.5 m before it, -16 / 16 = -1 m/s^2, to standstill
    assert expert_accel(4.0, None, 9.5, free_speed=8.0) == (-1.0, 0.0)


def test_told_to_change_lanes_or_drive_towards_an_object_the_dreamer_still_brakes_as_the_careful_driver():
    checked = 0
    for seed in range(300):
        for mode in ("lane_change", "objects"):
            scene = sample_scene(seed, mode)
            if scene.lead is None and scene.stop_line is None:
                continue
            # the same speed law as the expert's: the same metres driven by each speed waypoint, each along its own
            # path (the arc length of the dense driven curve, which the waypoints sit on)
            np.testing.assert_allclose(travelled_along(scene.dreamer), travelled_along(scene.expert), atol=0.02)
            checked += 1
            assert speeds(scene.dreamer.speed)[-1] < scene.speed - 0.1 or scene.stop_line is not None or \
                scene.lead[1] >= scene.speed or scene.lead[0] - 4.0 - scene.lead[1] >= 3.0 * scene.speed
    assert checked > 20


def travelled_along(tr) -> np.ndarray:
    """Metres along the 20 path points' polyline to each speed waypoint (nearest path point, then straight on)."""
    path = np.vstack([[0.0, 0.0], tr.path])
    arc = np.concatenate([[0.0], np.cumsum(np.linalg.norm(np.diff(path, axis=0), axis=1))])
    i = np.argmin(np.linalg.norm(path[None] - tr.speed[:, None], axis=2), axis=1)
    return arc[i] + np.linalg.norm(tr.speed - path[i], axis=1) * np.sign(np.einsum("ij,ij->i", tr.speed - path[i],
                                                                                   path[np.minimum(i + 1, 20)] - path[i]))


def test_a_free_road_speed_changes_the_speed_alone_and_drives_off_from_standstill():
    t = 0.25 * np.arange(1, 11)
    for seed in range(40):
        keep, free = sample_scene(seed), sample_scene(seed, free_speed=8.0)
        assert (free.mode, free.curvature, free.lead is None, free.stop_line, free.objects, free.looks) == (
            keep.mode, keep.curvature, keep.lead is None, keep.stop_line, keep.objects, keep.looks)
        # one uniform draw, mapped to 1 .. 10 m/s or to 0 .. 10 m/s
        assert free.speed == pytest.approx(10.0 * (keep.speed - 1.0) / 9.0, abs=0.11)  # both rounded to 0.1
        assert free.free_speed == 8.0 and keep.free_speed is None
        if free.lead is None and free.stop_line is None and free.speed < 8.0:
            v0 = free.speed
            t_hit = (8.0 - v0) / FREE_ACCEL
            want = np.where(t < t_hit, v0 * t + 0.75 * t**2, v0 * t_hit + 0.75 * t_hit**2 + 8.0 * (t - t_hit))
            np.testing.assert_allclose(np.linalg.norm(free.expert.speed, axis=1), want, rtol=0.02)
        for mode in ("lane_change", "objects"):  # the lateral families leave the speed to the road too
            lateral = sample_scene(seed, mode, free_speed=8.0)
            if lateral.speed < 8.0 and lateral.lead is None and lateral.stop_line is None:
                v0, t_hit = lateral.speed, (8.0 - lateral.speed) / FREE_ACCEL
                want = np.where(t < t_hit, v0 * t + 0.75 * t**2, v0 * t_hit + 0.75 * t_hit**2 + 8.0 * (t - t_hit))
                got = np.concatenate([[0.0], np.cumsum(np.linalg.norm(np.diff(lateral.dreamer.speed, axis=0), axis=1))])
                np.testing.assert_allclose(got + np.linalg.norm(lateral.dreamer.speed[0]), want, rtol=0.03)
    standing = next(s for i in range(2000) if (s := sample_scene(i, "none", free_speed=8.0)).speed <= 0.1
                    and s.lead is None and s.stop_line is None)
    # from (near) standstill: 1.5 m/s^2 for all of the 2.5 s
    assert np.linalg.norm(standing.expert.speed[-1]) == pytest.approx(2.5 * standing.speed + 0.75 * 2.5**2, rel=0.02)
    for bad in (0.0, -1.0, 16.0):
        with pytest.raises(ValueError, match="free_speed must be in"):
            sample_scene(0, free_speed=bad)


def test_expert_stops_at_a_stop_line():
    s = next(sample_scene(i, "none") for i in range(500) if sample_scene(i, "none").stop_line)
    assert np.linalg.norm(s.expert.speed[-1]) < s.stop_line
    assert speeds(s.expert.speed)[-1] < speeds(s.expert.speed)[0]


def test_mode_mix_and_bad_mode():
    modes = [sample_scene(i).mode for i in range(2000)]
    assert set(modes) == set(MODES)
    for m in MODES:
        assert abs(modes.count(m) / len(modes) - MODE_SHARE[m]) < 0.03, m
    assert sum(MODE_SHARE.values()) == pytest.approx(1.0) and set(MODE_SHARE) == set(MODES)
    with pytest.raises(ValueError, match="mode must be one of"):
        sample_scene(0, "fly")


@pytest.mark.parametrize("mode", [m for m in MODES if m not in ("none", "objects")])
def test_redream_keeps_the_road_and_draws_what_the_new_family_says(mode):
    for seed in range(20):
        scene = sample_scene(seed)  # any family, any road
        new = redream(scene, mode, np.random.default_rng(seed))
        assert new.mode == mode and success(new, new.truth)  # the family's own Action Dreaming criterion
        kept = ("seed", "curvature", "n_lanes", "ego_lane", "speed", "lead", "stop_line", "objects", "looks")
        assert all(getattr(new, f) == getattr(scene, f) for f in kept) and new.target_object is None
        np.testing.assert_array_equal(new.expert.points(), scene.expert.points())
        text = caption(new)
        assert family_of(text) == mode
        if mode == "lane_change":
            lateral = (new.dreamer.path[-1] - new.expert.path[-1]) @ lane_centre(new.curvature, np.array([20.0]))[1][0]
            assert lane_side(text) == new.direction == ("right" if lateral > 0 else "left")
        if mode != "target_speed":
            assert new.target_speed is None  # not carried over from a target-speed scene


def test_redream_refuses_the_family_that_needs_the_picture():
    with pytest.raises(ValueError, match="without looking at the road"):
        redream(sample_scene(0), "objects", np.random.default_rng(0))
