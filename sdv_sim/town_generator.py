"""Procedural towns: a pure function of (family, seed).

A town is a jittered grid of nodes whose edges are thinned at random (never leaving a
dead end or a straight pass-through node), so that the families differ the way CARLA's
Town02 and Town01 do: `dense` is small with many four-way junctions and buildings close
to the road; `sparse` has long roads, mostly T-junctions, few buildings set far back and
driveways that look like roads.
"""

from __future__ import annotations

import math
from dataclasses import dataclass

import numpy as np

from .geometry import line_intersection, quadratic_bezier, rects_overlap, resample_polyline
from .town import (
    COLOR_RGB,
    LANE_STEP,
    LANE_WIDTH,
    NODE_HALF_SIZE,
    ROAD_HALF_WIDTH,
    SIDEWALK_WIDTH,
    Building,
    Control,
    Lane,
    LightTiming,
    Node,
    NodeKind,
    Road,
    Sign,
    Town,
    TrafficLight,
    Turn,
)

DIRS = ((1, 0), (0, 1), (-1, 0), (0, -1))
TURN_THRESHOLD_DEG = 35.0  # as CARLA's planner: below it a connector is STRAIGHT


@dataclass(frozen=True)
class FamilyParams:
    grid_x: tuple[int, int]
    grid_y: tuple[int, int]
    spacing: tuple[float, float]
    remove_fraction: float
    lot_gap: tuple[float, float]
    setback: tuple[float, float]
    lot_skip: float
    driveway_prob: float
    type_weights: dict[str, float]
    speed_limits: tuple[int, ...]
    lights_4way: float
    lights_t: float


FAMILIES: dict[str, FamilyParams] = {
    "dense": FamilyParams(
        grid_x=(4, 4),
        grid_y=(3, 4),
        spacing=(42.0, 56.0),
        remove_fraction=0.10,
        lot_gap=(1.0, 3.5),
        setback=(0.8, 2.5),
        lot_skip=0.06,
        driveway_prob=0.0,
        type_weights={"house": 0.38, "building": 0.42, "garage": 0.14, "gas station": 0.06},
        speed_limits=(30, 30, 30, 40),
        lights_4way=1.0,
        lights_t=0.7,
    ),
    "sparse": FamilyParams(
        grid_x=(4, 5),
        grid_y=(3, 4),
        spacing=(70.0, 105.0),
        remove_fraction=0.32,
        lot_gap=(5.0, 22.0),
        setback=(3.0, 9.0),
        lot_skip=0.4,
        driveway_prob=0.6,
        type_weights={"house": 0.5, "building": 0.18, "garage": 0.22, "gas station": 0.10},
        speed_limits=(30, 40, 40, 50),
        lights_4way=0.6,
        lights_t=0.3,
    ),
}


def _choice(rng: np.random.Generator, seq):
    return seq[int(rng.integers(len(seq)))]


def _thin_edges(nx: int, ny: int, fraction: float, rng: np.random.Generator) -> set[tuple[int, int]]:  # noqa: C901 (over the cap of 15: to split, issue 34)
    """Remove grid edges while keeping the graph connected, every node of degree >= 2
    and no node with only two collinear arms (which would be a junction with no choice)."""
    nid = lambda i, j: j * nx + i  # noqa: E731
    edges = set()
    for j in range(ny):
        for i in range(nx):
            if i + 1 < nx:
                edges.add((nid(i, j), nid(i + 1, j)))
            if j + 1 < ny:
                edges.add((nid(i, j), nid(i, j + 1)))
    target = int(round(fraction * len(edges)))
    order = sorted(edges)
    rng.shuffle(order)

    def ok(es: set[tuple[int, int]]) -> bool:
        adj: dict[int, list[int]] = {k: [] for k in range(nx * ny)}
        for a, b in es:
            adj[a].append(b)
            adj[b].append(a)
        for k, nb in adj.items():
            if len(nb) < 2:
                return False
            if len(nb) == 2:
                (a, b) = nb
                da, db = a - k, b - k
                if da == -db:  # collinear pass-through
                    return False
        seen, stack = {0}, [0]
        while stack:
            for m in adj[stack.pop()]:
                if m not in seen:
                    seen.add(m)
                    stack.append(m)
        return len(seen) == nx * ny

    removed = 0
    for e in order:
        if removed >= target:
            break
        trial = edges - {e}
        if ok(trial):
            edges = trial
            removed += 1
    assert ok(edges)
    return edges


