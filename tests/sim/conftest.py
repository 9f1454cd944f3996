"""Scripted closed-loop worlds: a straight two-lane road, or one arc of constant curvature, and nothing on it unless a
test puts it there."""

import pytest
from linkvla.sim.route import build
from linkvla.sim.scene import Looks
from linkvla.sim.world import World


@pytest.fixture
def straight_world():
    def make(length: float = 150.0, cruise: float = 8.0, **things) -> World:
        looks = Looks(sky=(230, 200, 160), grass=(60, 120, 70), asphalt=90, marking=(235, 235, 235), noise=0.0)
        kw = {"cars": [], "props": [], "stops": [], "orders": [], **things}
        return World(seed=0, route=build([(length, 0.0, 0.0)], n_lanes=2, length=length), looks=looks, cruise=cruise,
                     start_lane=0, **kw)
    return make


@pytest.fixture
def arc_world():
    def make(kappa: float, start_lane: int = 1, length: float = 200.0, cruise: float = 8.0, **things) -> World:
        looks = Looks(sky=(230, 200, 160), grass=(60, 120, 70), asphalt=90, marking=(235, 235, 235), noise=0.0)
        kw = {"cars": [], "props": [], "stops": [], "orders": [], **things}
        return World(seed=0, route=build([(length, kappa, kappa)], n_lanes=2, length=length), looks=looks,
                     cruise=cruise, start_lane=start_lane, **kw)
    return make
