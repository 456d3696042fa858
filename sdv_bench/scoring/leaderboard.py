"""CARLA leaderboard 2.0's route criteria, as its own code computes them, on sdv's towns.

Pure (no rclpy). Checked against `carla-simulator/leaderboard`
(`leaderboard/utils/statistics_manager.py`, `leaderboard/scenarios/route_scenario.py`) and
`carla-simulator/scenario_runner` (`srunner/scenariomanager/scenarioatomics/
atomic_criteria.py`), master of 2026-12:

- penalty factors per event (`PENALTY_VALUE_DICT`): pedestrian collision 0.50, vehicle
  0.60, static ("layout") 0.65, red light 0.70, stop sign 0.80, scenario timeout 0.70;
- percentage penalties (`PENALTY_PERC_DICT`): the share of the route driven outside its
  lanes multiplies by (1 - share) (value 0, "increases"), and each minimum-speed checkpoint
  below 100% of the traffic's speed by 1 - 0.3 (1 - pct / 100) (value 0.7, "decreases");
- `OutsideRouteLanesTest`: each metre of route advanced while the car is outside the
  driving lanes (more than half a lane plus 0.5 m from a lane centre) or in a lane of the
  other direction (not checked inside junctions) counts as outside; the share is over the
  route distance advanced, so completion x (1 - share) is the route completed in the
  route's own lanes;
- `MinimumSpeedRouteTest` (4 checkpoints, `route_scenario.py`): at each quarter of the
  route, the car's mean speed over the frames since the last checkpoint against the mean
  speed of the background traffic over the same frames; no traffic, no infraction;
- `CollisionTest`: a collision while the car is slower than 0.1 m/s is not its fault, one
  with the same actor within 5 s or within 5 m of the last one is the same collision;
- `ActorBlockedTest` (min_speed 0.1 m/s, max_time 180 s) ends the route.

sdv's towns give the lanes exactly: a route's waypoints run on its lanes' centre lines,
traffic drives on the right, so the other direction's lane lies to the left of the route
on a road.
"""

from __future__ import annotations

import math
from dataclasses import dataclass, field

import numpy as np

SCORING = "leaderboard-2.0"
# TrafficEventType -> factor, named as the leaderboard's PENALTY_NAME_DICT names them
PENALTY_VALUE = {
    "collisions_pedestrian": 0.50,
    "collisions_vehicle": 0.60,
    "collisions_layout": 0.65,
    "red_light": 0.70,
    "stop_infraction": 0.80,
    "scenario_timeouts": 0.70,
}
OUTSIDE_LANES_VALUE = 0.0  # "increases": the higher the share, the higher the penalty
MIN_SPEED_VALUE = 0.7  # "decreases": 100% is ideal
MIN_SPEED_CHECKPOINTS = 4
ALLOWED_OUT_M = 0.5  # OutsideRouteLanesTest.ALLOWED_OUT_DISTANCE
COLLISION_RADIUS_M = 5.0  # CollisionTest.COLLISION_RADIUS
COLLISION_SAME_ID_S = 5.0  # CollisionTest.MAX_ID_TIME
COLLISION_MIN_SPEED = 0.1  # CollisionTest.EPSILON
BLOCKED_SPEED = 0.1  # route_scenario: ActorBlockedTest(min_speed=0.1, max_time=180.0)
BLOCKED_S = 180.0


def percentage_factor(value: float, kind: str, percentage: float) -> float:
    """statistics_manager.set_score_penalty for one event."""
    if kind == "decreases":
        return 1.0 - (1.0 - value) * (1.0 - percentage / 100.0)
    if kind == "increases":
        return 1.0 - (1.0 - value) * percentage / 100.0
    raise ValueError(f"unknown penalty type {kind!r}")


def penalty(counts: dict[str, int], outside_lanes_pct: float, min_speed_pcts: list[float]) -> float:
    """The route's score_penalty: every counted event's factor, then the percentage ones
    (an outside-lanes event exists only when some distance was outside; a min-speed event
    only for a checkpoint under 100%)."""
    p = 1.0
    for name, n in counts.items():
        if name in PENALTY_VALUE:
            p *= PENALTY_VALUE[name] ** int(n)
    if outside_lanes_pct > 0:
        p *= percentage_factor(OUTSIDE_LANES_VALUE, "increases", outside_lanes_pct)
    for pct in min_speed_pcts:
        if pct < 100.0:
            p *= percentage_factor(MIN_SPEED_VALUE, "decreases", pct)
    return max(p, 0.0)


