"""The survival layer's device part (:class:`sorl.step.LayerCore`): what the compiled step
rates and how D learns.

At each step D rates the previous pair (or the proposal, ``gate_on``) and, where the
avoidance computes its candidate on the device (min-danger), that candidate; the host's gate
then decides from them (:mod:`sorl.survival.gate`). Only what the configured gate and
avoidance read is computed: a step's cost matters.
"""

from __future__ import annotations

from collections.abc import Callable
from typing import Any

import jax
import jax.numpy as jnp
import numpy as np

from sorl.config import SurvivalConfig
from sorl.step import LayerCore
from sorl.survival.avoid import Avoidance
from sorl.survival.danger import DangerModel


def rated(v: np.ndarray, k: int) -> tuple[np.ndarray, float, float]:
    """The host's view of :func:`core`'s ratings of a ``k``-d action: (the avoidance's
    candidate, D of the previous pair, D of the proposal)."""
    return v[:k], float(v[k]), float(v[k + 1])


def core(sc: SurvivalConfig, danger: DangerModel, split: Callable[..., Any],
         avoidance: Avoidance) -> LayerCore:  # fmt: skip
    """The layer core of NA function ``danger``; ``split`` gathers D's minibatch from its
    device rows (:class:`sorl.replay.DeviceRows`)."""
    predict = danger.predict
    need_prop = sc.gate_on == "proposed"
    need_prev = not need_prop
    device = avoidance.device

    def rate(dparams: Any, obs: jax.Array, a: jax.Array, prev: tuple[jax.Array, jax.Array],
             key: Any) -> tuple[jax.Array, jax.Array, jax.Array]:  # fmt: skip
        """(the avoidance's candidate, D of the previous pair, D of the proposal); 0.0 for a
        D the gate does not read, the proposal for a candidate the avoidance does not use."""
        prev_obs, prev_act = prev
        d_prev = (
            predict(dparams, prev_obs[None], prev_act[None])[0] if need_prev else jnp.float32(0)
        )
        d_prop = predict(dparams, obs[None], a[None])[0] if need_prop else jnp.float32(0)
        cand = (
            device(lambda o, c: predict(dparams, o, c), obs, a, key, sc) if device is not None
            else a
        )  # fmt: skip
        return cand, d_prev, d_prop

    def update(dstate: Any, lbatch: tuple[jax.Array, jax.Array]) -> tuple[Any, jax.Array]:
        rows, idx = lbatch
        return danger.update(dstate, split(rows, idx))

    return LayerCore(rate=rate, update=update, params=lambda s: s.params,
                     draws=device is not None)  # fmt: skip