def _turn_of(d_in: np.ndarray, d_out: np.ndarray) -> Turn:
    ang = math.degrees(math.atan2(d_in[0] * d_out[1] - d_in[1] * d_out[0], d_in @ d_out))
    if abs(ang) < TURN_THRESHOLD_DEG:
        return "STRAIGHT"
    return "LEFT" if ang > 0 else "RIGHT"


def generate_town(family: str, seed: int) -> Town:
    """Build the town of a family and seed. Same arguments, same town, bit for bit."""
    if family not in FAMILIES:
        raise ValueError(f"unknown town family {family!r}; choose one of {', '.join(FAMILIES)}")
    if isinstance(seed, bool) or not isinstance(seed, (int, np.integer)) or seed < 0:
        raise ValueError(f"town seed must be a non-negative integer, got {seed!r}")
    p = FAMILIES[family]
    rng = np.random.default_rng([0x5D5, list(FAMILIES).index(family), int(seed)])

    nx = int(rng.integers(p.grid_x[0], p.grid_x[1] + 1))
    ny = int(rng.integers(p.grid_y[0], p.grid_y[1] + 1))
    xs = np.concatenate([[0.0], np.cumsum(rng.uniform(*p.spacing, size=nx - 1))])
    ys = np.concatenate([[0.0], np.cumsum(rng.uniform(*p.spacing, size=ny - 1))])
    xs, ys = np.round(xs, 1), np.round(ys, 1)
    edges = _thin_edges(nx, ny, p.remove_fraction, rng)
    return _build(family, int(seed), p, nx, ny, xs, ys, edges, rng)


def grid_town(
    nx: int, ny: int, spacing: float = 50.0, removed: tuple[tuple[int, int], ...] = (), family: str = "dense", seed: int = 0
) -> Town:
    """A hand-built town: a full nx-by-ny grid of roads minus `removed` edges (node ids
    j * nx + i). Buildings, lights and signs still follow the family's rules."""
    p = FAMILIES[family]
    rng = np.random.default_rng([0x6D5, nx, ny, seed])
    xs = np.arange(nx) * float(spacing)
    ys = np.arange(ny) * float(spacing)
    edges = set()
    for j in range(ny):
        for i in range(nx):
            if i + 1 < nx:
                edges.add((j * nx + i, j * nx + i + 1))
            if j + 1 < ny:
                edges.add((j * nx + i, (j + 1) * nx + i))
    edges -= {tuple(sorted(e)) for e in removed}
    return _build(family, seed, p, nx, ny, xs, ys, edges, rng)


