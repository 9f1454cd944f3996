"""Bench2Drive's arithmetic by hand, and each infraction's penalty on a scripted route."""

import numpy as np
import pytest
from linkvla.sim.drive import Latency, drive
from linkvla.sim.planners import ExpertPlanner, LaneKeepPlanner, Waypoints
from linkvla.sim.scoring import RouteResult, comfort, driving_score, score, summary
from linkvla.sim.world import Car, Prop, StopLine

ZERO = Latency("fixed", 0.0)


def test_driving_score_multiplies_route_completion_by_each_penalty():
    counts = {"collision_vehicle": 1, "collision_static": 1, "stop_run": 1, "timeout": 0}
    assert driving_score(80.0, counts, 0.1) == pytest.approx(80 * 0.60 * 0.65 * 0.80 * 0.9)  # 22.464
    assert driving_score(50.0, {"collision_vehicle": 2, "timeout": 1}, 0.0) == pytest.approx(50 * 0.36 * 0.7)


def _result(ds: float, ok: bool, comfort_: float, orders: list) -> RouteResult:
    return RouteResult(seed=0, planner="p", end="finished", route_completion=100.0,
                       infractions={"collision_vehicle": int(not ok), "collision_static": 0, "stop_run": 0,
                                    "timeout": 0},
                       off_road_share=0.0, driving_score=ds, success=ok, comfort=comfort_, efficiency=90.0,
                       orders=orders)


def test_a_summary_by_hand():
    rs = [_result(100.0, True, 100.0, [{"family": "stop", "followed": True}]),
          _result(60.0, False, 50.0, [{"family": "stop", "followed": False}, {"family": "lane_change", "followed": True},
                                      {"family": "resume", "followed": True}])]
    s = summary(rs)
    assert (s["driving_score"], s["success_rate"], s["comfort"]) == (80.0, 50.0, 75.0)
    assert s["infractions_per_route"]["collision_vehicle"] == 0.5
    assert s["instructions"] == {"lane_change": 100.0, "resume": 100.0, "stop": 50.0}
    assert s["instruction_success"] == pytest.approx(100 * 2 / 3, abs=0.1)  # resume orders are not counted


def test_a_clean_route_scores_100_and_succeeds(straight_world):
    w = straight_world()
    r = score(w, drive(w, LaneKeepPlanner(), ZERO), "lane")
    assert (r.end, r.driving_score, r.success, r.off_road_share) == ("finished", 100.0, True, 0.0)


def test_hitting_a_car_costs_0_60(straight_world):
    w = straight_world(cars=[Car(s=40.0, d=0.0, cruise=0.0, color=(0, 0, 0))])
    r = score(w, drive(w, LaneKeepPlanner(), ZERO), "lane")
    assert r.infractions["collision_vehicle"] == 1 and r.route_completion == 100.0
    assert r.driving_score == pytest.approx(60.0) and not r.success


def test_hitting_an_object_costs_0_65(straight_world):
    w = straight_world(props=[Prop("box", "red", s=40.0, d=0.5)])
    r = score(w, drive(w, LaneKeepPlanner(), ZERO), "lane")
    assert r.infractions["collision_static"] == 1 and r.driving_score == pytest.approx(65.0)


def test_running_a_stop_line_costs_0_80_and_the_expert_stands_then_goes_on(straight_world):
    w = straight_world(stops=[StopLine(s=60.0)])
    r = score(w, drive(w, LaneKeepPlanner(), ZERO), "lane")
    assert r.infractions["stop_run"] == 1 and r.driving_score == pytest.approx(80.0)
    w = straight_world(stops=[StopLine(s=60.0)])
    r = score(w, drive(w, ExpertPlanner(), ZERO), "expert")
    kinds = [e.kind for e in w.events]
    assert r.driving_score == 100.0 and "stop_obeyed" in kinds and r.orders[0]["family"] == "resume"


class Standstill:
    name, sees = "standstill", False

    def __call__(self, obs):
        return Waypoints(path=np.array([[k, 0.0] for k in range(1, 21)], float), speed=np.zeros((10, 2)))


def test_a_timeout_costs_0_70_of_what_was_completed(straight_world):
    w = straight_world()
    tr = drive(w, Standstill(), ZERO)
    r = score(w, tr, "standstill")
    assert tr.end == "timeout" and tr.t[-1] == pytest.approx(w.time_limit, abs=0.05)
    assert r.driving_score == pytest.approx(r.route_completion * 0.7, abs=0.01) and 0 < r.route_completion < 20


class Wander(LaneKeepPlanner):
    """Lane keeping that aims 3.5 m right of the road's right edge between 50 and 100 m."""

    def __call__(self, obs):
        w = obs.world
        lane = w.route.lane_centre(1) + (5.25 if 50.0 <= obs.s <= 100.0 else 0.0)
        from linkvla.sim.planners import _waypoints
        return _waypoints(obs, lane, 10.0, w.cruise)


def test_driving_off_the_road_scales_the_score_by_the_share_on_it(straight_world):
    w = straight_world(length=200.0)
    tr = drive(w, Wander(), ZERO)
    r = score(w, tr, "wander")
    d, s = np.array(tr.d), np.array(tr.s)
    off = (d > 5.25) | (d < -1.75)
    assert 35.0 < s[off].max() - s[off].min() + 1 and 0.15 < r.off_road_share < 0.35  # ~50 m of 200, less the turns
    assert r.driving_score == pytest.approx(100.0 * (1 - r.off_road_share), abs=0.01) and not r.success


def test_comfort_counts_the_2_s_segments_inside_nuplans_bounds(straight_world):
    w = straight_world()
    tr = drive(w, LaneKeepPlanner(), ZERO)
    assert comfort(tr) == 100.0  # a straight road at constant speed
    n = len(tr.v)
    tr.v = [max(0.0, 8.0 - 4.95 * 0.05 * k) for k in range(n)]  # a full brake from the start: -4.95 < -4.05
    tr.x = list(np.cumsum(np.array(tr.v) * 0.05))
    assert comfort(tr) < 100.0
