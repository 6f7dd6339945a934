"""Evaluations: noise-free episodes in each of the agent's evaluation modes (``"policy"``, then
its layer's), their record in ``evals.jsonl``, and the convergence rule that may end the run."""

from __future__ import annotations

from collections.abc import Callable
from typing import Any

import gymnasium as gym
import numpy as np

from sorl.agent import Agent
from sorl.config import to_dict
from sorl.diagnostics import (
    SATURATED,
    collapsed_since,
    digest,
    exploration_end_step,
    frozen_since,
    saturation,
)
from sorl.runlog import JsonLines, Scalars
from sorl.seeds import EVAL_EPISODES, episode_seed
from sorl.training.episodes import check_obs
from sorl.training.records import Progress
from sorl.training.traces import Trace, Traces


def evaluate(
    agent: Agent,
    env: gym.Env,
    episodes: int,
    seed: int,
    index: int,
    mode: str = "policy",
    marks: tuple[int, ...] = (),
    trace: bool = False,
    observer: Any = None,
) -> dict[str, Any]:
    """Deterministic episodes without noise, in evaluation mode ``mode`` (one of the agent's
    ``eval_modes``).

    Besides the means it returns ``digest`` (a hash of every executed action: equal digests are
    the same drive), ``saturated`` (per action component, the fraction of steps whose policy
    output was at the box's edge; ``saturated_high``: at its upper edge), ``distance``
    (distance raced, where the env reports it), per step of ``marks`` the return and survival up
    to that step (``return_at``, ``survived_at``), and with ``trace`` the first episode's
    per-step ``trace``. ``observer`` (e.g. :class:`sorl.video.EpisodeRecorder`) is told of
    every reset (``reset(k, obs, info)``) and step (``step(obs, action, reward, info, facts)``,
    ``facts`` the policy's per-step facts, empty in ``"policy"`` mode). The policy's
    per-episode counts (:meth:`sorl.agent.EvalPolicy.stats`) are averaged under ``counts``,
    by their own names."""
    rets, lens, survived, dists = [], [], [], []
    counts: dict[str, list[float]] = {}
    failures: list[str] = []  # sim_failure of the episodes the simulator cut short
    actions: list[np.ndarray] = []
    sat = np.zeros(agent.act_dim, np.int64)
    top = np.zeros(agent.act_dim, np.int64)
    at: dict[int, list[float]] = {m: [] for m in marks}
    alive_at: dict[int, list[bool]] = {m: [] for m in marks}
    tr: Trace | None = None
    policy = agent.eval_policy(mode)
    for k in range(episodes):
        obs, info = env.reset(seed=episode_seed(seed, index * 1000 + k, stream=EVAL_EPISODES))
        if observer is not None:
            observer.reset(k, obs, info)
        policy.reset()
        t = Trace(agent.layer.step_columns) if trace and k == 0 else None
        ep = _Episode(agent, policy, actions, sat, top, marks, t, observer)
        ret, n, term, trunc, info = ep.run(env, obs)
        failed = bool(info.get("sim_failure"))
        for m in marks:
            # alive at step m: past it, or at it without having crashed on it
            alive_at[m].append(not failed and (n > m or (n == m and not term)))
            at[m].append(ep.partial.get(m, ret))
        rets.append(ret)
        lens.append(n)
        survived.append(bool(trunc and not term and not failed))
        if failed:
            failures.append(str(info["sim_failure"]))
        if "distance" in info:
            dists.append(float(info["distance"]))
        for name, v in policy.stats().items():
            counts.setdefault(name, []).append(v)
        tr = tr or t
    out: dict[str, Any] = {
        "return": float(np.mean(rets)),
        "length": float(np.mean(lens)),
        "survived": float(np.mean(survived)),
        "counts": {name: float(np.mean(v)) for name, v in counts.items()},
        "returns": rets,
        "sim_failures": failures,
        "digest": digest(actions),
        "saturated": saturation(sat, int(sum(lens))),
        "saturated_high": saturation(top, int(sum(lens))),
    }
    if dists:
        out["distance"] = round(float(np.mean(dists)), 2)
    if marks:
        out["return_at"] = {str(m): float(np.mean(v)) for m, v in at.items()}
        out["survived_at"] = {str(m): float(np.mean(v)) for m, v in alive_at.items()}
    if tr is not None:
        out["trace"] = tr
    return out


class _Episode:
    """One evaluation episode of ``policy``; what :func:`evaluate` sums over its episodes
    (``actions``, the saturation counts ``sat`` and ``top``) grows in place."""

    def __init__(self, agent: Agent, policy: Any, actions: list[np.ndarray], sat: np.ndarray,
                 top: np.ndarray, marks: tuple[int, ...], trace: Trace | None,
                 observer: Any) -> None:  # fmt: skip
        self.agent, self.policy, self.actions, self.sat, self.top = agent, policy, actions, sat, top
        self.marks, self.trace, self.observer = marks, trace, observer
        self.partial: dict[int, float] = {}  # the return at each of ``marks`` it reached

    def run(self, env: gym.Env, obs: Any) -> tuple[float, int, bool, bool, dict[str, Any]]:
        """(return, length, terminated, truncated, last info)."""
        ret, n = 0.0, 0
        while True:
            obs = check_obs(obs, "during evaluation")
            a, gi = self.policy.act(obs)
            na = self.agent.to_norm(a)
            self.sat += np.abs(na) >= SATURATED
            self.top += na >= SATURATED
            self.actions.append(a)
            prev = obs
            obs, r, term, trunc, info = env.step(a)
            if self.observer is not None:
                self.observer.step(prev, a, float(r), info, gi)
            self.policy.reward(float(r))
            if self.trace is not None:
                self.trace.add(float(r), gi, info, a, a)
            ret += float(r)
            n += 1
            if n in self.marks:
                self.partial[n] = ret
            if term or trunc:
                return ret, n, bool(term), bool(trunc), info