def _build(  # noqa: C901 (over the cap of 15: to split, issue 34)
    family: str,
    seed: int,
    p: FamilyParams,
    nx: int,
    ny: int,
    xs: np.ndarray,
    ys: np.ndarray,
    edges: set[tuple[int, int]],
    rng: np.random.Generator,
) -> Town:

    # --- nodes -------------------------------------------------------------------------
    arms: dict[int, list[tuple[int, int]]] = {k: [] for k in range(nx * ny)}
    for a, b in edges:
        step = (1, 0) if b - a == 1 else (0, 1)
        arms[a].append(step)
        arms[b].append((-step[0], -step[1]))
    nodes: list[Node] = []
    for k in range(nx * ny):
        i, j = k % nx, k // nx
        kind: NodeKind = "junction" if len(arms[k]) >= 3 else "bend"
        control: Control = "none"
        if kind == "junction":
            prob = p.lights_4way if len(arms[k]) == 4 else p.lights_t
            control = "lights" if rng.random() < prob else "stop"
        nodes.append(
            Node(
                k,
                float(xs[i]),
                float(ys[j]),
                kind,
                tuple(sorted(arms[k], key=DIRS.index)),
                control,
                float(rng.uniform(0.0, 30.0)),
            )
        )

    # --- roads ---------------------------------------------------------------------------
    default_limit = p.speed_limits[0]
    roads: list[Road] = []
    for a, b in sorted(edges):
        na, nb = nodes[a], nodes[b]
        ab = np.array([nb.x - na.x, nb.y - na.y])
        ab /= np.linalg.norm(ab)
        start = (na.x + ab[0] * NODE_HALF_SIZE, na.y + ab[1] * NODE_HALF_SIZE)
        end = (nb.x - ab[0] * NODE_HALF_SIZE, nb.y - ab[1] * NODE_HALF_SIZE)
        roads.append(Road(len(roads), a, b, start, end, int(_choice(rng, p.speed_limits))))

    # --- lanes ---------------------------------------------------------------------------
    lanes: list[Lane] = []
    incoming: dict[int, list[int]] = {k: [] for k in range(len(nodes))}
    outgoing: dict[int, list[int]] = {k: [] for k in range(len(nodes))}
    for road in roads:
        d = road.direction
        half = np.array([d[1], -d[0]]) * (LANE_WIDTH / 2.0)
        rs, re_ = np.array(road.start), np.array(road.end)
        for p0, p1, n_from, n_to in ((rs + half, re_ + half, road.a, road.b), (re_ - half, rs - half, road.b, road.a)):
            pts = resample_polyline(np.stack([p0, p1]), LANE_STEP)
            lane = Lane(len(lanes), "road", pts, road.id, n_to, n_from, "LANE_FOLLOW", road.speed_limit_kmh)
            lanes.append(lane)
            incoming[n_to].append(lane.id)
            outgoing[n_from].append(lane.id)
    for node in nodes:
        for lin in incoming[node.id]:
            for lout in outgoing[node.id]:
                la, lb = lanes[lin], lanes[lout]
                if la.road == lb.road:
                    continue  # no U-turns
                p0, p1 = la.points[-1], lb.points[0]
                d_in = la.points[-1] - la.points[-2]
                d_in /= np.linalg.norm(d_in)
                d_out = lb.points[1] - lb.points[0]
                d_out /= np.linalg.norm(d_out)
                turn = _turn_of(d_in, d_out)
                if turn == "STRAIGHT":
                    poly = np.stack([p0, p1])
                else:
                    c = line_intersection(p0, d_in, p1, d_out)
                    poly = quadratic_bezier(p0, c if c is not None else (p0 + p1) / 2, p1, 40)
                pts = resample_polyline(poly, LANE_STEP)
                limit = min(la.speed_limit_kmh, lb.speed_limit_kmh)
                con = Lane(len(lanes), "connector", pts, None, node.id, node.id, turn, limit)
                lanes.append(con)
                la.successors.append(con.id)
                con.predecessors.append(la.id)
                con.successors.append(lb.id)
                lb.predecessors.append(con.id)

    # --- traffic control -------------------------------------------------------------------
    lights: list[TrafficLight] = []
    signs: list[Sign] = []
    for node in nodes:
        if node.kind != "junction":
            continue
        approaches = incoming[node.id]
        # A T-junction with stop control stops only its stem (the arm with no opposite).
        stem_dirs = [d for d in node.arms if (-d[0], -d[1]) not in node.arms]
        for lid in approaches:
            lane = lanes[lid]
            d = lane.points[-1] - lane.points[-2]
            d /= np.linalg.norm(d)
            r = np.array([d[1], -d[0]])
            stop = lane.points[-1]
            pole = stop + r * (LANE_WIDTH / 2.0 + SIDEWALK_WIDTH / 2.0 + 0.3) - d * 0.5
            arm_dir = (int(round(-d[0])), int(round(-d[1])))
            if node.control == "lights":
                group = 0 if abs(d[0]) > 0.5 else 1
                # Far side: just past the junction box on the road ahead's right sidewalk, or
                # where nothing goes on (the stem of a T), on the far sidewalk of the cross road.
                ahead = (int(round(d[0])), int(round(d[1])))
                across = (
                    2.0 * NODE_HALF_SIZE + 0.5 if ahead in node.arms else NODE_HALF_SIZE + ROAD_HALF_WIDTH + SIDEWALK_WIDTH / 2.0
                )
                far = stop + r * (LANE_WIDTH / 2.0 + SIDEWALK_WIDTH / 2.0 + 0.3) + d * across
                lights.append(
                    TrafficLight(
                        len(lights), node.id, lid, group, tuple(stop), tuple(pole), (-d[0], -d[1]), (float(far[0]), float(far[1]))
                    )
                )
            elif node.control == "stop" and (len(node.arms) == 4 or arm_dir in stem_dirs):
                signs.append(Sign(len(signs), "stop", 0, lid, tuple(pole), (-d[0], -d[1]), node.id, tuple(stop)))
    for lane in lanes:
        if lane.kind != "road" or lane.length < 20.0:
            continue
        if lane.speed_limit_kmh != default_limit or rng.random() < 0.4:
            d = lane.points[1] - lane.points[0]
            d /= np.linalg.norm(d)
            r = np.array([d[1], -d[0]])
            pos = lane.points[0] + d * 5.0 + r * (LANE_WIDTH / 2.0 + SIDEWALK_WIDTH / 2.0 + 0.3)
            signs.append(Sign(len(signs), "speed_limit", lane.speed_limit_kmh, lane.id, tuple(pos), (-d[0], -d[1])))

    # --- buildings -------------------------------------------------------------------------
    buildings = _place_buildings(p, roads, nodes, rng)

    margin = 45.0 if family == "sparse" else 35.0
    bounds = (float(xs[0] - margin), float(ys[0] - margin), float(xs[-1] + margin), float(ys[-1] + margin))
    spawn_points = []
    for lane in lanes:
        if lane.kind == "road":
            for at in np.arange(4.0, lane.length - 12.0, 10.0):
                spawn_points.append((lane.id, float(at)))
    return Town(
        family, int(seed), nodes, roads, lanes, buildings, lights, signs, bounds, default_limit, LightTiming(), spawn_points
    )


