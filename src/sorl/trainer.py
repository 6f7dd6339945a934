"""The host loop: environment <-> agent, evaluation, logs, checkpoints, exact resume."""

from __future__ import annotations

import dataclasses
import json
import math
import time
from pathlib import Path
from typing import Any

import gymnasium as gym
import numpy as np

from sorl import checkpoint
from sorl.agent import Agent
from sorl.config import dump_toml
from sorl.errors import EnvError, NonFiniteLossError
from sorl.runlog import JsonLines, Scalars

CKPT = Path("checkpoints") / "latest.pkl"


@dataclasses.dataclass
class Progress:
    """Trainer counters saved with every checkpoint."""

    episode: int = 0
    step: int = 0
    evals: int = 0
    good_evals: int = 0
    eval_lines: int = 0
    wall_s: float = 0.0
    done: bool = False
    stop_reason: str = ""


def episode_seed(seed: int, episode: int, stream: int = 0) -> int:
    """Reset seed of an episode: a function of (seed, episode), so a resumed run sees the same."""
    return int(np.random.SeedSequence([seed, stream, episode]).generate_state(1)[0])


def _check_obs(obs: Any, where: str) -> np.ndarray:
    o = np.asarray(obs, np.float32)
    if not np.all(np.isfinite(o)):
        raise EnvError(
            f"observation has NaN or inf {where}; fix the environment or wrap it with "
            "a sanitising observation wrapper"
        )
    return o


def evaluate(
    agent: Agent, env: gym.Env, episodes: int, seed: int, index: int, gate: bool = False
) -> dict[str, Any]:
    """Deterministic episodes without noise (and, with ``gate``, through the survival gate)."""
    from sorl.survival.agent import GateMemory

    rets, lens, survived, fired = [], [], [], []
    failures: list[str] = []  # sim_failure of the episodes the simulator cut short
    for k in range(episodes):
        obs, _ = env.reset(seed=episode_seed(seed, index * 1000 + k, stream=1))
        mem = GateMemory()
        ret, n, f = 0.0, 0, 0
        while True:
            obs = _check_obs(obs, "during evaluation")
            if gate:
                a, hit, _ = agent.gated_policy(obs, mem)  # type: ignore[attr-defined]
                f += hit
            else:
                a = agent.act(obs, deterministic=True)
            obs, r, term, trunc, info = env.step(a)
            mem.reward = float(r)
            ret += float(r)
            n += 1
            if term or trunc:
                break
        rets.append(ret)
        lens.append(n)
        survived.append(bool(trunc and not term and not info.get("sim_failure")))
        if info.get("sim_failure"):
            failures.append(str(info["sim_failure"]))
        fired.append(f)
    return {
        "return": float(np.mean(rets)),
        "length": float(np.mean(lens)),
        "survived": float(np.mean(survived)),
        "gate_activations": float(np.mean(fired)),
        "returns": rets,
        "sim_failures": failures,
    }


