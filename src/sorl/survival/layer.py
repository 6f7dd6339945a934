"""The survival layer: turns any base algorithm into its SO- version (SO-DDPG, SO-TD3, SO-SAC).

Per step (section 4 of the paper): the base algorithm proposes a reward-based action; the NA
function rates the danger d (of the previous state-action by default); the gate decides whether the
agent is in danger; if so the avoidance action f(a) is executed instead. When an episode ends early
its pairs are labelled with f_d(i, n) and D is trained on them by supervised learning.

Common random numbers: the layer draws from random streams of its own (``sorl.seeds.LAYER``:
D's initialisation, its minibatches, the min-danger candidates), so the base algorithm's
streams (noise, replay sampling, its JAX key) are those of the base agent with the same seed.
An SO run whose gate never fires is the base run, step for step.
"""

from __future__ import annotations

import math
from collections.abc import Mapping
from types import MappingProxyType
from typing import Any

import jax
import jax.numpy as jnp
import numpy as np

from sorl import seeds
from sorl.algorithms import Algorithm
from sorl.checkpoint import restore_tree
from sorl.config import TrainConfig
from sorl.errors import CheckpointError
from sorl.layer import Act, Host, Layer
from sorl.replay import DeviceRows, LabelledBuffer, ReplayBuffer
from sorl.step import StepOut
from sorl.survival import avoid as avoidance
from sorl.survival import danger, labels, recovery, scoring, td
from sorl.survival.gate import Gate
from sorl.survival.step import WithRecovery, core, danger_state, rated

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


class GatedPolicy:
    """The deterministic policy through a survival gate of its own (an evaluation's)."""

    def __init__(self, agent: Host, layer: SurvivalLayer):
        self.agent, self.layer = agent, layer

    def reset(self) -> None:
        self.gate = self.layer.new_gate()
        self.fired = 0

    def act(self, obs: np.ndarray) -> tuple[np.ndarray, dict[str, Any]]:
        a, fired, d = self.layer.gated_policy(self.agent, obs, self.gate)
        self.fired += fired
        return a, {"danger": d, "fired": fired}

    def reward(self, r: float) -> None:
        self.gate.reward(r)

    def stats(self) -> dict[str, float]:
        return {"gate_activations": self.fired}


