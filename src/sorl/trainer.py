"""The host loop: environment <-> agent, evaluation, logs, checkpoints, exact resume."""

from __future__ import annotations

import dataclasses
import json
import math
import sys
import time
from collections import deque
from collections.abc import Callable
from pathlib import Path
from typing import Any

import gymnasium as gym
import numpy as np

import sorl.checkpoint as checkpoint
from sorl import interrupt
from sorl.agent import Agent
from sorl.config import dump_toml, to_dict
from sorl.diagnostics import SATURATED, digest, exploration_end_step, frozen_since, saturation
from sorl.errors import EnvError, NonFiniteLossError
from sorl.runlog import CsvLog, JsonLines, Scalars, read_jsonl

CKPT = Path("checkpoints") / "latest.pkl"
#: The agent at its first passing evaluation (the metric's convergence point), kept apart from
#: CKPT because a run that passes once and then fails trains on: its policy that converged is
#: this one, and the generalisation evaluation needs it.
FIRST_PASS = Path("checkpoints") / "first-pass.pkl"
#: stop_reason of a run stopped at ``stop_at_unix``: checkpointed, no summary.json, resumable.
DEADLINE = "deadline"
#: The trace of the run's best (ungated) evaluation so far, kept when the run traces episodes.
BEST_EVAL_TRACE = Path("traces") / "eval-best.npz"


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
    # The last evaluation (without per-episode returns): a resumed run's summary keeps it.
    last_eval: dict[str, Any] | None = None
    # Training episodes before the first evaluation that counted toward stop_after_evals.
    first_pass_episode: int | None = None
    # The survival layer's signal over the whole run, for the summary and the status lines.
    gate_total: int = 0
    gate_episodes: int = 0
    danger_sum: float = 0.0
    danger_episodes: int = 0
    # The best ungated evaluation return so far (its trace is BEST_EVAL_TRACE).
    best_eval: float | None = None
    # Training episode since which the evaluations repeat one trajectory after exploration
    # ended (sorl.diagnostics.frozen_since), or None.
    frozen_episode: int | None = None
    # A stop (Ctrl-C, SIGTERM) came during the evaluation due after episode ``episode``: a
    # resumed run does that evaluation first, as a run never stopped did.
    eval_pending: bool = False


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
    agent: Agent,
    env: gym.Env,
    episodes: int,
    seed: int,
    index: int,
    gate: bool = False,
    marks: tuple[int, ...] = (),
    trace: bool = False,
    observer: Any = None,
) -> dict[str, Any]:
    """Deterministic episodes without noise (and, with ``gate``, through the survival gate).

    Besides the means it returns ``digest`` (a hash of every executed action: equal digests are
    the same drive), ``saturated`` (per action component, the fraction of steps whose policy
    output was at the box's edge; ``saturated_high``: at its upper edge), ``distance``
    (distance raced, where the env reports it), per step of ``marks`` the return and survival up
    to that step (``return_at``, ``survived_at``), and with ``trace`` the first episode's
    per-step ``trace``. ``observer`` (e.g. :class:`sorl.video.EpisodeRecorder`) is told of
    every reset (``reset(k, obs, info)``) and step (``step(obs, action, reward, info, gate)``,
    ``gate`` with the gate's ``danger`` and ``fired``, empty when ungated)."""
    rets, lens, survived, fired, dists = [], [], [], [], []
    failures: list[str] = []  # sim_failure of the episodes the simulator cut short
    actions: list[np.ndarray] = []
    sat = np.zeros(agent.act_dim, np.int64)
    top = np.zeros(agent.act_dim, np.int64)
    at: dict[int, list[float]] = {m: [] for m in marks}
    alive_at: dict[int, list[bool]] = {m: [] for m in marks}
    tr: _Trace | None = None
    for k in range(episodes):
        obs, info = env.reset(seed=episode_seed(seed, index * 1000 + k, stream=1))
        if observer is not None:
            observer.reset(k, obs, info)
        g = agent.new_gate() if gate else None  # type: ignore[attr-defined]
        t = _Trace() if trace and k == 0 else None
        ret, n, f = 0.0, 0, 0
        partial: dict[int, float] = {}
        while True:
            obs = _check_obs(obs, "during evaluation")
            if g is not None:
                a, hit, d = agent.gated_policy(obs, g)  # type: ignore[attr-defined]
                f += hit
                gi = {"danger": d, "fired": hit}
            else:
                a = agent.act(obs, deterministic=True)
                gi = {}
            na = agent.to_norm(a)
            sat += np.abs(na) >= SATURATED
            top += na >= SATURATED
            actions.append(a)
            prev = obs
            obs, r, term, trunc, info = env.step(a)
            if observer is not None:
                observer.step(prev, a, float(r), info, gi)
            if g is not None:
                g.reward(float(r))
            if t is not None:
                t.add(float(r), gi, info, a, a)
            ret += float(r)
            n += 1
            if n in at:
                partial[n] = ret
            if term or trunc:
                break
        failed = bool(info.get("sim_failure"))
        for m in marks:
            # alive at step m: past it, or at it without having crashed on it
            alive_at[m].append(not failed and (n > m or (n == m and not term)))
            at[m].append(partial.get(m, ret))
        rets.append(ret)
        lens.append(n)
        survived.append(bool(trunc and not term and not failed))
        if failed:
            failures.append(str(info["sim_failure"]))
        if "distance" in info:
            dists.append(float(info["distance"]))
        fired.append(f)
        tr = tr or t
    out: dict[str, Any] = {
        "return": float(np.mean(rets)),
        "length": float(np.mean(lens)),
        "survived": float(np.mean(survived)),
        "gate_activations": float(np.mean(fired)),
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


def _count_gate(prog: Progress, rec: dict[str, Any]) -> None:
    fired = int(rec.get("gate_activations") or 0)
    prog.gate_total += fired
    prog.gate_episodes += fired > 0
    if rec.get("mean_danger") is not None and math.isfinite(rec["mean_danger"]):
        prog.danger_sum += float(rec["mean_danger"])
        prog.danger_episodes += 1


def _gate_summary(prog: Progress) -> dict[str, Any]:
    """The survival layer's signal over the run: how often the gate fired, and where."""
    return {
        "gate_activations": prog.gate_total,
        "gate_episodes": prog.gate_episodes,
        "mean_danger": round(prog.danger_sum / prog.danger_episodes, 4)
        if prog.danger_episodes
        else None,
    }


def _last_eval_from_log(path: Path) -> dict[str, Any] | None:
    """The last evaluation of a run whose checkpoint predates ``Progress.last_eval``."""
    rows = read_jsonl(path)
    if not rows:
        return None
    r = rows[-1]
    out = {"return": r.get("eval_return"), "length": r.get("eval_length"),
           "survived": r.get("eval_survived")}
    if "eval_return_gated" in r:
        out["return_gated"] = r["eval_return_gated"]
        out["gate_activations_gated"] = r.get("eval_gate_activations")
    return out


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
        if prog.stop_reason != "converged":
            # the budget may have grown; "interrupted" is no longer true once it continues
            prog.done, prog.stop_reason = False, ""
        episodes_log.truncate(prog.episode)
        evals_log.truncate(prog.eval_lines)
        if prog.last_eval is None and prog.eval_lines:
            prog.last_eval = _last_eval_from_log(evals_log.path)
    else:
        episodes_log.truncate(0)
        evals_log.truncate(0)
    # what the frozen mark is computed from (the log, as cut back to the checkpoint)
    eval_rows = read_jsonl(evals_log.path) if resume else []
    explore_end = exploration_end_step(to_dict(cfg))
    if prog.first_pass_episode is None:
        # one left by an attempt killed before its next checkpoint, or a run started again:
        # the file exists only for the first pass the progress records
        (rd / FIRST_PASS).unlink(missing_ok=True)
    # A deadline belongs to this session, not to the run: an interrupted and resumed run keeps
    # the config.toml of one never stopped.
    checkpoint.write_bytes_atomic(
        rd / "config.toml", dump_toml(dataclasses.replace(cfg, stop_at_unix=0.0)).encode()
    )
    scalars = Scalars(
        rd / "tb" if cfg.tensorboard else None, purge_step=prog.step if resume else None
    )
    eval_env = eval_env if eval_env is not None else env

    def save(path: Path = ckpt) -> None:
        episodes_log.sync()
        evals_log.sync()
        bar.sync()
        checkpoint.save(
            path,
            {
                "config": cfg,
                "agent": agent.state_dict(),
                "progress": dataclasses.asdict(prog),
                "spaces": (agent.obs_dim, agent.low, agent.high),
            },
        )

    bar = _Monitor(cfg, prog, rd, agent.survival, resume)
    t0 = time.perf_counter() - prog.wall_s
    saved_at = time.monotonic()
    last_eval: dict[str, Any] | None = prog.last_eval

    def evaluate() -> dict[str, Any]:
        prog.eval_pending = True
        ev = _eval(agent, eval_env, cfg, prog, evals_log, scalars, rd, eval_rows)
        prog.eval_pending = False
        prog.frozen_episode = frozen_since(eval_rows, cfg.frozen_evals, explore_end)
        # the ungated evaluation's gate_activations is 0 by construction
        prog.last_eval = {
            k: v
            for k, v in ev.items()
            if k in ("return", "length", "survived", "return_gated", "gate_activations_gated")
        }
        if prog.first_pass_episode == prog.episode:
            save(rd / FIRST_PASS)
        return ev

    try:
        if prog.eval_pending:  # stopped during this evaluation: it comes before the next episode
            last_eval = evaluate()
            prog.wall_s = time.perf_counter() - t0
        while _budget_left(cfg, prog) and not prog.done:
            interrupt.check()
            if cfg.stop_at_unix and time.time() >= cfg.stop_at_unix:
                # a clean stop between episodes: checkpointed below, no summary (resumable)
                prog.stop_reason = DEADLINE
                break
            rec = _episode(agent, env, cfg, prog, rd, bar.tick)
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
            _count_gate(prog, rec)
            for k in (
                "return",
                "length",
                "terminated",
                "gate_activations",
                "mean_danger",
                "danger_loss",
                "critic_loss",
                "actor_loss",
            ):
                scalars.add(f"train/{k}", rec.get(k), prog.step)
            scalars.add("time/steps_per_s", bar.steps_per_s(prog), prog.step)
            if cfg.eval_every and prog.episode % cfg.eval_every == 0:
                last_eval = evaluate()
            prog.wall_s = time.perf_counter() - t0
            bar.update(rec, last_eval, prog)
            due = cfg.checkpoint_every and prog.episode % cfg.checkpoint_every == 0
            # Long episodes on preemptible machines: a kill costs at most this much work.
            minutes = cfg.checkpoint_minutes
            late = minutes and time.monotonic() - saved_at >= 60 * minutes
            if due or late:
                save()
                saved_at = time.monotonic()
        if prog.stop_reason != DEADLINE:
            prog.stop_reason = prog.stop_reason or "budget"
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
        "last_eval": prog.last_eval,
        "first_pass_episode": prog.first_pass_episode,
        "frozen": prog.frozen_episode is not None,
        "frozen_episode": prog.frozen_episode,
    }
    if agent.survival:
        summary.update(_gate_summary(prog))
    if prog.stop_reason != DEADLINE:  # summary.json marks a run complete
        checkpoint.write_bytes_atomic(
            rd / "summary.json", (json.dumps(summary, indent=2) + "\n").encode()
        )
    return summary


