"""The closed-loop world: the ego's view against a Scene's frame, footprints, routes, orders and their rules."""

from dataclasses import replace

import numpy as np
import pytest
from linkvla.sim.drive import Latency, drive
from linkvla.sim.orders import Order
from linkvla.sim.planners import ExpertPlanner
from linkvla.sim.render import draw, render
from linkvla.sim.route import MAX_CURVATURE, build, sample_route
from linkvla.sim.scene import LANE_WIDTH, sample_scene
from linkvla.sim.world import World, overlap, sample_world


@pytest.mark.parametrize("seed", [1_000_003, 1_000_010, 1_000_020])
def test_the_view_from_a_lane_centre_on_an_arc_is_the_scene_frame_of_that_arc(seed):
    sc = sample_scene(seed, "none")
    sc = replace(sc, objects=(), lead=None, stop_line=None, looks=replace(sc.looks, noise=0.0))
    route = build([(300.0, sc.curvature, sc.curvature)], n_lanes=sc.n_lanes, length=200.0)
    w = World(seed=0, route=route, looks=sc.looks, cruise=5.0, start_lane=sc.ego_lane, cars=[], props=[], stops=[],
              orders=[])
    diff = np.abs(draw(w.view(w.start_pose(), 0.0, 0)).astype(int) - render(sc).astype(int))
    # the route integrates its curvature numerically; a Scene's arc is closed form: anti-aliased edges differ
    assert diff.mean() < 0.5 and (diff.max(axis=2) > 30).mean() < 0.005


def test_a_route_integrates_its_curvature():
    r = build([(100.0, 0.01, 0.01)], n_lanes=2, length=100.0)
    (p,), (th,) = r.at([100.0])
    assert th == pytest.approx(1.0, abs=1e-6)  # kappa s
    assert p == pytest.approx([np.sin(1.0) / 0.01, (1 - np.cos(1.0)) / 0.01], abs=1e-3)  # an arc of radius 100 m, right
    s, d = r.frenet(p + 2.0 * np.array([-np.sin(th), np.cos(th)]))
    assert (s, d) == pytest.approx((100.0, 2.0), abs=1e-3)


def test_sampled_routes_stay_inside_the_training_curvatures():
    for seed in range(20):
        r = sample_route(np.random.default_rng(seed), 250.0)
        assert np.abs(r.kappa).max() <= MAX_CURVATURE and r.s[-1] >= 250.0 and r.n_lanes in (2, 3)


def test_overlap_by_hand():
    sq = np.array([[0, 0], [2, 0], [2, 2], [0, 2]], float)
    assert overlap(sq, sq + 1.5) and not overlap(sq, sq + 2.1)
    diamond = np.array([[3.0, 1.0], [4.0, 2.0], [3.0, 3.0], [2.0, 2.0]]) - [0.05, 0.0]  # its left tip 0.05 inside
    assert overlap(sq, diamond) and not overlap(sq, diamond + [0.1, 0.0])


def test_a_lane_change_order_moves_the_navigation_to_the_new_lane(straight_world):
    w = straight_world(orders=[Order(s=20.0, mode="lane_change", variant=0, direction="right")])
    drive(w, ExpertPlanner(), Latency("fixed", 0.0))
    kinds = [(e.kind, e.detail.get("family")) for e in w.events]
    assert kinds == [("order_issued", "lane_change"), ("order_done", "lane_change")] and w.lane == 1
    assert w.events[0].detail["text"] == "change to the right lane"


def test_an_impossible_side_is_swapped_for_the_one_the_lane_has(straight_world):
    w = straight_world(orders=[Order(s=20.0, mode="lane_change", variant=1, direction="left")])
    drive(w, ExpertPlanner(), Latency("fixed", 0.0))
    assert w.orders[0].direction == "right" and w.lane == 1 and w.orders[0].done


def test_stop_then_the_navigation_says_to_drive_on(straight_world):
    w = straight_world(length=200.0, orders=[Order(s=30.0, mode="stop", variant=2)])
    tr = drive(w, ExpertPlanner(), Latency("fixed", 0.0))
    fam = [(e.kind, e.detail.get("family")) for e in w.events]
    assert fam[:2] == [("order_issued", "stop"), ("order_done", "stop")]
    assert ("order_issued", "resume") in fam and tr.end == "finished" and min(tr.v) < 0.1
    assert w.orders[-1].text(w) == "drive at 8 m/s"


def test_the_inputs_are_two_route_points_ahead_on_the_navigation_lane(straight_world):
    w = straight_world()
    assert np.allclose(w.inputs(w.start_pose(), 0.0)["target"], [[20.0, 0.0], [36.0, 0.0]])
    w.lane = 1
    assert np.allclose(w.inputs(w.start_pose(), 0.0)["target"], [[20.0, LANE_WIDTH], [36.0, LANE_WIDTH]])


def test_sampled_worlds_are_deterministic_and_the_expert_drives_them_without_infraction():
    a, b = sample_world(7), sample_world(7)
    assert [(o.s, o.mode) for o in a.orders] == [(o.s, o.mode) for o in b.orders] and a.cruise == b.cruise
    for seed in range(6):
        w = sample_world(seed)
        tr = drive(w, ExpertPlanner(), Latency("fixed", 0.0))
        bad = [e.kind for e in w.events if e.kind.startswith("collision") or e.kind == "stop_run"]
        assert tr.end == "finished" and bad == []


@pytest.mark.parametrize("kappa", [0.025, -0.025])
def test_the_length_along_a_lane_of_an_arc_is_its_circles(arc_world, kappa):
    # by hand: 40 m of the reference line (radius 40 m) are 40 (1 - kappa 3.5) m of lane 1's circle
    route = arc_world(kappa).route
    assert route.length_along(0.0, 40.0, LANE_WIDTH) == pytest.approx(40.0 * (1.0 - kappa * LANE_WIDTH), abs=1e-6)
    np.testing.assert_allclose(route.length_along(10.0, np.array([10.0, 50.0]), 0.0), [0.0, 40.0], atol=1e-9)
