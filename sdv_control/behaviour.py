"""Driving styles of the expert, after CARLA's BehaviorAgent (cautious / normal / erratic).

CARLA uses max speeds 40 / 50 / 70 km/h, speed-limit margins 6 / 3 / 1 km/h and braking
distances 6 / 5 / 4 m. sdv towns are small (limits 30-50 km/h, junctions every 40-100 m),
so the top speeds are lower; the margins and distances keep CARLA's ordering.
"""

from __future__ import annotations

from dataclasses import dataclass


@dataclass(frozen=True)
class Behaviour:
    name: str
    max_speed_kmh: float
    speed_limit_margin_kmh: float
    min_gap_m: float  # standstill distance to the vehicle ahead (bumper to bumper)
    time_gap_s: float  # headway kept to the vehicle ahead
    comfort_decel: float  # m/s^2 used to plan stops
    turn_lateral_accel: float  # m/s^2 allowed through curves
    lookahead_gain_s: float  # pure-pursuit lookahead = base + gain * speed
    lookahead_base_m: float
    speed_kp: float
    speed_ki: float
    steer_kd: float
    yield_time_s: float  # gap to oncoming traffic accepted before crossing it


BEHAVIOURS: dict[str, Behaviour] = {
    b.name: b
    for b in (
        Behaviour("cautious", 35.0, 6.0, 6.0, 2.0, 2.0, 2.0, 0.3, 3.5, 0.05, 0.02, 0.08, 6.0),
        Behaviour("normal", 45.0, 3.0, 5.0, 1.5, 2.5, 2.6, 0.3, 3.5, 0.06, 0.03, 0.08, 5.0),
        Behaviour("erratic", 60.0, 1.0, 4.0, 1.0, 3.5, 3.4, 0.25, 3.0, 0.08, 0.04, 0.05, 3.5),
    )
}


def get_behaviour(name: str) -> Behaviour:
    try:
        return BEHAVIOURS[name]
    except KeyError:
        raise ValueError(f"unknown behaviour {name!r}; choose one of {', '.join(BEHAVIOURS)}") from None
