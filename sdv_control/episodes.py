"""Episode sampling: a start, a destination and the junction decisions between them.

A single-decision episode makes exactly one instructed choice (LEFT, RIGHT or STRAIGHT)
at a junction, sometimes after driving straight through earlier junctions first: those
are the junctions an instruction like "turn left at the gas station" must skip. A
two-decision episode makes two instructed choices, for multi-turn instructions; three to
five decisions at successive junctions make a roaming episode (the benchmark's operator
suite speaks one instruction per junction). The episode is a pure function of (town, seed).
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np

from sdv_sim.commands import LowLevelCommand as C
from sdv_sim.town import Town

from .route_planner import LanePosition, Route, RouteError, RoutePlanner

EXPECTED_SPEED = 6.0  # m/s, average incl. turns and stops, for the 50-600 frame window


@dataclass(frozen=True)
class EpisodeSpec:
    town_family: str
    town_seed: int
    seed: int
    start: LanePosition
    goal: LanePosition
    lanes: tuple[int, ...]
    decisions: tuple[int, ...]  # indices into route.junctions that are instructed
    skipped: int  # junctions driven straight through before the first decision

    def commands(self, route: Route) -> list[C]:
        return [route.junctions[k].command for k in self.decisions]


def sample_episode(
    town: Town,
    seed: int,
    n_decisions: int = 1,
    max_skips: int = 2,
    min_frames: int = 50,
    max_frames: int = 600,
    dt: float = 0.1,
    planner: RoutePlanner | None = None,
    tries: int = 200,
    start: LanePosition | None = None,
) -> tuple[EpisodeSpec, Route]:
    """Sample an episode; with `start`, one that begins there (the car's current place)."""
    if not 1 <= n_decisions <= 5:
        raise ValueError(f"n_decisions must be 1 to 5, got {n_decisions}")
    if n_decisions > 2:
        max_skips = 0  # roaming: a decision at every junction
    planner = planner or RoutePlanner(town)
    rng = np.random.default_rng([0xE915 + n_decisions, town.seed, seed])
    wanted = min(int(rng.choice([0, 1, 2], p=[0.6, 0.3, 0.1])), max_skips)
    for attempt in range(tries):
        # Keep the drawn number of skipped junctions for a while before settling for fewer,
        # so long-road towns still get their share of skip-junction episodes.
        skips = max(wanted - attempt // 40, 0)
        if start is not None:
            lane_id, s = start.lane, start.s
            if town.lanes[lane_id].kind != "road":
                raise RouteError(f"episodes start on a road lane; lane {lane_id} is a junction connector")
        else:
            lane_id, s = town.spawn_points[int(rng.integers(len(town.spawn_points)))]
            s = min(s, max(town.lanes[lane_id].length - 18.0, 0.0))
        lanes, n_junction = [lane_id], 0
        decisions: list[int] = []
        ok = True
        while len(decisions) < n_decisions:
            cur = town.lanes[lanes[-1]]
            options = cur.successors
            node = town.nodes[int(town.lanes[options[0]].node)]  # type: ignore[arg-type]  # a road's successors are connectors
            if node.kind != "junction":
                lanes.append(options[0])  # a bend: no choice
                lanes.append(town.lanes[options[0]].successors[0])
                continue
            must_skip = n_junction < skips and not decisions
            if must_skip:
                straight = [c for c in options if town.lanes[c].turn == "STRAIGHT"]
                if not straight:
                    ok = False
                    break
                choice = straight[0]
            else:
                choice = options[int(rng.integers(len(options)))]
                decisions.append(n_junction)
            lanes.append(choice)
            lanes.append(town.lanes[choice].successors[0])
            n_junction += 1
        if not ok:
            continue
        if len(set(lanes)) != len(lanes):
            continue  # a loop round a block: the shortest route would not be this one
        exit_lane = town.lanes[lanes[-1]]
        if exit_lane.length < 14.0:
            continue
        goal_s = float(rng.uniform(8.0, min(exit_lane.length - 6.0, 30.0)))
        try:
            route = planner.route_along(lanes, LanePosition(lane_id, float(s)), LanePosition(lanes[-1], goal_s))
        except RouteError:
            continue
        est = route.length / EXPECTED_SPEED / dt
        if not (min_frames <= est <= max_frames * 0.7) and start is None:
            continue
        spec = EpisodeSpec(town.family, town.seed, int(seed), route.start, route.goal, tuple(lanes), tuple(decisions), skips)
        return spec, route
    raise RouteError(f"no {n_decisions}-decision episode found in {town.name} for seed {seed}")
