"""Infraction detection: collisions, lane invasions, off-road, red-light and stop-sign runs.

Everything is 2D geometry against the town model (PyBullet reports no contacts between
mass-0 bodies, and 2D is exact for a flat town). Events fire on onset: touching a line
for ten frames is one lane invasion, not ten, as with CARLA's sensors.
"""

from __future__ import annotations

import math
from dataclasses import dataclass, field

import numpy as np

from .geometry import obb_corners, polygons_overlap, rect_corners
from .ground import GroundMap
from .town import ROAD_HALF_WIDTH, Town

STOP_SPEED = 0.1  # m/s: below this a car has stopped at a stop sign (CARLA uses 0.1)
STOP_ZONE_M = 10.0  # the stop must happen within this distance before the line
EDGE_LINE_LAT = ROAD_HALF_WIDTH - 0.2


@dataclass(frozen=True)
class Event:
    """One infraction or notable happening in a frame."""

    kind: str  # collision | lane_invasion | off_road | red_light | stop_sign | ...
    detail: str = ""  # e.g. 'vehicle 3', 'building 12', 'center_line', 'edge_line'
    frame: int = 0

    def as_dict(self) -> dict:
        return {"kind": self.kind, "detail": self.detail, "frame": self.frame}


@dataclass
class Counters:
    collisions_vehicle: int = 0
    collisions_static: int = 0
    lane_invasions: int = 0
    off_road: int = 0
    red_light_runs: int = 0
    stop_sign_runs: int = 0
    invalid_controls: int = 0
    clamped_controls: int = 0
    lockstep_timeouts: int = 0
    distance_m: float = 0.0


class StaticObstacles:
    """Axis-aligned solid rectangles (walls, pillars, poles) with a coarse grid index."""

    def __init__(self, town: Town, cell: float = 20.0):
        self.cell = cell
        self.rects: list[tuple[tuple[float, float, float, float], str]] = []
        for b in town.buildings:
            for r in b.obstacles:
                self.rects.append((r, f"building {b.id}"))
        for lt in town.lights:
            for x, y in lt.poles:
                self.rects.append(((x - 0.15, y - 0.15, x + 0.15, y + 0.15), f"traffic_light {lt.id}"))
        for sg in town.signs:
            x, y = sg.position
            self.rects.append(((x - 0.1, y - 0.1, x + 0.1, y + 0.1), f"sign {sg.id}"))
        self.grid: dict[tuple[int, int], list[int]] = {}
        for k, (r, _) in enumerate(self.rects):
            for gx in range(int(math.floor(r[0] / cell)), int(math.floor(r[2] / cell)) + 1):
                for gy in range(int(math.floor(r[1] / cell)), int(math.floor(r[3] / cell)) + 1):
                    self.grid.setdefault((gx, gy), []).append(k)

    def hits(self, corners: np.ndarray) -> list[str]:
        lo, hi = corners.min(axis=0), corners.max(axis=0)
        cand: set[int] = set()
        for gx in range(int(math.floor(lo[0] / self.cell)), int(math.floor(hi[0] / self.cell)) + 1):
            for gy in range(int(math.floor(lo[1] / self.cell)), int(math.floor(hi[1] / self.cell)) + 1):
                cand.update(self.grid.get((gx, gy), ()))
        out = []
        for k in sorted(cand):
            r, name = self.rects[k]
            if r[2] < lo[0] or r[0] > hi[0] or r[3] < lo[1] or r[1] > hi[1]:
                continue
            if polygons_overlap(corners, rect_corners(*r)):
                out.append(name)
        return out


@dataclass
class _Approach:
    lane: int
    min_speed: float = math.inf


