"""NPC traffic: cars that follow the lane graph, keep their distance, obey lights and
stop signs, and take turns through junctions.

Each NPC is a point moving along lane centre lines with the Intelligent Driver Model
(IDM) for its speed. Its leader is whatever vehicle (NPC or ego) stands on its path
within a lane width; stop lines act as standing leaders when the light is red, when a
stop sign has not been served yet, or when a conflicting connector of the junction is
occupied or reserved. Reservations are claimed one NPC at a time, in a fixed order, so
two NPCs never enter conflicting paths together and the result is deterministic.
"""

from __future__ import annotations

import math
from dataclasses import dataclass, field

import numpy as np

from .town import LANE_STEP, Town

NPC_LENGTH = 4.4
NPC_WIDTH = 1.8
LOOKAHEAD_M = 45.0
TURN_SPEED = 6.0


@dataclass
class Npc:
    id: int
    lane: int
    s: float
    speed: float
    speed_factor: float
    color: tuple[int, int, int]
    plan: list[int] = field(default_factory=list)
    sign_served: int | None = None  # stop-sign lane already served
    stopped_time: float = 0.0
    reserved: int | None = None  # connector id reserved next
    x: float = 0.0
    y: float = 0.0
    yaw: float = 0.0


def connector_conflicts(town: Town) -> dict[int, set[int]]:
    """For every connector, the connectors of the same node whose paths cross or merge."""
    by_node: dict[int, list[int]] = {}
    for lane in town.lanes:
        if lane.kind == "connector" and lane.node is not None:
            by_node.setdefault(lane.node, []).append(lane.id)
    out: dict[int, set[int]] = {}
    for ids in by_node.values():
        for a in ids:
            out[a] = set()
            la = town.lanes[a]
            for b in ids:
                if a == b:
                    continue
                lb = town.lanes[b]
                if la.predecessors == lb.predecessors:
                    continue  # same entry: they diverge; car following handles the leader
                d = np.hypot(la.points[:, None, 0] - lb.points[None, :, 0], la.points[:, None, 1] - lb.points[None, :, 1])
                if d.min() < 2.6:
                    out[a].add(b)
    return out


