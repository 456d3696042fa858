"""Ego vehicle dynamics: a kinematic bicycle with actuator and friction limits.

Kinematic (not dynamic) because the simulator runs at 10 Hz on a CPU, but every limit a
driving model could exploit is there: a maximum wheel angle and steering rate, a throttle
whose authority falls with speed, a finite brake, drag and rolling resistance, and a
lateral-acceleration (friction) cap on the yaw rate so that a sharp turn at speed
understeers instead of pivoting.
"""

from __future__ import annotations

import math
from dataclasses import dataclass, replace

from .geometry import wrap_angle


@dataclass(frozen=True)
class VehicleParams:
    length: float = 4.5
    width: float = 1.9
    wheelbase: float = 2.7
    max_wheel_angle_rad: float = math.radians(35.0)
    max_steer_rate_rad_s: float = math.radians(120.0)
    steer_time_constant_s: float = 0.08
    max_accel: float = 3.6  # m/s^2 at standstill, full throttle
    top_speed: float = 30.0  # m/s where the engine's authority runs out
    max_brake: float = 8.0  # m/s^2 at full brake (about 0.8 g)
    drag: float = 0.0004  # 1/m, aerodynamic deceleration = drag * v^2
    rolling: float = 0.12  # m/s^2
    max_lateral_accel: float = 7.5  # m/s^2, tyre friction


@dataclass(frozen=True)
class VehicleState:
    """Pose of the car's centre, forward speed and the current wheel angle."""

    x: float
    y: float
    yaw: float
    speed: float = 0.0
    wheel_angle: float = 0.0
    yaw_rate: float = 0.0
    accel: float = 0.0


def step_vehicle(
    s: VehicleState, steer: float, throttle: float, brake: float, dt: float, p: VehicleParams = VehicleParams(), substeps: int = 4
) -> VehicleState:
    """Advance the car by dt under (steer [-1, 1], + = left; throttle, brake [0, 1]).

    Inputs must already be validated and clamped; see `sim_env.validate_control`.
    """
    h = dt / substeps
    x, y, yaw, v, delta = s.x, s.y, s.yaw, s.speed, s.wheel_angle
    target = steer * p.max_wheel_angle_rad
    yaw_rate = 0.0
    v0 = v
    for _ in range(substeps):
        # Steering actuator: first-order lag, then a rate limit.
        d_delta = (target - delta) * min(1.0, h / p.steer_time_constant_s)
        d_delta = max(-p.max_steer_rate_rad_s * h, min(p.max_steer_rate_rad_s * h, d_delta))
        delta += d_delta
        # Longitudinal: engine authority fades towards top speed; brake and resistances.
        a = throttle * p.max_accel * max(0.0, 1.0 - v / p.top_speed)
        resist = brake * p.max_brake + p.drag * v * v + (p.rolling if v > 0.0 else 0.0)
        v_new = v + (a - resist) * h
        if v_new < 0.0:
            v_new = 0.0 if a < resist else v_new
        v_mid = 0.5 * (v + max(v_new, 0.0))
        # Lateral: bicycle yaw rate, capped by tyre friction.
        yaw_rate = v_mid * math.tan(delta) / p.wheelbase
        if v_mid > 0.5:
            cap = p.max_lateral_accel / v_mid
            yaw_rate = max(-cap, min(cap, yaw_rate))
        yaw_mid = yaw + 0.5 * yaw_rate * h
        x += v_mid * math.cos(yaw_mid) * h
        y += v_mid * math.sin(yaw_mid) * h
        yaw = wrap_angle(yaw + yaw_rate * h)
        v = max(v_new, 0.0)
    return VehicleState(x, y, yaw, v, delta, yaw_rate, (v - v0) / dt)


def stopped(s: VehicleState) -> VehicleState:
    """The same pose at rest, used when a collision stops the car."""
    return replace(s, speed=0.0, yaw_rate=0.0, accel=0.0)
