"""The real-TORCS lane-keeping environment (SCR protocol over UDP to the sorlbridge robot).

Importing this package is cheap (no jax, no Gymnasium): the env and its helpers load on first
use. :func:`register` adds ``sorl/TorcsLaneKeeping-v0`` to Gymnasium's registry.
"""

from __future__ import annotations

from typing import TYPE_CHECKING, Any

if TYPE_CHECKING:
    from sorl.envs.torcs.env import TorcsLaneKeepingEnv

__all__ = ["ENV_ID", "TorcsLaneKeepingEnv", "make_vec", "pcontroller", "register"]

ENV_ID = "sorl/TorcsLaneKeeping-v0"
DEFAULT_MAX_EPISODE_STEPS = 3000


def register() -> None:
    """Register ``sorl/TorcsLaneKeeping-v0`` with Gymnasium (idempotent).

    The time limit is Gymnasium's ``TimeLimit`` at 3000 steps (change it with
    ``gym.make(ENV_ID, max_episode_steps=N)``); the env's own limit is switched off so that the
    two never disagree.
    """
    import gymnasium as gym

    if ENV_ID in gym.registry:
        return
    gym.register(
        id=ENV_ID,
        entry_point="sorl.envs.torcs.env:TorcsLaneKeepingEnv",
        max_episode_steps=DEFAULT_MAX_EPISODE_STEPS,
        kwargs={"max_episode_steps": None},
        nondeterministic=False,
    )


def __getattr__(name: str) -> Any:
    # Lazy attributes keep `import sorl` light.
    if name == "TorcsLaneKeepingEnv":
        from sorl.envs.torcs.env import TorcsLaneKeepingEnv

        return TorcsLaneKeepingEnv
    if name == "make_vec":
        from sorl.envs.torcs.vector import make_vec

        return make_vec
    if name == "pcontroller":
        from sorl.envs.torcs.controllers import pcontroller

        return pcontroller
    raise AttributeError(f"module {__name__!r} has no attribute {name!r}")
