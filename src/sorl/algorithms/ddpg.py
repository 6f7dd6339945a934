"""DDPG (Lillicrap et al. 2016): deterministic actor, one critic, soft targets."""

from __future__ import annotations

from dataclasses import dataclass
from typing import Literal, NamedTuple

import jax
import jax.numpy as jnp
import numpy as np
import optax

from sorl.algorithms.base import Algorithm, Batch, Metrics, Noise, OffPolicyConfig, register
from sorl.errors import ConfigError
from sorl.nets import Actor, Critic, LineageCritic, init_actor_critic, polyak
from sorl.noise import Gaussian, Lineage, OrnsteinUhlenbeck


@register("ddpg")
@dataclass
class DDPGConfig(OffPolicyConfig):
    """DDPG (Lillicrap et al. 2016) with the usual TORCS settings of the paper's era."""

    actor_hidden: tuple[int, ...] = (300, 600)
    critic_hidden: tuple[int, ...] = (300, 600)
    actor_lr: float = 1e-4
    critic_lr: float = 1e-3
    tau: float = 1e-3
    batch_size: int = 32
    buffer_size: int = 100_000
    critic: Literal["concat", "lineage"] = "concat"
    """Critic shape: concat ((s, a) at the input, then critic_hidden) or lineage (the
    DDPG-Keras-Torcs critic: s -> h0 relu -> h1 linear, a -> h1 linear, summed, -> h1 relu -> Q,
    Glorot-uniform init; needs two critic_hidden sizes)."""
    noise: Literal["ou", "gaussian", "lineage"] = "ou"
    """Exploration noise: ou (an Ornstein-Uhlenbeck process added to the action), gaussian (std
    ou_sigma), or lineage (the DDPG-Keras-Torcs rule eps * (theta (mu - a) + sigma N(0, 1)),
    computed from the current action a; docs/survival.md)."""
    ou_theta: tuple[float, ...] = (0.15,)
    """Mean reversion per action dimension (one value is broadcast to every dimension)."""
    ou_mu: tuple[float, ...] = (0.0,)
    """Mean per action dimension: normalised units [-1, 1] for ou; environment units for lineage."""
    ou_sigma: tuple[float, ...] = (0.2,)
    """Noise scale per action dimension: normalised units for ou and gaussian; environment units
    for lineage."""
    noise_decay_steps: int = 0
    """Linear decay of the noise scale (eps) from 1 to 0 over this many env steps (0: no decay)."""
    store_unclipped: bool = False
    """Store the noisy action before it is clipped to the action box (the lineage does)."""

    def build(self, obs_dim: int, act_dim: int) -> Algorithm:
        return make(self, obs_dim, act_dim)

    def make_noise(self, act_dim: int, low: np.ndarray, high: np.ndarray,
              rng: np.random.Generator) -> Noise:  # fmt: skip
        if self.noise == "ou":
            return OrnsteinUhlenbeck(act_dim, self.ou_theta, self.ou_mu, self.ou_sigma, rng)
        if self.noise == "lineage":
            return Lineage(act_dim, self.ou_theta, self.ou_mu, self.ou_sigma, low, high, rng)
        return Gaussian(act_dim, self.ou_sigma, rng)

    def noise_scale(self, steps: int) -> float:
        if self.noise_decay_steps <= 0:
            return 1.0
        return max(0.0, 1.0 - steps / self.noise_decay_steps)

    def stores_unclipped(self) -> bool:
        return bool(self.store_unclipped)

    def check(self) -> None:
        super().check()
        for name in ("ou_theta", "ou_mu", "ou_sigma"):
            if not getattr(self, name):
                raise ConfigError(f"ddpg.{name} needs at least one value")
        if self.critic == "lineage" and len(self.critic_hidden) != 2:
            raise ConfigError(
                "ddpg.critic lineage needs two ddpg.critic_hidden sizes (e.g. 300 600), "
                f"got {list(self.critic_hidden)}"
            )

    def check_env(self, act_dim: int) -> None:
        for name in ("ou_theta", "ou_mu", "ou_sigma"):
            v = getattr(self, name)
            if len(v) not in (1, act_dim):
                raise ConfigError(
                    f"ddpg.{name} has {len(v)} values but the action has {act_dim} "
                    f"dimension(s); give 1 value (for all) or {act_dim}"
                )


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
        return DDPGState(*init_actor_critic(actor, critic, actor_tx, critic_tx, key, obs_dim,
                                            act_dim))  # fmt: skip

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

    return Algorithm("ddpg", init, act, policy, update, cfg.batch_size, cfg.buffer_size)
