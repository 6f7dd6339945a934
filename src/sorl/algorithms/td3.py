"""TD3 (Fujimoto et al. 2018): twin critics, delayed actor, target policy smoothing."""

from __future__ import annotations

import math
from dataclasses import dataclass
from typing import NamedTuple

import jax
import jax.numpy as jnp
import numpy as np
import optax

from sorl.algorithms.base import Algorithm, Batch, Metrics, Noise, OffPolicyConfig, register
from sorl.errors import ConfigError
from sorl.nets import Actor, TwinCritic, init_actor_critic, polyak
from sorl.noise import Gaussian


@register("td3")
@dataclass
class TD3Config(OffPolicyConfig):
    """TD3 (Fujimoto et al. 2018) with its published defaults."""

    policy_delay: int = 2
    """Critic updates per actor and target-network update."""
    target_noise: float = 0.2
    """Std of the target policy smoothing noise, in normalised action units."""
    noise_clip: float = 0.5
    """Clip of the target policy smoothing noise, in normalised action units."""
    exploration_noise: float = 0.1
    """Std of the Gaussian exploration noise, in normalised action units."""

    def build(self, obs_dim: int, act_dim: int) -> Algorithm:
        return make(self, obs_dim, act_dim)

    def make_noise(self, act_dim: int, low: np.ndarray, high: np.ndarray,
                   rng: np.random.Generator) -> Noise:  # fmt: skip
        return Gaussian(act_dim, self.exploration_noise, rng)

    def check(self) -> None:
        super().check()
        for name in ("exploration_noise", "noise_clip", "target_noise"):
            v = getattr(self, name)
            if not (v >= 0 and math.isfinite(v)):
                raise ConfigError(f"td3.{name} must be a number >= 0, got {v}")
        if self.policy_delay < 1:
            raise ConfigError("td3.policy_delay must be >= 1")


class TD3State(NamedTuple):
    actor: dict
    critic: dict
    actor_target: dict
    critic_target: dict
    actor_opt: optax.OptState
    critic_opt: optax.OptState
    step: jax.Array


def make(cfg: TD3Config, obs_dim: int, act_dim: int) -> Algorithm:
    actor = Actor(cfg.actor_hidden, act_dim)
    critic = TwinCritic(cfg.critic_hidden)
    actor_tx = optax.adam(cfg.actor_lr)
    critic_tx = optax.adam(cfg.critic_lr)

    def init(key: jax.Array) -> TD3State:
        return TD3State(*init_actor_critic(actor, critic, actor_tx, critic_tx, key, obs_dim,
                                           act_dim), jnp.zeros((), jnp.int32))  # fmt: skip

    def policy(params: dict, obs: jax.Array) -> jax.Array:
        return actor.apply(params, obs)

    def act(params: dict, obs: jax.Array, key: jax.Array) -> jax.Array:
        del key  # Gaussian exploration noise is added on the host
        return actor.apply(params, obs)

    def update(state: TD3State, b: Batch, key: jax.Array) -> tuple[TD3State, Metrics]:
        noise = jnp.clip(
            cfg.target_noise * jax.random.normal(key, b["act"].shape),
            -cfg.noise_clip,
            cfg.noise_clip,
        )
        next_a = jnp.clip(actor.apply(state.actor_target, b["next_obs"]) + noise, -1.0, 1.0)
        q_next = jnp.min(critic.apply(state.critic_target, b["next_obs"], next_a), axis=0)
        y = jax.lax.stop_gradient(b["rew"] + cfg.gamma * (1.0 - b["done"]) * q_next)

        def critic_loss(pc: dict) -> jax.Array:
            q = critic.apply(pc, b["obs"], b["act"])
            return jnp.mean(jnp.sum((q - y[None]) ** 2, axis=0))

        lc, gc = jax.value_and_grad(critic_loss)(state.critic)
        uc, copt = critic_tx.update(gc, state.critic_opt, state.critic)
        pc = optax.apply_updates(state.critic, uc)

        def actor_loss(pa: dict) -> jax.Array:
            return -jnp.mean(critic.apply(pc, b["obs"], actor.apply(pa, b["obs"]))[0])

        def actor_step(_: None) -> tuple[dict, optax.OptState, dict, dict, jax.Array]:
            la, ga = jax.value_and_grad(actor_loss)(state.actor)
            ua, aopt = actor_tx.update(ga, state.actor_opt, state.actor)
            pa = optax.apply_updates(state.actor, ua)
            return (
                pa,
                aopt,
                polyak(state.actor_target, pa, cfg.tau),
                polyak(state.critic_target, pc, cfg.tau),
                la,
            )

        def skip(_: None) -> tuple[dict, optax.OptState, dict, dict, jax.Array]:
            return (
                state.actor,
                state.actor_opt,
                state.actor_target,
                state.critic_target,
                jnp.zeros(()),
            )

        pa, aopt, at, ct, la = jax.lax.cond(
            (state.step + 1) % cfg.policy_delay == 0, actor_step, skip, None
        )
        new = TD3State(pa, pc, at, ct, aopt, copt, state.step + 1)
        return new, {"critic_loss": lc, "actor_loss": la}

    return Algorithm("td3", init, act, policy, update, cfg.batch_size, cfg.buffer_size)
