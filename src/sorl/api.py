"""The Python API: ``make_env``, ``make_agent``, ``train``, ``load``."""

from __future__ import annotations

import dataclasses
import os
import re
import tempfile
import time
from pathlib import Path
from typing import Any

import gymnasium as gym

from sorl.agent import Agent
from sorl.algorithms import ALGORITHMS
from sorl.checkpoint import load as load_checkpoint
from sorl.config import ALGOS, TrainConfig, from_dict, load_toml, merge, to_dict, validate
from sorl.errors import ConfigError, EnvError, ResumeError, SorlError

# Settings that may change when a run is resumed: the budget and the bookkeeping.
RESUMABLE = {
    "steps",
    "episodes",
    "progress",
    "tensorboard",
    "run_dir",
    "eval_every",
    "checkpoint_every",
    "checkpoint_minutes",
    "stop_at_unix",
    "log_every_s",
}


def make_env(env_id: str, **kwargs: Any) -> gym.Env:
    """``gymnasium.make`` with sorl's environments registered and a clear unknown-id error."""
    # sorl/TorcsLaneKeeping-v0 is registered: importing sorl.api ran sorl/__init__.py first
    try:
        return gym.make(env_id, **kwargs)
    except gym.error.Error as e:
        if (
            "not found" in str(e).lower()
            or "doesn't exist" in str(e).lower()
            or isinstance(
                e, (gym.error.NameNotFound, gym.error.VersionNotFound, gym.error.NamespaceNotFound)
            )
        ):
            raise EnvError(
                f"unknown environment {env_id!r}; use a registered Gymnasium id such as "
                "InvertedPendulum-v5 or sorl/TorcsLaneKeeping-v0"
            ) from None
        raise EnvError(f"cannot make {env_id!r}: {e}") from None
    except TypeError as e:
        raise EnvError(f"bad keyword for {env_id!r}: {e}; check env_kwargs") from None
    except SorlError:
        raise
    except ValueError as e:  # an env constructor refusing a value (reward="bogus")
        raise EnvError(f"bad env_kwargs for {env_id!r}: {e}") from None


def nest_settings(algo: str, kwargs: dict[str, Any]) -> dict[str, Any]:
    """Accept flat keyword settings (``actor_lr=...``, ``gate=...``) beside nested tables."""
    top = {f.name for f in dataclasses.fields(TrainConfig)}
    base = algo.removeprefix("so-")
    sections = {
        s: {f.name for f in dataclasses.fields(type(getattr(TrainConfig(), s)))}
        for s in (*ALGORITHMS, "survival")
    }
    out: dict[str, Any] = {}
    for k, v in kwargs.items():
        name = k.replace("-", "_")
        if name in top:
            # a copy: flat keys below are added to these tables, which belong to the caller
            out[name] = {**v, **out.get(name, {})} if isinstance(v, dict) else v
        elif name in sections[base]:
            out.setdefault(base, {})[name] = v
        elif name in sections["survival"]:
            out.setdefault("survival", {})[name] = v
        else:
            raise ConfigError(f"unknown setting {k!r} for {algo}; see sorl train --help")
    return out


def make_config(algo: str = "so-ddpg", **kwargs: Any) -> TrainConfig:
    """A validated :class:`TrainConfig` from an algorithm name and (flat or nested) settings."""
    if algo not in ALGOS:
        raise ConfigError(f"unknown algorithm {algo!r}; choose one of {', '.join(ALGOS)}")
    return validate(merge(TrainConfig(algo=algo), nest_settings(algo, kwargs)))  # type: ignore[arg-type]


def _available_memory() -> int | None:
    try:
        for line in Path("/proc/meminfo").read_text().splitlines():
            if line.startswith("MemAvailable:"):
                return int(line.split()[1]) * 1024
    except (OSError, ValueError, IndexError):
        pass
    return None