def building_spec(btype: str, rng: np.random.Generator) -> tuple[str, str, str, float, float, float]:
    """(size, color, texture, width along road, depth, wall height) for one building type."""
    if btype == "house":
        size, texture = "small", _choice(rng, ("roofed", "roofed", "gallery", "plain"))
        color = _choice(rng, ("white", "red", "grey", "yellow", "blue", "green", "brown"))
        return size, color, texture, rng.uniform(7, 9.5), rng.uniform(7, 9), rng.uniform(3.6, 4.6)
    if btype == "building":
        size = _choice(rng, ("big", "big", "tall"))
        texture = _choice(rng, ("concrete", "glassed", "plain"))
        color = _choice(rng, ("grey", "white", "brown", "red", "blue"))
        if size == "tall":
            return size, color, texture, rng.uniform(10, 13), rng.uniform(10, 13), rng.uniform(20, 30)
        return size, color, texture, rng.uniform(14, 19), rng.uniform(11, 15), rng.uniform(8, 12)
    if btype == "garage":
        color = _choice(rng, ("white", "grey", "red", "blue"))
        return "small", color, "plain", rng.uniform(5, 6.5), rng.uniform(6, 7.5), 3.0
    color = _choice(rng, ("red", "blue", "green", "yellow"))
    return "big", color, "plain", 16.0, 14.0, 4.5


