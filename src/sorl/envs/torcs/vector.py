"""Several TORCS environments stepping in parallel."""

from __future__ import annotations

from copy import deepcopy
from typing import Any

import gymnasium as gym
import numpy as np
from gymnasium.vector.utils import concatenate, iterate

__all__ = ["PipelinedVectorEnv", "make_vec"]


def _factory(kwargs: dict[str, Any]) -> Any:
    def make() -> gym.Env:
        from sorl.envs.torcs.env import TorcsLaneKeepingEnv

        return TorcsLaneKeepingEnv(**kwargs)

    return make


class PipelinedVectorEnv(gym.vector.SyncVectorEnv):
    """All envs in this process, their simulators stepping concurrently.

    ``step`` sends every action first, then collects every observation, so the TORCS processes
    compute in parallel while Python parses; no pipes, no worker processes. Autoreset is
    Gymnasium's next-step mode (an env that ended resets on the following ``step``).
    """

    def step(self, actions: Any) -> tuple[Any, np.ndarray, np.ndarray, np.ndarray, dict]:
        """Step every env (see the class docstring)."""
        infos: dict[str, Any] = {}
        sent = []
        for i, action in enumerate(iterate(self.action_space, actions)):
            if self._autoreset_envs[i]:
                self._env_obs[i], info = self.envs[i].reset()
                self._rewards[i] = 0.0
                self._terminations[i] = self._truncations[i] = False
                infos = self._add_info(infos, info, i)
            else:
                self.envs[i].send_action(action)
                sent.append(i)
        for i in sent:
            (
                self._env_obs[i],
                self._rewards[i],
                self._terminations[i],
                self._truncations[i],
                info,
            ) = self.envs[i].finish_step()
            infos = self._add_info(infos, info, i)
        self._observations = concatenate(
            self.single_observation_space, self._env_obs, self._observations
        )
        self._autoreset_envs = np.logical_or(self._terminations, self._truncations)
        return (
            deepcopy(self._observations) if self.copy else self._observations,
            np.copy(self._rewards),
            np.copy(self._terminations),
            np.copy(self._truncations),
            infos,
        )


def make_vec(
    n: int, *, mode: str = "async", context: str | None = "forkserver", **kwargs: Any
) -> gym.vector.VectorEnv:
    """``n`` :class:`TorcsLaneKeepingEnv`, each with its own simulator and port.

    Args:
        n: number of environments.
        mode: ``"async"``: Gymnasium's ``AsyncVectorEnv``, one worker process per env (the
            ``forkserver`` context keeps workers free of the parent's threads and jax state);
            ``"pipelined"``: :class:`PipelinedVectorEnv`, all in this process (faster when the
            per-step work is small, as with TORCS on few cores).
        context: multiprocessing start method for ``"async"``.
        **kwargs: for each :class:`TorcsLaneKeepingEnv`; a fixed ``port=P`` gives env ``i``
            the port ``P + i``.
    Sub-envs reset themselves on the step after an episode ends (next-step autoreset).
    """
    if n < 1:
        raise ValueError("n must be at least 1")
    if mode not in ("async", "pipelined"):
        raise ValueError(f"mode must be 'async' or 'pipelined', not {mode!r}")
    base_port = kwargs.pop("port", None)
    fns = []
    for i in range(n):
        kw = dict(kwargs)
        if base_port is not None:
            kw["port"] = int(base_port) + i
        fns.append(_factory(kw))
    if mode == "pipelined":
        return PipelinedVectorEnv(fns)
    return gym.vector.AsyncVectorEnv(fns, context=context, shared_memory=True)
