"""The survival layer: wraps any base agent into its SO- version (SO-DDPG, SO-TD3, SO-SAC).

Per step (section 4 of the paper): the base algorithm proposes a reward-based action; the NA
function rates the danger d (of the previous state-action by default); the gate decides whether the
agent is in danger; if so the avoidance action f(a) is executed instead. When an episode ends early
its pairs are labelled with f_d(i, n) and D is trained on them by supervised learning.
"""

from __future__ import annotations

import math
from collections.abc import Mapping
from typing import Any

import gymnasium as gym
import jax
import jax.numpy as jnp
import numpy as np

from sorl.agent import Agent, EvalPolicy, Prepared, _as_obs
from sorl.config import TrainConfig
from sorl.errors import CheckpointError
from sorl.replay import DeviceRows, LabelledBuffer
from sorl.survival import avoid as avoidance
from sorl.survival import danger, labels, scoring
from sorl.survival.gate import Gate
from sorl.survival.step import Carry, Inputs, StepOut, make_step

#: What an evaluation's record holds of D's score since the last one (``danger_`` + key).
DANGER_EVAL_KEYS = ("episodes", "early_episodes", "auroc_k10", "auroc_k50", "auroc_k150",
                    "brier_k50", "warned", "missed", "warned_100", "lead_steps_median",
                    "false_alarm_rate")  # fmt: skip


def _head_tail(d: list[float]) -> tuple[float | None, float | None]:
    """Mean D over the first 4/5 of an episode's steps and over its final fifth."""
    if len(d) < 5:
        return None, None
    cut = int(0.8 * len(d))
    return float(np.mean(d[:cut])), float(np.mean(d[cut:]))