def collision_category(detail: str) -> str:
    """The leaderboard's collision kinds from the simulator's 'vehicle 3', 'building 12',
    'pedestrian 4', 'traffic_light 2', 'sign 5'."""
    if detail.startswith("vehicle"):
        return "collisions_vehicle"
    if detail.startswith(("pedestrian", "walker")):
        return "collisions_pedestrian"
    return "collisions_layout"


@dataclass
class CollisionFilter:
    """CollisionTest's rules for which contacts count."""

    _last_id: str | None = None
    _last_id_t: float = -math.inf
    _last_xy: tuple[float, float] | None = None

    def tick(self, t: float, x: float, y: float) -> None:
        """Every frame, as CollisionTest.update forgets the last collision's place once the
        car is 5 m from it and its actor after 5 s."""
        if self._last_xy is not None and math.hypot(x - self._last_xy[0], y - self._last_xy[1]) > COLLISION_RADIUS_M:
            self._last_xy = None
        if self._last_id is not None and t - self._last_id_t > COLLISION_SAME_ID_S:
            self._last_id = None

    def counts(self, detail: str, t: float, x: float, y: float, speed: float) -> bool:
        self.tick(t, x, y)
        if detail == self._last_id:
            return False
        if self._last_xy is not None:
            return False
        if speed < COLLISION_MIN_SPEED:
            return False
        self._last_xy = (x, y)
        self._last_id, self._last_id_t = detail, t
        return True


@dataclass
class LaneShare:
    """OutsideRouteLanesTest on the route's waypoints: `advance` is told each step of route
    progress (metres) and whether the car is outside its lanes at that moment."""

    total_m: float = 0.0
    outside_m: float = 0.0

    def advance(self, metres: float, outside: bool) -> None:
        self.total_m += metres
        if outside:
            self.outside_m += metres

    @property
    def percentage(self) -> float:
        return 100.0 * self.outside_m / self.total_m if self.total_m > 0 else 0.0


def outside_route_lanes(route, town, ground, index: int, x: float, y: float, lane_width: float) -> bool:
    """Is the car's centre outside the route's lanes next to route waypoint `index`?

    On a road: more than half a lane to the left of the route's lane centre is the other
    direction's lane (the wrong lane), more than half a lane plus 0.5 m to the right is off
    the driving lanes. On a junction's connector the leaderboard does not judge lanes (they
    cross), only being off the drivable surface."""
    wp = route.waypoints
    lo, hi = max(0, index - 4), min(len(wp), index + 6)
    d = np.hypot(*(wp[lo:hi] - np.array([x, y])).T)
    j = lo + int(np.argmin(d))
    lane = town.lanes[route.lane_of_waypoint[min(j, len(route.lane_of_waypoint) - 1)]]
    if lane.kind == "connector":
        return not ground.is_drivable(x, y)
    a, b = wp[max(j - 1, 0)], wp[min(j + 1, len(wp) - 1)]
    fx, fy = b - a
    n = math.hypot(fx, fy)
    if n == 0:
        return False
    lat = (fx * (y - wp[j][1]) - fy * (x - wp[j][0])) / n  # + = left of travel
    return lat > lane_width / 2 or lat < -(lane_width / 2 + ALLOWED_OUT_M)


@dataclass
class MinimumSpeed:
    """MinimumSpeedRouteTest with the leaderboard's 4 checkpoints."""

    route_length_m: float
    checkpoints: int = MIN_SPEED_CHECKPOINTS
    values: list[float] = field(default_factory=list)
    _last_cp_m: float = 0.0
    _ego: float = 0.0
    _traffic: float = 0.0
    _points: int = 0

    def update(self, driven_m: float, speed: float, traffic_speeds: list[float]) -> None:
        if self.route_length_m > 0 and driven_m - self._last_cp_m > self.route_length_m / self.checkpoints:
            self._checkpoint()
            self._last_cp_m = driven_m
        if traffic_speeds:
            self._traffic += sum(traffic_speeds) / len(traffic_speeds)
            self._ego += speed
            self._points += 1

    def _checkpoint(self) -> None:
        if self._points > 0 and self._traffic:
            value = round(self._ego / self._traffic * 100.0, 2)  # RATIO = 1
        else:
            value = 100.0
        self.values.append(value)
        self._ego = self._traffic = 0.0
        self._points = 0

    def finish(self, driven_m: float) -> None:
        """terminate(): routes end short of 100%, so the last checkpoint is recorded from 95%."""
        if self.route_length_m > 0 and driven_m / self.route_length_m > 0.95:
            self._checkpoint()

    @property
    def infractions(self) -> list[float]:
        return [v for v in self.values if v < 100.0]

    @property
    def factor(self) -> float:
        f = 1.0
        for v in self.infractions:
            f *= percentage_factor(MIN_SPEED_VALUE, "decreases", v)
        return f