def check_for_env(cfg: TrainConfig, env: gym.Env) -> None:
    """Refuse settings that do not fit ``env``'s spaces or this machine, before anything runs.

    Raises:
        ConfigError: an OU parameter of the wrong length, a brake dimension outside the action,
            or replay buffers larger than the available memory.
    """
    from sorl.agent import check_spaces

    obs_dim, act_dim = check_spaces(env.observation_space, env.action_space)
    cfg.algo_config.check_env(act_dim)
    sc = cfg.survival
    if cfg.survival_enabled and sc.avoid == "brake":
        for name in ("brake_throttle_dims", "brake_dims"):
            bad = [d for d in getattr(sc, name) if not -act_dim <= d < act_dim]
            if bad:
                raise ConfigError(
                    f"survival.{name} {bad} is outside the {act_dim}-d action (indices 0.."
                    f"{act_dim - 1}); set --survival.{name.replace('_', '-')} or choose "
                    "another --survival.avoid"
                )
    # float32 replay rows: obs, act, reward, next_obs, done; the survival layer's: obs, act, label
    need = cfg.algo_config.buffer_size * (2 * obs_dim + act_dim + 2) * 4
    if cfg.survival_enabled:
        need += sc.buffer_size * (obs_dim + act_dim + 1) * 4
    avail = _available_memory()
    if avail is not None and need > avail:
        raise ConfigError(
            f"the replay buffers need {need / 2**30:.3g} GiB but {avail / 2**30:.3g} GiB of "
            f"memory is available; lower --{cfg.base_algo}.buffer-size"
            + (" or --survival.buffer-size" if cfg.survival_enabled else "")
        )


def agent_from_config(
    cfg: TrainConfig, env: gym.Env, label: Any = None, avoid: Any = None
) -> Agent:
    validate(cfg)
    check_for_env(cfg, env)
    return Agent(cfg, env.observation_space, env.action_space, label, avoid)


def make_agent(
    algo: str,
    env: gym.Env,
    *,
    label: Any = None,
    avoid: Any = None,
    config: TrainConfig | None = None,
    **kwargs: Any,
) -> Agent:
    """An agent for ``env``: ``make_agent("so-ddpg", env, seed=0, gate="threshold")``.

    ``label`` (f(i, n)) and ``avoid`` (f(a) on normalised actions) may be user callables.
    """
    # a name selects a built-in (a config setting); a callable replaces it
    if isinstance(label, str):
        kwargs["label"], label = label, None
    if isinstance(avoid, str):
        kwargs["avoid"], avoid = avoid, None
    cfg = config if config is not None else make_config(algo, **kwargs)
    if env.spec is not None and cfg.env != env.spec.id and config is None:
        cfg = dataclasses.replace(cfg, env=env.spec.id)
    return agent_from_config(cfg, env, label, avoid)


def check_fresh_run_dir(run_dir: str | Path) -> None:
    """Refuse to start a new run over an existing one (it would overwrite its logs)."""
    rd = Path(run_dir)
    if (rd / "config.toml").exists():
        raise ResumeError(
            f"{rd} already holds a run; resume it (--resume {rd}) or choose a new --run-dir"
        )
    check_run_dir_writable(rd)


def check_run_dir_writable(run_dir: str | Path) -> None:
    """Refuse a run directory that cannot be made (a file in the way, no permission) up front,
    so that a run never starts only to fail on its first write."""
    rd = Path(run_dir).absolute()
    p = rd
    while not p.exists():  # the nearest existing ancestor must be a writable directory
        if p.is_symlink():
            raise ConfigError(f"run_dir {run_dir}: {p} is a dangling link; choose another path")
        p = p.parent
    if not p.is_dir():
        what = "is a file" if p == rd else f"has a file in the way ({p})"
        raise ConfigError(f"run_dir {run_dir} {what}; choose a directory path for --run-dir")
    try:  # a real probe: permissions alone miss read-only mounts, /proc, and root
        os.rmdir(tempfile.mkdtemp(prefix=".sorl-probe-", dir=p))
    except OSError as e:
        raise ConfigError(
            f"run_dir {run_dir} cannot be created or written ({p}: {e.strerror}); "
            "choose another --run-dir"
        ) from None


def default_run_dir(cfg: TrainConfig) -> str:
    """``runs/ALGO[-GATE-fAVOID]-ENV-sSEED-TIME``: an SO run's name says its gate and avoidance
    (``so-ddpg-threshold-fpaper-InvertedPendulum-v5-s0-20260101-120000``; the ``f`` keeps the
    paper's gate and the paper's f apart)."""
    parts = [cfg.algo]
    if cfg.survival_enabled:
        parts += [cfg.survival.gate, "f" + cfg.survival.avoid]
    parts += [cfg.env, f"s{cfg.seed}", time.strftime("%Y%m%d-%H%M%S")]
    name = re.sub(r"[^A-Za-z0-9._-]+", "-", "-".join(parts))
    return str(Path("runs") / name)