class _Trace:
    """Per-step record of one episode: reward, danger and gate; where the env reports them
    (TORCS's sensors), position, distance from the start line (``dist``) and raced
    (``raced``), speed (km/h), gear, damage and track position; the executed and the proposed
    action in the env's units (``action``, ``proposed``; for 3-d actions also by name:
    ``steer``, ``throttle``, ``brake`` and ``p_steer`` ...)."""

    FIELDS = ("reward", "danger", "fired", "x", "y", "dist", "raced", "speed", "gear", "damage",
              "track_pos")  # fmt: skip
    _SENSORS = ("x", "y", "distFromStart", "distRaced", "speedX", "gear", "damage", "trackPos")
    ACTION_NAMES = ("steer", "throttle", "brake")

    def __init__(self) -> None:
        self.rows: list[tuple[float, ...]] = []
        self.actions: list[np.ndarray] = []
        self.proposed: list[np.ndarray] = []

    def add(self, r: float, g: dict[str, Any], info: dict[str, Any], executed: np.ndarray,
            proposed: np.ndarray) -> None:  # fmt: skip
        s = info.get("sensors") or {}
        self.rows.append((r, g.get("danger", np.nan), float(g.get("fired", False)),
                          *(float(s.get(k, np.nan)) for k in self._SENSORS)))  # fmt: skip
        self.actions.append(np.asarray(executed, np.float32))
        self.proposed.append(np.asarray(proposed, np.float32))

    def save(self, path: Path) -> None:
        import io

        arr = np.asarray(self.rows, np.float64).reshape(-1, len(self.FIELDS))
        cols: dict[str, np.ndarray] = {k: arr[:, i] for i, k in enumerate(self.FIELDS)}
        if self.actions:
            cols["action"] = np.stack(self.actions)
            cols["proposed"] = np.stack(self.proposed)
            if cols["action"].shape[1] == len(self.ACTION_NAMES):
                for i, k in enumerate(self.ACTION_NAMES):
                    cols[k] = cols["action"][:, i]
                    cols[f"p_{k}"] = cols["proposed"][:, i]
        buf = io.BytesIO()
        np.savez_compressed(buf, **cols)
        checkpoint.write_bytes_atomic(path, buf.getvalue())


