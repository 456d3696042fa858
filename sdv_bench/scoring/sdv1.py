"""sdv's first scoring ("sdv-1"), kept beside leaderboard 2.0's for one release, and the
statistics every suite reports (km per infraction, Wilson intervals).

Leaderboard 2.0's scoring, the default, is `sdv_bench.scoring.leaderboard`; sdv-1 was:

penalty = 0.60^(vehicle collisions) x 0.65^(static collisions) x 0.70^(red-light runs)
          x 0.80^(stop-sign runs) x 0.95^(lane invasions + off-road events)
driving score = route completion x penalty

The first four factors are the CARLA leaderboard's; the last stands for the thesis's
lane-invasion factor (Table 5.6), which the thesis does not define: sdv charges each
crossing of a centre or edge line, and each time the car leaves the road, 5%. A suite's
figures are means over its episodes; km per infraction is the distance driven over the
number of infractions of any kind (the distance when there were none, marked as a lower
bound).
"""

from __future__ import annotations

import math
from dataclasses import dataclass

LEGACY = "sdv-1"

PENALTY = {"collisions_vehicle": 0.60, "collisions_static": 0.65, "red_light_runs": 0.70, "stop_sign_runs": 0.80, "lane": 0.95}


@dataclass(frozen=True)
class Score:
    route_completion: float
    penalty: float
    driving_score: float
    infractions: int


def infraction_counts(counters: dict) -> dict[str, int]:
    return {
        "collisions_vehicle": int(counters.get("collisions_vehicle", 0)),
        "collisions_static": int(counters.get("collisions_static", 0)),
        "red_light_runs": int(counters.get("red_light_runs", 0)),
        "stop_sign_runs": int(counters.get("stop_sign_runs", 0)),
        "lane": int(counters.get("lane_invasions", 0)) + int(counters.get("off_road", 0)),
    }


def score(route_completion: float, counters: dict) -> Score:
    n = infraction_counts(counters)
    p = 1.0
    for k, c in n.items():
        p *= PENALTY[k] ** c
    return Score(route_completion, p, route_completion * p, sum(n.values()))


def km_per_infraction(distance_m: float, infractions: int) -> tuple[float, bool]:
    """(km per infraction, True when it is only a lower bound because there were none)."""
    km = distance_m / 1000.0
    return (km / infractions, False) if infractions else (km, True)


def wilson(successes: int, n: int, z: float = 1.959964) -> tuple[float, float]:
    """The Wilson score interval of a success rate (95% by default): unlike the normal
    approximation it stays inside [0, 1] and is honest at 18 of 20 (0.70-0.97)."""
    if n <= 0:
        return (0.0, 1.0)
    p = successes / n
    d = 1 + z * z / n
    centre = (p + z * z / (2 * n)) / d
    half = z * math.sqrt(p * (1 - p) / n + z * z / (4 * n * n)) / d
    return (max(0.0, centre - half), min(1.0, centre + half))
