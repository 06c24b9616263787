"""The lazily started asynchronous vector env of ``sbr_metaworld`` (no MetaWorld needed: CartPole)."""

from __future__ import annotations

from functools import partial

import gymnasium as gym
import numpy as np

from lerobot_sbr.sim.metaworld_env import LazyAsyncVectorEnv


def test_workers_start_on_first_reset_and_stop_on_close():
    env = LazyAsyncVectorEnv([partial(gym.make, "CartPole-v1") for _ in range(2)])
    assert env._env is None and env.num_envs == 2 and env.unwrapped is env
    assert env.single_action_space == gym.make("CartPole-v1").action_space
    try:
        obs, _ = env.reset(seed=0)
        assert env._env is not None and obs.shape == (2, 4)
        obs, reward, terminated, truncated, _ = env.step(np.zeros(2, dtype=np.int64))
        assert obs.shape == (2, 4) and reward.shape == (2,)
        assert len(env.get_attr("spec")) == 2
    finally:
        env.close()
    assert env._env is None
    env.close()  # twice is fine