def _episode(agent: Agent, env: gym.Env, cfg: Any, prog: Progress,
             run_dir: Path | None = None,
             tick: Callable[[Progress], None] | None = None) -> dict[str, Any]:
    obs, _ = env.reset(seed=episode_seed(cfg.seed, prog.episode))
    obs = _check_obs(obs, "after reset")
    agent.begin_episode()
    ret, n = 0.0, 0
    term = trunc = False
    info: dict[str, Any] = {}
    trace = _Trace() if cfg.trace_every and prog.episode % cfg.trace_every == 0 else None
    sat = np.zeros(agent.act_dim, np.int64)
    top = np.zeros(agent.act_dim, np.int64)  # at the upper edge: full throttle, full brake
    try:
        while True:
            a, g = agent.explore(obs)
            raw = agent.raw_action
            if raw is not None:
                sat += np.abs(raw) >= SATURATED  # the actor's tanh at the box's edge
                top += raw >= SATURATED
            executed = agent.to_env(a)
            next_obs, r, term, trunc, info = env.step(executed)
            if trace is not None:
                p = g.get("proposed")
                trace.add(float(r), g, info, executed, executed if p is None else agent.to_env(p))
            next_obs = _check_obs(next_obs, f"at step {prog.step}")
            agent.observe(obs, a, float(r), next_obs, bool(term), bool(trunc))
            last = term or trunc or (cfg.steps and prog.step + 1 >= cfg.steps)
            # the next action in the update's call when there is a next step; not split by a
            # stop, which would leave the agent's donated state deleted
            with interrupt.atomic():
                agent.train_step(None if last else next_obs)
            ret += float(r)
            n += 1
            prog.step += 1
            obs = next_obs
            interrupt.check()
            if tick is not None and not prog.step & 255:
                tick(prog)  # a status line is due even within a long episode
            if last:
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


