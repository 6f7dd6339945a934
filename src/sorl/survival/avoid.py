"""Avoidance actions f(a), all in the normalised action box [-1, 1]^k.

Reflection about the centre of a box [low, high] becomes negation once actions are normalised,
which is the paper's f(ρ(s) + ε) = -ρ(s) - ε.
"""

from __future__ import annotations

from collections.abc import Callable, Sequence

import jax
import jax.numpy as jnp
import numpy as np

AvoidFn = Callable[[np.ndarray], np.ndarray]


def negate(a: jnp.ndarray) -> jnp.ndarray:
    """The paper's f(a) = -a (reflection about the centre of the action box)."""
    return -a


def reflect(a: np.ndarray, low: np.ndarray, high: np.ndarray) -> np.ndarray:
    """Reflection about the centre of [low, high], in the environment's own units."""
    return np.asarray(low) + np.asarray(high) - np.asarray(a)


def brake(
    a: np.ndarray, throttle_dims: Sequence[int], brake_dims: Sequence[int], brake_value: float
) -> np.ndarray:
    """Keep steering, cut the throttle to its lowest value, press the brake to ``brake_value``.

    ``brake_value`` is a fraction of the brake's range (0: released, 1: full). NumPy on the host,
    where the agent calls it each time the gate fires: a JAX dispatch per index would cost more.
    """
    out = np.array(a, dtype=np.float32)
    out[..., list(throttle_dims)] = -1.0
    out[..., list(brake_dims)] = 2.0 * brake_value - 1.0
    return out


def min_danger(
    predict: Callable[[jnp.ndarray, jnp.ndarray], jnp.ndarray],
    obs: jnp.ndarray,
    a: jnp.ndarray,
    key: jax.Array,
    k: int,
    sigma: float,
) -> jnp.ndarray:
    """Among the proposal, its negation and k-2 perturbations of it, the one of lowest D(s, ·)."""
    noise = sigma * jax.random.normal(key, (max(k - 2, 0), a.shape[-1]))
    cands = jnp.concatenate([a[None], -a[None], jnp.clip(a[None] + noise, -1.0, 1.0)], 0)
    d = predict(jnp.broadcast_to(obs, (cands.shape[0], obs.shape[-1])), cands)
    return cands[jnp.argmin(d)]
