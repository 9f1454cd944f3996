"""The loop's time: which frames a planner gets under latency, how old the plan is that the controller follows,
what shifting a plan does, the fallback stop, and the faults."""

import math

import numpy as np
import pytest
from linkvla.sim.drive import FALLBACK_BRAKE, Fault, Latency, drive, shift_plan
from linkvla.sim.planners import LaneKeepPlanner, Waypoints
from linkvla.sim.world import Pose


class Scripted(LaneKeepPlanner):
    """Lane keeping that writes down the time of every frame it is given."""

    name = "scripted"

    def __init__(self, valid: bool = True):
        self.seen, self.valid = [], valid

    def __call__(self, obs):
        self.seen.append(round(obs.t, 3))
        wp = super().__call__(obs)
        return Waypoints(wp.path, wp.speed, valid=self.valid)


def test_a_fixed_latency_hands_the_planner_the_newest_frame_when_it_is_free(straight_world):
    p = Scripted()
    tr = drive(straight_world(), p, Latency("fixed", 250.0), camera_hz=10.0)
    # frames every 0.1 s; a plan takes 0.25 s, so the planner is free at 0.25, 0.5, ... and takes the newest frame
    # then: 0.2 at 0.25 (0.1 was replaced), 0.5 at 0.5 (its frame arrives on that tick), 0.7 at 0.75, 1.0 ...
    assert p.seen[:6] == [0.0, 0.2, 0.5, 0.7, 1.0, 1.2]
    ages = np.array(tr.plan_age_s)
    t = np.array(tr.t)
    assert np.all(np.isinf(ages[t < 0.25 - 1e-9]))  # no plan before the first one is done
    later = ages[t > 1.0]
    # at least the latency; at most the frame's wait for the planner plus two latencies (followed until the next lands)
    assert later.min() >= 0.25 - 1e-6 and later.max() <= 0.1 + 2 * 0.25 + 1e-6
    assert all(tr.fallback[: int(round(0.25 / 0.05)) - 1]) and not any(tr.fallback[10:])


def test_measured_latency_is_the_wall_time_and_a_profile_draws_around_its_p50():
    rng = np.random.default_rng(0)
    assert Latency("measured").seconds(0.123, rng) == 0.123
    draws = [Latency("profile", p50_ms=1000.0, p99_ms=2000.0).seconds(0.0, rng) for _ in range(4000)]
    assert np.median(draws) == pytest.approx(1.0, rel=0.05) and np.percentile(draws, 99) == pytest.approx(2.0, rel=0.1)


def test_shifting_moves_the_path_by_the_motion_and_the_speed_waypoints_by_the_time_since_the_frame():
    wp = Waypoints(path=np.array([[k, 0.0] for k in range(1, 21)], float),
                   speed=np.array([[k, 0.0] for k in range(1, 11)], float))  # 4 m/s
    path, speed = shift_plan(wp, Pose(0.0, 0.0, 0.0), Pose(2.0, 0.0, 0.0), age=0.5)
    assert np.allclose(path, [[k - 2.0, 0.0] for k in range(3, 21)])  # the two points behind (and at 0 m) dropped
    # resampled at 0.75 .. 3.0 s, held at 2.5 s: 3, 4, .., 10, 10, 10 m from the frame, 2 m less from here
    assert np.allclose(speed[:, 0], [1, 2, 3, 4, 5, 6, 7, 8, 8, 8]) and np.allclose(speed[:, 1], 0.0)
    # the ego now at (10, -5) facing the world's +y (a quarter turn right): the frame's x axis crosses its view
    # 5 m ahead, from 9 m right (the frame's 1 m point) to 10 m left (its 20 m point)
    path, _ = shift_plan(wp, Pose(0.0, 0.0, 0.0), Pose(10.0, -5.0, math.pi / 2), age=0.0)
    assert np.allclose(path[0], [5.0, 9.0]) and np.allclose(path[-1], [5.0, -10.0])


def test_shift_and_no_shift_drive_differently_under_latency(straight_world):
    a = drive(straight_world(), LaneKeepPlanner(), Latency("fixed", 500.0), shift=True)
    b = drive(straight_world(), LaneKeepPlanner(), Latency("fixed", 500.0), shift=False)
    assert a.end == b.end == "finished" and not np.allclose(a.v[:200], b.v[:200])


def test_a_plan_older_than_max_age_is_not_followed_the_car_stops_comfortably(straight_world):
    tr = drive(straight_world(), LaneKeepPlanner(), Latency("fixed", 3000.0), max_age=2.5)
    assert all(tr.fallback) and tr.end == "timeout"
    acc = np.array(tr.accel)
    assert acc.min() == pytest.approx(-FALLBACK_BRAKE * 4.952399) and acc.min() > -4.05 and tr.v[-1] == 0.0


def test_an_invalid_plan_is_not_followed(straight_world):
    tr = drive(straight_world(), Scripted(valid=False), Latency("fixed", 0.0))
    assert all(tr.fallback) and tr.invalid == tr.plans > 0


def test_a_camera_dropout_gives_the_planner_no_frame_in_its_window(straight_world):
    p = Scripted()
    drive(straight_world(), p, Latency("fixed", 0.0), faults=(Fault("camera", 1.0, 1.0),))
    seen = np.array(p.seen)
    assert not np.any((seen >= 1.0) & (seen < 2.0)) and np.any(seen >= 2.0)


def test_a_stall_delays_the_plans_started_in_it(straight_world):
    p = Scripted()
    tr = drive(straight_world(), p, Latency("fixed", 0.0), faults=(Fault("stall", 1.0, 2.0),))
    ages = np.array(tr.plan_age_s)
    # the plan of frame 1.0 lands at 3.0: until then the car follows the one of frame 0.9, 2.1 s old at most
    assert ages.max() == pytest.approx(2.1, abs=0.051) and not any(tr.fallback)
    assert 1.0 in p.seen and not any(1.0 < t < 2.95 for t in p.seen)
