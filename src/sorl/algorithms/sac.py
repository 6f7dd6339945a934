"""SAC (Haarnoja et al. 2018) with twin critics and automatic temperature."""

from __future__ import annotations

import math
from dataclasses import dataclass
from typing import NamedTuple

import jax
import jax.numpy as jnp
import optax

from sorl.algorithms.base import Algorithm, Batch, Metrics, OffPolicyConfig, register
from sorl.errors import ConfigError
from sorl.nets import GaussianActor, TwinCritic, copy_tree, polyak


@register("sac")
@dataclass
class SACConfig(OffPolicyConfig):
    """SAC (Haarnoja et al. 2018, automatic temperature) with its published defaults; it
    samples its own exploration (no host noise)."""

    alpha_lr: float = 3e-4
    """Adam learning rate of the entropy temperature alpha."""
    init_alpha: float = 1.0
    """Initial entropy temperature alpha."""
    target_entropy: float | None = None
    """Target entropy of the temperature update (None: -dim(A), the published heuristic)."""

    def build(self, obs_dim: int, act_dim: int) -> Algorithm:
        return make(self, obs_dim, act_dim)

    def check(self) -> None:
        super().check()
        if not (self.init_alpha > 0 and math.isfinite(self.init_alpha)):
            raise ConfigError(f"sac.init_alpha must be a positive number, got {self.init_alpha}")


class SACState(NamedTuple):
    actor: dict
    critic: dict
    critic_target: dict
    log_alpha: jax.Array
    actor_opt: optax.OptState
    critic_opt: optax.OptState
    alpha_opt: optax.OptState


def _sample(mean: jax.Array, log_std: jax.Array, key: jax.Array) -> tuple[jax.Array, jax.Array]:
    """A tanh-squashed Gaussian sample and its log-density (with the tanh correction)."""
    std = jnp.exp(log_std)
    u = mean + std * jax.random.normal(key, mean.shape)
    a = jnp.tanh(u)
    logp = jnp.sum(-0.5 * ((u - mean) / std) ** 2 - log_std - 0.5 * jnp.log(2 * jnp.pi), axis=-1)
    # log(1 - tanh(u)^2) written stably
    logp -= jnp.sum(2 * (jnp.log(2.0) - u - jax.nn.softplus(-2 * u)), axis=-1)
    return a, logp


def make(cfg: SACConfig, obs_dim: int, act_dim: int) -> Algorithm:
    actor = GaussianActor(cfg.actor_hidden, act_dim)
    critic = TwinCritic(cfg.critic_hidden)
    actor_tx = optax.adam(cfg.actor_lr)
    critic_tx = optax.adam(cfg.critic_lr)
    alpha_tx = optax.adam(cfg.alpha_lr)
    target_entropy = -float(act_dim) if cfg.target_entropy is None else cfg.target_entropy

    def init(key: jax.Array) -> SACState:
        ka, kc = jax.random.split(key)
        o = jnp.zeros((1, obs_dim))
        a = jnp.zeros((1, act_dim))
        pa = actor.init(ka, o)
        pc = critic.init(kc, o, a)
        la = jnp.log(jnp.asarray(cfg.init_alpha, jnp.float32))
        return SACState(
            pa, pc, copy_tree(pc), la, actor_tx.init(pa), critic_tx.init(pc), alpha_tx.init(la)
        )

    def policy(params: dict, obs: jax.Array) -> jax.Array:
        mean, _ = actor.apply(params, obs)
        return jnp.tanh(mean)

    def act(params: dict, obs: jax.Array, key: jax.Array) -> jax.Array:
        mean, log_std = actor.apply(params, obs)
        return _sample(mean, log_std, key)[0]

    def update(state: SACState, b: Batch, key: jax.Array) -> tuple[SACState, Metrics]:
        k1, k2 = jax.random.split(key)
        alpha = jnp.exp(state.log_alpha)
        m, ls = actor.apply(state.actor, b["next_obs"])
        next_a, next_logp = _sample(m, ls, k1)
        q_next = jnp.min(critic.apply(state.critic_target, b["next_obs"], next_a), axis=0)
        y = b["rew"] + cfg.gamma * (1.0 - b["done"]) * (q_next - alpha * next_logp)
        y = jax.lax.stop_gradient(y)

        def critic_loss(pc: dict) -> jax.Array:
            q = critic.apply(pc, b["obs"], b["act"])
            return jnp.mean(jnp.sum((q - y[None]) ** 2, axis=0))

        lc, gc = jax.value_and_grad(critic_loss)(state.critic)
        uc, copt = critic_tx.update(gc, state.critic_opt, state.critic)
        pc = optax.apply_updates(state.critic, uc)

        def actor_loss(pa: dict) -> tuple[jax.Array, jax.Array]:
            mean, log_std = actor.apply(pa, b["obs"])
            a, logp = _sample(mean, log_std, k2)
            q = jnp.min(critic.apply(pc, b["obs"], a), axis=0)
            return jnp.mean(alpha * logp - q), logp

        (la, logp), ga = jax.value_and_grad(actor_loss, has_aux=True)(state.actor)
        ua, aopt = actor_tx.update(ga, state.actor_opt, state.actor)
        pa = optax.apply_updates(state.actor, ua)

        def alpha_loss(log_alpha: jax.Array) -> jax.Array:
            return -jnp.mean(log_alpha * jax.lax.stop_gradient(logp + target_entropy))

        _, gal = jax.value_and_grad(alpha_loss)(state.log_alpha)
        ual, alopt = alpha_tx.update(gal, state.alpha_opt, state.log_alpha)
        log_alpha = optax.apply_updates(state.log_alpha, ual)
        new = SACState(
            pa, pc, polyak(state.critic_target, pc, cfg.tau), log_alpha, aopt, copt, alopt
        )
        return new, {"critic_loss": lc, "actor_loss": la, "alpha": jnp.exp(log_alpha)}

    return Algorithm("sac", init, act, policy, update, cfg.batch_size, cfg.buffer_size)
