"""The vehicle's side of the service: frames and inputs out over loopback zenoh, plans back off a virtual CAN bus."""

import time

import numpy as np
import pytest
from linkvla.runtime import Engine
from linkvla.sim.render import road_frame

pytest.importorskip("zenoh")
from linkvla.bridge.vehicle_link import loopback  # noqa: E402

FRAME = road_frame(0.002)
TARGET = np.array([[20.0, 0.35], [36.0, -1.2]])


@pytest.fixture(scope="module")
def engine(bundles):
    return Engine.load(bundles["int8"])


@pytest.fixture()
def link(engine):
    with loopback(engine) as wired:
        yield wired


def test_a_plan_off_the_bus_is_the_engines_plan_to_the_centimetre(engine, link):
    vehicle, service, _ = link
    got = vehicle.plan(FRAME, seq=1, stamp_ns=0, speed=6.1, target=TARGET, instruction="change to the left lane")
    want = engine.plan(FRAME, speed=6.1, target=TARGET, instruction="change to the left lane")
    assert got.valid == want.valid and got.timings_ms["total"] > 0
    # the DBC's X / Y signals are 0.01 m a step (docs/bridge.md): the decoded plan is the plan rounded to cm
    np.testing.assert_array_equal(got.path, np.round(want.path, 2))
    np.testing.assert_array_equal(got.speed, np.round(want.speed, 2))
    assert service.status()["inputs"]["instruction"] == "change to the left lane"
    # an instruction of None clears the service's, as an empty sample on the key does
    again = vehicle.plan(FRAME, seq=2, stamp_ns=0, speed=6.1, target=TARGET, instruction=None)
    np.testing.assert_array_equal(again.path, np.round(engine.plan(FRAME, speed=6.1, target=TARGET).path, 2))
    assert service.status()["inputs"]["instruction"] is None
    assert vehicle.counters.plans == 2 and vehicle.counters.no_plan == 0 and not vehicle.counters.can_errors


def test_a_bus_that_is_down_gives_no_plan_soon_and_plans_come_back_with_it(link):
    vehicle, service, bus = link
    assert vehicle.plan(FRAME, seq=1, stamp_ns=0, speed=5.0, target=TARGET, instruction=None).valid
    bus.down = True
    t0 = time.monotonic()
    lost = vehicle.plan(FRAME, seq=2, stamp_ns=0, speed=5.0, target=TARGET, instruction=None)
    waited = time.monotonic() - t0
    assert not lost.valid and "CAN silent" in lost.reason and waited < 5 * vehicle.silence_s
    status = service.status()
    assert status["can_send_errors"] > 0 and status["plans_out"] == 2  # planned, but nothing reached the bus
    bus.down = False
    back = vehicle.plan(FRAME, seq=3, stamp_ns=0, speed=5.0, target=TARGET, instruction=None)
    assert back.valid and vehicle.counters.no_plan == 1
    # the E2E counters jumped over the frames that were never sent: the receiver sees the gap
    assert any("counter jumped" in e for e in vehicle.counters.can_errors)


def test_deadline_headers_between_plans_are_counted_and_passed_over(link):
    vehicle, service, _ = link
    time.sleep(0.6)  # over the service's 250 ms deadline with no frame: it says INVALID_DEADLINE on the bus
    plan = vehicle.plan(FRAME, seq=1, stamp_ns=0, speed=5.0, target=TARGET, instruction=None)
    assert plan.valid and vehicle.counters.deadline_headers >= 1 and service.status()["deadline_misses"] >= 1
