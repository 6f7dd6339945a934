"""Avoidance actions f(a): what the agent executes when the gate fires, registered by name.

The agent acts in the normalised box [-1, 1]^k; every f here takes an :class:`Context` and
returns a normalised action, and says in which units it negates.

- ``paper``: the paper's f(ρ(s) + ε) = -ρ(s) - ε **in the environment's units**, clipped to the
  action box as the lineage's SCR client clips what it sends. On TORCS (steer in [-1, 1], throttle
  and brake in [0, 1]) that is (-steer, no throttle, no brake): the car coasts, steering reversed.
- ``reflect``: reflection about the centre of the box, i.e. -a in normalised units: throttle a
  becomes brake 1 - a. Not the paper's f (it is what sorl called ``negate`` before 2026-12-12).
- ``brake``: keep steering, cut the throttle (and press a brake dimension if one is named).
- ``min-danger``: among the proposal, its reflection and perturbations of it, the one of least D.
- ``recovery``: the recovery actor's action, a policy trained to minimise D(s, .)
  (:mod:`sorl.survival.recovery`; sorl's addition, after Recovery RL).

Adding an avoidance is one function here decorated with :func:`register`: the choices of
``survival.avoid`` (and ``--help``) are this registry's names. One that needs D on the device
also gives ``device``, a pure function that computes its candidate in the step's compiled call
(``Context.candidate``).
"""

from __future__ import annotations

from collections.abc import Callable, Sequence
from dataclasses import dataclass
from typing import Any, NamedTuple

import jax
import jax.numpy as jnp
import numpy as np


@dataclass(frozen=True)
class Context:
    """What an avoidance may read at a step where the gate fired (normalised units)."""

    proposed: np.ndarray  # the base policy's action, in the box
    raw: np.ndarray  # the same before its clip
    candidate: np.ndarray  # the device's candidate (``device`` rules; else the proposal)
    low: np.ndarray  # the action box in the environment's units
    high: np.ndarray
    cfg: Any  # the SurvivalConfig (sorl.config reads this module: no import back)


class DeviceContext(NamedTuple):
    """What a device rule may read, inside the step's compiled call (JAX arrays)."""

    predict: Callable[[jax.Array, jax.Array], jax.Array]  # D(obs batch, action batch)
    recover: Callable[[jax.Array], jax.Array] | None  # the recovery actor on an obs batch
    obs: jax.Array
    proposed: jax.Array
    key: jax.Array  # this step's key of the layer's stream (rules with ``draws``)
    cfg: Any  # the SurvivalConfig


#: DeviceContext -> the candidate action, computed on the device with the step's D values
DeviceRule = Callable[[DeviceContext], jax.Array]


class Avoidance(NamedTuple):
    host: Callable[[Context], np.ndarray]
    device: DeviceRule | None  # the candidate computed on the device, with the step
    draws: bool = False  # whether ``device`` draws random numbers (the layer's key advances)
    recovery: bool = False  # whether ``device`` reads the recovery actor (which then learns)


REGISTRY: dict[str, Avoidance] = {}


def register(*names: str, device: DeviceRule | None = None, draws: bool = False,
             recovery: bool = False) -> Callable[[Any], Any]:  # fmt: skip
    """Decorator: ``@register("brake")`` makes ``f(ctx) -> action`` the avoidance ``brake``."""

    def deco(fn: Callable[[Context], np.ndarray]) -> Callable[[Context], np.ndarray]:
        for name in names:
            REGISTRY[name] = Avoidance(fn, device, draws, recovery)
        return fn

    return deco


def paper_action(raw: np.ndarray, low: np.ndarray, high: np.ndarray) -> np.ndarray:
    """-a in the environment's units, clipped to [low, high]; normalised in and out."""
    half = (high - low) / 2.0
    env = low + (np.asarray(raw, np.float32) + 1.0) * half
    out = np.clip(-env, low, high)
    return ((out - low) / half - 1.0).astype(np.float32)


def reflect_action(a: np.ndarray) -> np.ndarray:
    """Reflection about the centre of the action box: -a in normalised units."""
    return (-np.asarray(a, np.float32)).astype(np.float32)


def brake_action(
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


@register("paper")
def paper(ctx: Context) -> np.ndarray:
    return paper_action(ctx.raw, ctx.low, ctx.high)


@register("reflect", "negate")
def reflect(ctx: Context) -> np.ndarray:
    return reflect_action(ctx.proposed)


@register("brake")
def brake(ctx: Context) -> np.ndarray:
    c = ctx.cfg
    return brake_action(ctx.proposed, c.brake_throttle_dims, c.brake_dims, c.brake_value)


def _min_danger_device(dc: DeviceContext) -> jax.Array:
    c = dc.cfg
    return min_danger(dc.predict, dc.obs, dc.proposed, dc.key, c.min_danger_candidates,
                      c.min_danger_sigma)  # fmt: skip


@register("min-danger", device=_min_danger_device, draws=True)
def min_danger_rule(ctx: Context) -> np.ndarray:
    return np.asarray(ctx.candidate, np.float32)


def _recovery_device(dc: DeviceContext) -> jax.Array:
    assert dc.recover is not None
    return dc.recover(dc.obs[None])[0]


@register("recovery", device=_recovery_device, recovery=True)
def recovery_rule(ctx: Context) -> np.ndarray:
    """The recovery actor's action (sorl.survival.recovery): trained to minimise D(s, .)."""
    return np.asarray(ctx.candidate, np.float32)


def get(sc: Any, user: Callable[[np.ndarray], np.ndarray] | None = None) -> Avoidance:
    """The avoidance ``sc.avoid`` names, or a user's f(a) on normalised actions (clipped)."""
    if user is not None:
        return Avoidance(lambda ctx: np.clip(np.asarray(user(ctx.proposed), np.float32),
                                             -1.0, 1.0), None)  # fmt: skip
    try:
        return REGISTRY[sc.avoid]
    except KeyError:
        raise ValueError(f"unknown avoidance {sc.avoid!r}; choose one of "
                         f"{', '.join(REGISTRY)}") from None  # fmt: skip
