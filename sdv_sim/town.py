"""The town data model: road network, lane graph, buildings, traffic control.

Everything here is plain data produced by `town_generator.generate_town` and consumed by
rendering, dynamics, the route planner and the instruction generator. Coordinates are
metres in a flat world frame: x east, y north, z up; headings counter-clockwise from +x.
Traffic drives on the right.
"""

from __future__ import annotations

import json
from dataclasses import dataclass, field
from typing import Literal

import numpy as np

LANE_WIDTH = 3.5  # m, one lane per direction
ROAD_HALF_WIDTH = LANE_WIDTH
SIDEWALK_WIDTH = 2.0
NODE_HALF_SIZE = 6.0  # junction / bend box, centre to stop line
LANE_STEP = 0.5  # m between lane centre-line samples

NodeKind = Literal["junction", "bend"]
Turn = Literal["LANE_FOLLOW", "LEFT", "RIGHT", "STRAIGHT"]
Control = Literal["lights", "stop", "none"]


@dataclass(frozen=True)
class Node:
    """A junction (three or four arms) or a bend (two perpendicular arms)."""

    id: int
    x: float
    y: float
    kind: NodeKind
    arms: tuple[tuple[int, int], ...]  # unit grid directions of the roads that leave it
    control: Control = "none"
    light_offset_s: float = 0.0  # phase offset of this junction's light cycle


@dataclass(frozen=True)
class Road:
    """A straight two-way road between the stop lines of two nodes."""

    id: int
    a: int
    b: int
    start: tuple[float, float]  # at node a's box edge, on the road centre line
    end: tuple[float, float]  # at node b's box edge
    speed_limit_kmh: int

    @property
    def direction(self) -> np.ndarray:
        d = np.subtract(self.end, self.start)
        return d / np.linalg.norm(d)

    @property
    def length(self) -> float:
        return float(np.linalg.norm(np.subtract(self.end, self.start)))


@dataclass
class Lane:
    """A directed lane centre line: either along a road or a connector through a node."""

    id: int
    kind: Literal["road", "connector"]
    points: np.ndarray  # (N, 2), every LANE_STEP metres
    road: int | None  # road id for road lanes
    node: int | None  # node id for connectors; for road lanes, the node it ends at
    from_node: int | None  # road lanes: the node it starts at
    turn: Turn  # geometric turn of a connector; LANE_FOLLOW on roads
    speed_limit_kmh: int
    successors: list[int] = field(default_factory=list)
    predecessors: list[int] = field(default_factory=list)

    @property
    def length(self) -> float:
        return float((len(self.points) - 1) * LANE_STEP)

    def headings(self) -> np.ndarray:
        d = np.gradient(self.points, axis=0)
        return np.arctan2(d[:, 1], d[:, 0])


# Building vocabulary (thesis Table 5.3): every building has four attributes.
SIZES = ("small", "big", "tall")
COLORS = ("white", "grey", "red", "brown", "yellow", "blue", "green")
TEXTURES = ("plain", "roofed", "gallery", "concrete", "glassed")
TYPES = ("house", "building", "garage", "gas station")
COLOR_RGB: dict[str, tuple[int, int, int]] = {
    "white": (232, 230, 222),
    "grey": (138, 138, 140),
    "red": (168, 48, 42),
    "brown": (118, 78, 48),
    "yellow": (222, 188, 64),
    "blue": (58, 88, 160),
    "green": (66, 128, 76),
}


@dataclass(frozen=True)
class Building:
    """A building on a lot beside a road; `front` points from the building to its road."""

    id: int
    size: str
    color: str
    texture: str
    type: str
    footprint: tuple[float, float, float, float]  # xmin, ymin, xmax, ymax of the walls
    height: float
    front: tuple[int, int]
    road: int
    driveway: tuple[float, float, float, float] | None = None
    obstacles: tuple[tuple[float, float, float, float], ...] = ()  # solid rects for collision

    @property
    def center(self) -> tuple[float, float]:
        f = self.footprint
        return ((f[0] + f[2]) / 2.0, (f[1] + f[3]) / 2.0)

    @property
    def description(self) -> str:
        """The words a person would use: 'small red roofed house', 'gas station'."""
        if self.type == "gas station":
            return "gas station"
        words = [self.size, self.color]
        if self.texture != "plain":
            words.append(self.texture)
        words.append(self.type)
        return " ".join(words)


@dataclass(frozen=True)
class TrafficLight:
    """The light governing one approach (an incoming road lane) of a junction."""

    id: int
    node: int
    lane: int  # the incoming road lane it governs
    group: int  # 0: approaches along x, 1: along y
    stop_line: tuple[float, float]  # centre of the stop line on the lane
    position: tuple[float, float]  # pole, on the near right-hand sidewalk corner
    facing: tuple[float, float]  # unit vector towards the approaching traffic
    # A second head across the junction, on the far right-hand corner: the near one is
    # behind the driver's camera once the car waits at the line (sdv_bench.light_visibility).
    far_position: tuple[float, float] | None = None

    @property
    def poles(self) -> tuple[tuple[float, float], ...]:
        """Every pole carrying a head of this light (near first)."""
        return (self.position,) if self.far_position is None else (self.position, self.far_position)


