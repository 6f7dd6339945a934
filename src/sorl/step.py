"""One agent's compiled step: a base algorithm composed with a layer, as pure functions of one
carried state (:class:`Carry`).

A step is: the base policy proposes an exploring action; the layer rates it on the device
(the survival layer: D of the previous pair or of the proposal, the min-danger candidate); the
updates of the base algorithm and of the layer run on their minibatches. :func:`make_step`
returns the calls; the host agent (:class:`sorl.agent.Agent`) decides from their output.
Without a layer (:data:`NO_LAYER`) the calls are the base algorithm's alone: the same programs.
"""

from __future__ import annotations

from collections.abc import Callable
from typing import Any, NamedTuple

import jax
import jax.numpy as jnp
import numpy as np

from sorl.algorithms import Algorithm
from sorl.xla import donating_jit


class Carry(NamedTuple):
    """What the step's calls consume and return."""

    base: Any  # the base algorithm's training state (actor, critics, targets, optimisers)
    layer: Any  # the layer's device state (None without a layer)
    key: jax.Array  # the base algorithm's key: its streams are the base agent's
    # The layer's key; None where nothing draws from it: a key in and out of each call would
    # cost a step a copy and two transfers.
    lkey: jax.Array | None


class Inputs(NamedTuple):
    """The host's inputs of an exploring step: the observation, the base agent's noise draws
    (:meth:`sorl.agent.Agent.explore`) and the layer's own inputs (the survival gate's previous
    pair)."""

    obs: Any
    noise: Any
    pull: Any
    rand_a: Any
    use_rand: Any
    layer: Any


class StepOut(NamedTuple):
    """One step's output on the host, in normalised units: the base policy's action, the same
    before the clip, and what the layer rated (its :attr:`LayerCore.rate` values, packed)."""

    action: np.ndarray
    raw: np.ndarray
    rated: np.ndarray

    @staticmethod
    def pack(action: jax.Array, raw: jax.Array, rated: tuple[jax.Array, ...]) -> jax.Array:
        """On the device, one vector: a step makes one device-to-host copy, not several."""
        return jnp.concatenate([action, raw, *(jnp.atleast_1d(r) for r in rated)])

    @classmethod
    def unpack(cls, packed: Any, k: int) -> StepOut:
        """The host's view of :meth:`pack`'s vector for a ``k``-d action."""
        v = np.asarray(packed)
        return cls(v[:k], v[k : 2 * k], v[2 * k :])


class LayerCore(NamedTuple):
    """A layer's device part: pure functions the step composes with the base algorithm's."""

    #: (layer params, obs, proposed action, layer inputs, key) -> arrays packed after the action
    rate: Callable[..., tuple[jax.Array, ...]]
    #: (layer state, layer batch, base state) -> (layer state, loss); None: it does not learn
    update: Callable[..., tuple[Any, jax.Array]] | None
    #: layer state -> what ``rate`` reads (D's parameters)
    params: Callable[[Any], Any]
    #: whether ``rate`` draws from the layer's key (else Carry.lkey is None)
    draws: bool


NO_LAYER = LayerCore(rate=lambda *_: (), update=None, params=lambda _: None, draws=False)


class Step(NamedTuple):
    """The calls of one agent. Those that learn consume their Carry (donated)."""

    #: (carry, inputs) -> (carry, packed StepOut): an exploring step's action and ratings
    explore: Callable[..., tuple[Carry, jax.Array]]
    #: (carry, obs, layer inputs) -> (carry, packed StepOut): the deterministic policy's
    policy: Callable[..., tuple[Carry, jax.Array]]
    #: (carry, batch, layer batch or None) -> (carry, metrics, layer loss or None)
    learn: Callable[..., tuple[Carry, Any, Any]]
    #: (carry, batch, layer batch or None, inputs) -> (carry, metrics, layer loss, packed):
    #: the updates, then the next step's action from the updated networks, as one program
    learn_explore: Callable[..., tuple[Carry, Any, Any, jax.Array]]
    #: (carry, layer batch) -> (carry, layer loss): the layer's update alone
    layer_learn: Callable[..., tuple[Carry, jax.Array]]


