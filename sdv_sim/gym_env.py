"""`TownEnv` as a `gymnasium.Env`, so reinforcement-learning users drive it with the tools
they already have:

    import gymnasium, sdv_sim.gym_env
    env = gymnasium.make("sdv/Town-v0", family="dense", town_seed=1100)
    obs, info = env.reset(seed=3)
    obs, reward, terminated, truncated, info = env.step(env.action_space.sample())

Action: Box([-1, 0, 0], [1, 1, 1]) = (steer, throttle, brake), as on vehicle/control.
Observation: a Dict of the camera (`rgb` HxWx3 uint8, `depth` HxW float32 metres,
`semantic` HxW uint8 class ids, sdv_sim.semantics) and the car's state (`speed` m/s,
`yaw_rate` rad/s, `accel` [longitudinal, lateral] m/s^2, `wheel_angle` rad), all from the
same frame. Reward: the metres driven this frame (TownEnv's), minus 10 for each collision,
1 for each red-light or stop-sign run and 0.5 for each lane invasion or departure from the
road. An episode terminates on a collision and is truncated after `max_steps` frames.
`info` carries the frame's events and the privileged pose (`x`, `y`, `yaw`, `lane_id`).
The episode seed is the `seed` given to reset (default: the next of a seeded sequence),
so an episode is a pure function of (family, town_seed, seed), as everywhere in sdv.
"""

from __future__ import annotations

import gymnasium as gym
import numpy as np
from gymnasium import spaces

from .camera import CameraConfig
from .semantics import NUM_CLASSES
from .sim_env import EpisodeConfig, SimConfig, TownEnv

ENV_ID = "sdv/Town-v0"
PENALTY = {"collision": 10.0, "red_light": 1.0, "stop_sign": 1.0, "lane_invasion": 0.5, "off_road": 0.5}
MAX_DEPTH_M = 1000.0


class TownGymEnv(gym.Env):
    metadata = {"render_modes": ["rgb_array"], "render_fps": 10}

    def __init__(
        self,
        family: str = "dense",
        town_seed: int = 1100,
        weather: str = "clear_noon",
        npc_count: int = 0,
        camera_width: int = 200,
        camera_height: int = 88,
        max_steps: int = 1000,
        render_mode: str | None = None,
    ):
        if render_mode not in (None, "rgb_array"):
            raise ValueError(f"render_mode {render_mode!r}: only 'rgb_array' (or None) is offered")
        self.render_mode = render_mode
        self.episode = EpisodeConfig(family, int(town_seed), 0, weather, int(npc_count))
        self.episode.validate()
        self.max_steps = int(max_steps)
        self.sim = TownEnv(SimConfig(camera=CameraConfig(width=int(camera_width), height=int(camera_height))))
        h, w = int(camera_height), int(camera_width)
        self.action_space = spaces.Box(
            low=np.array([-1.0, 0.0, 0.0], np.float32), high=np.array([1.0, 1.0, 1.0], np.float32), dtype=np.float32
        )
        self.spaces = spaces.Dict(
            {
                "rgb": spaces.Box(0, 255, (h, w, 3), np.uint8),
                "depth": spaces.Box(0.0, MAX_DEPTH_M, (h, w), np.float32),
                "semantic": spaces.Box(0, NUM_CLASSES - 1, (h, w), np.uint8),
                "speed": spaces.Box(-60.0, 60.0, (1,), np.float32),
                "yaw_rate": spaces.Box(-10.0, 10.0, (1,), np.float32),
                "accel": spaces.Box(-100.0, 100.0, (2,), np.float32),
                "wheel_angle": spaces.Box(-1.0, 1.0, (1,), np.float32),
            }
        )
        self.observation_space = self.spaces
        self._steps = 0
        self._last_rgb: np.ndarray | None = None

    def _obs(self, o) -> dict:
        self._last_rgb = o.rgb
        box = self.spaces.spaces

        def clip(name: str, value) -> np.ndarray:
            b = box[name]
            assert isinstance(b, spaces.Box)
            return np.clip(np.asarray(value, np.float32).reshape(b.shape), b.low, b.high).astype(b.dtype)

        return {
            "rgb": np.ascontiguousarray(o.rgb, dtype=np.uint8),
            "depth": clip("depth", o.depth),
            "semantic": np.ascontiguousarray(o.semantic, dtype=np.uint8),
            "speed": clip("speed", [o.speed]),
            "yaw_rate": clip("yaw_rate", [o.yaw_rate]),
            "accel": clip("accel", [o.accel_long, o.accel_lat]),
            "wheel_angle": clip("wheel_angle", [o.wheel_angle]),
        }

    @staticmethod
    def _info(o) -> dict:
        return {
            "x": o.x,
            "y": o.y,
            "yaw": o.yaw,
            "lane_id": o.lane_id,
            "frame": o.frame,
            "events": [(e.kind, e.detail) for e in o.events],
        }

    def reset(self, *, seed: int | None = None, options: dict | None = None):
        super().reset(seed=seed)
        episode_seed = int(seed) if seed is not None else int(self.np_random.integers(0, 2**31 - 1))
        ep = EpisodeConfig(**({**vars(self.episode), "episode_seed": episode_seed} | dict(options or {})))
        o, info = self.sim.reset(options=ep)
        self._steps = 0
        return self._obs(o), self._info(o) | {"town": info["town"], "episode_seed": episode_seed}

    def step(self, action):
        steer, throttle, brake = (float(v) for v in np.asarray(action, np.float32).reshape(3))
        o, dist, _, _, _ = self.sim.step(steer, throttle, brake)
        self._steps += 1
        reward = float(dist) - sum(PENALTY.get(e.kind, 0.0) for e in o.events)
        terminated = any(e.kind == "collision" for e in o.events)
        truncated = self._steps >= self.max_steps
        return self._obs(o), reward, terminated, truncated, self._info(o)

    def render(self):
        return None if self.render_mode is None else self._last_rgb

    def close(self) -> None:
        self.sim.close()


def register() -> None:
    """Register ENV_ID with gymnasium (done on import; idempotent)."""
    if ENV_ID not in gym.registry:
        gym.register(id=ENV_ID, entry_point="sdv_sim.gym_env:TownGymEnv")


register()
