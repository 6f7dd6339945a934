"""What every base algorithm provides: pure functions of (state, batch, key)."""

from __future__ import annotations

from collections.abc import Callable
from dataclasses import dataclass
from typing import Any

import jax

Batch = dict[str, jax.Array]
Metrics = dict[str, jax.Array]


@dataclass(frozen=True)
class Algorithm:
    """A base RL algorithm in normalised action space [-1, 1]^k.

    ``init(key) -> state``; ``act(state.actor, obs, key) -> action`` (exploring),
    ``policy(state.actor, obs) -> action`` (deterministic): acting takes only the actor's
    parameters, so a compiled call does not flatten the whole training state;
    ``update(state, batch, key) -> (state, metrics)``. All are pure and jit-compatible.
    ``host_noise`` says whether exploration noise is added on the host (DDPG, TD3) or sampled by
    ``act`` (SAC).
    """

    name: str
    init: Callable[[jax.Array], Any]
    act: Callable[[Any, jax.Array, jax.Array], jax.Array]
    policy: Callable[[Any, jax.Array], jax.Array]
    update: Callable[[Any, Batch, jax.Array], tuple[Any, Metrics]]
    host_noise: bool
    batch_size: int
    buffer_size: int
