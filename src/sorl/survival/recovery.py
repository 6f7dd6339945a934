"""The recovery actor (``survival.avoid = "recovery"``; sorl's addition): a policy trained to
minimise D(s, .) by the gradient through D, executed where the gate fires, as Recovery RL's
recovery policy (Thananjeyan et al., RA-L 2021). It learns from the states of D's minibatches,
after D's update, with D's parameters held fixed."""

from __future__ import annotations

from collections.abc import Callable
from typing import Any, NamedTuple

import jax
import jax.numpy as jnp
import optax

from sorl.config import SurvivalConfig
from sorl.nets import Actor


class RecoveryState(NamedTuple):
    params: Any
    opt: optax.OptState


class Recovery(NamedTuple):
    """Pure functions: ``init(key)``, ``act(params, obs)`` (a batch, in the box),
    ``update(state, d_params, obs) -> (state, mean D of its actions)``."""

    init: Callable[[jax.Array], RecoveryState]
    act: Callable[[Any, jax.Array], jax.Array]
    update: Callable[[RecoveryState, Any, jax.Array], tuple[RecoveryState, jax.Array]]


def act_fn(cfg: SurvivalConfig, act_dim: int) -> Callable[[Any, jax.Array], jax.Array]:
    """The recovery actor's ``act(params, obs)``, without D (the TD critic's gated target)."""
    return Actor(cfg.recovery_hidden, act_dim).apply


def make(cfg: SurvivalConfig, obs_dim: int, act_dim: int,
         predict: Callable[[Any, jax.Array, jax.Array], jax.Array]) -> Recovery:  # fmt: skip
    """The recovery actor for D's ``predict(d_params, obs, act)``."""
    actor = Actor(cfg.recovery_hidden, act_dim)
    act = act_fn(cfg, act_dim)
    tx = optax.adam(cfg.recovery_lr)

    def init(key: jax.Array) -> RecoveryState:
        p = actor.init(key, jnp.zeros((1, obs_dim)))
        return RecoveryState(p, tx.init(p))

    def update(state: RecoveryState, d_params: Any,
               obs: jax.Array) -> tuple[RecoveryState, jax.Array]:  # fmt: skip
        def loss_fn(p: Any) -> jax.Array:
            return jnp.mean(predict(d_params, obs, act(p, obs)))

        loss, g = jax.value_and_grad(loss_fn)(state.params)
        u, opt = tx.update(g, state.opt, state.params)
        return RecoveryState(optax.apply_updates(state.params, u), opt), loss

    return Recovery(init, act, update)
