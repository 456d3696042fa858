"""Drive one episode with the expert in-process (no ROS): for the benchmark, the demo
and tests. The node graph does the same through topics."""

from __future__ import annotations

import time
from collections import Counter
from collections.abc import Callable
from dataclasses import dataclass, field

import numpy as np

from sdv_sim.infractions import Counters
from sdv_sim.sim_env import EpisodeConfig, Observation, TownEnv

from .episodes import EpisodeSpec
from .expert import Expert, ExpertOutput, WorldView
from .noise import SteeringNoise
from .route_planner import Route


def world_view(obs: Observation) -> WorldView:
    tl, ss = obs.traffic_light, obs.stop_sign
    return WorldView(
        obs.time,
        obs.x,
        obs.y,
        obs.yaw,
        obs.speed,
        tl.state if tl else None,
        tl.distance_m if tl else None,
        ss.id if ss else None,
        ss.distance_m if ss else None,
        tuple(obs.npcs),
    )


@dataclass
class EpisodeResult:
    completed: bool
    frames: int
    counters: Counters
    lateral_errors: list[float] = field(default_factory=list)
    commands: Counter = field(default_factory=Counter)
    control_ms: list[float] = field(default_factory=list)
    trajectory: list[tuple[float, float]] = field(default_factory=list)
    events: list = field(default_factory=list)
    noisy: bool = False


def run_expert_episode(
    env: TownEnv,
    spec: EpisodeSpec,
    route: Route,
    *,
    weather: str = "clear_noon",
    npc_count: int = 0,
    behaviour: str = "normal",
    noise: bool = False,
    max_frames: int = 600,
    on_frame: Callable[[Observation, ExpertOutput], None] | None = None,
) -> EpisodeResult:
    obs, _ = env.reset(
        options=EpisodeConfig(spec.town_family, spec.town_seed, spec.seed, weather, npc_count, (spec.start.lane, spec.start.s))
    )
    rng = np.random.default_rng([0x401, spec.town_seed, spec.seed])
    expert = Expert(env.current_town, route, behaviour, SteeringNoise(rng, enabled=noise), env.config.dt, env.config.vehicle)
    res = EpisodeResult(False, 0, obs.counters, noisy=noise)
    for _ in range(max_frames):
        t0 = time.perf_counter()
        out = expert.step(world_view(obs))
        res.control_ms.append((time.perf_counter() - t0) * 1e3)
        res.lateral_errors.append(abs(out.lateral_error_m))
        res.commands[out.command] += 1
        res.trajectory.append((obs.x, obs.y))
        if on_frame:
            on_frame(obs, out)
        if out.done:
            res.completed = True
            break
        obs, *_ = env.step(*out.executed)
        res.events += obs.events
        res.frames += 1
    res.counters = obs.counters
    return res