def _budget_left(cfg: Any, prog: Progress) -> bool:
    if cfg.steps and prog.step >= cfg.steps:
        return False
    return not (cfg.episodes and prog.episode >= cfg.episodes)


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
    cfg = agent.cfg
    rd = Path(run_dir)
    rd.mkdir(parents=True, exist_ok=True)
    ckpt = rd / CKPT
    prog = Progress()
    episodes_log = JsonLines(rd / "episodes.jsonl")
    evals_log = JsonLines(rd / "evals.jsonl")
    if resume and not ckpt.exists():
        # killed before its first checkpoint: nothing to continue from, start it again
        resume = False
    if resume:
        payload = checkpoint.load(ckpt)
        agent.load_state_dict(payload["agent"])
        prog = Progress(**payload["progress"])
        prog.done = False
        episodes_log.truncate(prog.episode)
        evals_log.truncate(prog.eval_lines)
    else:
        episodes_log.truncate(0)
        evals_log.truncate(0)
    checkpoint.write_bytes_atomic(rd / "config.toml", dump_toml(cfg).encode())
    scalars = Scalars(
        rd / "tb" if cfg.tensorboard else None, purge_step=prog.step if resume else None
    )
    eval_env = eval_env if eval_env is not None else env

    def save() -> None:
        episodes_log.sync()
        evals_log.sync()
        checkpoint.save(
            ckpt,
            {
                "config": cfg,
                "agent": agent.state_dict(),
                "progress": dataclasses.asdict(prog),
                "spaces": (agent.obs_dim, agent.low, agent.high),
            },
        )

    bar = _ProgressBar(cfg, prog)
    t0 = time.perf_counter() - prog.wall_s
    saved_at = time.monotonic()
    last_eval: dict[str, Any] | None = None
    try:
        while _budget_left(cfg, prog) and not prog.done:
            rec = _episode(agent, env, cfg, prog, rd)
            if rec.pop("interrupted", False):
                raise KeyboardInterrupt
            losses = agent.losses()
            bad = [k for k, v in losses.items() if not math.isfinite(v)]
            if bad:
                raise NonFiniteLossError(
                    f"{', '.join(bad)} became non-finite at step {prog.step}; the last good "
                    f"checkpoint {ckpt} is kept: lower the learning rates and resume from it"
                )
            rec.update({k: v for k, v in losses.items()})
            prog.episode += 1
            rec["wall_s"] = round(time.perf_counter() - t0, 3)
            episodes_log.write(rec)
            for k in (
                "return",
                "length",
                "gate_activations",
                "mean_danger",
                "danger_loss",
                "critic_loss",
                "actor_loss",
            ):
                scalars.add(f"train/{k}", rec.get(k), prog.step)
            if cfg.eval_every and prog.episode % cfg.eval_every == 0:
                last_eval = _eval(agent, eval_env, cfg, prog, evals_log, scalars)
            prog.wall_s = time.perf_counter() - t0
            bar.update(rec, last_eval)
            due = cfg.checkpoint_every and prog.episode % cfg.checkpoint_every == 0
            # Long episodes on preemptible machines: a kill costs at most this much work.
            minutes = cfg.checkpoint_minutes
            late = minutes and time.monotonic() - saved_at >= 60 * minutes
            if due or late:
                save()
                saved_at = time.monotonic()
        if not prog.stop_reason:
            prog.stop_reason = "budget"
        prog.done = True
    except KeyboardInterrupt:
        prog.stop_reason = "interrupted"
        prog.wall_s = time.perf_counter() - t0
        save()
        bar.close()
        scalars.close()
        episodes_log.close()
        evals_log.close()
        raise
    except NonFiniteLossError:
        raise  # the agent's state is poisoned: the last good checkpoint stays as it is
    except Exception as e:
        # Whatever killed the run (a simulator that cannot be restarted, a full disk, a bug),
        # the work done so far is kept: the state is consistent, as at an interruption.
        prog.wall_s = time.perf_counter() - t0
        try:
            save()
        except Exception as save_error:
            e.add_note(f"sorl: the checkpoint could not be written either ({save_error})")
        for closable in (bar, scalars, episodes_log, evals_log):
            try:  # noqa: SIM105 -- the first error is the one to report
                closable.close()
            except Exception:
                pass
        raise
    finally:
        bar.close()
    prog.wall_s = time.perf_counter() - t0
    save()
    scalars.close()
    episodes_log.close()
    evals_log.close()
    summary = {
        "run_dir": str(rd),
        "algo": cfg.algo,
        "env": cfg.env,
        "seed": cfg.seed,
        "episodes": prog.episode,
        "steps": prog.step,
        "updates": agent.updates,
        "wall_s": round(prog.wall_s, 2),
        "stop_reason": prog.stop_reason,
        "last_eval": None
        if last_eval is None
        else {k: v for k, v in last_eval.items() if k != "returns"},
    }
    checkpoint.write_bytes_atomic(
        rd / "summary.json", (json.dumps(summary, indent=2) + "\n").encode()
    )
    return summary


class _Trace:
    """Per-step record of one episode: position (when the env reports one), danger, gate."""

    FIELDS = ("reward", "danger", "fired", "x", "y", "dist")

    def __init__(self) -> None:
        self.rows: list[tuple[float, ...]] = []

    def add(self, r: float, g: dict[str, Any], info: dict[str, Any]) -> None:
        s = info.get("sensors") or {}
        self.rows.append((r, g.get("danger", np.nan), float(g.get("fired", False)),
                          s.get("x", np.nan), s.get("y", np.nan),
                          s.get("distFromStart", np.nan)))

    def save(self, path: Path) -> None:
        import io

        arr = np.asarray(self.rows, np.float64).reshape(-1, len(self.FIELDS))
        buf = io.BytesIO()
        np.savez_compressed(buf, **{k: arr[:, i] for i, k in enumerate(self.FIELDS)})
        checkpoint.write_bytes_atomic(path, buf.getvalue())