@dataclass
class InfractionMonitor:
    """Per-episode state needed to fire events on onset and judge stop-line crossings."""

    town: Town
    ground: GroundMap
    length: float
    width: float
    obstacles: StaticObstacles = field(init=False)
    counters: Counters = field(default_factory=Counters)
    _touching: set[str] = field(default_factory=set)
    _lines: set[str] = field(default_factory=set)
    _off_road: bool = False
    _approach: _Approach | None = None

    def __post_init__(self) -> None:
        self.obstacles = StaticObstacles(self.town)

    def collisions(
        self, x: float, y: float, yaw: float, npcs: list[tuple[float, float, float, float, float]], grow: float = 0.0
    ) -> list[str]:
        """Everything the ego footprint at (x, y, yaw), grown by `grow` metres, overlaps."""
        corners = obb_corners(x, y, yaw, self.length + 2 * grow, self.width + 2 * grow)
        hits = self.obstacles.hits(corners)
        for k, (nx, ny, nyaw, nl, nw) in enumerate(npcs):
            if math.hypot(nx - x, ny - y) < (self.length + nl) / 2 + 1.0:
                if polygons_overlap(corners, obb_corners(nx, ny, nyaw, nl, nw)):
                    hits.append(f"vehicle {k}")
        return hits

    def update(
        self,
        frame: int,
        t: float,
        x: float,
        y: float,
        yaw: float,
        speed: float,
        hits: list[str],
        lane_id: int | None,
        dist: float,
        npcs: list[tuple[float, float, float, float, float]] | None = None,
    ) -> list[Event]:
        """Events of this frame given the new pose and what it collided with."""
        ev: list[Event] = []
        c = self.counters
        c.distance_m += dist
        now = set(hits)
        if self._touching:
            # A car resting against what it hit is still in the same collision.
            now |= self._touching & set(self.collisions(x, y, yaw, npcs or [], grow=0.25))
        for h in sorted(now - self._touching):
            ev.append(Event("collision", h, frame))
            if h.startswith("vehicle"):
                c.collisions_vehicle += 1
            else:
                c.collisions_static += 1
        self._touching = now

        # Lane markings exist only on roads: centre line at lat 0, edge lines near +-3.5.
        lines: set[str] = set()
        rf = self.town.road_frame(x, y)
        if rf is not None:
            road_id, s, lat = rf
            road = self.town.roads[road_id]
            d = road.direction
            corners = obb_corners(x, y, yaw, self.length, self.width)
            rel = corners - np.array(road.start)
            lats = d[0] * rel[:, 1] - d[1] * rel[:, 0]
            along = rel @ d
            inside = (along > 0.0) & (along < road.length)
            if inside.any():
                lats = lats[inside]
                if lats.min() < 0.0 < lats.max():
                    lines.add("center_line")
                if np.abs(lats).max() > EDGE_LINE_LAT:
                    lines.add("edge_line")
        for ln in sorted(lines - self._lines):
            ev.append(Event("lane_invasion", ln, frame))
            c.lane_invasions += 1
        self._lines = lines

        off = not self.ground.is_drivable(x, y)
        if off and not self._off_road:
            ev.append(Event("off_road", "", frame))
            c.off_road += 1
        self._off_road = off

        ev.extend(self._stop_lines(frame, t, x, y, yaw, speed, lane_id))
        return ev

    def _stop_lines(self, frame, t, x, y, yaw, speed, lane_id) -> list[Event]:
        """Judge the crossing of a stop line: the red light or stop sign of that approach."""
        town = self.town
        ev: list[Event] = []
        lane = town.lanes[lane_id] if lane_id is not None else None
        if lane is not None and lane.kind == "road" and (lane.id in town.lights_by_lane or lane.id in town.stop_signs_by_lane):
            if self._approach is None or self._approach.lane != lane.id:
                self._approach = _Approach(lane.id)
            end = lane.points[-1]
            if math.hypot(end[0] - x, end[1] - y) < STOP_ZONE_M:
                self._approach.min_speed = min(self._approach.min_speed, speed)
            return ev
        if (
            lane is not None
            and lane.kind == "connector"
            and self._approach is not None
            and self._approach.lane in lane.predecessors
        ):
            entry = self._approach.lane
            light = town.lights_by_lane.get(entry)
            if light is not None and town.light_state(light, t) == "red":
                ev.append(Event("red_light", f"traffic_light {light.id}", frame))
                self.counters.red_light_runs += 1
            sign = town.stop_signs_by_lane.get(entry)
            if sign is not None and self._approach.min_speed > STOP_SPEED:
                ev.append(Event("stop_sign", f"sign {sign.id}", frame))
                self.counters.stop_sign_runs += 1
        self._approach = None
        return ev