class GatedPolicy(EvalPolicy):
    """The deterministic policy through a survival gate of its own (an evaluation's)."""

    agent: SurvivalAgent

    def reset(self) -> None:
        self.gate = self.agent.new_gate()

    def act(self, obs: np.ndarray) -> tuple[np.ndarray, dict[str, Any]]:
        a, fired, d = self.agent.gated_policy(obs, self.gate)
        return a, {"danger": d, "fired": fired}

    def reward(self, r: float) -> None:
        self.gate.reward(r)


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
        # per step, NaN kept, for D's score: the episodes since the last evaluation
        self._ep_signal: list[tuple[float, bool]] = []
        self._scored: list[scoring.EpisodeSignal] = []

        self.step_fns = make_step(sc, self.algo, self.danger, self.drows.split, self.explore_core,
                                  self.update_core, user_avoid=avoid is not None)  # fmt: skip

    # -- the carried state -------------------------------------------------------------------
    def _carry(self) -> Carry:
        return Carry(self.state, self.dstate, self.key, self._dkey_in())

    def _keep(self, c: Carry) -> None:
        """Take a call's carried state (the one passed in is consumed)."""
        self.state, self.dstate, self.key = c.state, c.dstate, c.key
        self._dkey_out(c.dkey)

    def _dkey_in(self) -> jax.Array | None:
        """D's key as the compiled calls take it: None where nothing draws from it."""
        return self.dkey if self.step_fns.draws else None

    def _dkey_out(self, dkey: jax.Array | None) -> None:
        if dkey is not None:
            self.dkey = dkey

    # -- the gate ------------------------------------------------------------------------------
    def gate_ready(self) -> bool:
        return self.terminations >= self.cfg.survival.min_terminations

    def new_gate(self) -> Gate:
        """A gate with an empty memory (an evaluation's own)."""
        return Gate(self.cfg.survival, self.obs_dim, self.act_dim)

    def _through_gate(self, out: StepOut, obs: np.ndarray, gate: Gate) -> tuple[
        np.ndarray, bool, float
    ]:
        """(executed, fired, d) of one step; updates ``gate``."""
        fired, d = gate.decide(out.d_prev, out.d_prop, self.gate_ready())
        gate.remember(obs, out.action)
        return (self.avoid_fn(out.action, out.raw, out.a_min) if fired else out.action), fired, d

    def _inputs(self, obs: np.ndarray) -> Inputs:
        noise, pull, rand_a, warm = self._explore_inputs()
        po, pa = self.gate.previous()
        return Inputs(obs, po, pa, noise, pull, rand_a, warm)

    def explore(self, obs: np.ndarray, prepared: Prepared | None = None
                ) -> tuple[np.ndarray, dict[str, Any]]:  # fmt: skip
        obs = _as_obs(obs)
        packed = self._prepared(obs, prepared)
        if packed is None:
            c, packed = self.step_fns.explore(self._carry(), self._inputs(obs))
            self._keep(c)
        out = StepOut.unpack(packed, self.act_dim)  # the step's one device-to-host copy
        self._raw, self._proposed = out.raw, out.action
        executed, fired, d = self._through_gate(out, obs, self.gate)
        self._fired_now = fired
        self._ep_fired += fired
        if math.isfinite(d):  # a Python float: no NumPy call per step
            self._ep_d.append(d)
        self._ep_signal.append((d, fired))
        return executed, {"fired": fired, "danger": d, "proposed": self._proposed}

    def act(self, obs: np.ndarray, deterministic: bool = True, gate: Any = False) -> np.ndarray:
        if gate is False or gate is None:
            return super().act(obs, deterministic)
        if gate is True:
            if getattr(self, "act_gate", None) is None:
                self.act_gate = self.new_gate()
            gate = self.act_gate
        return self.gated_policy(obs, gate)[0]

    act.__doc__ = Agent.act.__doc__
    eval_modes = ("policy", "gated")

    def eval_policy(self, mode: str = "policy") -> EvalPolicy:
        return GatedPolicy(self) if mode == "gated" else super().eval_policy(mode)

    def run_stats(self, totals: Mapping[str, Any]) -> dict[str, Any]:
        """How often the gate fired over the run, in how many episodes, and the mean D."""
        n = totals["danger_episodes"]
        return {"gate_activations": totals["gate_total"],
                "gate_episodes": totals["gate_episodes"],
                "mean_danger": round(totals["danger_sum"] / n, 4) if n else None}  # fmt: skip

    def since_eval(self) -> dict[str, Any]:
        """D scored as a predictor (:func:`sorl.survival.scoring.score`) on the training
        episodes since the last evaluation, each step's D as read while acting, before the
        episode's labels reached D's buffer: ``danger_*`` keys."""
        if not self._scored:
            return {}
        s = scoring.score(self._scored)
        self._scored = []
        return {f"danger_{k}": s.get(k) for k in DANGER_EVAL_KEYS}

    def gated_policy(self, obs: np.ndarray, gate: Gate) -> tuple[np.ndarray, bool, float]:
        """Deterministic action through ``gate``, in environment units (the caller passes each
        reward to ``gate.reward``)."""
        obs = np.asarray(obs, np.float32)
        c, packed = self.step_fns.policy(self._carry(), obs, *gate.previous())
        self._keep(c)
        executed, fired, d = self._through_gate(StepOut.unpack(packed, self.act_dim), obs, gate)
        return self.to_env(executed), fired, d

    def danger_of(self, obs: np.ndarray, act: np.ndarray) -> np.ndarray:
        """D(s, a) for batches of observations and environment-unit actions."""
        obs = np.atleast_2d(np.asarray(obs, np.float32))
        a = np.atleast_2d(self.to_norm(act))
        return np.asarray(self.step_fns.predict(self.dstate.params, obs, a))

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

    def train_step(self, next_obs: np.ndarray | None = None) -> Prepared | None:
        """The base update(s) with D's, as :meth:`Agent.train_step`; ``next_obs`` fuses the next
        step's exploring action into the call when that call is the step's only one
        (``updates_per_step`` and ``survival.updates_per_step`` 1, the defaults)."""
        fns = self.step_fns
        d_ready = self.labelled.size > 0
        if not self.ready():
            if d_ready:
                for _ in range(self.cfg.survival.updates_per_step):
                    c, self._dloss = fns.d_update(self._carry(), *self._dbatch())
                    self._keep(c)
            return None
        single = self.cfg.updates_per_step == 1 and self.cfg.survival.updates_per_step == 1
        if next_obs is not None and single:
            return self._fused_step(next_obs, d_ready)
        for _ in range(self.cfg.updates_per_step):
            batch = self._sample()
            if d_ready:
                c, self.metrics, self._dloss = fns.update(self._carry(), batch, *self._dbatch())
            else:
                c, self.metrics = fns.base_update(self._carry(), batch)
            self._keep(c)
            self.updates += 1
        for _ in range(self.cfg.survival.updates_per_step - 1):
            if d_ready:
                c, self._dloss = fns.d_update(self._carry(), *self._dbatch())
                self._keep(c)
        return None

    def _fused_step(self, next_obs: np.ndarray, d_ready: bool) -> Prepared:
        # the base generator's draws in the unfused step's order: replay indices, then the next
        # step's noise (D's batch comes from its own generator)
        batch = self._sample()
        obs = _as_obs(next_obs)
        x = self._inputs(obs)
        if d_ready:
            c, self.metrics, self._dloss, packed = self.step_fns.update_explore(
                self._carry(), batch, *self._dbatch(), x)
        else:
            c, self.metrics, packed = self.step_fns.base_update_explore(self._carry(), batch, x)
        self._keep(c)
        self.updates += 1
        return Prepared(obs, packed)

    def begin_episode(self) -> None:
        super().begin_episode()
        self.gate.reset()
        self._ep_obs, self._ep_act, self._ep_fired, self._ep_d = [], [], 0, []
        self._ep_signal = []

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
        if self._ep_signal:
            d, fired = zip(*self._ep_signal, strict=True)
            self._scored.append(scoring.EpisodeSignal(
                np.asarray(d, np.float64), np.asarray(fired, bool),
                bool(terminated and not failed)))  # fmt: skip
            self._ep_signal = []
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
            "scored": [(s.danger, s.fired, s.early) for s in self._scored],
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
        # checkpoints before D was scored while training hold none: the next score starts there
        self._scored = [scoring.EpisodeSignal(d, f, e) for d, f, e in s.get("scored", [])]
        self._dloss = None if s["dloss"] is None else jnp.asarray(s["dloss"], jnp.float32)
