"""The training loop: episodes until the budget, convergence, a deadline or a stop, with
evaluations and checkpoints as hooks; an exact resume from the last checkpoint."""

from __future__ import annotations

import dataclasses
import json
import math
import time
from pathlib import Path
from typing import Any

import gymnasium as gym

import sorl.checkpoint as checkpoint
from sorl import interrupt, safety
from sorl.agent import Agent
from sorl.config import dump_toml
from sorl.errors import NonFiniteLossError
from sorl.runlog import JsonLines, Scalars, read_jsonl
from sorl.training import records
from sorl.training.episodes import train_episode
from sorl.training.evaluation import Evaluations
from sorl.training.monitor import Monitor
from sorl.training.records import DEADLINE, Progress
from sorl.training.traces import Traces

#: What TensorBoard gets of each training episode's record, beside the agent's columns.
_TRAIN_SCALARS = ("return", "length", "terminated")


def run(
    agent: Agent,
    env: gym.Env,
    run_dir: str | Path,
    resume: bool = False,
    eval_env: gym.Env | None = None,
) -> dict[str, Any]:
    """Train ``agent`` on ``env`` under ``agent.cfg``; write logs and checkpoints in ``run_dir``.

    With ``resume`` the run directory's latest checkpoint is loaded first; the logs are cut back
    to it, so a killed and resumed run writes the same episodes as one never stopped.
    """
    interrupt.begin()
    cfg = agent.cfg
    rd = Path(run_dir)
    episodes_log, evals_log = JsonLines(rd / records.EPISODES), JsonLines(rd / records.EVALS)
    # killed before its first checkpoint: nothing to continue from, start it again
    resume = resume and (rd / records.CKPT).exists()
    prog = _start(agent, rd, resume, episodes_log, evals_log)
    if not resume:
        agent.start(env)
    scalars = Scalars(rd / records.TENSORBOARD if cfg.tensorboard else None,
                      purge_step=prog.step if resume else None)  # fmt: skip
    monitor = Monitor(agent, prog, rd, resume)
    ckpts = Checkpoints(agent, prog, rd, (episodes_log, evals_log, monitor))
    traces = Traces(cfg.trace_every, rd)
    evals = Evaluations(agent, eval_env if eval_env is not None else env, prog, evals_log,
                        scalars, traces, lambda: ckpts.save(records.FIRST_PASS),
                        read_jsonl(evals_log.path) if resume else [])  # fmt: skip
    logs = (monitor, scalars, episodes_log, evals_log)  # what _close closes, in this order
    t0 = time.perf_counter() - prog.wall_s
    last_eval: dict[str, Any] | None = prog.last_eval

    def finish(rec: dict[str, Any]) -> None:
        """A whole episode's losses checked, its count and its record (``train_episode`` runs
        this in one block with its last step)."""
        rec.update(_finite_losses(agent, prog.step, rd / records.CKPT))
        prog.episode += 1
        _log_episode(agent, episodes_log, prog, rec, t0)

    try:
        if prog.eval_pending:  # stopped during this evaluation: it comes before the next episode
            last_eval = evals()
            prog.wall_s = time.perf_counter() - t0
        while _budget_left(cfg, prog) and not prog.done:
            interrupt.check()
            if cfg.stop_at_unix and time.time() >= cfg.stop_at_unix:
                # a clean stop between episodes: checkpointed below, no summary (resumable)
                prog.stop_reason = DEADLINE
                break
            rec = train_episode(agent, env, cfg, prog, traces, monitor.tick, finish)
            if rec.pop("interrupted", False):
                whole = rec.get("cut") != "stop"  # the stop came after its last step
                if not rec.pop("finished", False):
                    prog.episode += whole
                    if rec["length"]:
                        # its steps are in the counters and the replay: logged (as censored
                        # if cut)
                        _log_episode(agent, episodes_log, prog, rec, t0)
                # an evaluation due after it comes first when the run resumes
                prog.eval_pending = whole and evals.due()
                raise KeyboardInterrupt
            for k in (*_TRAIN_SCALARS, *agent.episode_columns):
                scalars.add(f"train/{k}", rec.get(k), prog.step)
            scalars.add("time/steps_per_s", monitor.steps_per_s(prog), prog.step)
            if evals.due():
                last_eval = evals()
            prog.wall_s = time.perf_counter() - t0
            monitor.update(rec, last_eval, prog)
            ckpts.after_episode()
        if prog.stop_reason != DEADLINE:
            prog.stop_reason = prog.stop_reason or "budget"
            prog.done = True
    except NonFiniteLossError:
        # the agent's state is poisoned: the last good checkpoint stays as it is
        _close(prog, t0, None, logs)
        raise
    except BaseException as e:
        # A stop (Ctrl-C, SIGTERM) or whatever killed the run (a simulator that cannot be
        # restarted, a full disk, a bug): the work done so far is kept, the state consistent.
        if isinstance(e, KeyboardInterrupt):
            prog.stop_reason = "interrupted"
        _close(prog, t0, ckpts, logs, error=e)
        raise
    _close(prog, t0, ckpts, logs)
    return _summary(agent, prog, rd)


