"""The survival layer: wraps any base agent into its SO- version (SO-DDPG, SO-TD3, SO-SAC).

Per step (section 4 of the paper): the base algorithm proposes a reward-based action; the NA
function rates the danger d (of the previous state-action by default); the gate decides whether the
agent is in danger; if so the avoidance action f(a) is executed instead. When an episode ends early
its pairs are labelled with f_d(i, n) and D is trained on them by supervised learning.
"""

from __future__ import annotations

import math
from typing import Any

import gymnasium as gym
import jax
import jax.numpy as jnp
import numpy as np

from sorl.agent import Agent, _as_obs
from sorl.config import TrainConfig
from sorl.errors import CheckpointError
from sorl.replay import DeviceRows, LabelledBuffer
from sorl.survival import avoid as avoidance
from sorl.survival import danger, labels
from sorl.survival.gate import Gate
from sorl.xla import donating_jit


def _head_tail(d: list[float]) -> tuple[float | None, float | None]:
    """Mean D over the first 4/5 of an episode's steps and over its final fifth."""
    if len(d) < 5:
        return None, None
    cut = int(0.8 * len(d))
    return float(np.mean(d[:cut])), float(np.mean(d[cut:]))


class SurvivalAgent(Agent):
    """A base agent plus the NA function, labels, gate and avoidance.

    ``label`` and ``avoid`` accept a user callable in place of a name: ``label(i, n)`` returns the
    labels of pairs i of an episode of n steps; ``avoid(a)`` maps a normalised action to another.

    Common random numbers: the survival layer draws from random streams of its own (D's
    initialisation, its minibatches, the min-danger candidates), so the base agent's streams
    (noise, replay sampling, its JAX key) are those of the base agent with the same seed. An SO
    run whose gate never fires is the base run, step for step.
    """

    survival = True

    def __init__(
        self,
        cfg: TrainConfig,
        obs_space: gym.Space,
        act_space: gym.Space,
        label: Any = None,
        avoid: Any = None,
    ):
        super().__init__(cfg, obs_space, act_space)
        sc = cfg.survival
        self.label_fn = labels.get(label if label is not None else sc.label)
        self.avoid_fn = avoidance.make(sc, self.low, self.high, avoid)
        self.danger = danger.make(sc, self.obs_dim, self.act_dim)
        self.dkey, k = jax.random.split(jax.random.fold_in(jax.random.PRNGKey(cfg.seed), 1))
        self.dstate = self.danger.init(k)
        self.drng = np.random.Generator(np.random.PCG64(np.random.SeedSequence([cfg.seed, 1])))
        self.labelled = LabelledBuffer(sc.buffer_size, self.obs_dim, self.act_dim)
        self.drows = DeviceRows(self.labelled)
        self.terminations = 0
        self._dloss: Any = None
        self.gate = Gate(sc, self.obs_dim, self.act_dim)
        self._proposed: np.ndarray | None = None
        self._fired_now = False
        self._ep_obs: list[np.ndarray] = []
        self._ep_act: list[np.ndarray] = []
        self._ep_fired = 0
        self._ep_d: list[float] = []

        predict = self.danger.predict
        explore_fn = self.explore_fn
        update_fn = self.update_fn
        dupdate = self.danger.update
        policy = self.algo.policy
        k_cand, sigma = sc.min_danger_candidates, sc.min_danger_sigma
        # Only what the configured gate and avoidance read is computed: a step's cost matters.
        need_prop = sc.gate_on == "proposed"
        need_prev = not need_prop
        need_min = sc.avoid == "min-danger" and avoid is None
        # Only min-danger avoidance draws from D's key: for the others the compiled calls take
        # None in its place (a key in and out would cost a step a copy and two transfers).
        self._draws = need_min
        split = self.drows.split

        def draw(dkey: Any) -> tuple[Any, Any]:
            """(the stream's next key, the min-danger candidates' key). Only min-danger avoidance
            draws from this stream: for the others it stays put, as a split nobody reads would
            cost every step a dozen compiled kernels (threefry's rounds)."""
            if need_min:
                nxt, kc = jax.random.split(dkey)
                return nxt, kc
            return dkey, dkey

        def dupdate_at(ds: Any, rows: jax.Array, idx: jax.Array) -> tuple[Any, jax.Array]:
            """D's update on its labelled pairs at ``idx``, gathered on the device."""
            return dupdate(ds, split(rows, idx))

        def rate(
            dparams: Any,
            obs: jax.Array,
            a: jax.Array,
            prev_obs: jax.Array,
            prev_act: jax.Array,
            kc: jax.Array,
        ) -> jax.Array:
            """[min-danger candidate, D of the previous pair, D of the proposal] in one vector:
            with the action, one device-to-host copy per step instead of four."""
            d_prev = (
                predict(dparams, prev_obs[None], prev_act[None])[0] if need_prev else jnp.float32(0)
            )
            d_prop = predict(dparams, obs[None], a[None])[0] if need_prop else jnp.float32(0)
            a_min = (
                avoidance.min_danger(lambda o, c: predict(dparams, o, c), obs, a, kc, k_cand, sigma)
                if need_min
                else a
            )
            return jnp.concatenate([a_min, d_prev[None], d_prop[None]])

        def so_explore(
            params: Any,
            dparams: Any,
            obs: jax.Array,
            prev_obs: jax.Array,
            prev_act: jax.Array,
            noise: jax.Array,
            pull: jax.Array,
            rand_a: jax.Array,
            use_rand: jax.Array,
            key: jax.Array,
            dkey: jax.Array,
        ) -> tuple[jax.Array, jax.Array, jax.Array]:
            packed, key = explore_fn(params, obs, noise, pull, rand_a, use_rand, key)
            dkey, kc = draw(dkey)
            rated = rate(dparams, obs, packed[: self.act_dim], prev_obs, prev_act, kc)
            return jnp.concatenate([packed, rated]), key, dkey

        def so_policy(
            params: Any,
            dparams: Any,
            obs: jax.Array,
            prev_obs: jax.Array,
            prev_act: jax.Array,
            dkey: jax.Array,
        ) -> tuple[jax.Array, jax.Array]:
            a = policy(params, obs[None])[0]
            dkey, kc = draw(dkey)
            return jnp.concatenate([a, a, rate(dparams, obs, a, prev_obs, prev_act, kc)]), dkey

        def so_update(
            state: Any, batch: dict, key: jax.Array, ds: Any, rows: jax.Array, idx: jax.Array
        ) -> tuple[Any, ...]:
            state, m, key = update_fn(state, batch, key)
            ds, dl = dupdate_at(ds, rows, idx)
            return state, m, key, ds, dl

        def so_update_explore(
            state: Any, batch: dict, key: jax.Array, ds: Any, rows: jax.Array, idx: jax.Array,
            explore_args: tuple, dkey: Any,
        ) -> tuple[Any, ...]:
            """Both updates, then the next step's exploring action and ratings from the updated
            networks: the two calls of a step as one program."""
            state, m, key, ds, dl = so_update(state, batch, key, ds, rows, idx)
            packed, key, dkey = so_explore(state.actor, ds.params, *explore_args, key, dkey)
            return state, m, key, ds, dl, packed, dkey

        def update_so_explore(
            state: Any, batch: dict, key: jax.Array, dparams: Any, explore_args: tuple,
            dkey: jax.Array,
        ) -> tuple[Any, ...]:
            """The base update (no labels for D yet), then the next step's exploring action."""
            state, m, key = update_fn(state, batch, key)
            packed, key, dkey = so_explore(state.actor, dparams, *explore_args, key, dkey)
            return state, m, key, packed, dkey

        self._so_explore = jax.jit(so_explore)
        self._so_policy = jax.jit(so_policy)
        self._so_update = donating_jit(so_update, (0, 3))
        self._so_update_explore = donating_jit(so_update_explore, (0, 3))
        self._update_so_explore = donating_jit(update_so_explore, (0,))
        self._d_update = donating_jit(dupdate_at, (0,))
        self._predict = jax.jit(predict)

    def _dkey_in(self) -> jax.Array | None:
        """D's key as the compiled calls take it: None where nothing draws from it."""
        return self.dkey if self._draws else None

    def _dkey_out(self, dkey: jax.Array | None) -> None:
        if dkey is not None:
            self.dkey = dkey

    # -- the gate ------------------------------------------------------------------------------
    def gate_ready(self) -> bool:
        return self.terminations >= self.cfg.survival.min_terminations

    def new_gate(self) -> Gate:
        """A gate with an empty memory (an evaluation's own)."""
        return Gate(self.cfg.survival, self.obs_dim, self.act_dim)

    def _through_gate(self, packed: Any, obs: np.ndarray, gate: Gate) -> tuple[
        np.ndarray, np.ndarray, bool, float
    ]:
        """(executed, proposed, fired, d) from one packed device result; updates ``gate``."""
        v, k = np.asarray(packed), self.act_dim
        a, raw, a_min = v[:k], v[k : 2 * k], v[2 * k : 3 * k]
        fired, d = gate.decide(float(v[3 * k]), float(v[3 * k + 1]), self.gate_ready())
        gate.remember(obs, a)
        return (self.avoid_fn(a, raw, a_min) if fired else a), a, fired, d

    def _explore_args(self, obs: np.ndarray) -> tuple[Any, ...]:
        """so_explore's inputs after the networks' parameters and before the keys."""
        noise, pull, rand_a, warm = self._explore_inputs()
        po, pa = self.gate.previous()
        return obs, po, pa, noise, pull, rand_a, warm

    def explore(self, obs: np.ndarray) -> tuple[np.ndarray, dict[str, Any]]:
        obs = _as_obs(obs)
        packed = self._take_prefetched(obs)
        if packed is None:
            packed, self.key, dkey = self._so_explore(
                self.state.actor, self.dstate.params, *self._explore_args(obs), self.key,
                self._dkey_in(),
            )
            self._dkey_out(dkey)
        v = np.asarray(packed)  # the step's one device-to-host copy
        self._raw = v[self.act_dim : 2 * self.act_dim]
        executed, self._proposed, fired, d = self._through_gate(v, obs, self.gate)
        self._fired_now = fired
        self._ep_fired += fired
        if math.isfinite(d):  # a Python float: no NumPy call per step
            self._ep_d.append(d)
        return executed, {"fired": fired, "danger": d, "proposed": self._proposed}

    def gated_policy(self, obs: np.ndarray, gate: Gate) -> tuple[np.ndarray, bool, float]:
        """Deterministic action through ``gate``, in environment units (the caller passes each
        reward to ``gate.reward``)."""
        obs = np.asarray(obs, np.float32)
        po, pa = gate.previous()
        packed, dkey = self._so_policy(
            self.state.actor, self.dstate.params, obs, po, pa, self._dkey_in()
        )
        self._dkey_out(dkey)
        executed, _, fired, d = self._through_gate(packed, obs, gate)
        return self.to_env(executed), fired, d

    def danger_of(self, obs: np.ndarray, act: np.ndarray) -> np.ndarray:
        """D(s, a) for batches of observations and environment-unit actions."""
        obs = np.atleast_2d(np.asarray(obs, np.float32))
        a = np.atleast_2d(self.to_norm(act))
        return np.asarray(self._predict(self.dstate.params, obs, a))

    # -- learning ------------------------------------------------------------------------------
    def _pair_action(self, executed: np.ndarray) -> np.ndarray:
        """The action of this step's pair for D: the executed one, or the proposal (``store``)."""
        if self.cfg.survival.store == "proposed" and self._proposed is not None:
            return self._proposed
        return executed

    def _stored_action(self, executed: np.ndarray) -> np.ndarray:
        if self._fired_now and self.cfg.survival.store == "executed":
            return executed
        # the proposal, as the base agent stores it (before clipping where it stores so)
        return super()._stored_action(self._pair_action(executed))

    def observe(
        self,
        obs: np.ndarray,
        action: np.ndarray,
        reward: float,
        next_obs: np.ndarray,
        terminated: bool,
        truncated: bool,
    ) -> None:
        super().observe(obs, action, reward, next_obs, terminated, truncated)
        self._ep_obs.append(np.asarray(obs, np.float32))
        self._ep_act.append(np.asarray(self._pair_action(action), np.float32))
        self.gate.reward(reward)

    def _dbatch(self) -> tuple[jax.Array, np.ndarray]:
        """(the device rows, D's minibatch indices): the D update's arguments after its state."""
        idx = self.drng.integers(0, self.labelled.size, self.cfg.survival.batch_size)
        return self.drows.rows, idx.astype(np.int32)

    def train_step(self, next_obs: np.ndarray | None = None) -> None:
        """The base update(s) with D's, as :meth:`Agent.train_step`; ``next_obs`` fuses the next
        step's exploring action into the call when that call is the step's only one
        (``updates_per_step`` and ``survival.updates_per_step`` 1, the defaults)."""
        d_ready = self.labelled.size > 0
        if not self.ready():
            if d_ready:
                for _ in range(self.cfg.survival.updates_per_step):
                    self.dstate, self._dloss = self._d_update(self.dstate, *self._dbatch())
            return
        single = self.cfg.updates_per_step == 1 and self.cfg.survival.updates_per_step == 1
        if next_obs is not None and single:
            self._fused_step(next_obs, d_ready)
            return
        for _ in range(self.cfg.updates_per_step):
            batch = self._sample()
            if d_ready:
                self.state, self.metrics, self.key, self.dstate, self._dloss = self._so_update(
                    self.state, batch, self.key, self.dstate, *self._dbatch()
                )
            else:
                self.state, self.metrics, self.key = self._update(self.state, batch, self.key)
            self.updates += 1
        for _ in range(self.cfg.survival.updates_per_step - 1):
            if d_ready:
                self.dstate, self._dloss = self._d_update(self.dstate, *self._dbatch())

    def _fused_step(self, next_obs: np.ndarray, d_ready: bool) -> None:
        # the base generator's draws in the unfused step's order: replay indices, then the next
        # step's noise (D's batch comes from its own generator)
        batch = self._sample()
        obs = _as_obs(next_obs)
        args = self._explore_args(obs)
        if d_ready:
            (self.state, self.metrics, self.key, self.dstate, self._dloss, packed,
             dkey) = self._so_update_explore(self.state, batch, self.key, self.dstate,
                                             *self._dbatch(), args, self._dkey_in())
        else:
            self.state, self.metrics, self.key, packed, dkey = self._update_so_explore(
                self.state, batch, self.key, self.dstate.params, args, self._dkey_in())
        self._dkey_out(dkey)
        self._prefetched = (obs, packed)
        self.updates += 1

    def begin_episode(self) -> None:
        super().begin_episode()
        self.gate.reset()
        self._ep_obs, self._ep_act, self._ep_fired, self._ep_d = [], [], 0, []

    def end_episode(
        self, terminated: bool, truncated: bool, info: dict[str, Any]
    ) -> dict[str, Any]:
        """Label the episode's pairs: f_d(i, n) on early termination, 0 (or skip) on survival."""
        n = len(self._ep_obs)
        labelled = 0
        # an episode the simulator cut short says nothing about danger: no labels either way
        failed = bool(info.get("sim_failure"))
        if n and terminated and not failed:
            y = labels.episode_labels(self.label_fn, n)
            pos = self.labelled.extend(np.stack(self._ep_obs), np.stack(self._ep_act), y)
            self.drows.write(self.labelled, pos)
            self.terminations += 1
            labelled = n
        elif (
            n
            and truncated
            and not failed
            and (self.cfg.survival.survived == "zero")
        ):
            pos = self.labelled.extend(
                np.stack(self._ep_obs), np.stack(self._ep_act), np.zeros(n, np.float32)
            )
            self.drows.write(self.labelled, pos)
            labelled = n
        head, tail = _head_tail(self._ep_d)
        stats = {
            "gate_activations": int(self._ep_fired),
            "danger_head": head,
            "danger_tail": tail,
            "mean_danger": float(np.mean(self._ep_d)) if self._ep_d else None,
            "max_danger": float(np.max(self._ep_d)) if self._ep_d else None,
            "labelled": labelled,
            "danger_loss": float(self._dloss) if self._dloss is not None else None,
        }
        self._ep_obs, self._ep_act = [], []
        return stats

    def losses(self) -> dict[str, float]:
        out = super().losses()
        if self._dloss is not None:
            out["danger_loss"] = float(self._dloss)
        return out

    def state_dict(self) -> dict[str, Any]:
        d = super().state_dict()
        d["survival"] = {
            "dstate": jax.device_get(self.dstate),
            "labelled": self.labelled.state_dict(),
            "terminations": self.terminations,
            "dloss": None if self._dloss is None else float(self._dloss),
            "dkey": np.asarray(self.dkey),
            "drng": self.drng.bit_generator.state,
        }
        return d

    def load_state_dict(self, d: dict[str, Any]) -> None:
        super().load_state_dict(d)
        s = d["survival"]
        self.dstate = danger.restore(s["dstate"], self.dstate)
        self.labelled.load_state_dict(s["labelled"])
        self.drows.load(self.labelled)
        self.terminations = int(s["terminations"])
        if "dkey" not in s:
            raise CheckpointError(
                "checkpoint was written by sorl before the survival layer had random streams of "
                "its own (2026-12-12); retrain the run with this version"
            )
        self.dkey = jnp.asarray(s["dkey"])
        self.drng.bit_generator.state = s["drng"]
        self._dloss = None if s["dloss"] is None else jnp.asarray(s["dloss"], jnp.float32)
