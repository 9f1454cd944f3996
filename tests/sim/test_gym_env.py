"""linkvla/Drive-v0 passes Gymnasium's own checker, is reached through the registry, and pays out its DS."""

import gymnasium as gym
import numpy as np
from gymnasium.utils.env_checker import check_env
from linkvla.sim.gym_env import ENV_ID, DriveEnv


def test_the_environment_passes_gymnasiums_env_checker():
    check_env(DriveEnv(scale=0.25), skip_render_check=True)


def test_gym_make_finds_it_by_module_and_id():
    env = gym.make(f"linkvla.sim.gym_env:{ENV_ID}", scale=0.25, route_length=60.0)
    obs, info = env.reset(seed=1)
    assert obs["image"].shape == (128, 256, 3) and info["route_completion"] == 0.0
    env.close()


def test_the_rewards_of_an_episode_sum_to_its_driving_score():
    env = DriveEnv(scale=0.25, route_length=60.0)
    env.reset(seed=3)
    total, done, info = 0.0, False, {}
    while not done:  # full throttle straight on: off the road or into something, never a clean route
        _, r, term, trunc, info = env.step(np.array([0.0, 0.6, 0.0], np.float32))
        total, done = total + r, term or trunc
    assert abs(total - info["driving_score"]) < 1e-9 and 0.0 <= info["driving_score"] <= 100.0
