"""The privileged planners' plans against geometry derived by hand: on an arc, a lane off the reference line is a
circle of another radius, and the plan's metres are that circle's metres."""

import numpy as np
import pytest
from linkvla.sim.drive import observe
from linkvla.sim.planners import LaneKeepPlanner
from linkvla.sim.scene import LANE_WIDTH
from linkvla.sim.vehicle import Vehicle


def on_circle(radius: float, kappa: float, a: np.ndarray) -> np.ndarray:
    """Ego-frame points a metres along a circle of `radius` bending as kappa does, the car on it and heading
    along it (y right)."""
    return np.stack([radius * np.sin(a / radius), np.sign(kappa) * radius * (1.0 - np.cos(a / radius))], axis=1)


@pytest.mark.parametrize("kappa", [0.025, -0.025])
def test_on_an_arc_the_plan_is_spaced_along_its_own_lane_not_the_reference_line(arc_world, kappa):
    # lane 1 of an arc of curvature kappa (reference line: lane 0's centre, radius 1 / kappa) is a circle of
    # radius R = 1 / |kappa| - sign(kappa) * 3.5 m: the inside of a right bend, the outside of a left one
    world = arc_world(kappa)
    start = world.start_pose()
    obs = observe(world, Vehicle(start.x, start.y, start.yaw, v=8.0), 0.0, 0.0, LANE_WIDTH, 0, sees=False).obs  # (s, d) = (0, lane 1)
    plan = LaneKeepPlanner()(obs)
    radius = 1.0 / abs(kappa) - np.sign(kappa) * LANE_WIDTH
    np.testing.assert_allclose(plan.path, on_circle(radius, kappa, np.arange(1.0, 21.0)), atol=2e-3)
    # at the cruise speed it already has: 8 m/s * 0.25 s per waypoint, along the circle
    np.testing.assert_allclose(plan.speed, on_circle(radius, kappa, 8.0 * 0.25 * np.arange(1, 11)), atol=2e-3)
