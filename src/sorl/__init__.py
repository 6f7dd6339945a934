"""sorl: survival-oriented reinforcement learning (Ye et al., ICIG 2017) in JAX.

>>> import sorl, gymnasium as gym
>>> env = gym.make("InvertedPendulum-v5")
>>> agent = sorl.make_agent("so-ddpg", env, seed=0, gate="threshold")
>>> summary = sorl.train(agent, env, steps=20_000)
>>> action = agent.act(env.reset(seed=0)[0], deterministic=True)
>>> sorl.evaluate(agent, env, episodes=10)["mean_return"]
"""

from __future__ import annotations

from typing import Any

__version__ = "0.1.0"

_API = ("make_env", "make_agent", "make_config", "train", "evaluate", "load", "resume_config")
_CLASSES = ("Agent", "TrainConfig")
# Listed although loaded lazily, so that dir(), help() and completion show the API.
__all__ = [*_API, *_CLASSES, "__version__"]


def __dir__() -> list[str]:
    return sorted({*globals(), *__all__} - {"Any", "annotations"})


def __getattr__(name: str) -> Any:
    # The API pulls in JAX; load it on first use so `import sorl` (env registration) stays light.
    if name in _API:
        from sorl import api

        return getattr(api, name)
    if name in _CLASSES:
        from sorl import agent, config

        return {"Agent": agent.Agent, "TrainConfig": config.TrainConfig}[name]
    raise AttributeError(f"module 'sorl' has no attribute {name!r}")


def _register_envs() -> None:
    try:
        from sorl.envs.torcs import register
    except ImportError:  # the TORCS package is optional at import time
        return
    register()


_register_envs()
