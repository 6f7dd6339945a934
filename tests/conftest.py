"""Shared fixtures: small environments and fast agent settings for unit tests."""

from __future__ import annotations

import gymnasium as gym
import numpy as np
import pytest


class NaNObsAfter(gym.Wrapper):
    """Returns a NaN observation from step ``k`` on (bad-input tests)."""

    def __init__(self, env: gym.Env, k: int):
        super().__init__(env)
        self.k, self.t = k, 0

    def reset(self, **kw):  # type: ignore[no-untyped-def]
        self.t = 0
        return self.env.reset(**kw)

    def step(self, a):  # type: ignore[no-untyped-def]
        o, r, te, tr, i = self.env.step(a)
        self.t += 1
        if self.t >= self.k:
            o = np.full_like(o, np.nan)
        return o, r, te, tr, i


class NaNRewardAfter(gym.Wrapper):
    """Returns a NaN reward after ``k`` steps in total, which poisons the critic loss."""

    def __init__(self, env: gym.Env, k: int):
        super().__init__(env)
        self.k, self.t = k, 0

    def step(self, a):  # type: ignore[no-untyped-def]
        o, r, te, tr, i = self.env.step(a)
        self.t += 1
        return o, (float("nan") if self.t >= self.k else r), te, tr, i


@pytest.fixture
def pendulum() -> gym.Env:
    env = gym.make("InvertedPendulum-v5")
    yield env
    env.close()


# Small networks: the unit tests check behaviour, not learning.
SMALL = {
    "ddpg": {"actor_hidden": [32, 32], "critic_hidden": [32, 32]},
    "td3": {"actor_hidden": [32, 32], "critic_hidden": [32, 32], "batch_size": 32},
    "sac": {"actor_hidden": [32, 32], "critic_hidden": [32, 32], "batch_size": 32},
    "survival": {"hidden": [16, 16]},
}
