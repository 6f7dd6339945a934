"""The survival layer: wraps any base agent into its SO- version (SO-DDPG, SO-TD3, SO-SAC).

Per step (section 4 of the paper): the base algorithm proposes a reward-based action; the NA
function rates the danger d (of the previous state-action by default); the gate decides whether the
agent is in danger; if so the avoidance action f(a) is executed instead. When an episode ends early
its pairs are labelled with f_d(i, n) and D is trained on them by supervised learning.
"""

from __future__ import annotations

from dataclasses import dataclass
from typing import Any

import gymnasium as gym
import jax
import jax.numpy as jnp
import numpy as np

from sorl.agent import Agent
from sorl.config import TrainConfig
from sorl.replay import LabelledBuffer
from sorl.survival import avoid as avoidance
from sorl.survival import danger, labels
from sorl.survival.gate import in_danger


@dataclass
class GateMemory:
    """What the gate needs from the previous step: s_{t-1}, a_{t-1} (proposed), r_{t-1}."""

    obs: np.ndarray | None = None
    act: np.ndarray | None = None
    reward: float = 0.0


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
        self.user_avoid = avoid
        self.danger = danger.make(sc, self.obs_dim, self.act_dim)
        self.key, k = jax.random.split(self.key)
        self.dstate = self.danger.init(k)
        self.labelled = LabelledBuffer(sc.buffer_size, self.obs_dim, self.act_dim)
        self.terminations = 0
        self.d_loss = float("nan")
        self._dloss: Any = None
        self.mem = GateMemory()
        self._ep_obs: list[np.ndarray] = []
        self._ep_act: list[np.ndarray] = []
        self._ep_fired = 0
        self._ep_d: list[float] = []

        predict = self.danger.predict
        explore_fn = self.explore_fn
        update_fn = self.update_fn
        dupdate = self.danger.update
        k_cand, sigma = sc.min_danger_candidates, sc.min_danger_sigma
        # Only what the configured gate and avoidance read is computed: a step's cost matters.
        need_prop = sc.gate_on == "proposed"
        need_prev = not need_prop
        need_min = sc.avoid == "min-danger" and avoid is None

        def rate(
            dparams: Any,
            obs: jax.Array,
            a: jax.Array,
            prev_obs: jax.Array,
            prev_act: jax.Array,
            kc: jax.Array,
        ) -> jax.Array:
            """[a, min-danger candidate, D of the previous pair, D of the proposal] in one vector:
            one device-to-host copy per step instead of four."""
            d_prev = (
                predict(dparams, prev_obs[None], prev_act[None])[0] if need_prev else jnp.float32(0)
            )
            d_prop = predict(dparams, obs[None], a[None])[0] if need_prop else jnp.float32(0)
            a_min = (
                avoidance.min_danger(lambda o, c: predict(dparams, o, c), obs, a, kc, k_cand, sigma)
                if need_min
                else a
            )
            return jnp.concatenate([a, a_min, d_prev[None], d_prop[None]])

        def so_explore(
            params: Any,
            dparams: Any,
            obs: jax.Array,
            prev_obs: jax.Array,
            prev_act: jax.Array,
            noise: jax.Array,
            rand_a: jax.Array,
            use_rand: jax.Array,
            key: jax.Array,
        ) -> tuple[jax.Array, jax.Array]:
            a, key = explore_fn(params, obs, noise, rand_a, use_rand, key)
            key, kc = jax.random.split(key)
            return rate(dparams, obs, a, prev_obs, prev_act, kc), key

        def so_policy(
            params: Any,
            dparams: Any,
            obs: jax.Array,
            prev_obs: jax.Array,
            prev_act: jax.Array,
            key: jax.Array,
        ) -> tuple[jax.Array, jax.Array]:
            a = self.algo.policy(params, obs[None])[0]
            key, kc = jax.random.split(key)
            return rate(dparams, obs, a, prev_obs, prev_act, kc), key

        def so_update(
            state: Any, batch: dict, key: jax.Array, ds: Any, dbatch: dict
        ) -> tuple[Any, ...]:
            state, m, key = update_fn(state, batch, key)
            ds, dl = dupdate(ds, dbatch)
            return state, m, key, ds, dl

        self._so_explore = jax.jit(so_explore)
        self._so_policy = jax.jit(so_policy)
        self._so_update = jax.jit(so_update, donate_argnums=(0, 3))
        self._d_update = jax.jit(dupdate, donate_argnums=(0,))
        self._predict = jax.jit(predict)

    # -- the gate ------------------------------------------------------------------------------
    def gate_ready(self) -> bool:
        return self.terminations >= self.cfg.survival.min_terminations

    def _unpack(self, packed: jax.Array) -> tuple[np.ndarray, np.ndarray, float, float]:
        v, k = np.asarray(packed), self.act_dim
        return v[:k], v[k : 2 * k], float(v[2 * k]), float(v[2 * k + 1])

    def _avoid(self, a: np.ndarray, a_min: np.ndarray) -> np.ndarray:
        sc = self.cfg.survival
        if self.user_avoid is not None:
            return np.clip(np.asarray(self.user_avoid(a), np.float32), -1.0, 1.0)
        if sc.avoid == "negate":
            return -a
        if sc.avoid == "brake":
            return avoidance.brake(a, sc.brake_throttle_dims, sc.brake_dims, sc.brake_value)
        return a_min

    def _decide(
        self, a: np.ndarray, d_prev: float, d_prop: float, a_min: np.ndarray, mem: GateMemory
    ) -> tuple[np.ndarray, bool, float]:
        sc = self.cfg.survival
        has_prev = mem.obs is not None
        d = d_prev if sc.gate_on == "previous" else d_prop
        usable = self.gate_ready() and (has_prev or sc.gate_on == "proposed")
        fired = bool(usable and in_danger(sc.gate, d, mem.reward, sc.threshold))
        if not has_prev and sc.gate_on == "previous":
            d = float("nan")
        return (self._avoid(a, a_min) if fired else a), fired, d

    def _prev(self, mem: GateMemory) -> tuple[np.ndarray, np.ndarray]:
        if mem.obs is None:
            return np.zeros(self.obs_dim, np.float32), np.zeros(self.act_dim, np.float32)
        return mem.obs, mem.act

    def explore(self, obs: np.ndarray) -> tuple[np.ndarray, dict[str, Any]]:
        obs = np.asarray(obs, np.float32)
        noise, rand_a, warm = self._explore_inputs()
        po, pa = self._prev(self.mem)
        packed, self.key = self._so_explore(
            self.state.actor, self.dstate.params, obs, po, pa, noise, rand_a, warm, self.key
        )
        a, a_min, d_prev, d_prop = self._unpack(packed)
        executed, fired, d = self._decide(a, d_prev, d_prop, a_min, self.mem)
        self.mem.obs, self.mem.act = obs, a
        self._proposed = a
        self._ep_fired += fired
        if np.isfinite(d):
            self._ep_d.append(d)
        return executed, {"fired": fired, "danger": d}

    def gated_policy(self, obs: np.ndarray, mem: GateMemory) -> tuple[np.ndarray, bool, float]:
        """Deterministic action through the gate, in environment units; updates ``mem``."""
        obs = np.asarray(obs, np.float32)
        po, pa = self._prev(mem)
        packed, self.key = self._so_policy(
            self.state.actor, self.dstate.params, obs, po, pa, self.key
        )
        a, a_min, d_prev, d_prop = self._unpack(packed)
        executed, fired, d = self._decide(a, d_prev, d_prop, a_min, mem)
        mem.obs, mem.act = obs, a
        return self.to_env(executed), fired, d

    def danger_of(self, obs: np.ndarray, act: np.ndarray) -> np.ndarray:
        """D(s, a) for batches of observations and environment-unit actions."""
        obs = np.atleast_2d(np.asarray(obs, np.float32))
        a = np.atleast_2d(self.to_norm(act))
        return np.asarray(self._predict(self.dstate.params, obs, a))

    # -- learning ------------------------------------------------------------------------------
    def _stored_action(self, executed: np.ndarray) -> np.ndarray:
        return self._proposed if self.cfg.survival.store == "proposed" else executed

    def observe(
        self,
        obs: np.ndarray,
        action: np.ndarray,
        reward: float,
        next_obs: np.ndarray,
        terminated: bool,
        truncated: bool,
    ) -> None:
        stored = self._stored_action(action)
        super().observe(obs, action, reward, next_obs, terminated, truncated)
        self._ep_obs.append(np.asarray(obs, np.float32))
        self._ep_act.append(np.asarray(stored, np.float32))
        self.mem.reward = float(reward)

    def _dbatch(self) -> dict[str, np.ndarray]:
        idx = self.rng.integers(0, self.labelled.size, self.cfg.survival.batch_size)
        return self.labelled.gather(idx)

    def train_step(self) -> None:
        d_ready = self.labelled.size > 0
        if not self.ready():
            if d_ready:
                for _ in range(self.cfg.survival.updates_per_step):
                    self.dstate, self._dloss = self._d_update(self.dstate, self._dbatch())
            return
        for _ in range(self.cfg.updates_per_step):
            batch = self._sample()
            if d_ready:
                self.state, self.metrics, self.key, self.dstate, self._dloss = self._so_update(
                    self.state, batch, self.key, self.dstate, self._dbatch()
                )
            else:
                self.state, self.metrics, self.key = self._update(self.state, batch, self.key)
            self.updates += 1
        for _ in range(self.cfg.survival.updates_per_step - 1):
            if d_ready:
                self.dstate, self._dloss = self._d_update(self.dstate, self._dbatch())

    def begin_episode(self) -> None:
        super().begin_episode()
        self.mem = GateMemory()
        self._ep_obs, self._ep_act, self._ep_fired, self._ep_d = [], [], 0, []

    def end_episode(
        self, terminated: bool, truncated: bool, info: dict[str, Any]
    ) -> dict[str, Any]:
        """Label the episode's pairs: f_d(i, n) on early termination, 0 (or skip) on survival."""
        n = len(self._ep_obs)
        labelled = 0
        if n and terminated:
            y = labels.episode_labels(self.label_fn, n)
            self.labelled.extend(np.stack(self._ep_obs), np.stack(self._ep_act), y)
            self.terminations += 1
            labelled = n
        elif (
            n
            and truncated
            and not info.get("sim_failure")
            and (self.cfg.survival.survived == "zero")
        ):
            self.labelled.extend(
                np.stack(self._ep_obs), np.stack(self._ep_act), np.zeros(n, np.float32)
            )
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
        }
        return d

    def load_state_dict(self, d: dict[str, Any]) -> None:
        super().load_state_dict(d)
        s = d["survival"]
        treedef = jax.tree.structure(self.dstate)
        self.dstate = jax.tree.unflatten(
            treedef, [jnp.asarray(x) for x in jax.tree.leaves(s["dstate"])]
        )
        self.labelled.load_state_dict(s["labelled"])
        self.terminations = int(s["terminations"])
        self._dloss = None if s["dloss"] is None else jnp.asarray(s["dloss"], jnp.float32)
