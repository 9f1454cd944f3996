"""The privileged planners' plans against geometry derived by hand: on an arc, a lane off the reference line is a
circle of another radius, and the plan's metres are that circle's metres."""

import numpy as np
import pytest
from linkvla.sim.drive import observe
from linkvla.sim.planners import LaneKeepPlanner
from linkvla.sim.route import build
from linkvla.sim.scene import LANE_WIDTH, Looks
from linkvla.sim.vehicle import Vehicle
from linkvla.sim.world import World

LOOKS = Looks(sky=(230, 200, 160), grass=(60, 120, 70), asphalt=90, marking=(235, 235, 235), noise=0.0)


@pytest.mark.parametrize("kappa", [0.025, -0.025])
def test_on_an_arc_the_plan_is_spaced_along_its_own_lane_not_the_reference_line(kappa):
    # lane 1 of an arc of curvature kappa (reference line: lane 0's centre, radius 1 / kappa) is a circle of
    # radius R = 1 / |kappa| - sign(kappa) * 3.5 m: the inside of a right bend, the outside of a left one
    world = World(seed=0, route=build([(200.0, kappa, kappa)], n_lanes=2, length=200.0), looks=LOOKS, cruise=8.0,
                  start_lane=1, cars=[], props=[], stops=[], orders=[])
    start = world.start_pose()
    obs = observe(world, Vehicle(start.x, start.y, start.yaw, v=8.0), 0.0, 0.0, LANE_WIDTH, 0, sees=False).obs  # (s, d) = (0, lane 1)
    plan = LaneKeepPlanner()(obs)
    radius = 1.0 / abs(kappa) - np.sign(kappa) * LANE_WIDTH

    def on_circle(a: np.ndarray) -> np.ndarray:
        """Ego-frame points a metres along the circle, the car on it and heading along it (y right)."""
        return np.stack([radius * np.sin(a / radius), np.sign(kappa) * radius * (1.0 - np.cos(a / radius))], axis=1)

    np.testing.assert_allclose(plan.path, on_circle(np.arange(1.0, 21.0)), atol=2e-3)
    # at the cruise speed it already has: 8 m/s * 0.25 s per waypoint, along the circle
    np.testing.assert_allclose(plan.speed, on_circle(8.0 * 0.25 * np.arange(1, 11)), atol=2e-3)