class SurvivalLayer(Layer):
    """The NA function, its labels, the gate and the avoidance, on any base algorithm.

    ``label`` and ``avoid`` accept a user callable in place of a name (:class:`sorl.Agent`).
    """

    name = "survival"
    eval_modes = ("gated",)
    episode_columns = ("gate_activations", "mean_danger")
    loss_columns = ("danger_loss",)
    step_columns: Mapping[str, float] = MappingProxyType({"danger": math.nan, "fired": 0.0})

    def __init__(self, cfg: TrainConfig, algo: Algorithm, obs_dim: int, act_dim: int,
                 low: np.ndarray, high: np.ndarray, label: Any = None,
                 avoid: Any = None):  # fmt: skip
        sc = self.sc = cfg.survival
        self.obs_dim, self.act_dim, self.low, self.high = obs_dim, act_dim, low, high
        self.updates_per_step = sc.updates_per_step
        self.label_fn = labels.get(label if label is not None else sc.label)
        self.avoidance = avoidance.get(sc, avoid)
        self.drng = seeds.rng(cfg.seed, seeds.LAYER)
        self.td = sc.danger == "td"
        if self.td:
            # every transition, with the action executed: D rates what the agent did
            recover = recovery.act_fn(sc, act_dim) if sc.danger_policy == "gated" else None
            self.danger = td.make(sc, obs_dim, act_dim, algo.policy, recover)
            self.transitions = ReplayBuffer(sc.buffer_size, obs_dim, act_dim)
            gather: Any = dict
        else:
            self.danger = danger.make(sc, obs_dim, act_dim)
            self.labelled = LabelledBuffer(sc.buffer_size, obs_dim, act_dim)
            self.drows = DeviceRows(self.labelled)
            split = self.drows.split

            def gather(lb: tuple[Any, Any]) -> dict[str, Any]:
                return split(*lb)

        self.recovery = (recovery.make(sc, obs_dim, act_dim, self.danger.predict)
                         if self.avoidance.recovery else None)  # fmt: skip
        self.core = core(sc, self.danger, gather, self.avoidance, self.recovery)
        self.predict = jax.jit(self.danger.predict)
        self.terminations = 0
        self._dloss: Any = None
        self.gate = self.new_gate()
        self.act_gate: Gate | None = None  # agent.act(obs, gate=True)'s
        self._ep_obs: list[np.ndarray] = []
        self._ep_act: list[np.ndarray] = []
        self._ep_fired = 0
        self._ep_d: list[float] = []
        # per step, NaN kept, for D's score: the episodes since the last evaluation
        self._ep_signal: list[tuple[float, bool]] = []
        self._scored: list[scoring.EpisodeSignal] = []

    def init(self, seed: int) -> tuple[Any, Any]:
        dkey, k = jax.random.split(seeds.key(seed, seeds.LAYER))
        if self.recovery is None:
            return self.danger.init(k), dkey
        kd, kr = jax.random.split(k)
        return WithRecovery(self.danger.init(kd), self.recovery.init(kr)), dkey

    # -- pretraining ---------------------------------------------------------------------------
    def start(self, host: Host, env: Any) -> None:
        """Pretraining (``survival.pretrain``): the dataset's transitions join D's (td), or its
        episodes are labelled as online ones are (labels); then ``pretrain_steps`` updates of
        D (and the recovery actor). The dataset is written first when it is absent."""
        sc = self.sc
        if not sc.pretrain:
            return
        from pathlib import Path

        from sorl import datasets

        path = Path(sc.pretrain)
        if not path.exists():
            policy = datasets.make_policy(sc.pretrain_policy, env, np.random.default_rng(0))
            out = datasets.collect(env, policy, sc.pretrain_episodes, path,
                                   name=f"pretrain-{sc.pretrain_policy}", progress=False)
            print(f"sorl: wrote {out['episodes']} {sc.pretrain_policy} episodes "
                  f"({out['failures']} early ends) to {path}", flush=True)  # fmt: skip
        t = datasets.load(path, env.observation_space, env.action_space)
        self._take(t)
        for _ in range(sc.pretrain_steps):
            host.carry, loss = host.step.layer_learn(host.carry, self.batch())
            self.learned(loss)
        print(f"sorl: pretrained D on {len(t.fail)} transitions of {len(t.lengths)} episodes "
              f"({t.failures} early ends) for {sc.pretrain_steps} updates", flush=True)

    def _take(self, t: Any) -> None:
        """A dataset's transitions as D's data, its early ends counted toward the gate."""
        self.terminations += t.failures
        if self.td:
            self.transitions.extend(t.obs, t.act, np.zeros(len(t.fail), np.float32),
                                    t.next_obs, t.fail > 0)  # fmt: skip
            return
        ends = np.cumsum(t.lengths)
        for end, n in zip(ends, t.lengths, strict=True):
            sl = slice(end - n, end)
            if not n:
                continue
            if t.fail[end - 1]:
                y = labels.episode_labels(self.label_fn, int(n))
            elif self.sc.survived == "zero":
                y = np.zeros(n, np.float32)
            else:
                continue
            pos = self.labelled.extend(t.obs[sl], t.act[sl], y)
            self.drows.write(self.labelled, pos)

    # -- the gate ------------------------------------------------------------------------------
    def gate_ready(self) -> bool:
        return self.terminations >= self.sc.min_terminations

    def new_gate(self) -> Gate:
        """A gate with an empty memory (an evaluation's own)."""
        return Gate(self.sc, self.obs_dim, self.act_dim)

    def inputs(self) -> Any:
        return self.gate.previous()

    def _through(self, out: StepOut, obs: np.ndarray, gate: Gate) -> tuple[np.ndarray, bool, float]:
        """(executed, fired, d) of one step; updates ``gate``."""
        cand, d_prev, d_prop = rated(out.rated, self.act_dim)
        fired, d = gate.decide(d_prev, d_prop, self.gate_ready())
        gate.remember(obs, out.action)
        if not fired:
            return out.action, fired, d
        ctx = avoidance.Context(out.action, out.raw, cand, self.low, self.high, self.sc)
        return self.avoidance.host(ctx), fired, d

    def decide(self, out: StepOut, obs: np.ndarray) -> Act:
        executed, fired, d = self._through(out, obs, self.gate)
        return Act(executed, out.action, out.raw, {"fired": fired, "danger": d})

    def gated_policy(self, agent: Host, obs: np.ndarray,
                     gate: Gate) -> tuple[np.ndarray, bool, float]:  # fmt: skip
        """Deterministic action through ``gate``, in environment units (the caller passes each
        reward to ``gate.reward``)."""
        obs = np.asarray(obs, np.float32)
        agent.carry, packed = agent.step.policy(agent.carry, obs, gate.previous())
        executed, fired, d = self._through(StepOut.unpack(packed, self.act_dim), obs, gate)
        return agent.to_env(executed), fired, d

    def gated_act(self, agent: Host, obs: np.ndarray, gate: Any) -> np.ndarray:
        """``agent.act(obs, gate=...)``: ``True``, the layer's own ``act_gate``; or a gate."""
        if gate is True:
            if self.act_gate is None:
                self.act_gate = self.new_gate()
            gate = self.act_gate
        return self.gated_policy(agent, obs, gate)[0]

    def danger_of(self, agent: Host, obs: np.ndarray, act: np.ndarray) -> np.ndarray:
        """D(s, a) for batches of observations and environment-unit actions."""
        obs = np.atleast_2d(np.asarray(obs, np.float32))
        a = np.atleast_2d(agent.to_norm(act))
        return np.asarray(self.predict(danger_state(agent.carry.layer).params, obs, a))

    def eval_policy(self, agent: Host, mode: str) -> Any:
        return GatedPolicy(agent, self)

    # -- learning ------------------------------------------------------------------------------
    def pair(self, act: Act) -> np.ndarray:
        """The action of this step's pair for D: the executed one, or the proposal (``store``)."""
        return act.proposed if self.sc.store == "proposed" else act.action

    def stored(self, act: Act) -> np.ndarray | None:
        if act.facts["fired"] and self.sc.store == "executed":
            return act.action
        return None

    def observe(self, obs: np.ndarray, act: Act, reward: float, next_obs: np.ndarray,
                terminated: bool) -> None:  # fmt: skip
        fired, d = act.facts["fired"], act.facts["danger"]
        if self.td:
            self.transitions.add(obs, act.action, 0.0, next_obs, terminated)
        self._ep_fired += fired
        if math.isfinite(d):  # a Python float: no NumPy call per step
            self._ep_d.append(d)
        self._ep_signal.append((d, fired))
        self._ep_obs.append(np.asarray(obs, np.float32))
        self._ep_act.append(np.asarray(self.pair(act), np.float32))
        self.gate.reward(reward)

    def batch(self) -> Any:
        """D's next minibatch, or None before D has data: (the device rows, the indices) of
        labelled pairs; or the transitions, failures oversampled to ``failure_fraction``."""
        if self.td:
            return self._td_batch()
        if not self.labelled.size:
            return None
        idx = self.drng.integers(0, self.labelled.size, self.sc.batch_size)
        return self.drows.rows, idx.astype(np.int32)

    def _td_batch(self) -> dict[str, np.ndarray] | None:
        buf, n = self.transitions, self.sc.batch_size
        if not buf.size:
            return None
        idx = buf.sample_indices(self.drng, n)
        k = round(n * self.sc.failure_fraction)
        if k:
            fails = buf.failures()
            if len(fails):
                idx[:k] = fails[self.drng.integers(0, len(fails), k)]
        return buf.gather(idx)

    def probe_batch(self) -> Any:
        if self.td:
            return self.transitions.gather(np.zeros(self.sc.batch_size, np.int64))
        return self.drows.rows, np.zeros(self.sc.batch_size, np.int32)

    def learned(self, loss: Any) -> None:
        if loss is not None:
            self._dloss = loss

    def losses(self) -> dict[str, float]:
        return {} if self._dloss is None else {"danger_loss": float(self._dloss)}

    def begin_episode(self) -> None:
        self.gate.reset()
        self._ep_obs, self._ep_act, self._ep_fired, self._ep_d = [], [], 0, []
        self._ep_signal = []

    def _label(self, terminated: bool, truncated: bool, failed: bool) -> int:
        """Label the episode's pairs: f_d(i, n) on early termination, 0 (or skip) on survival;
        how many were labelled."""
        n = len(self._ep_obs)
        # an episode the simulator cut short says nothing about danger: no labels either way
        if not n or failed:
            return 0
        if self.td:  # D learns from every transition (observe): nothing to label
            self.terminations += bool(terminated)
            return 0
        if terminated:
            y = labels.episode_labels(self.label_fn, n)
            self.terminations += 1
        elif truncated and self.sc.survived == "zero":
            y = np.zeros(n, np.float32)
        else:
            return 0
        pos = self.labelled.extend(np.stack(self._ep_obs), np.stack(self._ep_act), y)
        self.drows.write(self.labelled, pos)
        return n

    def end_episode(self, terminated: bool, truncated: bool,
                    info: dict[str, Any]) -> dict[str, Any]:  # fmt: skip
        failed = bool(info.get("sim_failure"))
        if terminated and info.get("termination") in self.sc.not_failures:
            terminated = False  # for D only: not a failure (survival.not_failures)
            if self.td:
                self.transitions.relabel_last(False)
        labelled = self._label(terminated, truncated, failed)
        lead = None
        if self._ep_signal:
            d, fired = zip(*self._ep_signal, strict=True)
            sig = scoring.EpisodeSignal(np.asarray(d, np.float64), np.asarray(fired, bool),
                                        bool(terminated and not failed))  # fmt: skip
            self._scored.append(sig)
            self._ep_signal = []
            if sig.early:  # how long before this crash the gate's alarm came on (0: missed)
                lead = (scoring.lead(sig.fired, sig.n) or {}).get("lead_steps")
        head, tail = _head_tail(self._ep_d)
        stats = {
            "gate_activations": int(self._ep_fired),
            "danger_head": head,
            "danger_tail": tail,
            "mean_danger": float(np.mean(self._ep_d)) if self._ep_d else None,
            "max_danger": float(np.max(self._ep_d)) if self._ep_d else None,
            "labelled": labelled,
            "danger_loss": float(self._dloss) if self._dloss is not None else None,
            "danger_lead_steps": lead,
        }
        self._ep_obs, self._ep_act = [], []
        return stats

    # -- what the loop, the monitor and the records show --------------------------------------
    def tally(self, totals: dict[str, float], rec: Mapping[str, Any]) -> None:
        fired = int(rec.get("gate_activations") or 0)
        totals["gate_total"] = totals.get("gate_total", 0) + fired
        totals["gate_episodes"] = totals.get("gate_episodes", 0) + (fired > 0)
        d = rec.get("mean_danger")
        if d is not None and math.isfinite(d):
            totals["danger_sum"] = totals.get("danger_sum", 0.0) + float(d)
            totals["danger_episodes"] = totals.get("danger_episodes", 0) + 1

    def run_stats(self, totals: Mapping[str, float]) -> dict[str, Any]:
        """How often the gate fired over the run, in how many episodes, and the mean D."""
        n = totals.get("danger_episodes", 0)
        return {"gate_activations": int(totals.get("gate_total", 0)),
                "gate_episodes": int(totals.get("gate_episodes", 0)),
                "mean_danger": round(totals["danger_sum"] / n, 4) if n else None}  # fmt: skip

    def status(self, rec: Mapping[str, Any], totals: Mapping[str, float], short: bool) -> list[str]:
        fired, d = rec.get("gate_activations", 0), rec.get("mean_danger")
        total, eps = int(totals.get("gate_total", 0)), int(totals.get("gate_episodes", 0))
        gate = (f"gate {fired} ({total})" if short
                else f"gate {fired} (total {total} in {eps} episodes)")  # fmt: skip
        out = [gate, ("D " if short else "danger ") + ("-" if d is None else f"{d:.3f}")]
        lead = rec.get("danger_lead_steps")
        if lead is not None:  # the episode crashed: did the alarm come before it?
            out.append(("missed" if short else "crash not warned") if not lead else
                       (f"warned {lead}" if short else f"crash warned {lead} steps ahead"))
        return out

    def since_eval(self) -> dict[str, Any]:
        """D scored as a predictor (:func:`sorl.survival.scoring.score`) on the training
        episodes since the last evaluation, each step's D as read while acting, before the
        episode's labels reached D's buffer: ``danger_*`` keys."""
        if not self._scored:
            return {}
        s = scoring.score(self._scored)
        self._scored = []
        return {f"danger_{k}": s.get(k) for k in DANGER_EVAL_KEYS}

    # -- persistence ---------------------------------------------------------------------------
    def state_dict(self, state: Any, key: Any) -> dict[str, Any]:
        data = ({"transitions": self.transitions.state_dict()} if self.td
                else {"labelled": self.labelled.state_dict()})  # fmt: skip
        return {
            "dstate": jax.device_get(state),
            **data,
            "terminations": self.terminations,
            "dloss": None if self._dloss is None else float(self._dloss),
            "dkey": np.asarray(key),
            "drng": self.drng.bit_generator.state,
            "scored": [(s.danger, s.fired, s.early) for s in self._scored],
        }

    def load_state_dict(self, s: Mapping[str, Any], like: Any) -> tuple[Any, Any]:
        if self.td or self.recovery is not None:
            dstate = restore_tree(s["dstate"], like,
                                  "checkpoint's survival-layer state differs from the config "
                                  "(survival.danger, avoid or sizes); use the config it was "
                                  "written with")  # fmt: skip
        else:
            dstate = danger.restore(s["dstate"], like)
        if self.td:
            self.transitions.load_state_dict(s["transitions"])
        else:
            self.labelled.load_state_dict(s["labelled"])
            self.drows.load(self.labelled)
        self.terminations = int(s["terminations"])
        if "dkey" not in s:
            raise CheckpointError(
                "checkpoint was written by sorl before the survival layer had random streams of "
                "its own (2026-12-12); retrain the run with this version"
            )
        self.drng.bit_generator.state = s["drng"]
        # checkpoints before D was scored while training hold none: the next score starts there
        self._scored = [scoring.EpisodeSignal(d, f, e) for d, f, e in s.get("scored", [])]
        self._dloss = None if s["dloss"] is None else jnp.asarray(s["dloss"], jnp.float32)
        return dstate, jnp.asarray(s["dkey"])


__all__ = ["DANGER_EVAL_KEYS", "GatedPolicy", "SurvivalLayer"]
