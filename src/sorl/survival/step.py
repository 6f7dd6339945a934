"""The survival layer's device part (:class:`sorl.step.LayerCore`): what the compiled step
rates and how D (and the recovery actor) learn.

At each step D rates the previous pair (or the proposal, ``gate_on``) and, where the
avoidance computes its candidate on the device (min-danger, recovery), that candidate; the
host's gate then decides from them (:mod:`sorl.survival.gate`). Only what the configured gate and
avoidance read is computed: a step's cost matters.
"""

from __future__ import annotations

from collections.abc import Callable
from typing import Any, NamedTuple

import jax
import jax.numpy as jnp
import numpy as np

from sorl.config import SurvivalConfig
from sorl.step import LayerCore
from sorl.survival.avoid import Avoidance, DeviceContext
from sorl.survival.danger import DangerModel
from sorl.survival.recovery import Recovery


class WithRecovery(NamedTuple):
    """The layer's device state when a recovery actor learns beside D."""

    danger: Any
    recovery: Any


def danger_state(lstate: Any) -> Any:
    """D's part of the layer's device state (all of it without a recovery actor)."""
    return lstate.danger if isinstance(lstate, WithRecovery) else lstate


def rated(v: np.ndarray, k: int) -> tuple[np.ndarray, float, float]:
    """The host's view of :func:`core`'s ratings of a ``k``-d action: (the avoidance's
    candidate, D of the previous pair, D of the proposal)."""
    return v[:k], float(v[k]), float(v[k + 1])


def core(sc: SurvivalConfig, danger: DangerModel, batch: Callable[[Any], dict[str, Any]],
         avoidance: Avoidance, recovery: Recovery | None = None) -> LayerCore:  # fmt: skip
    """The layer core of NA function ``danger``; ``batch`` turns the host's layer batch into
    D's minibatch inside the compiled step (the labelled pairs' device rows gathered, or the
    transitions as they are); ``recovery``: the recovery actor, with ``avoid = "recovery"``."""
    predict = danger.predict
    need_prop = sc.gate_on == "proposed"
    need_prev = not need_prop
    device = avoidance.device
    gated = sc.danger == "td" and sc.danger_policy == "gated"

    def rate(lparams: Any, obs: jax.Array, a: jax.Array, prev: tuple[jax.Array, jax.Array],
             key: Any) -> tuple[jax.Array, jax.Array, jax.Array]:  # fmt: skip
        """(the avoidance's candidate, D of the previous pair, D of the proposal); 0.0 for a
        D the gate does not read, the proposal for a candidate the avoidance does not use."""
        dparams, rparams = lparams if recovery is not None else (lparams, None)
        prev_obs, prev_act = prev
        d_prev = (
            predict(dparams, prev_obs[None], prev_act[None])[0] if need_prev else jnp.float32(0)
        )
        d_prop = predict(dparams, obs[None], a[None])[0] if need_prop else jnp.float32(0)
        if device is None:
            return a, d_prev, d_prop
        recover = None if recovery is None else (lambda o: recovery.act(rparams, o))
        dc = DeviceContext(lambda o, c: predict(dparams, o, c), recover, obs, a, key, sc)
        return device(dc), d_prev, d_prop

    def update(lstate: Any, lbatch: Any, base: Any) -> tuple[Any, jax.Array]:
        b = batch(lbatch)
        if recovery is None:
            return danger.update(lstate, b, base.actor)
        follow = (base.actor, lstate.recovery.params) if gated else base.actor
        ds, loss = danger.update(lstate.danger, b, follow)
        rs, _ = recovery.update(lstate.recovery, ds.params, b["obs"])
        return WithRecovery(ds, rs), loss

    def params(lstate: Any) -> Any:
        dparams = danger_state(lstate).params
        return dparams if recovery is None else (dparams, lstate.recovery.params)

    return LayerCore(rate=rate, update=update, params=params, draws=avoidance.draws)