def make_step(algo: Algorithm, mu: np.ndarray, core: LayerCore = NO_LAYER) -> Step:
    """The calls of ``algo`` composed with the layer ``core``. ``mu``: the point the lineage's
    noise pulls the action towards (``pull`` 0 elsewhere: a + 0 * (mu - a) == a)."""
    mu_dev = jnp.asarray(mu)

    def propose(params: Any, x: Inputs, key: jax.Array) -> tuple[jax.Array, jax.Array, Any]:
        """(exploring action in the box, the same before the clip, the new key)."""
        key, k = jax.random.split(key)
        p = algo.act(params, x.obs[None], k)[0]
        raw = jnp.where(x.use_rand, x.rand_a, p + x.pull * (mu_dev - p) + x.noise)
        return jnp.clip(raw, -1.0, 1.0), raw, key

    def draw(lkey: Any) -> tuple[Any, Any]:
        """(the layer stream's next key, this step's key). Only a layer that draws advances
        it: a split nobody reads would cost every step a dozen compiled kernels."""
        if core.draws:
            nxt, k = jax.random.split(lkey)
            return nxt, k
        return lkey, lkey

    def explore_kernel(params: Any, lparams: Any, x: Inputs, key: jax.Array,
                       lkey: Any) -> tuple[jax.Array, jax.Array, Any]:  # fmt: skip
        a, raw, key = propose(params, x, key)
        lkey, k = draw(lkey)
        return StepOut.pack(a, raw, core.rate(lparams, x.obs, a, x.layer, k)), key, lkey

    def policy_kernel(params: Any, lparams: Any, obs: jax.Array, lx: Any,
                      lkey: Any) -> tuple[jax.Array, Any]:  # fmt: skip
        a = algo.policy(params, obs[None])[0]
        lkey, k = draw(lkey)
        return StepOut.pack(a, a, core.rate(lparams, obs, a, lx, k)), lkey

    def layer_learn(c: Carry, lbatch: Any) -> tuple[Carry, jax.Array]:
        assert core.update is not None
        ls, loss = core.update(c.layer, lbatch, c.base)
        return c._replace(layer=ls), loss

    def learn(c: Carry, batch: dict, lbatch: Any) -> tuple[Carry, Any, Any]:
        key, k = jax.random.split(c.key)
        state, m = algo.update(c.base, batch, k)
        c = c._replace(base=state, key=key)
        if lbatch is None:  # the layer has nothing to learn from yet
            return c, m, None
        c, loss = layer_learn(c, lbatch)
        return c, m, loss

    def acting(c: Carry, x: Inputs) -> tuple[Carry, jax.Array]:
        packed, key, lkey = explore_kernel(c.base.actor, core.params(c.layer), x, c.key, c.lkey)
        return c._replace(key=key, lkey=lkey), packed

    def learn_explore(c: Carry, batch: dict, lbatch: Any, x: Inputs) -> tuple[Any, ...]:
        c, m, loss = learn(c, batch, lbatch)
        c, packed = acting(c, x)
        return c, m, loss, packed

    # The two calls that read the state without consuming it take and return only what they
    # need: returning the state would copy it every step.
    explore_jit = jax.jit(explore_kernel)
    policy_jit = jax.jit(policy_kernel)

    def explore(c: Carry, x: Inputs) -> tuple[Carry, jax.Array]:
        packed, key, lkey = explore_jit(c.base.actor, core.params(c.layer), x, c.key, c.lkey)
        return c._replace(key=key, lkey=lkey), packed

    def policy(c: Carry, obs: Any, lx: Any) -> tuple[Carry, jax.Array]:
        packed, lkey = policy_jit(c.base.actor, core.params(c.layer), obs, lx, c.lkey)
        return c._replace(lkey=lkey), packed

    return Step(
        explore=explore,
        policy=policy,
        learn=donating_jit(learn, (0,)),
        learn_explore=donating_jit(learn_explore, (0,)),
        layer_learn=donating_jit(layer_learn, (0,)),
    )
