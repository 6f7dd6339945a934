"""Episodes as data: ``sorl collect`` writes them from a named policy to a Minari dataset (the
Farama Foundation's offline-RL format, HDF5), and the survival layer pretrains D on one
(``survival.pretrain``).

A dataset is a directory: ``PATH/data`` holds Minari's files (``minari.MinariDataset(PATH /
"data")`` reads it). Its observations and actions are the environment's own (actions in its
units); each episode says whether it terminated (an early end: a failure) or was truncated.
"""

from __future__ import annotations

import contextlib
import os
import shutil
import tempfile
import warnings
from collections.abc import Callable, Iterator
from dataclasses import dataclass
from pathlib import Path
from typing import Any

import gymnasium as gym
import numpy as np

from sorl.errors import ConfigError

#: Policies ``sorl collect`` names: ``random`` (uniform in the action box), ``pcontroller``
#: (TORCS's proportional lane keeper with Gaussian noise), ``checkpoint`` (a trained agent's
#: exploring policy).
POLICIES = ("random", "pcontroller", "checkpoint")


@dataclass(frozen=True)
class Transitions:
    """A dataset's transitions: actions normalised to [-1, 1]^k; ``fail`` 1 where the
    transition ended its episode early."""

    obs: np.ndarray
    act: np.ndarray
    next_obs: np.ndarray
    fail: np.ndarray
    lengths: np.ndarray  # each episode's transitions, in order
    failures: int


Policy = Callable[[np.ndarray, dict[str, Any]], np.ndarray]


#: pcontroller's target speeds, km/h: one drawn uniformly per episode. On the lineage's TORCS
#: setting the noisy lane keeper holds the track at 70-80 km/h and leaves it at 100 and above
#: (measured: 100, 120, 140 km/h off track after 2490, 2334, 1718 steps), so a dataset of this
#: range holds both laps and crashes.
SPEEDS = (60.0, 140.0)


class _PController:
    """TORCS's proportional lane keeper with Gaussian action noise, its target speed drawn
    per episode from ``speeds``."""

    def __init__(self, rng: np.random.Generator, noise: float, speeds: tuple[float, float],
                 low: np.ndarray, high: np.ndarray) -> None:  # fmt: skip
        self.rng, self.noise, self.speeds, self.low, self.high = rng, noise, speeds, low, high
        self.target = speeds[0]

    def begin_episode(self) -> None:
        self.target = float(self.rng.uniform(*self.speeds))

    def __call__(self, obs: np.ndarray, info: dict[str, Any]) -> np.ndarray:
        from sorl.envs.torcs import pcontroller

        a = pcontroller(info.get("sensors") or obs, self.target)
        a = a + self.rng.normal(0.0, self.noise, 3)
        return np.clip(a, self.low, self.high).astype(np.float32)


def make_policy(name: str, env: gym.Env, rng: np.random.Generator, checkpoint: str = "",
                noise: float = 0.1, speeds: tuple[float, float] = SPEEDS) -> Policy:  # fmt: skip
    """``policy(obs, info) -> action`` in the env's units for ``name`` (:data:`POLICIES`); a
    policy with a ``begin_episode()`` is told of each reset."""
    space = env.action_space
    if not isinstance(space, gym.spaces.Box):
        raise ConfigError(f"action space {space} is not a Box; sorl collects continuous actions")
    low, high = np.asarray(space.low, np.float32), np.asarray(space.high, np.float32)
    if name == "random":
        return lambda obs, info: rng.uniform(low, high).astype(np.float32)
    if name == "pcontroller":
        if low.shape != (3,):
            raise ConfigError("policy pcontroller drives TORCS (a 3-d action); use random or "
                              "checkpoint for this env")  # fmt: skip
        if not 0 < speeds[0] <= speeds[1]:
            raise ConfigError(f"pcontroller speeds must be 0 < LOW <= HIGH km/h, got {speeds}")
        return _PController(rng, noise, speeds, low, high)
    if name == "checkpoint":
        if not checkpoint:
            raise ConfigError("policy checkpoint needs --checkpoint RUN_DIR_OR_PKL")
        from sorl.api import load

        agent = load(checkpoint, env)
        return lambda obs, info: agent.act(obs, deterministic=False)
    raise ConfigError(f"unknown policy {name!r}; choose one of {', '.join(POLICIES)}")


@contextlib.contextmanager
def _minari_home(path: Path) -> Iterator[Path]:
    """A private MINARI_DATASETS_PATH beside ``path``: Minari writes by dataset id under it."""
    # absolute: Minari joins a relative MINARI_DATASETS_PATH with itself
    tmp = Path(tempfile.mkdtemp(prefix=f".{path.name}.", dir=path.parent)).resolve()
    old = os.environ.get("MINARI_DATASETS_PATH")
    os.environ["MINARI_DATASETS_PATH"] = str(tmp)
    try:
        yield tmp
    finally:
        if old is None:
            os.environ.pop("MINARI_DATASETS_PATH", None)
        else:
            os.environ["MINARI_DATASETS_PATH"] = old
        shutil.rmtree(tmp, ignore_errors=True)


class _KeepOpen(gym.Wrapper):
    """``env`` with a ``close`` that leaves it open (its owner closes it)."""

    def close(self) -> None:
        pass


