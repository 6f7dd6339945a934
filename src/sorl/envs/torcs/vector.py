"""Several TORCS environments stepping in parallel processes."""

from __future__ import annotations

from typing import Any

import gymnasium as gym

__all__ = ["make_vec"]


def _factory(kwargs: dict[str, Any]) -> Any:
    def make() -> gym.Env:
        from sorl.envs.torcs.env import TorcsLaneKeepingEnv

        return TorcsLaneKeepingEnv(**kwargs)

    return make


def make_vec(
    n: int, *, context: str | None = "forkserver", **kwargs: Any
) -> gym.vector.AsyncVectorEnv:
    """``n`` :class:`TorcsLaneKeepingEnv` in an ``AsyncVectorEnv``, one worker process each.

    Each env picks its own free port (a fixed ``port=P`` gives env ``i`` the port ``P + i``).
    Sub-envs reset themselves when an episode ends (Gymnasium's next-step autoreset), and the
    ``forkserver`` context keeps workers free of the parent's threads and jax state.
    """
    if n < 1:
        raise ValueError("n must be at least 1")
    fns = []
    base_port = kwargs.pop("port", None)
    for i in range(n):
        kw = dict(kwargs)
        if base_port is not None:
            kw["port"] = int(base_port) + i
        fns.append(_factory(kw))
    return gym.vector.AsyncVectorEnv(fns, context=context, shared_memory=True)
