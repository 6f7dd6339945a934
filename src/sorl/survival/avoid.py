"""Avoidance actions f(a): what the agent executes when the gate fires.

The agent acts in the normalised box [-1, 1]^k; every f here takes and returns normalised
actions, and says in which units it negates.

- ``paper``: the paper's f(ρ(s) + ε) = -ρ(s) - ε **in the environment's units**, clipped to the
  action box as the lineage's SCR client clips what it sends. On TORCS (steer in [-1, 1], throttle
  and brake in [0, 1]) that is (-steer, no throttle, no brake): the car coasts, steering reversed.
- ``reflect``: reflection about the centre of the box, i.e. -a in normalised units: throttle a
  becomes brake 1 - a. Not the paper's f (it is what sorl called ``negate`` before 2026-12-12).
- ``brake``: keep steering, cut the throttle (and press a brake dimension if one is named).
- ``min-danger``: among the proposal, its reflection and perturbations of it, the one of least D.
"""

from __future__ import annotations

from collections.abc import Callable, Sequence

import jax
import jax.numpy as jnp
import numpy as np

from sorl.config import SurvivalConfig

AvoidFn = Callable[[np.ndarray, np.ndarray, np.ndarray], np.ndarray]
"""f(proposed, proposed before clipping, min-danger candidate) -> executed, all normalised."""


def paper(raw: np.ndarray, low: np.ndarray, high: np.ndarray) -> np.ndarray:
    """-a in the environment's units, clipped to [low, high]; normalised in and out."""
    half = (high - low) / 2.0
    env = low + (np.asarray(raw, np.float32) + 1.0) * half
    out = np.clip(-env, low, high)
    return ((out - low) / half - 1.0).astype(np.float32)


def reflect(a: np.ndarray) -> np.ndarray:
    """Reflection about the centre of the action box: -a in normalised units."""
    return (-np.asarray(a, np.float32)).astype(np.float32)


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
    """Among the proposal, its reflection and k-2 perturbations of it, the one of lowest D(s, ·).
    Pure JAX: the agent computes it on the device with the step's other D values."""
    noise = sigma * jax.random.normal(key, (max(k - 2, 0), a.shape[-1]))
    cands = jnp.concatenate([a[None], -a[None], jnp.clip(a[None] + noise, -1.0, 1.0)], 0)
    d = predict(jnp.broadcast_to(obs, (cands.shape[0], obs.shape[-1])), cands)
    return cands[jnp.argmin(d)]


def make(
    sc: SurvivalConfig,
    low: np.ndarray,
    high: np.ndarray,
    user: Callable[[np.ndarray], np.ndarray] | None = None,
) -> AvoidFn:
    """The host-side f for ``sc.avoid`` (or a user's f(a) on normalised actions, clipped)."""
    low = np.asarray(low, np.float32)
    high = np.asarray(high, np.float32)
    if user is not None:
        return lambda a, raw, a_min: np.clip(np.asarray(user(a), np.float32), -1.0, 1.0)
    if sc.avoid == "paper":
        return lambda a, raw, a_min: paper(raw, low, high)
    if sc.avoid in ("reflect", "negate"):
        return lambda a, raw, a_min: reflect(a)
    if sc.avoid == "brake":
        t, b, v = sc.brake_throttle_dims, sc.brake_dims, sc.brake_value
        return lambda a, raw, a_min: brake(a, t, b, v)
    if sc.avoid == "min-danger":
        return lambda a, raw, a_min: np.asarray(a_min, np.float32)
    raise ValueError(f"unknown avoidance {sc.avoid!r}")
