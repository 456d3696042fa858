"""Global route planning: A* over the town's lane graph, waypoints every 2 m, each
labelled with the low-level command the car is executing there.

Turn labels come from each connector's geometry (the signed angle between entry and exit
headings against a 35 degree threshold, computed once in the town generator), not from
yaw arithmetic modulo 180 degrees, which is how CARLA's planner mislabels some junctions.
Only junctions (three or four arms) carry LEFT / RIGHT / STRAIGHT; a bend, where there
is no choice, is LANE_FOLLOW. The approach to a junction is labelled with its command
from `command_lead_m` before the stop line, so a policy hears the command in time.
"""

from __future__ import annotations

import heapq
import math
from dataclasses import dataclass, field

import numpy as np

from sdv_sim.commands import LowLevelCommand as C
from sdv_sim.geometry import resample_polyline
from sdv_sim.town import LANE_STEP, Town

WAYPOINT_STEP = 2.0


class RouteError(ValueError):
    """A route that cannot be planned: off-lane start, unreachable or wrong-side goal."""


@dataclass(frozen=True)
class LanePosition:
    lane: int
    s: float


@dataclass(frozen=True)
class Decision:
    """A junction where the route chooses: the node, the command, and where it happens."""

    node: int
    command: C
    connector: int
    waypoint_index: int  # first waypoint on the connector
    distance_m: float  # route distance from the start to the stop line


@dataclass
class Route:
    lanes: list[int]
    start: LanePosition
    goal: LanePosition
    waypoints: np.ndarray  # (N, 2)
    commands: list[C]
    lane_of_waypoint: list[int]
    junctions: list[Decision] = field(default_factory=list)  # every junction traversed, in order

    @property
    def length(self) -> float:
        return float(np.sum(np.hypot(*np.diff(self.waypoints, axis=0).T)))

    def cumulative(self) -> np.ndarray:
        return np.concatenate([[0.0], np.cumsum(np.hypot(*np.diff(self.waypoints, axis=0).T))])

    def junction_exit_m(self, j: int) -> float:
        """Route distance where junction j's connector ends (its stop line if it has no waypoint)."""
        jn = self.junctions[j]
        on = [i for i, lane in enumerate(self.lane_of_waypoint) if lane == jn.connector]
        return float(self.cumulative()[on[-1]]) if on else float(jn.distance_m)


def turns_offered(town: Town, route: Route, j: int) -> set[str]:
    """The turns (LEFT / RIGHT / STRAIGHT) the approach lane of the route's junction j offers."""
    approach = town.lanes[town.lanes[route.junctions[j].connector].predecessors[0]]
    return {town.lanes[s].turn for s in approach.successors}


