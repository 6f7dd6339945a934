"""The NA function D(s, a | θ3) in [0, 1] and its supervised update.

θ3 is held as one flat float32 vector, the :class:`sorl.nets.Danger` network's leaves (in
``jax.tree`` order) raveled end to end, and Adam's moments likewise. The arithmetic is the
per-leaf version's; what changes is the compiled update: one Adam kernel for all of D instead of
three per leaf (43 kernels become 29), which is most of what D's update costs a training step,
since its 2 MFLOP are small beside each kernel's fixed cost (issue 10).
"""

from __future__ import annotations

from typing import Any, NamedTuple

import jax
import jax.numpy as jnp
import numpy as np
import optax

from sorl.config import SurvivalConfig
from sorl.errors import CheckpointError
from sorl.nets import Danger


class DangerState(NamedTuple):
    params: jax.Array  # θ3, flat: see :func:`make`'s ``unflatten``
    opt: optax.OptState


class DangerModel(NamedTuple):
    """Pure functions: ``init(key)``, ``predict(params, obs, act)``, ``update(state, batch,
    actor)`` (``actor``: the base policy's parameters, which a TD critic reads);
    ``unflatten(params)`` gives the network's parameter tree (flax's ``{"params": ...}``) and
    ``flatten(tree)`` the flat vector back."""

    init: Any
    predict: Any
    update: Any
    unflatten: Any
    flatten: Any


def _end_to_end(arrays: list[Any]) -> jax.Array:
    """``arrays`` raveled and laid end to end: the flat layout of θ3 and of Adam's moments."""
    return jnp.concatenate([jnp.ravel(jnp.asarray(x)) for x in arrays])


class FlatNet(NamedTuple):
    """D's network with its parameters as one flat vector: ``init(key)`` (flat θ),
    ``logits(θ, obs, act)``, and the two layouts' converters."""

    init: Any
    logits: Any
    unflatten: Any
    flatten: Any


def flat_net(hidden: tuple[int, ...], obs_dim: int, act_dim: int) -> FlatNet:
    """The :class:`sorl.nets.Danger` network of ``hidden`` sizes on flat parameters."""
    net = Danger(hidden)
    o, a = jnp.zeros((1, obs_dim)), jnp.zeros((1, act_dim))
    shapes_tree = jax.eval_shape(net.init, jax.random.PRNGKey(0), o, a)
    leaves, treedef = jax.tree.flatten(shapes_tree)
    shapes = [x.shape for x in leaves]
    ends = np.cumsum([int(np.prod(s)) for s in shapes]).tolist()
    starts = [0, *ends[:-1]]

    def unflatten(theta: jax.Array) -> Any:
        return jax.tree.unflatten(
            treedef, [theta[i:j].reshape(s) for i, j, s in zip(starts, ends, shapes, strict=True)]
        )

    def flatten(tree: Any) -> jax.Array:
        return _end_to_end(jax.tree.leaves(tree))

    def init(key: jax.Array) -> jax.Array:
        return flatten(net.init(key, o, a))

    def logits(theta: jax.Array, obs: jax.Array, act: jax.Array) -> jax.Array:
        return net.apply(unflatten(theta), obs, act)

    return FlatNet(init, logits, unflatten, flatten)


def make(cfg: SurvivalConfig, obs_dim: int, act_dim: int) -> DangerModel:
    """The paper's D: trained by supervised learning on the labels of early-ended episodes."""
    fn = flat_net(cfg.hidden, obs_dim, act_dim)
    unflatten, flatten, logits = fn.unflatten, fn.flatten, fn.logits
    tx = optax.adam(cfg.lr)

    def init(key: jax.Array) -> DangerState:
        theta = fn.init(key)
        return DangerState(theta, tx.init(theta))

    def predict(theta: jax.Array, obs: jax.Array, act: jax.Array) -> jax.Array:
        return jax.nn.sigmoid(logits(theta, obs, act))

    def loss_fn(theta: jax.Array, b: dict[str, jax.Array]) -> jax.Array:
        z = logits(theta, b["obs"], b["act"])
        if cfg.loss == "bce":
            return jnp.mean(optax.sigmoid_binary_cross_entropy(z, b["label"]))
        # The paper's choice: squared error on the sigmoid output.
        return jnp.mean((jax.nn.sigmoid(z) - b["label"]) ** 2)

    def update(state: DangerState, b: dict[str, jax.Array],
               actor: Any = None) -> tuple[DangerState, jax.Array]:  # fmt: skip
        del actor  # the labels already say what the policy did
        loss, g = jax.value_and_grad(loss_fn)(state.params, b)
        u, opt = tx.update(g, state.opt, state.params)
        return DangerState(optax.apply_updates(state.params, u), opt), loss

    return DangerModel(init, predict, update, unflatten, flatten)


def restore(saved: Any, like: DangerState) -> DangerState:
    """A checkpoint's D state as ``like``'s structure. Checkpoints written before D was flat
    (before 2026-12-13) hold each layer's arrays apart: they are raveled in ``jax.tree`` order,
    which is the flat layout, so an old run resumes where it stopped."""
    new = jax.tree.leaves(saved)
    treedef = jax.tree.structure(like)
    if len(new) == treedef.num_leaves:
        flat = [jnp.asarray(x) for x in new]
    else:
        # per-leaf layout: params (n leaves), then Adam's count, mu (n), nu (n)
        n = (len(new) - 1) // 3
        if len(new) != 3 * n + 1 or treedef.num_leaves != 4:
            raise CheckpointError(
                f"checkpoint's NA-function state has {len(new)} arrays, expected "
                f"{treedef.num_leaves}; use the config the checkpoint was written with"
            )
        flat = [_end_to_end(new[:n]), jnp.asarray(new[n]), _end_to_end(new[n + 1 : 2 * n + 1]),
                _end_to_end(new[2 * n + 1 :])]
    for x, y in zip(flat, jax.tree.leaves(like), strict=True):
        if x.shape != y.shape:
            raise CheckpointError(
                "checkpoint's NA-function sizes differ from the config (survival.hidden); "
                "use the config the checkpoint was written with"
            )
    return jax.tree.unflatten(treedef, flat)
