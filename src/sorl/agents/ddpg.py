"""DDPG (Lillicrap et al. 2016): deterministic actor, one critic, soft targets."""

from __future__ import annotations

from typing import NamedTuple

import jax
import jax.numpy as jnp
import optax

from sorl.agents.base import Algorithm, Batch, Metrics
from sorl.config import DDPGConfig
from sorl.nets import Actor, Critic, LineageCritic, copy_tree, polyak


class DDPGState(NamedTuple):
    actor: dict
    critic: dict
    actor_target: dict
    critic_target: dict
    actor_opt: optax.OptState
    critic_opt: optax.OptState


def make(cfg: DDPGConfig, obs_dim: int, act_dim: int) -> Algorithm:
    actor = Actor(cfg.actor_hidden, act_dim)
    critic = (LineageCritic if cfg.critic == "lineage" else Critic)(cfg.critic_hidden)
    actor_tx = optax.adam(cfg.actor_lr)
    critic_tx = optax.adam(cfg.critic_lr)

    def init(key: jax.Array) -> DDPGState:
        ka, kc = jax.random.split(key)
        o = jnp.zeros((1, obs_dim))
        a = jnp.zeros((1, act_dim))
        pa = actor.init(ka, o)
        pc = critic.init(kc, o, a)
        return DDPGState(
            pa, pc, copy_tree(pa), copy_tree(pc), actor_tx.init(pa), critic_tx.init(pc)
        )

    def policy(params: dict, obs: jax.Array) -> jax.Array:
        return actor.apply(params, obs)

    def act(params: dict, obs: jax.Array, key: jax.Array) -> jax.Array:
        del key  # exploration noise (Ornstein-Uhlenbeck) is added on the host
        return actor.apply(params, obs)

    def update(state: DDPGState, b: Batch, key: jax.Array) -> tuple[DDPGState, Metrics]:
        del key
        next_a = actor.apply(state.actor_target, b["next_obs"])
        q_next = critic.apply(state.critic_target, b["next_obs"], next_a)
        y = b["rew"] + cfg.gamma * (1.0 - b["done"]) * q_next

        def critic_loss(pc: dict) -> jax.Array:
            q = critic.apply(pc, b["obs"], b["act"])
            return jnp.mean((q - jax.lax.stop_gradient(y)) ** 2)

        lc, gc = jax.value_and_grad(critic_loss)(state.critic)
        uc, copt = critic_tx.update(gc, state.critic_opt, state.critic)
        pc = optax.apply_updates(state.critic, uc)

        def actor_loss(pa: dict) -> jax.Array:
            return -jnp.mean(critic.apply(pc, b["obs"], actor.apply(pa, b["obs"])))

        la, ga = jax.value_and_grad(actor_loss)(state.actor)
        ua, aopt = actor_tx.update(ga, state.actor_opt, state.actor)
        pa = optax.apply_updates(state.actor, ua)
        new = DDPGState(
            pa,
            pc,
            polyak(state.actor_target, pa, cfg.tau),
            polyak(state.critic_target, pc, cfg.tau),
            aopt,
            copt,
        )
        return new, {"critic_loss": lc, "actor_loss": la}

    return Algorithm("ddpg", init, act, policy, update, True, cfg.batch_size, cfg.buffer_size)