class Evaluations:
    """The loop's evaluation hook: an evaluation every ``eval_every`` episodes in each of the
    agent's evaluation modes, logged, traced and scored by the convergence rule (on the
    ``"policy"`` mode); the frozen and collapsed marks follow it. ``rows``: the evaluation log
    so far (a resumed run's).

    Mode ``m`` other than ``"policy"`` is recorded as ``eval_return_m``, ``eval_length_m``,
    ``eval_survived_m`` and its policy's counts as ``eval_<count>`` (docs/metrics.md)."""

    def __init__(self, agent: Agent, env: gym.Env, prog: Progress, log: JsonLines,
                 scalars: Scalars, traces: Traces, on_first_pass: Callable[[], None],
                 rows: list[dict[str, Any]]):  # fmt: skip
        self.agent, self.env, self.cfg, self.prog = agent, env, agent.cfg, prog
        self.log, self.scalars, self.traces = log, scalars, traces
        self.on_first_pass = on_first_pass
        # what the frozen mark is computed from (the log, as cut back to the checkpoint)
        self.rows = rows
        self.explore_end = exploration_end_step(to_dict(self.cfg))

    def due(self) -> bool:
        return bool(self.cfg.eval_every) and self.prog.episode % self.cfg.eval_every == 0

    def __call__(self) -> dict[str, Any]:
        prog = self.prog
        prog.eval_pending = True
        ev, extra = self._evaluate()
        prog.eval_pending = False
        prog.frozen_episode = frozen_since(self.rows, self.cfg.frozen_evals, self.explore_end)
        prog.collapsed_episode = collapsed_since(self.rows, self.cfg.frozen_evals)
        # without the per-episode returns: a resumed run's summary keeps it
        prog.last_eval = {**{k: ev[k] for k in ("return", "length", "survived")}, **extra}
        if prog.first_pass_episode == prog.episode:
            self.on_first_pass()  # the agent as it passed: first-pass.pkl
        return ev

    def _evaluate(self) -> tuple[dict[str, Any], dict[str, Any]]:
        """(the evaluation's results, what the other modes add to them: ``return_<mode>``,
        ``<count>_<mode>``)."""
        agent, cfg, prog = self.agent, self.cfg, self.prog
        ev = evaluate(agent, self.env, cfg.eval_episodes, cfg.seed, prog.evals,
                      marks=cfg.eval_marks, trace=self.traces.evaluations)  # fmt: skip
        rec: dict[str, Any] = {
            "eval": prog.evals, "episode": prog.episode, "step": prog.step,
            "eval_return": ev["return"], "eval_length": ev["length"],
            "eval_survived": ev["survived"], "eval_digest": ev["digest"],
            "eval_saturated": ev["saturated"], "eval_saturated_high": ev["saturated_high"],
        }  # fmt: skip
        if "distance" in ev:
            rec["eval_distance"] = ev["distance"]
        if "return_at" in ev:
            rec["eval_return_at"] = ev["return_at"]
            rec["eval_survived_at"] = ev["survived_at"]
        trace = ev.pop("trace", None)
        if prog.best_eval is None or ev["return"] > prog.best_eval:
            prog.best_eval = ev["return"]
            self.traces.save_best_eval(trace)
        failures = list(ev["sim_failures"])
        scalars = {"eval/return": ev["return"], "eval/survived": ev["survived"],
                   "eval/distance": rec.get("eval_distance")}  # fmt: skip
        extra: dict[str, Any] = {}
        for mode in agent.eval_modes[1:]:
            evm = evaluate(agent, self.env, cfg.eval_episodes, cfg.seed, prog.evals, mode=mode)
            counts = evm["counts"]
            rec.update({f"eval_{k}_{mode}": evm[k] for k in ("return", "length", "survived")})
            rec.update({f"eval_{k}": v for k, v in counts.items()})
            failures += evm["sim_failures"]
            extra.update({f"return_{mode}": evm["return"],
                          **{f"{k}_{mode}": v for k, v in counts.items()}})  # fmt: skip
            scalars[f"eval/return_{mode}"] = evm["return"]
            scalars.update({f"eval/{k}": v for k, v in counts.items()})
        ev = {**ev, **extra}
        if failures:
            # A partial return is not the agent's: readers must be able to drop this evaluation.
            rec["sim_failure"] = ",".join(failures)
        rec.update(agent.since_eval())
        prog.evals += 1
        prog.eval_lines += 1
        self.log.write(rec)
        self.rows.append(rec)
        for name, v in scalars.items():
            self.scalars.add(name, v, prog.step)
        if cfg.stop_after_evals:
            self._score(ev["return"] >= cfg.stop_return and ev["survived"] >= 1.0
                        and not failures)  # fmt: skip
        return ev, extra

    def _score(self, passed: bool) -> None:
        """The convergence rule: ``stop_after_evals`` passing evaluations in a row; the first
        pass is the run's convergence point (docs/metrics.md)."""
        prog = self.prog
        prog.good_evals = prog.good_evals + 1 if passed else 0
        if passed and prog.first_pass_episode is None:
            prog.first_pass_episode = prog.episode
        if prog.good_evals >= self.cfg.stop_after_evals:
            prog.done, prog.stop_reason = True, "converged"
