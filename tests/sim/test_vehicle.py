"""The bicycle model against hand-derived cases: braking, the steering actuator, the circle it turns on."""

import math

import pytest
from linkvla.sim import vehicle as V
from linkvla.sim.vehicle import Vehicle


def test_full_brake_from_10_mps_for_one_second_by_hand():
    car = Vehicle(0.0, 0.0, 0.0, v=10.0)
    for _ in range(20):
        car.step(0.05, 0.0, 0.0, 1.0)
    # Euler at 20 Hz: v_k = 10 - 4.952399 k dt; x = dt * sum_{k=0..19} v_k = 10 - 0.05 * 4.952399 * 0.05 * 190
    assert car.v == pytest.approx(10.0 - 4.952399)
    assert car.x == pytest.approx(7.6476104, abs=1e-6) and car.y == 0.0


def test_braking_never_reverses_the_car():
    car = Vehicle(0.0, 0.0, 0.0, v=1.0)
    for _ in range(40):
        car.step(0.05, 0.0, 0.0, 1.0)
    assert car.v == 0.0 and car.x == pytest.approx(sum(max(0.0, 1.0 - 4.952399 * 0.05 * k) * 0.05 for k in range(40)))


def test_the_steering_actuator_moves_at_its_rate_up_to_its_gain():
    car = Vehicle(0.0, 0.0, 0.0, v=0.0)
    for _ in range(6):  # 0.3 s
        car.step(0.05, 1.0, 0.0, 0.0)
    assert car.delta == pytest.approx(0.6 * 0.3)
    for _ in range(20):
        car.step(0.05, 1.0, 0.0, 0.0)
    assert car.delta == pytest.approx(0.36848336)  # steer 1 is SimLingo's steering gain, no more


def test_a_held_full_lock_turns_on_the_circle_of_radius_lr_over_sin_beta():
    # beta = atan(1.4178275 / (1.4178275 - 0.090769015) * tan 0.36848336) = atan(1.0684 * 0.38619) = 0.391249
    # R = lr / sin(beta) = 1.4178275 / 0.381357 = 3.71785 m; the reference point turns right (positive yaw)
    car = Vehicle(0.0, 0.0, 0.0, v=0.0, delta=0.36848336)
    points = []
    for _ in range(400):
        car.v = 2.0
        car.step(0.005, 1.0, 0.0, 0.0)
        points.append((car.x, car.y))
    beta = 0.391249
    centre = (-3.71785 * math.sin(beta), 3.71785 * math.cos(beta))  # to the right of the heading yaw + beta
    radii = [math.dist(p, centre) for p in points]
    assert max(radii) - min(radii) < 0.02 and sum(radii) / len(radii) == pytest.approx(3.71785, abs=0.02)
    assert car.yaw > 0


def test_throttle_accelerates_against_rolling_resistance_and_drag():
    car = Vehicle(0.0, 0.0, 0.0, v=10.0)
    a = car.step(0.05, 0.0, 1.0, 0.0)
    assert a == pytest.approx(V.ACCEL - V.ROLLING - V.DRAG * 100.0)