def train(
    agent: Agent,
    env: gym.Env,
    *,
    steps: int | None = None,
    episodes: int | None = None,
    run_dir: str | Path | None = None,
    resume: bool = False,
    progress: bool | None = None,
    eval_env: gym.Env | None = None,
) -> dict[str, Any]:
    """Train ``agent`` on ``env``; returns the run summary (also in ``RUN_DIR/summary.json``)."""
    from sorl.training.loop import run
    from sorl.training.records import CKPT

    changes: dict[str, Any] = {}
    if steps is not None:
        changes["steps"] = steps
    if episodes is not None:
        changes["episodes"] = episodes
        if steps is None:
            changes["steps"] = 0
    if progress is not None:
        changes["progress"] = progress
    cfg = dataclasses.replace(agent.cfg, **changes)
    cfg = dataclasses.replace(
        cfg, run_dir=str(run_dir) if run_dir else (cfg.run_dir or default_run_dir(cfg))
    )
    validate(cfg)
    rd = Path(cfg.run_dir)
    if not resume and ((rd / CKPT).exists() or (rd / "config.toml").exists()):
        raise ResumeError(
            f"{rd} already holds a run; resume it (--resume {rd}) or choose a new --run-dir"
        )
    check_run_dir_writable(rd)
    agent.cfg = cfg
    return run(agent, env, rd, resume=resume, eval_env=eval_env)


def resume_config(run_dir: str | Path, overrides: dict[str, Any]) -> TrainConfig:
    """The config a run was started with, plus budget changes; other changes are refused."""
    rd = Path(run_dir)
    if not (rd / "config.toml").exists():
        raise ResumeError(f"{rd} is not a sorl run directory (no config.toml); check the path")
    saved = from_dict(TrainConfig, load_toml(rd / "config.toml"))
    want = merge(saved, overrides)
    a, b = to_dict(saved), to_dict(want)
    diff = [k for k in a if a[k] != b[k] and k not in RESUMABLE]
    if diff:
        k = diff[0]
        raise ResumeError(
            f"--resume {rd}: {k} is {a[k]!r} there but {b[k]!r} was given; drop the "
            "option or start a new --run-dir"
        )
    return validate(dataclasses.replace(want, run_dir=str(rd)))


def evaluate(
    agent: Agent,
    env: gym.Env,
    episodes: int = 10,
    *,
    gate: bool = False,
    seed: int = 12345,
    observer: Any = None,
) -> dict[str, Any]:
    """Deterministic episodes without exploration noise, as SB3's ``evaluate_policy``:
    ``{"mean_return", "std_return", "returns", "mean_length", "survived", ...}``.

    ``gate=True`` acts through the survival gate (SO agents only). Episodes are reset with seeds
    derived from ``seed``, so two calls with the same agent give the same returns.
    ``observer`` sees every reset and step (:class:`sorl.video.EpisodeRecorder` records them).
    """
    import numpy as np

    from sorl.training.evaluation import evaluate as run_episodes

    if episodes < 1:
        raise ConfigError(f"episodes must be >= 1, got {episodes}")
    if gate and "gated" not in agent.eval_modes:
        raise ConfigError(f"gate=True needs a survival agent (so-...); {agent.cfg.algo} has none")
    ev = run_episodes(agent, env, episodes, seed, 0, mode="gated" if gate else "policy",
                      observer=observer)  # fmt: skip
    rets = [float(r) for r in ev["returns"]]
    out: dict[str, Any] = {
        "mean_return": float(np.mean(rets)),
        "std_return": float(np.std(rets)),
        "returns": rets,
        "mean_length": ev["length"],
        "survived": ev["survived"],
        "episodes": episodes,
        "gate": gate,
    }
    out.update(ev["counts"])  # the policy's own counts: gate_activations through the gate
    return out


def load(path: str | Path, env: gym.Env | None = None) -> Agent:
    """An agent restored from a run directory or checkpoint file, ready to ``act``."""
    return agent_from_checkpoint(load_checkpoint(path), env)


def agent_from_checkpoint(payload: dict[str, Any], env: gym.Env | None = None) -> Agent:
    """:func:`load` for a checkpoint already read (``sorl.checkpoint.load``), so that a caller
    who needs its other fields (the progress) reads it once."""
    cfg = payload["config"]
    obs_space, act_space = Agent.payload_spaces(payload)
    if env is not None:
        obs_space, act_space = env.observation_space, env.action_space
    agent = Agent(cfg, obs_space, act_space)
    agent.load_state_dict(payload["agent"])
    return agent
