"""The survival layer's compiled step: :func:`make_step` returns pure functions of one carried
state (:class:`Carry`) whose action output is one named :class:`StepOut`.

A step of SO-DDPG is: the base policy proposes an exploring action; D rates the previous pair
(or the proposal); the min-danger candidate is drawn where that avoidance is configured; the
updates of the base algorithm and of D run on their minibatches. The host's gate then decides
from the StepOut (:mod:`sorl.survival.gate`). Only what the configured gate and avoidance read
is computed: a step's cost matters.
"""

from __future__ import annotations

from collections.abc import Callable
from typing import Any, NamedTuple

import jax
import jax.numpy as jnp
import numpy as np

from sorl.config import SurvivalConfig
from sorl.survival import avoid as avoidance
from sorl.xla import donating_jit


class Carry(NamedTuple):
    """What the step's calls consume and return."""

    state: Any  # the base algorithm's training state (actor, critics, targets, optimisers)
    dstate: Any  # D's training state
    key: jax.Array  # the base agent's key: its streams are the base agent's (common numbers)
    # D's key; None where nothing draws from it (every avoidance but min-danger): a key in and
    # out of each call would cost a step a copy and two transfers.
    dkey: jax.Array | None


class Inputs(NamedTuple):
    """The host's inputs of an exploring step: the observation, the gate's previous pair, and
    the base agent's noise draws (``Agent._explore_inputs``)."""

    obs: Any
    prev_obs: Any
    prev_act: Any
    noise: Any
    pull: Any
    rand_a: Any
    use_rand: Any


class StepOut(NamedTuple):
    """One step's action facts, in normalised units."""

    action: np.ndarray  # the base policy's action, in the box (noise included when exploring)
    raw: np.ndarray  # the same before the clip
    a_min: np.ndarray  # the min-danger candidate (the action, unless avoidance is min-danger)
    d_prev: float  # D of the previous pair (0.0 unless the gate reads it)
    d_prop: float  # D of the proposed pair (0.0 unless the gate reads it)

    @staticmethod
    def pack(action: jax.Array, raw: jax.Array, a_min: jax.Array, d_prev: jax.Array,
             d_prop: jax.Array) -> jax.Array:  # fmt: skip
        """On the device, one vector: a step makes one device-to-host copy, not five."""
        return jnp.concatenate([action, raw, a_min, d_prev[None], d_prop[None]])

    @classmethod
    def unpack(cls, packed: Any, k: int) -> StepOut:
        """The host's view of :meth:`pack`'s vector for a ``k``-d action."""
        v = np.asarray(packed)
        return cls(v[:k], v[k : 2 * k], v[2 * k : 3 * k], float(v[3 * k]), float(v[3 * k + 1]))


class Step(NamedTuple):
    """The survival layer's calls. Those that update consume their Carry (donated)."""

    #: (carry, inputs) -> (carry, packed StepOut): an exploring step's action and ratings
    explore: Callable[..., tuple[Carry, jax.Array]]
    #: (carry, obs, prev_obs, prev_act) -> (carry, packed StepOut): the deterministic policy's
    policy: Callable[..., tuple[Carry, jax.Array]]
    #: (carry, batch) -> (carry, metrics): the base update alone (D has no labels yet)
    base_update: Callable[..., tuple[Carry, Any]]
    #: (carry, batch, rows, idx) -> (carry, metrics, D's loss): both updates
    update: Callable[..., tuple[Carry, Any, jax.Array]]
    #: (carry, rows, idx) -> (carry, D's loss): D's update alone
    d_update: Callable[..., tuple[Carry, jax.Array]]
    #: (carry, batch, inputs) -> (carry, metrics, packed): the base update, then the next
    #: step's exploring action from the updated actor, as one program
    base_update_explore: Callable[..., tuple[Carry, Any, jax.Array]]
    #: (carry, batch, rows, idx, inputs) -> (carry, metrics, D's loss, packed): both updates,
    #: then the next step's action and ratings from the updated networks, as one program
    update_explore: Callable[..., tuple[Carry, Any, jax.Array, jax.Array]]
    #: (D's params, obs batch, action batch) -> D(s, a)
    predict: Callable[..., jax.Array]
    #: whether the calls draw from D's key (min-danger avoidance); else Carry.dkey is None
    draws: bool


