"""One training episode and one evaluation's episodes: environment <-> agent, step by step."""

from __future__ import annotations

from collections.abc import Callable
from typing import Any

import gymnasium as gym
import numpy as np

from sorl import interrupt
from sorl.agent import Agent
from sorl.diagnostics import SATURATED, saturation
from sorl.errors import EnvError
from sorl.seeds import episode_seed
from sorl.training.records import Progress
from sorl.training.traces import Traces


def check_obs(obs: Any, where: str) -> np.ndarray:
    o = np.asarray(obs, np.float32)
    if not np.all(np.isfinite(o)):
        raise EnvError(
            f"observation has NaN or inf {where}; fix the environment or wrap it with "
            "a sanitising observation wrapper"
        )
    return o


def train_episode(agent: Agent, env: gym.Env, cfg: Any, prog: Progress, traces: Traces,
                  tick: Callable[[Progress], None] | None = None,
                  finish: Callable[[dict[str, Any]], None] | None = None) -> dict[str, Any]:
    """One exploring episode from ``prog``'s counters, which it advances step by step; its
    episode-log record. After a stop the record is the episode so far, with ``cut: "stop"`` and
    ``interrupted: True`` (the agent's episode closed; its steps are in ``prog`` and the
    replay); an episode the step budget ends has ``cut: "budget"``. ``tick(prog)`` is called
    every 256 steps. ``finish(rec)`` (the loop's logging of a whole episode) runs in one block
    with the last step and the close; a stop in that block returns the record with
    ``interrupted`` and ``finished: True`` once it is done."""
    obs, _ = env.reset(seed=episode_seed(cfg.seed, prog.episode))
    obs = check_obs(obs, "after reset")
    agent.begin_episode()
    ret, n = 0.0, 0
    term = trunc = False
    info: dict[str, Any] = {}
    trace = traces.for_episode(prog.episode, agent.layer.step_columns)
    sat = np.zeros(agent.act_dim, np.int64)
    top = np.zeros(agent.act_dim, np.int64)  # at the upper edge: full throttle, full brake
    prepared = None  # this step's action, when the last step's update call computed it
    ended = False  # the episode's last step is counted: a stop after it does not cut it
    rec: dict[str, Any] | None = None  # the whole episode's record, once closed
    finished = False  # ``finish`` has taken it
    try:
        while True:
            act = agent.explore(obs, prepared)
            sat += np.abs(act.raw) >= SATURATED  # the actor's tanh at the box's edge
            top += act.raw >= SATURATED
            executed = agent.to_env(act.action)
            next_obs, r, term, trunc, info = env.step(executed)
            if trace is not None:
                trace.add(float(r), act.facts, info, executed, agent.to_env(act.proposed))
            next_obs = check_obs(next_obs, f"at step {prog.step}")
            last = term or trunc or (cfg.steps and prog.step + 1 >= cfg.steps)
            # The transition, its count and the update (with the next action when there is a
            # next step) are not split by a stop: one between the update and the assignment of
            # its result would leave the agent's donated state deleted, and one after the
            # transition is stored but before it is counted would lose its step from ``prog``.
            # The last step's close and record go in the same block: a stop between them left
            # the episode's steps counted and its record unwritten.
            with interrupt.atomic():
                agent.observe(obs, act, float(r), next_obs, bool(term), bool(trunc))
                ret += float(r)
                n += 1
                prog.step += 1
                ended = bool(last)
                prepared = agent.train_step(None if last else next_obs)
                if last:
                    rec = _close(agent, prog, traces, trace, ret, n, term, trunc, info, sat, top)
                    if finish is not None:
                        finish(rec)
                        finished = True
            obs = next_obs
            if tick is not None and not prog.step & 255:
                tick(prog)  # a status line is due even within a long episode
            if last:
                break
            interrupt.check()
    except KeyboardInterrupt:
        if ended:  # the stop came after the last step: the episode is whole
            if rec is None:
                rec = _close(agent, prog, traces, trace, ret, n, term, trunc, info, sat, top)
            return {**rec, "interrupted": True, "finished": finished}
        stats = agent.end_episode(False, False, {"sim_failure": "interrupted"})
        rec = _record(prog, ret, n, bool(term), bool(trunc), info, sat, top, stats)
        return {**rec, "cut": "stop", "interrupted": True}
    except Exception:
        if rec is None:
            # Closed like an interrupted episode, so that the checkpoint written on the way
            # out holds a consistent agent.
            agent.end_episode(False, False, {"sim_failure": "error"})
        raise
    assert rec is not None  # the loop ends only after its last step
    return rec


def _close(agent: Agent, prog: Progress, traces: Traces, trace: Any, ret: float, n: int,
           term: Any, trunc: Any, info: dict[str, Any], sat: np.ndarray,
           top: np.ndarray) -> dict[str, Any]:  # fmt: skip
    """End a whole episode: the agent's labels, its trace, its record."""
    stats = agent.end_episode(bool(term), bool(trunc), info)
    traces.save_episode(trace, prog.episode)
    rec = _record(prog, ret, n, bool(term), bool(trunc), info, sat, top, stats)
    if not (term or trunc):
        rec["cut"] = "budget"  # neither a crash nor a survival: censored (sorl.safety)
    return rec


def _record(prog: Progress, ret: float, n: int, term: bool, trunc: bool, info: dict[str, Any],
            sat: np.ndarray, top: np.ndarray, stats: dict[str, Any]) -> dict[str, Any]:  # fmt: skip
    """An episode's record in ``episodes.jsonl``."""
    rec: dict[str, Any] = {
        "episode": prog.episode,
        "step": prog.step,
        "return": ret,
        "length": n,
        "terminated": term,
        "truncated": trunc,
    }
    if info.get("termination") is not None:
        rec["termination"] = info["termination"]
    if info.get("sim_failure"):
        rec["sim_failure"] = str(info["sim_failure"])
    rec["saturated"] = saturation(sat, n)
    rec["saturated_high"] = saturation(top, n)
    # where the episode ended, where the env says (TORCS: distance raced, and the track
    # coordinate: distance from the start line)
    if "distance" in info:
        rec["end_distance"] = round(float(info["distance"]), 2)
    s = info.get("sensors") or {}
    if "distFromStart" in s:
        rec["end_from_start"] = round(float(s["distFromStart"]), 2)
    rec.update(stats)
    return rec


