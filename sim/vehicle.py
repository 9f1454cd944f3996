"""The ego vehicle: SimLingo's kinematic bicycle model with actuator limits, integrated at the loop's tick.

Notation: pose (x, y, yaw) in the world frame (yaw from x towards y), speed v >= 0, wheel angle delta.
    delta* = STEERING_GAIN * steer                      steer in [-1, 1] (the controller's command)
    delta  -> delta* at most MAX_WHEEL_RATE rad/s       the steering actuator
    beta   = atan(lr / (lf + lr) * tan delta)           slip angle at the reference point
    x' = v cos(yaw + beta),  y' = v sin(yaw + beta),  yaw' = v / lr * sin beta
    v'     = ACCEL * throttle - ROLLING - DRAG v^2       (throttle in [0, 1])
           = -BRAKE_DECEL * brake                         (brake in [0, 1] overrides the throttle)
lf, lr, STEERING_GAIN and BRAKE_DECEL are SimLingo's fit of CARLA's car (team_code/kinematic_bicycle_model.py
and its config, after World on Rails; docs/facts.md), the car its controller gains were tuned on. ACCEL,
ROLLING, DRAG and MAX_WHEEL_RATE are this toolkit's: SimLingo's throttle model is a fitted polynomial
per CARLA tick, and its controller needs a car that slows when it lets go of the throttle.
"""

from __future__ import annotations

import math
from dataclasses import dataclass

FRONT_WHEEL_BASE = -0.090769015  # m (fitted; negative in SimLingo's fit too)
REAR_WHEEL_BASE = 1.4178275  # m
STEERING_GAIN = 0.36848336  # rad of wheel angle per unit steer
BRAKE_DECEL = 4.952399  # m/s^2 at full brake
ACCEL = 3.0  # m/s^2 at full throttle
ROLLING = 0.25  # m/s^2
DRAG = 0.0015  # 1/m: v^2 term
MAX_WHEEL_RATE = 0.6  # rad/s of wheel angle


@dataclass
class Vehicle:
    x: float
    y: float
    yaw: float
    v: float
    delta: float = 0.0  # wheel angle, rad

    def step(self, dt: float, steer: float, throttle: float, brake: float) -> float:
        """Advance by dt under a command; returns the longitudinal acceleration applied, m/s^2."""
        target = STEERING_GAIN * min(max(steer, -1.0), 1.0)
        self.delta += min(max(target - self.delta, -MAX_WHEEL_RATE * dt), MAX_WHEEL_RATE * dt)
        beta = math.atan(REAR_WHEEL_BASE / (FRONT_WHEEL_BASE + REAR_WHEEL_BASE) * math.tan(self.delta))
        self.x += self.v * math.cos(self.yaw + beta) * dt
        self.y += self.v * math.sin(self.yaw + beta) * dt
        self.yaw += self.v / REAR_WHEEL_BASE * math.sin(beta) * dt
        if brake > 0.0:
            a = -BRAKE_DECEL * min(brake, 1.0)
        else:
            a = ACCEL * min(max(throttle, 0.0), 1.0) - (ROLLING + DRAG * self.v**2 if self.v > 0 else 0.0)
        v = max(0.0, self.v + a * dt)
        a = (v - self.v) / dt
        self.v = v
        return a