def _eval(
    agent: Agent, env: gym.Env, cfg: Any, prog: Progress, log: JsonLines, scalars: Scalars,
    run_dir: Path | None = None, rows: list[dict[str, Any]] | None = None,
) -> dict[str, Any]:
    traced = bool(cfg.trace_every) and run_dir is not None
    ev = evaluate(agent, env, cfg.eval_episodes, cfg.seed, prog.evals, marks=cfg.eval_marks,
                  trace=traced)  # fmt: skip
    rec: dict[str, Any] = {
        "eval": prog.evals,
        "episode": prog.episode,
        "step": prog.step,
        "eval_return": ev["return"],
        "eval_length": ev["length"],
        "eval_survived": ev["survived"],
        "eval_digest": ev["digest"],
        "eval_saturated": ev["saturated"],
        "eval_saturated_high": ev["saturated_high"],
    }
    if "distance" in ev:
        rec["eval_distance"] = ev["distance"]
    if "return_at" in ev:
        rec["eval_return_at"] = ev["return_at"]
        rec["eval_survived_at"] = ev["survived_at"]
    trace = ev.pop("trace", None)
    if prog.best_eval is None or ev["return"] > prog.best_eval:
        prog.best_eval = ev["return"]
        if trace is not None and run_dir is not None:
            trace.save(run_dir / BEST_EVAL_TRACE)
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
    if agent.survival:
        ev = {**ev, "return_gated": evg["return"],
              "gate_activations_gated": evg["gate_activations"]}
    prog.evals += 1
    prog.eval_lines += 1
    log.write(rec)
    if rows is not None:
        rows.append(rec)
    scalars.add("eval/return", ev["return"], prog.step)
    scalars.add("eval/survived", ev["survived"], prog.step)
    scalars.add("eval/distance", rec.get("eval_distance"), prog.step)
    if agent.survival:
        scalars.add("eval/return_gated", rec["eval_return_gated"], prog.step)
        scalars.add("eval/gate_activations", rec["eval_gate_activations"], prog.step)
    if cfg.stop_after_evals:
        ok = ev["return"] >= cfg.stop_return and ev["survived"] >= 1.0 and not failures
        prog.good_evals = prog.good_evals + 1 if ok else 0
        if ok and prog.first_pass_episode is None:
            prog.first_pass_episode = prog.episode
        if prog.good_evals >= cfg.stop_after_evals:
            prog.done = True
            prog.stop_reason = "converged"
    return ev


