"""A danger critic learned by temporal difference (``survival.danger = "td"``; sorl's addition,
not the paper's).

D(s, a) in [0, 1] approximates the discounted probability that the episode ends early (a
failure: an early termination; reaching the max-allowed step or a time limit is not one) when
the agent takes a in s and then follows its policy. Every transition (s, a, s', term') trains it
toward ``term' + (1 - term') * gamma_danger * D_target(s', pi(s'))``, by binary cross-entropy on
the sigmoid's logit, as Recovery RL's Q_risk (Thananjeyan et al., RA-L 2021) with a discount of
its own. ``pi`` is, by ``danger_policy``, the base algorithm's deterministic policy (task: D of
the policy the agent is trying to follow, a recovery action the exception) or the layer as it
acts (gated: the recovery actor where D_target(s', task action) passes the gate's threshold, the
task action elsewhere; D is then the danger of a now, with the layer keeping watch after), and
``D_target`` a Polyak-averaged copy of D (``danger_tau``).

Why gated exists: where the untrained task policy fails within a few steps from anywhere (a
pendulum), D under it is ~1 everywhere, the gate fires at every step, and a task policy that
learns from its own proposals learns nothing, since their consequences are the recovery's
(measured on InvertedPendulum-v5, docs/survival.md).

With a policy that fails k steps ahead for sure, the fixed point is gamma_danger^(k-1) for the
pair that fails (k = 1: D = 1); a failure that may happen is weighted by its probability. So
``gamma_danger`` = 0.99 warns over a horizon of ~1 / (1 - 0.99) = 100 steps (2 s on TORCS at
50 steps/s, about the distance it takes to brake for the 60 m corner from 120 km/h), and the
gate's ``threshold`` is a probability discounted by that horizon: D > 0.37 means a failure
within ~100 steps is likely (0.99^100 = 0.37).
"""

from __future__ import annotations

from collections.abc import Callable
from typing import Any, NamedTuple

import jax
import jax.numpy as jnp
import optax

from sorl.config import SurvivalConfig
from sorl.survival.danger import DangerModel, flat_net


class TDState(NamedTuple):
    params: jax.Array  # θ, flat (sorl.survival.danger.flat_net)
    target: jax.Array  # the target network's θ
    opt: optax.OptState


def td_target(fail: jax.Array, d_next: jax.Array, gamma: float) -> jax.Array:
    """``fail + (1 - fail) * gamma * d_next``: the TD target of D for a batch of transitions."""
    return fail + (1.0 - fail) * gamma * d_next


def make(cfg: SurvivalConfig, obs_dim: int, act_dim: int,
         policy: Callable[[Any, jax.Array], jax.Array],
         recover: Callable[[Any, jax.Array], jax.Array] | None = None) -> DangerModel:  # fmt: skip
    """The TD danger critic; ``policy(actor_params, obs)`` gives the task's a' at s' (the base
    algorithm's deterministic policy). With ``recover(params, obs)`` (danger_policy gated) the
    update's ``actor`` is the pair (task actor, recovery actor's params)."""
    fn = flat_net(cfg.hidden, obs_dim, act_dim)
    tx = optax.adam(cfg.lr)
    gamma, tau, thr = cfg.gamma_danger, cfg.danger_tau, cfg.threshold

    prior = float(cfg.danger_prior)

    def init(key: jax.Array) -> TDState:
        theta = fn.init(key)
        if prior != 0.5:  # 0.5: the untrained sigmoid's, the init as it always was
            tree = fn.unflatten(theta)
            # flax names the layers Dense_0 ... Dense_k: the last by number (Dense_10 sorts
            # before Dense_2 as text)
            last = max(tree["params"], key=lambda name: int(name.rsplit("_", 1)[1]))
            bias = jnp.full_like(tree["params"][last]["bias"], jnp.log(prior / (1 - prior)))
            tree = {"params": {**tree["params"], last: {**tree["params"][last], "bias": bias}}}
            theta = fn.flatten(tree)
        return TDState(theta, jnp.array(theta), tx.init(theta))

    def predict(theta: jax.Array, obs: jax.Array, act: jax.Array) -> jax.Array:
        return jax.nn.sigmoid(fn.logits(theta, obs, act))

    def update(state: TDState, b: dict[str, jax.Array],
               actor: Any) -> tuple[TDState, jax.Array]:  # fmt: skip
        s2 = b["next_obs"]
        if recover is None:
            d_next = predict(state.target, s2, policy(actor, s2))
        else:
            task, rparams = actor
            d_task = predict(state.target, s2, policy(task, s2))
            d_rec = predict(state.target, s2, recover(rparams, s2))
            d_next = jnp.where(d_task > thr, d_rec, d_task)
        y = td_target(b["done"], d_next, gamma)

        def loss_fn(theta: jax.Array) -> jax.Array:
            z = fn.logits(theta, b["obs"], b["act"])
            return jnp.mean(optax.sigmoid_binary_cross_entropy(z, jax.lax.stop_gradient(y)))

        loss, g = jax.value_and_grad(loss_fn)(state.params)
        u, opt = tx.update(g, state.opt, state.params)
        theta = optax.apply_updates(state.params, u)
        return TDState(theta, (1.0 - tau) * state.target + tau * theta, opt), loss

    return DangerModel(init, predict, update, fn.unflatten, fn.flatten)
