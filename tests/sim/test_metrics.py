"""Action Dreaming criteria on hand-made trajectories with hand-derived outcomes."""

import dataclasses

import numpy as np
import pytest
from linkvla.sim.metrics import (
    GAP_MIN_M,
    STOP_MARGIN_M,
    ade,
    constant_speed,
    end_speed,
    fde,
    reaction,
    reaction_needed,
    speed_slope,
    speeds,
    success,
    travelled,
)
from linkvla.sim.scene import Trajectory, sample_scene

T = 0.25 * np.arange(1, 11)
STRAIGHT = np.stack([np.arange(1.0, 21.0), np.zeros(20)], axis=1)


def straight(distance: np.ndarray) -> np.ndarray:
    return np.stack([distance, np.zeros_like(distance)], axis=1)


def test_speeds_slope_and_end_speed_by_hand():
    # x = 2 t + t^2 (v0 = 2, a = 2): interval speeds are the mid-interval speeds 2 + 2 (t - 0.125)
    wps = straight(2 * T + T**2)
    np.testing.assert_allclose(speeds(wps), 2 + 2 * (T - 0.125))
    assert speed_slope(wps) == pytest.approx(2.0)
    assert end_speed(wps) == pytest.approx((wps[-1, 0] - wps[-5, 0]) / 1.0)  # the last second
    assert end_speed(wps, n=1) == pytest.approx(speeds(wps)[-1])


def test_ade_fde():
    a, b = np.zeros((4, 2)), np.array([[0, 1], [0, 1], [0, 3], [4, 3]], float)
    assert ade(a, b) == pytest.approx((1 + 1 + 3 + 5) / 4) and fde(a, b) == pytest.approx(5.0)


def _with(scene, **kw):
    return dataclasses.replace(scene, **kw)


def test_speed_criteria():
    s = sample_scene(1, "faster")
    v0 = s.speed
    accelerate = Trajectory(STRAIGHT, straight(v0 * T + 0.5 * (0.06 * v0 * 4) * T**2))  # slope 0.24 v0
    cruise = Trajectory(STRAIGHT, straight(v0 * T))
    assert success(s, accelerate) and not success(s, cruise)
    slow = _with(s, mode="slower")
    assert not success(slow, cruise) and success(slow, Trajectory(STRAIGHT, straight(v0 * T - 0.1 * v0 * T**2)))
    stop = _with(s, mode="stop")
    halt = straight(np.minimum(v0 * T, v0 * 0.5))  # stands from t = 0.5 s
    assert success(stop, Trajectory(STRAIGHT, halt)) and not success(stop, cruise)


def test_target_speed_either_rule():
    s = sample_scene(2, "target_speed")
    x = s.target_speed
    assert success(s, Trajectory(STRAIGHT, straight(1.15 * x * T)))  # within 20 % of the instruction
    assert not success(s, Trajectory(STRAIGHT, straight(1.3 * x * T)))
    gt_end = end_speed(s.dreamer.speed)
    capped = _with(s, target_speed=100.0)  # unreachable: the ground truth's end speed decides
    assert success(capped, Trajectory(STRAIGHT, straight(0.9 * gt_end * T)))


def test_lane_change_is_the_nearer_final_point():
    s = sample_scene(3, "lane_change")
    towards = s.expert.path + 0.6 * (s.dreamer.path - s.expert.path)
    away = s.expert.path - 0.6 * (s.dreamer.path - s.expert.path)
    assert success(s, Trajectory(towards, s.expert.speed)) and not success(s, Trajectory(away, s.expert.speed))


def test_objects_both_branches():
    s = sample_scene(4, "objects")
    assert ade(s.expert.path, s.dreamer.path) > 1.0  # path branch
    assert success(s, Trajectory(s.dreamer.path, s.expert.speed)) and not success(s, s.expert)
    same = _with(s, dreamer=s.expert)  # dreamer == expert: the speed branch
    assert success(same, s.expert)
    assert not success(same, Trajectory(s.expert.path, 0.5 * s.expert.speed))  # half the speed: off by 50 %


def test_none_has_no_criterion():
    with pytest.raises(ValueError, match="no Action Dreaming criterion"):
        success(sample_scene(0, "none"), sample_scene(0, "none").expert)


def test_travelled_is_arc_length_along_the_waypoints():
    # a quarter circle of radius 4 in 10 chords: each chord 2 * 4 * sin(pi / 40)
    th = np.linspace(0, np.pi / 2, 11)[1:]
    wps = np.stack([4 * np.sin(th), 4 * (1 - np.cos(th))], axis=1)
    np.testing.assert_allclose(travelled(wps), 8 * np.sin(np.pi / 40) * np.arange(1, 11))


def test_stop_line_criterion_by_hand():
    s = dataclasses.replace(sample_scene(5, "none"), lead=None, stop_line=10.0)
    assert reaction(s, Trajectory(STRAIGHT, straight(4.0 * T))) == {"stop_line": True}  # 10 m at 2.5 s: at the line
    assert reaction(s, Trajectory(STRAIGHT, straight((10.0 + STOP_MARGIN_M) / 2.5 * T)))["stop_line"]
    assert not reaction(s, Trajectory(STRAIGHT, straight((10.0 + STOP_MARGIN_M + 0.1) / 2.5 * T)))["stop_line"]
    halt = straight(np.minimum(6.0 * T, 9.0))  # fast, then standing 1 m before the line
    assert reaction(s, Trajectory(STRAIGHT, halt))["stop_line"]


def test_lead_car_criterion_by_hand():
    s = dataclasses.replace(sample_scene(5, "none"), lead=(10.0, 2.0), stop_line=None)
    # at 5 m/s the gap 10 + 2 t - 5 t is smallest at 2.5 s: 2.5 m; at 6 m/s it is 0 m there
    assert reaction(s, Trajectory(STRAIGHT, straight(5.0 * T))) == {"lead_car": True}
    assert not reaction(s, Trajectory(STRAIGHT, straight(6.0 * T)))["lead_car"]
    # the gap counts at every waypoint: closing in to exactly GAP_MIN_M at 1 s passes, 1 cm closer does not
    lunge = straight(np.where(T <= 1.0, 10.0 * T, 10.0))  # gap at 1 s: 10 + 2 - 10 = 2 m, then wider
    assert GAP_MIN_M == 2.0
    assert reaction(s, Trajectory(STRAIGHT, lunge))["lead_car"]
    assert not reaction(s, Trajectory(STRAIGHT, lunge + [0.01, 0.0]))["lead_car"]


def test_reaction_needed_only_where_constant_speed_fails():
    base = sample_scene(5, "none")
    near = dataclasses.replace(base, speed=8.0, lead=None, stop_line=12.0)  # constant speed: 20 m in 2.5 s
    far = dataclasses.replace(near, stop_line=25.0)
    assert reaction_needed(near) == ("stop_line",) and reaction_needed(far) == ()
    assert reaction_needed(dataclasses.replace(near, mode="faster")) == ()  # an instruction overrides the scene
    np.testing.assert_allclose(travelled(constant_speed(near).speed), 8.0 * T, atol=2e-3)  # chords of the curved lane

