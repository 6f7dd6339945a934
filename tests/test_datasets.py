"""sorl collect writes Minari datasets; the survival layer pretrains D on one; a bad dataset is
one line naming the fix."""

from __future__ import annotations

import json
from pathlib import Path

import gymnasium as gym
import numpy as np
import pytest

import sorl
from sorl import datasets
from sorl.cli import main
from sorl.errors import ConfigError

SMALL = {"ddpg": {"actor_hidden": [16, 16], "critic_hidden": [16, 16], "batch_size": 16},
         "survival": {"hidden": [16, 16], "batch_size": 16}}  # fmt: skip


@pytest.fixture(scope="module")
def pendulum_data(tmp_path_factory: pytest.TempPathFactory) -> tuple[Path, dict]:
    out = tmp_path_factory.mktemp("data") / "random"
    env = gym.make("InvertedPendulum-v5")
    res = datasets.collect(env, datasets.make_policy("random", env, np.random.default_rng(0)),
                           12, out, progress=False)  # fmt: skip
    env.close()
    return out, res


def test_collect_and_load_round_trip(pendulum_data: tuple[Path, dict]) -> None:
    path, res = pendulum_data
    env = gym.make("InvertedPendulum-v5")
    t = datasets.load(path, env.observation_space, env.action_space)
    assert res["episodes"] == len(t.lengths) == 12 and int(t.lengths.sum()) == res["steps"]
    assert t.failures == res["failures"] == int(t.fail.sum()) > 0
    assert t.obs.shape == t.next_obs.shape == (res["steps"], 4) and t.act.shape == (res["steps"], 1)
    assert np.all(np.abs(t.act) <= 1.0)  # normalised
    # each episode's transitions chain: the next observation is the following one's
    first = int(t.lengths[0])
    np.testing.assert_array_equal(t.next_obs[: first - 1], t.obs[1:first])
    env.close()


def test_a_bad_dataset_is_one_line_naming_the_fix(pendulum_data: tuple[Path, dict],
                                                  tmp_path: Path) -> None:  # fmt: skip
    path, _ = pendulum_data
    env = gym.make("InvertedPendulum-v5")
    with pytest.raises(ConfigError, match=r"no dataset at .*sorl collect --out"):
        datasets.load(tmp_path / "nothing", env.observation_space, env.action_space)
    other_obs = gym.spaces.Box(-np.inf, np.inf, (11,), np.float64)
    with pytest.raises(ConfigError, match=r"observations of shape .*collect it from this env"):
        datasets.load(path, other_obs, env.action_space)
    other_act = gym.spaces.Box(-1.0, 1.0, (2,), np.float32)
    with pytest.raises(ConfigError, match=r"has actions .*collect it from this env"):
        datasets.load(path, env.observation_space, other_act)
    (tmp_path / "broken" / "data").mkdir(parents=True)
    with pytest.raises(ConfigError, match="unreadable"):
        datasets.load(tmp_path / "broken", env.observation_space, env.action_space)
    with pytest.raises(ConfigError, match="exists; remove it"):
        datasets.collect(env, lambda o, i: np.zeros(1, np.float32), 1, path, progress=False)
    # episodes that are all cut by a time limit hold no failure to learn danger from
    short = gym.wrappers.TimeLimit(gym.make("InvertedPendulum-v5"), max_episode_steps=1)
    safe = tmp_path / "safe"
    datasets.collect(short, lambda o, i: np.zeros(1, np.float32), 3, safe, progress=False)
    with pytest.raises(ConfigError, match="no early termination"):
        datasets.load(safe, env.observation_space, env.action_space)
    env.close()


