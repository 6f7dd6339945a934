"""Shared fixtures: small environments and fast agent settings for unit tests."""

from __future__ import annotations

import atexit
import os
import shutil
import tempfile

import gymnasium as gym
import numpy as np
import pytest

# The suite compiles the same functions in many processes (the learning tests' seeds, the grid
# workers, the TORCS runs): one JAX compilation cache for this session, inherited by every child
# process, compiles each once. A fresh directory per session, so no run depends on another's;
# the executables are the ones XLA would build anyway, so no result changes. A caller's own
# JAX_COMPILATION_CACHE_DIR is kept.
if "JAX_COMPILATION_CACHE_DIR" not in os.environ:
    _cache = tempfile.mkdtemp(prefix="sorl-tests-jax-cache-")
    atexit.register(shutil.rmtree, _cache, ignore_errors=True)
    os.environ["JAX_COMPILATION_CACHE_DIR"] = _cache
    os.environ.setdefault("JAX_PERSISTENT_CACHE_MIN_COMPILE_TIME_SECS", "0")
    os.environ.setdefault("JAX_PERSISTENT_CACHE_MIN_ENTRY_SIZE_BYTES", "0")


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
class InterruptAt(gym.Wrapper):
    """Raises KeyboardInterrupt (a Ctrl-C) inside ``step`` call number ``k`` (that step does
    not happen)."""

    def __init__(self, env: gym.Env, k: int):
        super().__init__(env)
        self.k, self.t = k, 0

    def step(self, a):  # type: ignore[no-untyped-def]
        self.t += 1
        if self.t == self.k:
            raise KeyboardInterrupt
        return self.env.step(a)


SMALL = {
    "ddpg": {"actor_hidden": [32, 32], "critic_hidden": [32, 32]},
    "td3": {"actor_hidden": [32, 32], "critic_hidden": [32, 32], "batch_size": 32},
    "sac": {"actor_hidden": [32, 32], "critic_hidden": [32, 32], "batch_size": 32},
    "survival": {"hidden": [16, 16]},
}
