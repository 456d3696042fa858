"""Words for an episode: the route's decisions, landmarks seen from the driver's seat,
and the generator. Needs a rendering `TownEnv` for visibility (ground truth)."""

from __future__ import annotations

import math

import numpy as np

from sdv_language.generator import DecisionContext, Instruction, InstructionGenerator
from sdv_language.landmarks import VIEW_DISTANCE_M, Seen, choose_landmark
from sdv_sim.commands import LowLevelCommand as C
from sdv_sim.sim_env import TownEnv

from .episodes import EpisodeSpec
from .route_planner import Route, turns_offered


def viewpoint(route: Route, distance_m: float) -> tuple[float, float, float]:
    """Pose on the route at a distance from its start (clamped to the route)."""
    cum = route.cumulative()
    d = float(np.clip(distance_m, 0.0, cum[-1]))
    wp = route.waypoints
    x, y = np.interp(d, cum, wp[:, 0]), np.interp(d, cum, wp[:, 1])
    k = int(np.clip(np.searchsorted(cum, d), 1, len(wp) - 1))
    yaw = math.atan2(wp[k, 1] - wp[k - 1, 1], wp[k, 0] - wp[k - 1, 0])
    return float(x), float(y), yaw


def seen_from(env: TownEnv, route: Route, junction_distance: float) -> list[Seen]:
    x, y, yaw = viewpoint(route, junction_distance - VIEW_DISTANCE_M)
    obs = env.peek(x, y, yaw)
    out = []
    for v in obs.visible_buildings:
        b = env.current_town.buildings[v.id]
        out.append(Seen(v.id, v.description, v.pixels, v.distance_m, b.center, b.footprint))
    return out


def _side_options(env: TownEnv, route: Route, j: int) -> set[C]:
    return {C[t] for t in turns_offered(env.current_town, route, j)}


def decision_contexts(env: TownEnv, route: Route, spec: EpisodeSpec) -> list[DecisionContext]:
    town = env.current_town
    out = []
    prev = -1
    for j in spec.decisions:
        jn = route.junctions[j]
        cmd = jn.command
        side = None
        if cmd in (C.LEFT, C.RIGHT):
            side = sum(cmd in _side_options(env, route, i) for i in range(prev + 1, j + 1))
        at = seen_from(env, route, jn.distance_m)
        before = [seen_from(env, route, route.junctions[i].distance_m) for i in range(prev + 1, j)]
        node = town.nodes[jn.node]
        lm, _ = choose_landmark(at, before, (node.x, node.y))
        out.append(
            DecisionContext(
                cmd, j, j - prev, side, node.control == "lights", lm.description if lm else None, lm.id if lm else None
            )
        )
        prev = j
    return out


def instruct(
    env: TownEnv, route: Route, spec: EpisodeSpec, generator: InstructionGenerator, rng: np.random.Generator
) -> Instruction:
    """The instruction for an episode; `env` must have been reset in the episode's town."""
    if env.town is None or (env.town.family, env.town.seed) != (spec.town_family, spec.town_seed):
        raise ValueError("reset the env in the episode's town first")
    return generator.generate(decision_contexts(env, route, spec), rng)