class Traffic:
    """The NPC population of one episode."""

    def __init__(self, town: Town, count: int, rng: np.random.Generator, avoid: tuple[float, float] | None = None):
        self.town = town
        self.rng = rng
        self.conflicts = connector_conflicts(town)
        self.npcs: list[Npc] = []
        spots = list(town.spawn_points)
        order = rng.permutation(len(spots))
        taken: list[tuple[float, float]] = [avoid] if avoid else []
        palette = [(200, 30, 30), (30, 60, 160), (230, 230, 230), (30, 30, 30), (120, 120, 125), (200, 170, 40), (40, 120, 60)]
        for k in order:
            if len(self.npcs) >= count:
                break
            lane, s = spots[int(k)]
            x, y, yaw = town.lane_pose(lane, s)
            if any(math.hypot(x - a, y - b) < 18.0 for a, b in taken):
                continue
            taken.append((x, y))
            npc = Npc(len(self.npcs), lane, s, 0.0, float(rng.uniform(0.75, 0.95)), palette[int(rng.integers(len(palette)))])
            self._extend_plan(npc)
            self._update_pose(npc)
            self.npcs.append(npc)

    # ------------------------------------------------------------------------------
    def _extend_plan(self, npc: Npc) -> None:
        last = npc.plan[-1] if npc.plan else npc.lane
        while len(npc.plan) < 4:
            succ = self.town.lanes[last].successors
            last = succ[int(self.rng.integers(len(succ)))]
            npc.plan.append(last)

    def _update_pose(self, npc: Npc) -> None:
        lane = self.town.lanes[npc.lane]
        f = npc.s / LANE_STEP
        i = int(min(max(math.floor(f), 0), len(lane.points) - 2))
        t = min(max(f - i, 0.0), 1.0)
        p = lane.points[i] * (1 - t) + lane.points[i + 1] * t
        d = lane.points[i + 1] - lane.points[i]
        npc.x, npc.y, npc.yaw = float(p[0]), float(p[1]), math.atan2(d[1], d[0])

    def footprints(self) -> list[tuple[float, float, float, float, float]]:
        return [(n.x, n.y, n.yaw, NPC_LENGTH, NPC_WIDTH) for n in self.npcs]

    def _path(self, npc: Npc) -> tuple[np.ndarray, np.ndarray, list[tuple[int, float]]]:
        """Points ahead (K, 2), their path distance, and (lane id, distance at lane start)."""
        pts, dist, starts = [], [], []
        lane = self.town.lanes[npc.lane]
        i0 = int(npc.s / LANE_STEP)
        seg = lane.points[i0:]
        base = -(npc.s - i0 * LANE_STEP)
        starts.append((lane.id, -npc.s))
        pts.append(seg)
        dist.append(base + LANE_STEP * np.arange(len(seg)))
        acc = lane.length - npc.s
        for lid in npc.plan:
            if acc > LOOKAHEAD_M:
                break
            ln = self.town.lanes[lid]
            starts.append((lid, acc))
            pts.append(ln.points[1:])
            dist.append(acc + LANE_STEP * np.arange(1, len(ln.points)))
            acc += ln.length
        return np.concatenate(pts), np.concatenate(dist), starts

    def step(self, dt: float, t: float, ego: tuple[float, float, float, float, float] | None, ego_lane: int | None) -> None:  # noqa: C901 (over the cap of 15: to split, issue 34)
        """Advance every NPC by dt; `ego` is (x, y, yaw, length, width)."""
        town = self.town
        occupied: set[int] = set()
        for n in self.npcs:
            if town.lanes[n.lane].kind == "connector":
                occupied.add(n.lane)
            if n.reserved is not None:
                occupied.add(n.reserved)
        if ego_lane is not None and town.lanes[ego_lane].kind == "connector":
            occupied.add(ego_lane)
        centres = [(n.x, n.y, NPC_LENGTH) for n in self.npcs]
        if ego is not None:
            centres.append((ego[0], ego[1], ego[3]))
        cen = np.array(centres, dtype=float).reshape(-1, 3)

        accels = []
        for k, n in enumerate(self.npcs):
            pts, dist, starts = self._path(n)
            lane = town.lanes[n.lane]
            v0 = lane.speed_limit_kmh / 3.6 * n.speed_factor
            gap = math.inf
            # Vehicles on the path ahead.
            others = np.delete(cen, k, axis=0) if len(cen) else cen
            if len(others):
                d = np.hypot(others[:, None, 0] - pts[None, :, 0], others[:, None, 1] - pts[None, :, 1])
                hit = d < 1.7
                for m in np.nonzero(hit.any(axis=1))[0]:
                    j = int(np.argmax(hit[m]))
                    if dist[j] > 0.0:
                        gap = min(gap, dist[j] - (NPC_LENGTH + others[m, 2]) / 2.0)
            # Junction rules at the next connector on the path.
            for idx, (lid, at) in enumerate(starts):
                ln = town.lanes[lid]
                if ln.kind != "connector" or idx == 0:
                    continue
                if ln.turn != "STRAIGHT":
                    # Slow to turning speed before the connector.
                    if at > 0:
                        v0 = min(v0, math.sqrt(TURN_SPEED**2 + 2 * 2.0 * max(at - 2.0, 0.0)))
                if at > 40.0:
                    break
                entry = ln.predecessors[0]
                must_stop = False
                light = town.lights_by_lane.get(entry)
                if light is not None:
                    state = town.light_state(light, t)
                    if state == "red" or (state == "yellow" and at > n.speed**2 / (2 * 3.0) + 1.0):
                        must_stop = True
                sign = town.stop_signs_by_lane.get(entry)
                if sign is not None and n.sign_served != entry:
                    must_stop = True
                    if at < 4.5 and n.speed < 0.1:
                        n.stopped_time += dt
                        if n.stopped_time >= 1.0:
                            n.sign_served = entry
                            n.stopped_time = 0.0
                if not must_stop and n.reserved != lid:
                    commit = max(3.0, n.speed**2 / (2 * 4.0) + 1.0)
                    clear = not (self.conflicts.get(lid, set()) & occupied)
                    if not clear:
                        must_stop = True
                    elif at <= commit:
                        n.reserved = lid
                        occupied.add(lid)
                if must_stop and n.reserved != lid:
                    # IDM keeps s0 = 2.5 m to a standing leader; this puts the front
                    # bumper about 1 m before the stop line.
                    gap = min(gap, at - NPC_LENGTH / 2.0 + 1.5)
                break
            if town.lanes[n.lane].kind == "connector" and lane.turn != "STRAIGHT":
                v0 = min(v0, TURN_SPEED)
            accels.append(_idm(n.speed, v0, gap))

        for n, a in zip(self.npcs, accels, strict=False):
            n.speed = max(0.0, n.speed + a * dt)
            n.s += n.speed * dt
            while n.s > town.lanes[n.lane].length:
                n.s -= town.lanes[n.lane].length
                n.lane = n.plan.pop(0)
                if n.reserved == n.lane:
                    n.reserved = None
                if town.lanes[n.lane].kind == "road":
                    n.sign_served = None
                self._extend_plan(n)
            self._update_pose(n)


def _idm(v: float, v0: float, gap: float, a_max: float = 2.0, b: float = 3.0, s0: float = 2.5, headway: float = 1.4) -> float:
    """Intelligent Driver Model acceleration, with a hard-braking floor of 8 m/s^2."""
    v0 = max(v0, 0.1)
    free = 1.0 - (v / v0) ** 4
    if not math.isfinite(gap):
        return max(-8.0, a_max * free)
    s_star = s0 + v * headway + v * v / (2.0 * math.sqrt(a_max * b))
    a = a_max * (free - (s_star / max(gap, 0.1)) ** 2)
    return max(-8.0, a)