@dataclass(frozen=True)
class Sign:
    """A speed-limit or stop sign facing traffic on `lane`."""

    id: int
    kind: Literal["speed_limit", "stop"]
    value: int  # km/h for speed limits, 0 for stop
    lane: int
    position: tuple[float, float]
    facing: tuple[float, float]
    node: int | None = None  # stop signs: the junction they control
    stop_line: tuple[float, float] | None = None


@dataclass(frozen=True)
class LightTiming:
    green_s: float = 10.0
    yellow_s: float = 3.0
    all_red_s: float = 1.5

    @property
    def period_s(self) -> float:
        return 2.0 * (self.green_s + self.yellow_s + self.all_red_s)

    def state(self, group: int, t: float, offset: float) -> str:
        """'green' | 'yellow' | 'red' for a light group at time t."""
        half = self.green_s + self.yellow_s + self.all_red_s
        phase = (t + offset) % self.period_s - group * half
        if 0.0 <= phase < self.green_s:
            return "green"
        if self.green_s <= phase < self.green_s + self.yellow_s:
            return "yellow"
        return "red"


@dataclass
class Town:
    family: str
    seed: int
    nodes: list[Node]
    roads: list[Road]
    lanes: list[Lane]
    buildings: list[Building]
    lights: list[TrafficLight]
    signs: list[Sign]
    bounds: tuple[float, float, float, float]
    default_speed_limit_kmh: int
    light_timing: LightTiming
    spawn_points: list[tuple[int, float]]  # (road lane id, distance along it)

    def __post_init__(self) -> None:
        pts, owners, idx = [], [], []
        for lane in self.lanes:
            pts.append(lane.points)
            owners.append(np.full(len(lane.points), lane.id))
            idx.append(np.arange(len(lane.points)))
        self._lane_pts = np.concatenate(pts)
        self._lane_owner = np.concatenate(owners)
        self._lane_idx = np.concatenate(idx)
        hd = [lane.headings() for lane in self.lanes]
        self._lane_hd = np.concatenate(hd)
        self.lights_by_lane = {l.lane: l for l in self.lights}
        self.stop_signs_by_lane = {s.lane: s for s in self.signs if s.kind == "stop"}

    @property
    def name(self) -> str:
        return f"{self.family}-{self.seed}"

    def lane_pose(self, lane_id: int, s: float) -> tuple[float, float, float]:
        """(x, y, heading) at distance s along a lane."""
        lane = self.lanes[lane_id]
        i = int(np.clip(round(s / LANE_STEP), 0, len(lane.points) - 1))
        return float(lane.points[i, 0]), float(lane.points[i, 1]), float(lane.headings()[i])

    def nearest_lane(
        self, x: float, y: float, heading: float | None = None, max_dist: float = 10.0
    ) -> tuple[int, int, float] | None:
        """Closest lane sample (lane id, sample index, distance), heading-aware when given.

        With a heading, samples pointing more than 60 degrees away are ignored, so a car
        is matched to its own direction's lane and not the oncoming one.
        """
        d = np.hypot(self._lane_pts[:, 0] - x, self._lane_pts[:, 1] - y)
        if heading is not None:
            dh = np.abs((self._lane_hd - heading + np.pi) % (2 * np.pi) - np.pi)
            d = np.where(dh < np.radians(60.0), d, np.inf)
        k = int(np.argmin(d))
        if not np.isfinite(d[k]) or d[k] > max_dist:
            return None
        return int(self._lane_owner[k]), int(self._lane_idx[k]), float(d[k])

    def road_frame(self, x: float, y: float) -> tuple[int, float, float] | None:
        """(road id, distance from road start, signed lateral offset, + = left of a->b).

        None inside node boxes and away from roads; lane markings exist only on roads.
        """
        for road in self.roads:
            d = road.direction
            rel = np.array([x - road.start[0], y - road.start[1]])
            s = float(rel @ d)
            lat = float(d[0] * rel[1] - d[1] * rel[0])
            if 0.0 <= s <= road.length and abs(lat) <= ROAD_HALF_WIDTH + SIDEWALK_WIDTH + 3.0:
                return road.id, s, lat
        return None

    def light_state(self, light: TrafficLight, t: float) -> str:
        return self.light_timing.state(light.group, t, self.nodes[light.node].light_offset_s)

    def to_json(self) -> str:
        """A summary a ROS consumer can rebuild the town from (family + seed) and check."""
        return json.dumps(
            {
                "family": self.family,
                "seed": self.seed,
                "bounds": self.bounds,
                "num_nodes": len(self.nodes),
                "num_roads": len(self.roads),
                "num_lanes": len(self.lanes),
                "junctions": sum(n.kind == "junction" for n in self.nodes),
                "buildings": [
                    {"id": b.id, "description": b.description, "center": b.center, "height": b.height} for b in self.buildings
                ],
                "traffic_lights": len(self.lights),
                "stop_signs": sum(s.kind == "stop" for s in self.signs),
                "speed_limit_signs": sum(s.kind == "speed_limit" for s in self.signs),
            }
        )
