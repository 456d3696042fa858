"""TownEnv as a gymnasium.Env: gymnasium.make builds it, gymnasium's own env checker
passes, and an episode is a pure function of (family, town_seed, seed)."""

from __future__ import annotations

import numpy as np


def test_gymnasium_make_and_the_env_checker():
    import gymnasium
    from gymnasium.utils.env_checker import check_env

    import sdv_sim.gym_env  # noqa: F401 - registers sdv/Town-v0

    env = gymnasium.make("sdv/Town-v0", family="sparse", town_seed=1003, camera_width=64, camera_height=32, max_steps=20)
    try:
        check_env(env.unwrapped, skip_render_check=True)
        obs, info = env.reset(seed=5)
        assert env.observation_space.contains(obs) and obs["rgb"].shape == (32, 64, 3)
        total, steps, done = 0.0, 0, False
        while not done:
            obs, reward, terminated, truncated, info = env.step(np.array([0.0, 0.6, 0.0], np.float32))
            total += reward
            steps += 1
            done = terminated or truncated
        assert steps == 20 and total > 0 and "events" in info
        a, _ = env.reset(seed=5)
        b, _ = env.reset(seed=5)
        assert all(np.array_equal(a[k], b[k]) for k in a)  # deterministic per seed
    finally:
        env.close()