def _episode(agent: Agent, env: gym.Env, cfg: Any, prog: Progress,
             run_dir: Path | None = None) -> dict[str, Any]:
    obs, _ = env.reset(seed=episode_seed(cfg.seed, prog.episode))
    obs = _check_obs(obs, "after reset")
    agent.begin_episode()
    ret, n = 0.0, 0
    term = trunc = False
    info: dict[str, Any] = {}
    trace = _Trace() if cfg.trace_every and prog.episode % cfg.trace_every == 0 else None
    try:
        while True:
            a, g = agent.explore(obs)
            next_obs, r, term, trunc, info = env.step(agent.to_env(a))
            if trace is not None:
                trace.add(float(r), g, info)
            next_obs = _check_obs(next_obs, f"at step {prog.step}")
            agent.observe(obs, a, float(r), next_obs, bool(term), bool(trunc))
            agent.train_step()
            ret += float(r)
            n += 1
            prog.step += 1
            obs = next_obs
            if term or trunc or (cfg.steps and prog.step >= cfg.steps):
                break
    except KeyboardInterrupt:
        agent.end_episode(False, False, {"sim_failure": "interrupted"})
        return {"interrupted": True}
    except Exception:
        # Closed like an interrupted episode, so that the checkpoint written on the way out
        # holds a consistent agent.
        agent.end_episode(False, False, {"sim_failure": "error"})
        raise
    stats = agent.end_episode(bool(term), bool(trunc), info)
    if trace is not None and run_dir is not None:
        trace.save(run_dir / "traces" / f"episode-{prog.episode:06d}.npz")
    rec: dict[str, Any] = {
        "episode": prog.episode,
        "step": prog.step,
        "return": ret,
        "length": n,
        "terminated": bool(term),
        "truncated": bool(trunc),
    }
    if info.get("termination") is not None:
        rec["termination"] = info["termination"]
    if info.get("sim_failure"):
        rec["sim_failure"] = str(info["sim_failure"])
    rec.update(stats)
    return rec


def _eval(
    agent: Agent, env: gym.Env, cfg: Any, prog: Progress, log: JsonLines, scalars: Scalars
) -> dict[str, Any]:
    ev = evaluate(agent, env, cfg.eval_episodes, cfg.seed, prog.evals)
    rec: dict[str, Any] = {
        "eval": prog.evals,
        "episode": prog.episode,
        "step": prog.step,
        "eval_return": ev["return"],
        "eval_length": ev["length"],
        "eval_survived": ev["survived"],
    }
    failures = list(ev["sim_failures"])
    if agent.survival:
        evg = evaluate(agent, env, cfg.eval_episodes, cfg.seed, prog.evals, gate=True)
        rec.update(
            {
                "eval_return_gated": evg["return"],
                "eval_length_gated": evg["length"],
                "eval_survived_gated": evg["survived"],
                "eval_gate_activations": evg["gate_activations"],
            }
        )
        failures += evg["sim_failures"]
    if failures:
        # A partial return is not the agent's: readers must be able to drop this evaluation.
        rec["sim_failure"] = ",".join(failures)
    prog.evals += 1
    prog.eval_lines += 1
    log.write(rec)
    scalars.add("eval/return", ev["return"], prog.step)
    scalars.add("eval/survived", ev["survived"], prog.step)
    if agent.survival:
        scalars.add("eval/return_gated", rec["eval_return_gated"], prog.step)
    if cfg.stop_after_evals:
        ok = ev["return"] >= cfg.stop_return and ev["survived"] >= 1.0 and not failures
        prog.good_evals = prog.good_evals + 1 if ok else 0
        if prog.good_evals >= cfg.stop_after_evals:
            prog.done = True
            prog.stop_reason = "converged"
    return ev


class _ProgressBar:
    """A rich progress bar over the step (or episode) budget."""

    def __init__(self, cfg: Any, prog: Progress):
        self._p = None
        if not cfg.progress:
            return
        from rich.progress import (
            BarColumn,
            MofNCompleteColumn,
            Progress,
            TextColumn,
            TimeElapsedColumn,
            TimeRemainingColumn,
        )

        self._by_steps = bool(cfg.steps)
        total = cfg.steps if cfg.steps else cfg.episodes
        self._p = Progress(
            TextColumn(f"[bold]{cfg.algo}[/] {cfg.env} s{cfg.seed}"),
            BarColumn(),
            MofNCompleteColumn(),
            TimeElapsedColumn(),
            TimeRemainingColumn(),
            TextColumn("{task.fields[info]}"),
            transient=False,
        )
        self._p.start()
        done = prog.step if self._by_steps else prog.episode
        self._task = self._p.add_task("train", total=total, completed=done, info="")

    def update(self, rec: dict[str, Any], ev: dict[str, Any] | None) -> None:
        if self._p is None:
            return
        info = f"ep {rec['episode'] + 1} ret {rec['return']:.1f} len {rec['length']}"
        if ev is not None:
            info += f" | eval {ev['return']:.1f}"
        self._p.update(
            self._task, completed=rec["step"] if self._by_steps else rec["episode"] + 1, info=info
        )

    def close(self) -> None:
        if self._p is not None:
            self._p.stop()
            self._p = None