class RoutePlanner:
    def __init__(self, town: Town, command_lead_m: float = 10.0, stop_lead_m: float = 5.0):
        self.town = town
        self.command_lead_m = command_lead_m
        self.stop_lead_m = stop_lead_m

    def locate(self, x: float, y: float, yaw: float | None = None, max_dist: float = 2.5) -> LanePosition:
        """The lane position of a pose; raises RouteError when it is off every lane."""
        hit = self.town.nearest_lane(x, y, yaw, max_dist=max_dist)
        if hit is None:
            any_dir = self.town.nearest_lane(x, y, None, max_dist=max_dist)
            if any_dir is not None and yaw is not None:
                raise RouteError(f"({x:.1f}, {y:.1f}) is on lane {any_dir[0]} but heading the wrong way")
            raise RouteError(f"({x:.1f}, {y:.1f}) is not on any lane (more than {max_dist} m away)")
        lane, idx, _ = hit
        return LanePosition(lane, idx * LANE_STEP)

    def _check(self, p: LanePosition, what: str) -> None:
        if not (0 <= p.lane < len(self.town.lanes)):
            raise RouteError(f"{what} lane {p.lane} does not exist in {self.town.name}")
        if not (0.0 <= p.s <= self.town.lanes[p.lane].length + 1e-6):
            raise RouteError(f"{what} s={p.s:.1f} is outside lane {p.lane} (length {self.town.lanes[p.lane].length:.1f})")

    def lane_sequence(self, start: LanePosition, goal: LanePosition) -> list[int]:
        """A* from start to goal over lanes; cost is driven length."""
        self._check(start, "start")
        self._check(goal, "goal")
        town = self.town
        if start.lane == goal.lane and goal.s >= start.s:
            return [start.lane]
        gx, gy = town.lanes[goal.lane].points[int(goal.s / LANE_STEP)]

        def h(lane_id: int) -> float:
            p = town.lanes[lane_id].points[-1]
            return math.hypot(p[0] - gx, p[1] - gy) * 0.99

        first = town.lanes[start.lane].length - start.s
        frontier = [(first + h(start.lane), first, start.lane)]
        parent: dict[int, int | None] = {start.lane: None}
        best = {start.lane: first}
        while frontier:
            _, g, lid = heapq.heappop(frontier)
            if g > best.get(lid, math.inf):
                continue
            for nxt in town.lanes[lid].successors:
                if nxt == goal.lane:
                    seq = [nxt, lid]
                    while (up := parent[seq[-1]]) is not None:
                        seq.append(up)
                    return seq[::-1]
                ng = g + town.lanes[nxt].length
                if ng < best.get(nxt, math.inf) and nxt != start.lane:
                    best[nxt] = ng
                    parent[nxt] = lid
                    heapq.heappush(frontier, (ng + h(nxt), ng, nxt))
        opposite = self._opposite_lane(goal)
        hint = f"; lane {opposite} is the other side of that road" if opposite is not None else ""
        raise RouteError(f"goal lane {goal.lane} is unreachable from lane {start.lane}{hint}")

    def _opposite_lane(self, p: LanePosition) -> int | None:
        lane = self.town.lanes[p.lane]
        if lane.kind != "road":
            return None
        return next((l.id for l in self.town.lanes if l.road == lane.road and l.id != lane.id), None)

    def plan(self, start: LanePosition, goal: LanePosition) -> Route:
        """The shortest route from start to goal."""
        return self.route_along(self.lane_sequence(start, goal), start, goal)

    def route_along(self, lanes: list[int], start: LanePosition, goal: LanePosition) -> Route:
        """The route along a given lane sequence (which must be connected)."""
        town = self.town
        self._check(start, "start")
        self._check(goal, "goal")
        if lanes[0] != start.lane or lanes[-1] != goal.lane:
            raise RouteError("lane sequence must begin at the start lane and end at the goal lane")
        for a, b in zip(lanes, lanes[1:], strict=False):
            if b not in town.lanes[a].successors:
                raise RouteError(f"lane {b} does not follow lane {a}")
        pts: list[np.ndarray] = []
        owners: list[int] = []
        for k, lid in enumerate(lanes):
            lp = town.lanes[lid].points
            i0 = int(round(start.s / LANE_STEP)) if k == 0 else 1
            i1 = int(round(goal.s / LANE_STEP)) + 1 if k == len(lanes) - 1 else len(lp)
            seg = lp[i0 : max(i1, i0 + 1)]
            pts.append(seg)
            owners += [lid] * len(seg)
        dense = np.concatenate(pts)
        owner = np.array(owners)
        if len(dense) < 2:
            raise RouteError("start and goal are the same place")
        wps = resample_polyline(dense, WAYPOINT_STEP)
        # Lane of each waypoint: the owner of the nearest dense sample.
        d_dense = np.concatenate([[0.0], np.cumsum(np.hypot(*np.diff(dense, axis=0).T))])
        d_wp = np.concatenate([[0.0], np.cumsum(np.hypot(*np.diff(wps, axis=0).T))])
        idx = np.clip(np.searchsorted(d_dense, d_wp), 0, len(dense) - 1)
        wp_lane = owner[idx].tolist()
        commands = [C.LANE_FOLLOW] * len(wps)
        junctions = []
        for lid in lanes:
            lane = town.lanes[lid]
            if lane.kind != "connector" or lane.node is None or town.nodes[lane.node].kind != "junction":
                continue
            cmd = C[lane.turn]
            on = [i for i, l in enumerate(wp_lane) if l == lid]
            if not on:
                continue
            i_first = on[0]
            stop_d = float(d_dense[int(np.argmax(owner == lid))])  # exact stop line, not a 2 m waypoint
            for i in range(len(wps)):
                if stop_d - self.command_lead_m <= d_wp[i] <= d_wp[on[-1]]:
                    commands[i] = cmd
            junctions.append(Decision(lane.node, cmd, lid, i_first, float(stop_d)))
        for i in range(len(wps)):
            if d_wp[-1] - d_wp[i] <= self.stop_lead_m:
                commands[i] = C.STOP
        return Route(lanes, start, goal, wps, commands, wp_lane, junctions)
