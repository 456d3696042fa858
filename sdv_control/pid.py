"""A discrete PID with output limits, anti-windup and derivative on measurement."""

from __future__ import annotations

from dataclasses import dataclass


@dataclass
class PID:
    kp: float
    ki: float = 0.0
    kd: float = 0.0
    out_min: float = -1.0
    out_max: float = 1.0
    integral_limit: float = 1.0
    _integral: float = 0.0
    _prev_meas: float | None = None

    def reset(self) -> None:
        self._integral, self._prev_meas = 0.0, None

    def __call__(self, setpoint: float, measurement: float, dt: float) -> float:
        err = setpoint - measurement
        d = 0.0
        if self._prev_meas is not None and dt > 0:
            d = -(measurement - self._prev_meas) / dt  # no derivative kick on setpoint steps
        self._prev_meas = measurement
        unclamped = self.kp * err + self.ki * self._integral + self.kd * d
        out = min(self.out_max, max(self.out_min, unclamped))
        # Conditional integration: stop integrating while saturated in the error's direction.
        if out == unclamped or (err > 0) != (unclamped > 0):
            self._integral = max(-self.integral_limit, min(self.integral_limit, self._integral + err * dt))
        return out