def test_the_cli_collects_and_refuses_bad_input(tmp_path: Path, capsys) -> None:  # type: ignore[no-untyped-def]
    out = tmp_path / "ds"
    assert main(["collect", "--env", "InvertedPendulum-v5", "--episodes", "3", "--out", str(out),
                 "--no-progress"]) == 0  # fmt: skip
    assert json.loads(capsys.readouterr().out.strip().splitlines()[-1])["episodes"] == 3
    assert (out / "data").is_dir()
    assert main(["collect", "--env", "InvertedPendulum-v5", "--out", str(tmp_path / "x"),
                 "--policy", "pcontroller"]) == 2  # fmt: skip
    assert "pcontroller drives TORCS" in capsys.readouterr().err
    assert main(["collect", "--env", "InvertedPendulum-v5", "--out", str(tmp_path / "y"),
                 "--policy", "checkpoint"]) == 2  # fmt: skip
    assert "--checkpoint" in capsys.readouterr().err


@pytest.mark.parametrize("danger", ["td", "labels"])
def test_pretraining_writes_an_absent_dataset_and_trains_d_first(tmp_path: Path,
                                                                 danger: str) -> None:  # fmt: skip
    env = gym.make("InvertedPendulum-v5")
    ds = tmp_path / "pretrain"
    sv = {**SMALL["survival"], "danger": danger, "gate": "threshold", "pretrain": str(ds),
          "pretrain_steps": 200, "pretrain_episodes": 10}  # fmt: skip
    agent = sorl.make_agent("so-ddpg", env, seed=0, **{**SMALL, "survival": sv})
    fresh = sorl.make_agent("so-ddpg", env, seed=0, **{**SMALL, "survival": sv})
    agent.start(env)
    assert (ds / "data").is_dir()  # written, as the recipe asks, since it was absent
    t = datasets.load(ds, env.observation_space, env.action_space)
    layer = agent.layer
    assert layer.terminations == t.failures > 0  # the gate may open from the first step
    held = layer.transitions.size if danger == "td" else layer.labelled.size
    assert held == len(t.fail)
    moved = [np.asarray(a) - np.asarray(b) for a, b in
             zip(jax_leaves(agent.carry.layer), jax_leaves(fresh.carry.layer), strict=True)]
    assert any(np.abs(m).max() > 0 for m in moved)  # D learned before the first step
    env.close()


def jax_leaves(tree):  # type: ignore[no-untyped-def]
    import jax

    return jax.tree.leaves(tree)


def test_a_relative_path_and_a_second_writer(tmp_path: Path, monkeypatch) -> None:  # type: ignore[no-untyped-def]
    """A recipe names its dataset relative to where sorl runs; two runs of a grid that find it
    absent both write it, and the second keeps the first's (the same episodes)."""
    monkeypatch.chdir(tmp_path)
    env = gym.make("InvertedPendulum-v5")
    rel = Path("runs") / "datasets" / "random"
    first = datasets.collect(env, datasets.make_policy("random", env, np.random.default_rng(0)),
                             3, rel, progress=False)  # fmt: skip
    assert (tmp_path / rel / "data").is_dir() and first["failures"] > 0
    before = sorted(p.name for p in (tmp_path / rel / "data").iterdir())
    real_exists = Path.exists
    # the second writer checked before the first finished: it does not see the dataset
    monkeypatch.setattr(Path, "exists", lambda p: False if p == rel else real_exists(p))
    datasets.collect(env, datasets.make_policy("random", env, np.random.default_rng(0)),
                     3, rel, progress=False)  # fmt: skip
    monkeypatch.setattr(Path, "exists", real_exists)
    assert sorted(p.name for p in (tmp_path / rel / "data").iterdir()) == before
    assert [p.name for p in (tmp_path / rel.parent).iterdir()] == ["random"]  # nothing left over
    datasets.load(rel, env.observation_space, env.action_space)
    env.close()


def test_collecting_leaves_the_env_open() -> None:
    """The layer pretrains from the env it then trains in (a TORCS simulator that a close
    would stop): collecting must not close it."""

    class Watched(gym.Wrapper):
        closed = 0

        def close(self) -> None:
            Watched.closed += 1
            super().close()

    env = Watched(gym.make("InvertedPendulum-v5"))
    import tempfile

    with tempfile.TemporaryDirectory() as d:
        datasets.collect(env, datasets.make_policy("random", env, np.random.default_rng(0)),
                         2, Path(d) / "ds", progress=False)  # fmt: skip
    assert Watched.closed == 0
    env.close()
    assert Watched.closed == 1
