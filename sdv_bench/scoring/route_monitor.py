"""Progress along the instructed route and the reasons an episode ends, for any agent.

Progress is the furthest route waypoint reached while the car is within `on_route_m` of
the route (searched in a window ahead of the last one, so a route that passes the same
place twice is still followed in order). The episode ends with:

- `success`: the route's last waypoint reached (within `on_route_m` of it), or within
  `goal_m` of the end,
- `wrong_turn`: more than `wrong_turn_m` off the route next to a junction of the route
  (within `junction_m` of where its connector starts), gone another way than instructed:
  which junction, what the route wanted, and the way the car went (off the route but the
  instructed way is left to the deviation and collision checks),
- `route_deviation`: more than `deviation_m` from every point of the route,
- `blocked`: `blocked_s` of sim time without progress and without a reason to wait (a red
  light or a vehicle ahead pauses that clock; progress resets it),
- `timeout`: the route's length at 2 m/s plus `timeout_margin_s`.
A collision is ended by the caller from the simulator's events.

These are the `strict` endings, sdv's own before leaderboard 2.0 scoring. With
`endings="leaderboard"` the monitor ends a route as the leaderboard's route criteria do
(`sdv_bench.scoring.leaderboard`): a wrong turn is noted but the route goes on until the car is
`deviation_m` from it (InRouteTest; it then ends as `wrong_turn` with the junction's
detail, or `route_deviation`), and `blocked` is the car slower than 0.1 m/s for 180 s
(ActorBlockedTest), whatever it waits for; a collision does not end the route.
"""

from __future__ import annotations

import math
from dataclasses import dataclass, field

import numpy as np

from sdv_bench.scoring.leaderboard import BLOCKED_S, BLOCKED_SPEED

ENDINGS = ("leaderboard", "strict")


@dataclass
class EndReason:
    reason: str
    detail: dict = field(default_factory=dict)


class RouteMonitor:
    def __init__(
        self,
        route,
        on_route_m: float = 4.0,
        goal_m: float = 3.0,
        wrong_turn_m: float = 6.0,
        junction_m: float = 30.0,
        deviation_m: float = 30.0,
        blocked_s: float = 30.0,
        timeout_margin_s: float = 30.0,
        endings: str = "strict",
    ):
        if endings not in ENDINGS:
            raise ValueError(f"unknown endings {endings!r}; choose one of {', '.join(ENDINGS)}")
        self.endings = endings
        self.wrong_turn: dict | None = None  # the first junction driven another way than instructed
        self._slow_since: float | None = None
        self.route = route
        self.wp = np.asarray(route.waypoints, float)
        self.cum = route.cumulative()
        self.length = float(self.cum[-1])
        self.on_route_m, self.goal_m, self.wrong_turn_m = on_route_m, goal_m, wrong_turn_m
        self.junction_m, self.deviation_m, self.blocked_s = junction_m, deviation_m, blocked_s
        self.timeout_s = self.length / 2.0 + timeout_margin_s
        self.index = 0
        self._last_progress_t = 0.0
        self._last_t = 0.0
        self._idle_s = 0.0
        self._best = 0.0

    @property
    def completion(self) -> float:
        """Share of the route driven (0..1)."""
        return min(1.0, float(self.cum[self.index]) / self.length) if self.length > 0 else 1.0

    @property
    def driven_m(self) -> float:
        return float(self.cum[self.index])

    def update(self, x: float, y: float, t: float, waiting: bool = False, speed: float | None = None) -> EndReason | None:
        p = np.array([x, y])
        lo, hi = max(0, self.index - 3), min(len(self.wp), self.index + 15)
        d = np.hypot(*(self.wp[lo:hi] - p).T)
        j = int(np.argmin(d))
        near = float(d[j])
        if near <= self.on_route_m and lo + j > self.index:
            self.index = lo + j
        # Time standing without progress counts only while there is no reason to wait
        # (a red light, a vehicle ahead): waiting pauses the clock, progress resets it.
        dt = max(0.0, t - self._last_t)
        self._last_t = t
        if self.cum[self.index] > self._best + 0.5:
            self._best = float(self.cum[self.index])
            self._idle_s = 0.0
            self._last_progress_t = t
        elif not waiting:
            self._idle_s += dt
        if self.index >= len(self.wp) - 1 or (math.hypot(*(self.wp[-1] - p)) <= self.goal_m and self.index >= len(self.wp) - 10):
            self.index = len(self.wp) - 1
            return EndReason("success")
        if near > self.wrong_turn_m and self.wrong_turn is None:
            jn = self._junction_near(p)
            if jn is not None and jn["went"] != jn["instructed"]:
                if self.endings == "strict":
                    return EndReason("wrong_turn", jn)
                self.wrong_turn = jn | {"t": round(t, 1)}
        if float(np.min(np.hypot(*(self.wp - p).T))) > self.deviation_m:
            if self.wrong_turn is not None:
                return EndReason("wrong_turn", self.wrong_turn | {"distance_m": round(near, 1)})
            return EndReason("route_deviation", {"distance_m": round(near, 1)})
        if self.endings == "leaderboard":
            if speed is not None and speed < BLOCKED_SPEED:
                self._slow_since = t if self._slow_since is None else self._slow_since
                if t - self._slow_since > BLOCKED_S:
                    return EndReason("blocked", {"since_s": round(self._slow_since, 1), "idle_s": round(t - self._slow_since, 1)})
            else:
                self._slow_since = None
        elif self._idle_s > self.blocked_s:
            return EndReason("blocked", {"since_s": round(self._last_progress_t, 1), "idle_s": round(self._idle_s, 1)})
        if t > self.timeout_s:
            return EndReason("timeout", {"limit_s": round(self.timeout_s, 1)})
        return None

    def _junction_near(self, p: np.ndarray) -> dict | None:
        for k, dec in enumerate(self.route.junctions):
            w = self.wp[min(dec.waypoint_index, len(self.wp) - 1)]
            if math.hypot(*(w - p)) <= self.junction_m and self.index <= dec.waypoint_index + 12:
                # Which way did the car go, seen from the junction's entry heading?
                a = self.wp[max(dec.waypoint_index - 2, 0)]
                hx, hy = w - a
                vx, vy = p - w
                cross = hx * vy - hy * vx
                dot = hx * vx + hy * vy
                ang = math.degrees(math.atan2(cross, dot))
                went = "LEFT" if ang > 35 else "RIGHT" if ang < -35 else "STRAIGHT"
                return {"junction": k, "node": int(dec.node), "instructed": dec.command.name, "went": went}
        return None