CSV_COLUMNS = (
    "episode", "step", "wall_s", "steps_per_s", "return", "length", "terminated", "truncated",
    "gate_activations", "mean_danger", "critic_loss", "actor_loss", "danger_loss",
    "eval_return", "eval_return_gated",
)  # fmt: skip


def _clock(s: float) -> str:
    s = int(max(s, 0))
    h, m = divmod(s // 60, 60)
    return f"{h}:{m:02d}:{s % 60:02d}" if h else f"{m}:{s % 60:02d}"


class _Monitor:
    """What someone watching a run sees, by steps (episode lengths vary ten-fold): a rich bar
    on a terminal; otherwise a plain status line at the first episode end, then at least every
    ``log_every_s`` and at the end (as SB3's ``verbose=1`` does for logs and schedulers). Also
    ``progress.csv``, one row per episode."""

    def __init__(self, cfg: Any, prog: Progress, rd: Path, survival: bool, resume: bool):
        self.cfg, self.survival = cfg, survival
        self._t0, self._step0 = time.perf_counter(), prog.step
        self._returns: deque[float] = deque(maxlen=10)
        self._last_line = -math.inf
        self._lined_step = -1
        self._evals_seen = prog.evals
        self._rec: dict[str, Any] | None = None
        self._ev: dict[str, Any] | None = prog.last_eval
        self._prog = prog
        self.csv: CsvLog | None = CsvLog(rd / "progress.csv", CSV_COLUMNS)
        self.csv.truncate(prog.episode if resume else 0)
        self._p: Any = None
        self._plain = False
        if cfg.progress and sys.stdout.isatty():
            from rich.progress import BarColumn, Progress, TextColumn
            from rich.table import Column

            self._p = Progress(
                TextColumn(f"[bold]{cfg.algo}[/] s{cfg.seed}"),
                BarColumn(bar_width=16),
                # wrapped, not cut: a narrow terminal still shows the gate and the ETA
                TextColumn("{task.fields[info]}", table_column=Column(overflow="fold")),
                transient=False,
            )
            self._p.start()
            total = self._total(prog)
            self._task = self._p.add_task(
                "train", total=total, completed=prog.step, info=self._status(prog, bar=True)
            )
        else:
            self._plain = cfg.log_every_s > 0

    # -- arithmetic ----------------------------------------------------------------------------
    def steps_per_s(self, prog: Progress) -> float:
        """Environment steps per second of this session (a resumed run counts from the resume)."""
        dt = time.perf_counter() - self._t0
        return (prog.step - self._step0) / dt if dt > 0 else 0.0

    def _total(self, prog: Progress) -> int | None:
        """The step at which the run will stop: the step budget, or, under an episode budget,
        the mean episode length so far times the episodes (whichever comes first)."""
        cfg = self.cfg
        est = None
        if cfg.episodes and prog.episode:
            est = round(prog.step / prog.episode * cfg.episodes)
        if cfg.steps:
            return min(cfg.steps, est) if est else cfg.steps
        return est

    def _status(self, prog: Progress, bar: bool = False) -> str:
        """One status line; ``bar``: the short spelling that fits beside a bar."""
        total = self._total(prog)
        rate = self.steps_per_s(prog)
        eps = f"/{self.cfg.episodes}" if self.cfg.episodes else ""
        of = f"/{total:,}" if total else ""
        parts = [f"step {prog.step:,}{of}", f"{rate:,.0f} steps/s",
                 f"{'ep' if bar else 'episode'} {prog.episode}{eps}"]
        rec = self._rec
        if rec is not None:
            mean, n = sum(self._returns) / len(self._returns), len(self._returns)
            parts.append(f"ret {rec['return']:.1f} avg{n} {mean:.1f}" if bar else
                         f"return {rec['return']:.1f} (mean of last {n}: {mean:.1f})")
            if self.survival:
                fired, d = rec.get("gate_activations", 0), rec.get("mean_danger")
                parts.append(f"gate {fired} ({prog.gate_total})" if bar else
                             f"gate {fired} (total {prog.gate_total} in {prog.gate_episodes} "
                             "episodes)")
                parts.append(("D " if bar else "danger ") + ("-" if d is None else f"{d:.3f}"))
        if self._ev is not None:
            ev = f"eval {self._ev['return']:.1f}"
            if self._ev.get("return_gated") is not None:
                ev += f"{'/' if bar else ' gated '}{self._ev['return_gated']:.1f}"
            parts.append(ev)
        if prog.frozen_episode is not None:
            parts.append(f"FROZEN since ep {prog.frozen_episode}")
        # no ETA from the first steps: their time is mostly JAX compiling, not the run's pace
        settled = prog.step - self._step0 >= 1000
        left = None if total is None or not settled else max(total - prog.step, 0) / rate
        eta = "" if left is None else f" eta {_clock(left)}"
        parts.append(("" if bar else "elapsed ") + f"{_clock(prog.wall_s)}{eta}")
        return ("  " if bar else " | ").join(parts)

    # -- events --------------------------------------------------------------------------------
    def _line(self, prog: Progress) -> None:
        self._last_line, self._lined_step = time.perf_counter(), prog.step
        print(f"sorl: {self._status(prog)}", flush=True)

    def tick(self, prog: Progress) -> None:
        """Within an episode: a status line if one is due (plain output only)."""
        if self._plain and time.perf_counter() - self._last_line >= self.cfg.log_every_s:
            self._line(prog)

    def update(self, rec: dict[str, Any], ev: dict[str, Any] | None, prog: Progress) -> None:
        """After an episode (and its evaluation, if one was due)."""
        self._rec, self._ev, self._prog = rec, ev, prog
        self._returns.append(float(rec["return"]))
        new_eval = prog.evals != self._evals_seen
        self._evals_seen = prog.evals
        if self.csv is not None:
            row = {**rec, "steps_per_s": round(self.steps_per_s(prog), 2)}
            if new_eval and ev is not None:
                row["eval_return"] = ev["return"]
                row["eval_return_gated"] = ev.get("return_gated")
            self.csv.write(row)
        if self._p is not None:
            self._p.update(self._task, completed=prog.step, total=self._total(prog),
                           info=self._status(prog, bar=True))
        elif self._plain and (
            time.perf_counter() - self._last_line >= self.cfg.log_every_s or self._lined_step < 0
        ):
            self._line(prog)

    def sync(self) -> None:
        if self.csv is not None:
            self.csv.sync()

    def close(self) -> None:
        if self._p is not None:
            self._p.stop()
            self._p = None
        if self._plain and self._lined_step not in (-1, self._prog.step):
            self._line(self._prog)  # where the run stopped
        self._plain = False
        if self.csv is not None:
            self.csv.close()
            self.csv = None
