"""Flax MLPs for actors, critics and the NA function."""

from __future__ import annotations

from collections.abc import Sequence
from typing import Any

import flax.linen as nn
import jax
import jax.numpy as jnp


class MLP(nn.Module):
    """ReLU hidden layers and a linear output of ``out`` units."""

    hidden: Sequence[int]
    out: int
    # DDPG's final-layer init (uniform ±3e-3) keeps the first actions and values near zero.
    final_scale: float = 3e-3

    @nn.compact
    def __call__(self, x: jax.Array) -> jax.Array:
        for h in self.hidden:
            x = nn.relu(nn.Dense(h)(x))
        if self.final_scale > 0:
            return nn.Dense(self.out, kernel_init=_centred_uniform(self.final_scale))(x)
        return nn.Dense(self.out)(x)


def _centred_uniform(scale: float) -> nn.initializers.Initializer:
    def init(key: jax.Array, shape: Sequence[int], dtype: jnp.dtype = jnp.float32) -> jax.Array:
        return jax.random.uniform(key, shape, dtype, -scale, scale)

    return init


class Actor(nn.Module):
    """Deterministic policy with tanh output in [-1, 1]^act_dim."""

    hidden: Sequence[int]
    act_dim: int

    @nn.compact
    def __call__(self, obs: jax.Array) -> jax.Array:
        return jnp.tanh(MLP(self.hidden, self.act_dim)(obs))


class Critic(nn.Module):
    """Q(s, a): the action joins the state at the input."""

    hidden: Sequence[int]

    @nn.compact
    def __call__(self, obs: jax.Array, act: jax.Array) -> jax.Array:
        return MLP(self.hidden, 1)(jnp.concatenate([obs, act], -1))[..., 0]


class LineageCritic(nn.Module):
    """Q(s, a) shaped as the DDPG-Keras-Torcs critic the paper's TORCS setting comes from.

    s -> h0 relu -> h1 linear; a -> h1 linear; the two summed -> h1 relu -> one output. Keras'
    default Glorot-uniform kernels and zero biases throughout. (That code's critic has one output
    per action dimension, a known bug there; this one has one.)
    """

    hidden: Sequence[int]

    @nn.compact
    def __call__(self, obs: jax.Array, act: jax.Array) -> jax.Array:
        glorot = nn.initializers.glorot_uniform()
        h0, h1 = self.hidden
        w1 = nn.relu(nn.Dense(h0, kernel_init=glorot)(obs))
        h = nn.Dense(h1, kernel_init=glorot)(w1) + nn.Dense(h1, kernel_init=glorot)(act)
        h = nn.relu(nn.Dense(h1, kernel_init=glorot)(h))
        return nn.Dense(1, kernel_init=glorot)(h)[..., 0]


class TwinCritic(nn.Module):
    """Two independent Q networks (TD3, SAC); returns shape (2, batch)."""

    hidden: Sequence[int]

    @nn.compact
    def __call__(self, obs: jax.Array, act: jax.Array) -> jax.Array:
        q1 = Critic(self.hidden, name="q1")(obs, act)
        q2 = Critic(self.hidden, name="q2")(obs, act)
        return jnp.stack([q1, q2])


class GaussianActor(nn.Module):
    """SAC policy head: mean and log-std of a tanh-squashed Gaussian."""

    hidden: Sequence[int]
    act_dim: int
    log_std_min: float = -5.0
    log_std_max: float = 2.0

    @nn.compact
    def __call__(self, obs: jax.Array) -> tuple[jax.Array, jax.Array]:
        x = obs
        for h in self.hidden:
            x = nn.relu(nn.Dense(h)(x))
        mean = nn.Dense(self.act_dim)(x)
        log_std = jnp.tanh(nn.Dense(self.act_dim)(x))
        log_std = self.log_std_min + 0.5 * (self.log_std_max - self.log_std_min) * (log_std + 1)
        return mean, log_std


class Danger(nn.Module):
    """The NA function D(s, a | θ3): a logit whose sigmoid is the danger in [0, 1]."""

    hidden: Sequence[int]

    @nn.compact
    def __call__(self, obs: jax.Array, act: jax.Array) -> jax.Array:
        x = jnp.concatenate([obs, act], -1)
        for h in self.hidden:
            x = nn.relu(nn.Dense(h)(x))
        return nn.Dense(1)(x)[..., 0]


def polyak(target: object, online: object, tau: float) -> object:
    """Soft target update θ' ← τ θ + (1 - τ) θ'."""
    return jax.tree.map(lambda t, o: (1 - tau) * t + tau * o, target, online)


def copy_tree(tree: object) -> object:
    """A copy with fresh buffers (targets start equal to, but must not alias, the online nets)."""
    return jax.tree.map(jnp.array, tree)


def init_actor_critic(actor: nn.Module, critic: nn.Module, actor_tx: Any, critic_tx: Any,
                      key: jax.Array, obs_dim: int, act_dim: int) -> tuple[Any, ...]:  # fmt: skip
    """The deterministic actor-critic start shared by DDPG and TD3: (actor, critic, their
    targets as copies, the two optimisers' states), the key split actor first."""
    ka, kc = jax.random.split(key)
    o, a = jnp.zeros((1, obs_dim)), jnp.zeros((1, act_dim))
    pa, pc = actor.init(ka, o), critic.init(kc, o, a)
    return pa, pc, copy_tree(pa), copy_tree(pc), actor_tx.init(pa), critic_tx.init(pc)