def make_step(sc: SurvivalConfig, algo: Any, danger: Any, split: Callable[..., Any],
              explore_core: Callable[..., tuple[jax.Array, jax.Array, jax.Array]],
              update_core: Callable[..., tuple[Any, Any, jax.Array]],
              user_avoid: bool) -> Step:  # fmt: skip
    """The calls of the survival layer on ``algo`` (the base algorithm) with NA function
    ``danger``: ``explore_core``/``update_core`` are the base agent's pure exploring action and
    update (:class:`sorl.agent.Agent`), ``split`` gathers D's minibatch from its device rows.
    ``user_avoid``: the avoidance is the user's callable (no min-danger candidates)."""
    predict, policy = danger.predict, algo.policy
    k_cand, sigma = sc.min_danger_candidates, sc.min_danger_sigma
    need_prop = sc.gate_on == "proposed"
    need_prev = not need_prop
    need_min = sc.avoid == "min-danger" and not user_avoid

    def draw(dkey: Any) -> tuple[Any, Any]:
        """(the stream's next key, the min-danger candidates' key). Only min-danger avoidance
        draws from this stream: for the others it stays put, as a split nobody reads would
        cost every step a dozen compiled kernels (threefry's rounds)."""
        if need_min:
            nxt, kc = jax.random.split(dkey)
            return nxt, kc
        return dkey, dkey

    def rate(dparams: Any, obs: jax.Array, a: jax.Array, prev_obs: jax.Array,
             prev_act: jax.Array, kc: Any) -> tuple[jax.Array, jax.Array, jax.Array]:  # fmt: skip
        """(min-danger candidate, D of the previous pair, D of the proposal)."""
        d_prev = (
            predict(dparams, prev_obs[None], prev_act[None])[0] if need_prev else jnp.float32(0)
        )
        d_prop = predict(dparams, obs[None], a[None])[0] if need_prop else jnp.float32(0)
        a_min = (
            avoidance.min_danger(lambda o, c: predict(dparams, o, c), obs, a, kc, k_cand, sigma)
            if need_min
            else a
        )
        return a_min, d_prev, d_prop

    def explore_kernel(params: Any, dparams: Any, x: Inputs, key: jax.Array,
                       dkey: Any) -> tuple[jax.Array, jax.Array, Any]:  # fmt: skip
        """(packed StepOut, key, dkey) of an exploring step."""
        a, raw, key = explore_core(params, x.obs, x.noise, x.pull, x.rand_a, x.use_rand, key)
        dkey, kc = draw(dkey)
        return StepOut.pack(a, raw, *rate(dparams, x.obs, a, x.prev_obs, x.prev_act, kc)), key, dkey

    def policy_kernel(params: Any, dparams: Any, obs: jax.Array, prev_obs: jax.Array,
                      prev_act: jax.Array, dkey: Any) -> tuple[jax.Array, Any]:  # fmt: skip
        a = policy(params, obs[None])[0]
        dkey, kc = draw(dkey)
        return StepOut.pack(a, a, *rate(dparams, obs, a, prev_obs, prev_act, kc)), dkey

    def d_update(c: Carry, rows: jax.Array, idx: jax.Array) -> tuple[Carry, jax.Array]:
        ds, dl = danger.update(c.dstate, split(rows, idx))
        return c._replace(dstate=ds), dl

    def base_update(c: Carry, batch: dict) -> tuple[Carry, Any]:
        state, m, key = update_core(c.state, batch, c.key)
        return c._replace(state=state, key=key), m

    def update(c: Carry, batch: dict, rows: jax.Array, idx: jax.Array) -> tuple[Any, ...]:
        c, m = base_update(c, batch)
        c, dl = d_update(c, rows, idx)
        return c, m, dl

    def with_action(c: Carry, x: Inputs) -> tuple[Carry, jax.Array]:
        packed, key, dkey = explore_kernel(c.state.actor, c.dstate.params, x, c.key, c.dkey)
        return c._replace(key=key, dkey=dkey), packed

    def base_update_explore(c: Carry, batch: dict, x: Inputs) -> tuple[Any, ...]:
        c, m = base_update(c, batch)
        c, packed = with_action(c, x)
        return c, m, packed

    def update_explore(c: Carry, batch: dict, rows: jax.Array, idx: jax.Array,
                       x: Inputs) -> tuple[Any, ...]:  # fmt: skip
        c, m, dl = update(c, batch, rows, idx)
        c, packed = with_action(c, x)
        return c, m, dl, packed

    # The two calls that read the state without consuming it return only the keys: returning
    # the state would copy it every step.
    explore_jit = jax.jit(explore_kernel)
    policy_jit = jax.jit(policy_kernel)

    def explore(c: Carry, x: Inputs) -> tuple[Carry, jax.Array]:
        packed, key, dkey = explore_jit(c.state.actor, c.dstate.params, x, c.key, c.dkey)
        return c._replace(key=key, dkey=dkey), packed

    def policy_step(c: Carry, obs: Any, prev_obs: Any, prev_act: Any) -> tuple[Carry, jax.Array]:
        packed, dkey = policy_jit(c.state.actor, c.dstate.params, obs, prev_obs, prev_act,
                                  c.dkey)  # fmt: skip
        return c._replace(dkey=dkey), packed

    return Step(
        explore=explore,
        policy=policy_step,
        base_update=donating_jit(base_update, (0,)),
        update=donating_jit(update, (0,)),
        d_update=donating_jit(d_update, (0,)),
        base_update_explore=donating_jit(base_update_explore, (0,)),
        update_explore=donating_jit(update_explore, (0,)),
        predict=jax.jit(predict),
        draws=need_min,
    )
