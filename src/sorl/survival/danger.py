"""The NA function D(s, a | θ3) in [0, 1] and its supervised update."""

from __future__ import annotations

from typing import NamedTuple

import jax
import jax.numpy as jnp
import optax

from sorl.config import SurvivalConfig
from sorl.nets import Danger


class DangerState(NamedTuple):
    params: dict
    opt: optax.OptState


class DangerModel(NamedTuple):
    """Pure functions: ``init(key)``, ``predict(params, obs, act)``, ``update(state, batch)``."""

    init: object
    predict: object
    update: object


def make(cfg: SurvivalConfig, obs_dim: int, act_dim: int) -> DangerModel:
    net = Danger(cfg.hidden)
    tx = optax.adam(cfg.lr)

    def init(key: jax.Array) -> DangerState:
        p = net.init(key, jnp.zeros((1, obs_dim)), jnp.zeros((1, act_dim)))
        return DangerState(p, tx.init(p))

    def predict(params: dict, obs: jax.Array, act: jax.Array) -> jax.Array:
        return jax.nn.sigmoid(net.apply(params, obs, act))

    def loss_fn(params: dict, b: dict[str, jax.Array]) -> jax.Array:
        logits = net.apply(params, b["obs"], b["act"])
        if cfg.loss == "bce":
            return jnp.mean(optax.sigmoid_binary_cross_entropy(logits, b["label"]))
        # The paper's choice: squared error on the sigmoid output.
        return jnp.mean((jax.nn.sigmoid(logits) - b["label"]) ** 2)

    def update(state: DangerState, b: dict[str, jax.Array]) -> tuple[DangerState, jax.Array]:
        loss, g = jax.value_and_grad(loss_fn)(state.params, b)
        u, opt = tx.update(g, state.opt, state.params)
        return DangerState(optax.apply_updates(state.params, u), opt), loss

    return DangerModel(init, predict, update)