def _place_buildings(p: FamilyParams, roads: list[Road], nodes: list[Node], rng: np.random.Generator) -> list[Building]:
    corridors = []  # road + sidewalk rects that nothing may stand on
    reach = ROAD_HALF_WIDTH + SIDEWALK_WIDTH
    for road in roads:
        xs = (road.start[0], road.end[0])
        ys = (road.start[1], road.end[1])
        corridors.append((min(xs) - reach, min(ys) - reach, max(xs) + reach, max(ys) + reach))
    for node in nodes:
        h = NODE_HALF_SIZE + SIDEWALK_WIDTH
        corridors.append((node.x - h, node.y - h, node.x + h, node.y + h))
    types = list(p.type_weights)
    weights = np.array([p.type_weights[t] for t in types])
    weights /= weights.sum()
    placed: list[Building] = []
    gas_count = 0
    for road in roads:
        d = road.direction
        for side in (1, -1):  # left, right of a->b
            n = np.array([-d[1], d[0]]) * side  # outward normal from the road
            s = float(rng.uniform(0.0, 3.0))
            while True:
                btype = str(rng.choice(types, p=weights))
                if btype == "gas station" and gas_count >= 2:
                    btype = "house"
                size, color, texture, w, depth, h = building_spec(btype, rng)
                if s + w > road.length:
                    break
                setback = float(rng.uniform(*p.setback))
                porch = 2.4 if texture == "gallery" else 0.0  # colonnade in front of the walls
                near = reach + setback + porch
                c_along = np.array(road.start) + d * (s + w / 2.0)
                c = c_along + n * (near + depth / 2.0)
                half = np.abs(d) * w / 2.0 + np.abs(n) * depth / 2.0
                fp = (float(c[0] - half[0]), float(c[1] - half[1]), float(c[0] + half[0]), float(c[1] + half[1]))
                lot = fp
                if porch:
                    lo = np.minimum(c - half, c - half - n * porch)
                    hi = np.maximum(c + half, c + half - n * porch)
                    lot = (float(lo[0]), float(lo[1]), float(hi[0]), float(hi[1]))
                skip = rng.random() < p.lot_skip
                ok = (
                    not skip
                    and not any(rects_overlap(lot, cr) for cr in corridors)
                    and not any(rects_overlap(lot, b.obstacles[0] if b.obstacles else b.footprint, margin=1.0) for b in placed)
                    and not any(rects_overlap(lot, b.footprint, margin=1.0) for b in placed)
                )
                if ok:
                    front = (int(round(-n[0])), int(round(-n[1])))
                    driveway = None
                    obstacles: tuple = (lot,) if porch else (fp,)
                    if btype == "gas station":
                        obstacles = _gas_station_obstacles(fp, front)
                        gas_count += 1
                    elif btype in ("house", "garage") and rng.random() < p.driveway_prob:
                        # From the road edge across the sidewalk to the front wall.
                        a0 = np.array(road.start) + d * (s + w / 2.0)
                        e0 = a0 + n * ROAD_HALF_WIDTH
                        e1 = a0 + n * near
                        half_w = 1.5
                        lo = np.minimum(e0, e1) - np.abs(d) * half_w
                        hi = np.maximum(e0, e1) + np.abs(d) * half_w
                        driveway = (float(lo[0]), float(lo[1]), float(hi[0]), float(hi[1]))
                    placed.append(
                        Building(len(placed), size, color, texture, btype, fp, float(h), front, road.id, driveway, obstacles)
                    )
                s += w + float(rng.uniform(*p.lot_gap))
    assert all(c in COLOR_RGB for c in (b.color for b in placed))
    return placed


def _gas_station_obstacles(fp, front) -> tuple[tuple[float, float, float, float], ...]:
    """A gas station lot is open under its canopy: only pillars, pumps and the shop are solid."""
    from .building_layout import gas_station_parts

    return tuple(r for r, solid in gas_station_parts(fp, front) if solid)