def collect(env: gym.Env, policy: Policy,
            episodes: int, path: str | Path, seed: int = 0, name: str = "",
            progress: bool = True) -> dict[str, Any]:  # fmt: skip
    """Run ``episodes`` episodes of ``policy`` in ``env`` and write them as a Minari dataset at
    ``path`` (written aside and moved there whole: an interrupted collection leaves nothing);
    returns its counts."""
    import minari

    path = Path(path)
    if path.exists():
        raise ConfigError(f"{path} exists; remove it or name another --out")
    if episodes < 1:
        raise ConfigError(f"episodes must be >= 1, got {episodes}")
    path.parent.mkdir(parents=True, exist_ok=True)
    failures = steps = 0
    with _minari_home(path) as home:
        # the caller's env stays open: Minari's close closes the env it wraps, and the
        # survival layer goes on training in the env it pretrained from (a TORCS simulator)
        rec = minari.DataCollector(_KeepOpen(env), data_format="hdf5", record_infos=False)
        bar = _bar(progress, episodes)
        for k in range(episodes):
            getattr(policy, "begin_episode", lambda: None)()
            obs, info = rec.reset(seed=seed + k)
            while True:
                obs, _, term, trunc, info = rec.step(policy(obs, info))
                steps += 1
                if term or trunc:
                    failures += bool(term)
                    break
            bar(k + 1, failures)
        dataset_id = f"sorl/{name or 'collected'}-v0"
        with warnings.catch_warnings():  # Minari asks for a contact a dataset of ours lacks
            for what in ("author", "code_permalink"):
                warnings.filterwarnings("ignore", message=f"`{what}", category=UserWarning)
            rec.create_dataset(dataset_id=dataset_id, algorithm_name=name or "sorl collect",
                               description="episodes written by sorl collect",
                               eval_env=env.spec)  # fmt: skip
        rec.close()
        ours = home / "sorl" / f"{name or 'collected'}-v0"
        try:
            os.rename(ours, path)
        except OSError as e:
            # a concurrent writer (two runs of a grid pretraining from one path) that finished
            # first wrote the same episodes: theirs is kept, ours goes with the temporary home
            if not (path / "data").is_dir():
                raise ConfigError(f"cannot write the dataset to {path} ({e.strerror}); "
                                  "name another --out") from None
    return {"path": str(path), "episodes": episodes, "steps": steps, "failures": failures}


def _bar(progress: bool, total: int) -> Callable[[int, int], None]:
    """A progress bar over the episodes (rich, on a terminal), or nothing."""
    import sys

    if not (progress and sys.stdout.isatty()):
        return lambda done, failures: None
    from rich.progress import Progress

    p = Progress()
    p.start()
    task = p.add_task("collect", total=total)

    def update(done: int, failures: int) -> None:
        p.update(task, completed=done, description=f"collect ({failures} early ends)")
        if done >= total:
            p.stop()

    return update


def load(path: str | Path, obs_space: gym.Space, act_space: gym.Space) -> Transitions:
    """The transitions of the dataset at ``path``, checked against the agent's spaces; a
    :class:`ConfigError` naming the fix for a missing, unreadable or mismatched dataset, or
    one without an early termination (nothing to learn danger from)."""
    import minari

    p = Path(path)
    if not (p / "data").is_dir():
        raise ConfigError(f"no dataset at {p} (expected {p / 'data'}); write one with "
                          "sorl collect --out PATH, or fix survival.pretrain")  # fmt: skip
    try:
        ds = minari.MinariDataset(p / "data")
    except Exception as e:  # Minari raises many kinds on a damaged dataset
        raise ConfigError(f"dataset {p} is unreadable ({e}); write it again with "
                          "sorl collect") from None
    _check_spaces(p, ds.spec.observation_space, ds.spec.action_space, obs_space, act_space)
    low, high = np.asarray(act_space.low, np.float32), np.asarray(act_space.high, np.float32)
    obs, act, nxt, fail, lengths = [], [], [], [], []
    failures = 0
    for e in ds.iterate_episodes():
        o = np.asarray(e.observations, np.float32)
        n = len(e.actions)
        obs.append(o[:n])
        nxt.append(o[1 : n + 1])
        act.append(2.0 * (np.asarray(e.actions, np.float32) - low) / (high - low) - 1.0)
        f = np.zeros(n, np.float32)
        if n and bool(e.terminations[-1]):
            f[-1] = 1.0
            failures += 1
        fail.append(f)
        lengths.append(n)
    if not failures:
        raise ConfigError(f"dataset {p} has no early termination in its {len(lengths)} episodes: "
                          "D learns nothing from it; collect with a policy that fails "
                          "(e.g. --policy random)")  # fmt: skip
    return Transitions(np.concatenate(obs), np.clip(np.concatenate(act), -1.0, 1.0),
                       np.concatenate(nxt), np.concatenate(fail), np.asarray(lengths), failures)


def _check_spaces(p: Path, d_obs: gym.Space, d_act: gym.Space, obs_space: gym.Space,
                  act_space: gym.Space) -> None:  # fmt: skip
    if getattr(d_obs, "shape", None) != getattr(obs_space, "shape", None):
        raise ConfigError(f"dataset {p} has observations of shape {d_obs.shape}, the env "
                          f"{obs_space.shape}: collect it from this env")  # fmt: skip
    same = (isinstance(d_act, gym.spaces.Box) and isinstance(act_space, gym.spaces.Box)
            and d_act.shape == act_space.shape and np.allclose(d_act.low, act_space.low)
            and np.allclose(d_act.high, act_space.high))  # fmt: skip
    if not same:
        raise ConfigError(f"dataset {p} has actions {d_act}, the env {act_space}: collect it "
                          "from this env")  # fmt: skip