def _start(agent: Agent, rd: Path, resume: bool, episodes_log: JsonLines,
           evals_log: JsonLines) -> Progress:  # fmt: skip
    """The run directory made ready: the checkpoint restored and the logs cut back to it
    (``resume``) or emptied, the run's config written; the progress to go on from."""
    rd.mkdir(parents=True, exist_ok=True)
    prog = _restore(agent, rd, episodes_log, evals_log) if resume else Progress(episode_lines=0)
    if not resume:
        episodes_log.truncate(0)
        evals_log.truncate(0)
    if prog.first_pass_episode is None:
        # one left by an attempt killed before its next checkpoint, or a run started again:
        # the file exists only for the first pass the progress records
        (rd / records.FIRST_PASS).unlink(missing_ok=True)
    # A deadline belongs to this session, not to the run: an interrupted and resumed run keeps
    # the config.toml of one never stopped.
    checkpoint.write_bytes_atomic(
        rd / records.CONFIG, dump_toml(dataclasses.replace(agent.cfg, stop_at_unix=0.0)).encode()
    )
    return prog


def _restore(agent: Agent, rd: Path, episodes_log: JsonLines, evals_log: JsonLines) -> Progress:
    """The checkpoint's agent and counters, the logs cut back to them."""
    payload = checkpoint.load(rd / records.CKPT)
    agent.load_state_dict(payload["agent"])
    prog = records.progress_from(payload["progress"])
    if prog.stop_reason != "converged":
        # the budget may have grown; "interrupted" is no longer true once it continues
        prog.done, prog.stop_reason = False, ""
    if prog.episode_lines < 0:  # written before cut episodes were logged: one line each
        prog.episode_lines = prog.episode
    episodes_log.truncate(prog.episode_lines)
    evals_log.truncate(prog.eval_lines)
    if prog.last_eval is None and prog.eval_lines:
        prog.last_eval = records.last_eval_from_log(evals_log.path)
    return prog


def _close(prog: Progress, t0: float, ckpts: Checkpoints | None, closables: tuple[Any, ...],
           error: BaseException | None = None) -> None:  # fmt: skip
    """The one way out of a run: checkpoint (unless ``ckpts`` is None), then close every log.
    After an ``error`` nothing here may hide it: a failure to save becomes a note on it."""
    prog.wall_s = time.perf_counter() - t0
    if ckpts is not None:
        try:
            ckpts.save()
        except Exception as save_error:
            if error is None:
                raise
            error.add_note(f"sorl: the checkpoint could not be written either ({save_error})")
    for closable in closables:
        try:
            closable.close()
        except Exception:
            if error is None:
                raise


