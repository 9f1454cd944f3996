"""SimLingo's controller against hand-derived ticks (gains and rules as upstream, docs/facts.md)."""

import math

import numpy as np
import pytest
from linkvla.sim.controller import Controller, resample


def _straight(heading_deg: float = 0.0, n: int = 20) -> np.ndarray:
    a = math.radians(heading_deg)
    return np.array([[k * math.cos(a), k * math.sin(a)] for k in range(1, n + 1)], float)


def _speed_wps(v: float) -> np.ndarray:
    return np.array([[v * 0.25 * k, 0.0] for k in range(1, 11)])


def test_target_speed_is_twice_the_distance_between_the_first_and_third_speed_waypoints():
    assert Controller.target_speed(_speed_wps(4.0)) == pytest.approx(4.0)
    wps = _speed_wps(4.0)
    wps[2] = (5.0, 0.0)  # |wp0 - wp2| = 4 m
    assert Controller.target_speed(wps) == pytest.approx(8.0)


def test_the_longitudinal_pid_by_hand():
    ctl = Controller()
    # desired 4 m/s at 3 m/s: error clip(1, 0, 1) = 1; window = 19 zeros + [1]: integral 0.05, derivative 1
    _, throttle, brake = ctl.step(_straight(), _speed_wps(4.0), 3.0)
    assert not brake and throttle == 1.0  # 1.75 + 0.05 + 2.0 = 3.8, clipped
    # then 0.2 m/s short: window 18 zeros + [1, 0.2]: 1.75 * 0.2 + 1.2 / 20 + 2.0 * (0.2 - 1) = -1.19 -> 0
    _, throttle, _ = ctl.step(_straight(), _speed_wps(4.0), 3.8)
    assert throttle == 0.0
    ctl = Controller()
    _, throttle, _ = ctl.step(_straight(), _speed_wps(3.1), 3.0)  # 0.1 short: 0.175 + 0.005 + 0.2
    assert throttle == pytest.approx(0.38)


@pytest.mark.parametrize("desired, speed, brake", [(4.0, 4.39, False), (4.0, 4.41, True), (0.39, 0.0, True),
                                                   (0.41, 0.0, False)])
def test_it_brakes_below_0_4_mps_or_above_1_1_times_the_target(desired, speed, brake):
    _, throttle, braking = Controller().step(_straight(), _speed_wps(desired), speed)
    assert braking is brake and (throttle == 0.0 or not brake)


def test_the_lateral_pid_by_hand():
    ctl = Controller()
    # a straight path 10 degrees right: heading error 10 / 90; first tick: no derivative, integral = the error
    steer = ctl.steer(_straight(10.0), 5.0)
    assert steer == round((3.118357247806046 + 0.6406067986034124) * (10 / 90), 3) == 0.418
    # the same again: derivative 0, integral the mean of two equal errors
    assert ctl.steer(_straight(10.0), 5.0) == 0.418
    assert Controller().steer(_straight(0.0), 5.0) == 0.0
    assert Controller().steer(_straight(-10.0), 5.0) == -0.418


def test_the_look_ahead_index_grows_with_speed_from_24_to_105_points():
    # a path straight for 3 m, then 90 degrees right: 2.4 m ahead is on the straight, 10.5 m ahead is not
    path = np.array([[x, 0.0] for x in (1.0, 2.0, 3.0)] + [[3.0, y] for y in range(1, 18)], float)
    assert Controller().steer(path, 0.0) == 0.0  # index 24: (2.5, 0)
    assert Controller().steer(path, 30.0) == 1.0  # index 105: 10.6 m along, well to the right


def test_resampling_keeps_the_points_every_tenth_of_a_metre_from_the_origin():
    r = resample(_straight())
    assert np.allclose(np.diff(r[:, 0])[:100], 0.1, atol=1e-3) and r[0, 0] == pytest.approx(0.1, abs=1e-3)