def _finite_losses(agent: Agent, step: int, ckpt: Path) -> dict[str, float]:
    losses = agent.losses()
    bad = [k for k, v in losses.items() if not math.isfinite(v)]
    if bad:
        raise NonFiniteLossError(
            f"{', '.join(bad)} became non-finite at step {step}; the last good checkpoint "
            f"{ckpt} is kept: lower the learning rates and resume from it"
        )
    return losses


def _budget_left(cfg: Any, prog: Progress) -> bool:
    if cfg.steps and prog.step >= cfg.steps:
        return False
    return not (cfg.episodes and prog.episode >= cfg.episodes)


class Checkpoints:
    """``checkpoints/latest.pkl`` every ``checkpoint_every`` episodes and every
    ``checkpoint_minutes``, and at the end or a stop; ``first-pass.pkl`` when asked. The logs
    are synced first: a checkpoint never counts an episode that its logs lack."""

    def __init__(self, agent: Agent, prog: Progress, rd: Path, logs: tuple[Any, ...]):
        self.agent, self.prog, self.rd, self.logs = agent, prog, rd, logs
        self.saved_at = time.monotonic()

    def save(self, path: Path = records.CKPT) -> None:
        for log in self.logs:
            log.sync()
        a = self.agent
        checkpoint.save(self.rd / path, {"config": a.cfg, "agent": a.state_dict(),
                                         "progress": dataclasses.asdict(self.prog),
                                         "spaces": (a.obs_dim, a.low, a.high)})  # fmt: skip

    def after_episode(self) -> None:
        cfg = self.agent.cfg
        due = cfg.checkpoint_every and self.prog.episode % cfg.checkpoint_every == 0
        # Long episodes on preemptible machines: a kill costs at most this much work.
        minutes = cfg.checkpoint_minutes
        if due or (minutes and time.monotonic() - self.saved_at >= 60 * minutes):
            self.save()
            self.saved_at = time.monotonic()


def _log_episode(agent: Agent, log: JsonLines, prog: Progress, rec: dict[str, Any],
                 t0: float) -> None:  # fmt: skip
    rec["wall_s"] = round(time.perf_counter() - t0, 3)
    log.write(rec)
    prog.episode_lines += 1
    agent.layer.tally(prog.totals, rec)


def _safety(cfg: Any, prog: Progress, rd: Path) -> dict[str, Any]:
    """The run's crash figures weighted by exposure (:func:`sorl.safety.safety`), from its logs;
    passing evaluations where the run scores them (``stop_after_evals``)."""
    evals = read_jsonl(rd / records.EVALS)
    passes = None
    if cfg.stop_after_evals:
        passes = sum(safety.eval_passes(e, cfg.stop_return) for e in evals)
    return safety.safety(read_jsonl(rd / records.EPISODES), passes, prog.first_pass_episode)


def _summary(agent: Agent, prog: Progress, rd: Path) -> dict[str, Any]:
    """The run's summary; written as ``summary.json`` (the mark of a complete run) unless the
    run stopped at its deadline."""
    cfg = agent.cfg
    summary = {
        "run_dir": str(rd), "algo": cfg.algo, "env": cfg.env, "seed": cfg.seed,
        "episodes": prog.episode, "steps": prog.step, "updates": agent.updates,
        "wall_s": round(prog.wall_s, 2), "stop_reason": prog.stop_reason,
        "last_eval": prog.last_eval, "first_pass_episode": prog.first_pass_episode,
        "frozen": prog.frozen_episode is not None, "frozen_episode": prog.frozen_episode,
        "collapsed": prog.collapsed_episode is not None,
        "collapsed_episode": prog.collapsed_episode,
    }  # fmt: skip
    summary.update(agent.run_stats(prog.totals))
    summary["safety"] = _safety(cfg, prog, rd)
    if prog.stop_reason != DEADLINE:
        checkpoint.write_bytes_atomic(
            rd / records.SUMMARY, (json.dumps(summary, indent=2) + "\n").encode()
        )
    return summary
