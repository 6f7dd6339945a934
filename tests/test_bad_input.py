"""Bad input gets a one-line error naming the fix, exit status 2, and damages nothing."""

from __future__ import annotations

import hashlib
from pathlib import Path

import gymnasium as gym
import numpy as np
import pytest

import sorl
from sorl.cli import main
from sorl.errors import ConfigError, EnvError, NonFiniteLossError, ResumeError

from .conftest import SMALL, NaNObsAfter, NaNRewardAfter

FAST = [
    "--ddpg.actor-hidden",
    "16",
    "16",
    "--ddpg.critic-hidden",
    "16",
    "16",
    "--survival.hidden",
    "8",
    "--warmup-steps",
    "50",
    "--progress",
    "false",
    "--tensorboard",
    "false",
    "--eval-every",
    "0",
]


def _one_line_error(capsys, argv, *needles):
    rc = main(argv)
    err = capsys.readouterr().err.strip()
    assert rc == 2, err
    assert len(err.splitlines()) == 1, err
    for n in needles:
        assert n in err, err
    return err


def _digest(d: Path) -> dict[str, str]:
    return {
        str(p.relative_to(d)): hashlib.sha256(p.read_bytes()).hexdigest()
        for p in sorted(d.rglob("*"))
        if p.is_file()
    }


@pytest.mark.parametrize(
    ("argv", "needle"),
    [
        (["train", "--algo", "ppo"], "invalid choice: 'ppo'"),
        (["train", "--env", "NoSuchEnv-v9", "--steps", "10"], "unknown environment"),
        (["train", "--survival.label", "cosine"], "invalid choice: 'cosine'"),
        (["train", "--ddpg.batch-size", "-4", "--steps", "10"], "batch_size must be > 0"),
        (["train", "--steps", "-1"], "steps must be >= 0"),
        (["train", "--seed", "abc"], "seed: expected int"),
        (["train", "--env", "CartPole-v1", "--steps", "10"], "not continuous"),
        (["train", "--no-such-flag"], "unrecognized arguments"),
        (["frobnicate"], "unknown command"),
    ],
)
def test_cli_rejects_bad_input(capsys, argv, needle):
    _one_line_error(capsys, argv, needle)


def test_bad_config_files(capsys, tmp_path):
    bad = tmp_path / "bad.toml"
    bad.write_text("algo = [unclosed")
    _one_line_error(capsys, ["train", "--config", str(bad)], "not valid TOML")
    unknown = tmp_path / "unknown.toml"
    unknown.write_text("[ddpg]\nactor_learning_rate = 1e-4\n")
    _one_line_error(capsys, ["train", "--config", str(unknown)], "unknown setting")
    _one_line_error(capsys, ["train", "--config", str(tmp_path / "missing.toml")], "not found")


def test_resume_mismatch_and_occupied_run_dir_damage_nothing(capsys, tmp_path):
    rd = tmp_path / "run"
    assert main(["train", "--algo", "so-ddpg", "--steps", "120", "--run-dir", str(rd), *FAST]) == 0
    capsys.readouterr()
    before = _digest(rd)
    _one_line_error(
        capsys, ["train", "--resume", str(rd), "--algo", "ddpg"], "algo is 'so-ddpg' there"
    )
    _one_line_error(capsys, ["train", "--resume", str(rd), "--ddpg.gamma", "0.5"], "ddpg")
    _one_line_error(
        capsys,
        ["train", "--algo", "so-ddpg", "--steps", "50", "--run-dir", str(rd), *FAST],
        "already holds a run",
    )
    _one_line_error(capsys, ["train", "--resume", str(tmp_path / "nothing")], "not a sorl run")
    assert _digest(rd) == before


def test_api_typed_errors(pendulum):
    with pytest.raises(ConfigError, match="unknown algorithm"):
        sorl.make_agent("a3c", pendulum)
    with pytest.raises(ConfigError, match=r"label: unknown value .bogus."):
        sorl.make_agent("so-ddpg", pendulum, label="bogus")
    with pytest.raises(ConfigError, match="unknown setting"):
        sorl.make_agent("ddpg", pendulum, gate_on_mars=True)
    with pytest.raises(ConfigError, match="must be > 0"):
        sorl.make_agent("ddpg", pendulum, buffer_size=0)
    with pytest.raises(EnvError, match="not continuous"):
        sorl.make_agent("ddpg", gym.make("CartPole-v1"))
    with pytest.raises(EnvError, match="unknown environment"):
        sorl.make_env("Nope-v0")


def test_nan_observation_stops_with_typed_error(tmp_path):
    env = NaNObsAfter(gym.make("InvertedPendulum-v5"), 5)
    agent = sorl.make_agent("ddpg", env, **SMALL, warmup_steps=10)
    with pytest.raises(EnvError, match="NaN"):
        sorl.train(agent, env, steps=100, run_dir=tmp_path / "r", progress=False)


def test_nan_loss_keeps_last_good_checkpoint(tmp_path):
    env = NaNRewardAfter(gym.make("InvertedPendulum-v5"), 400)
    agent = sorl.make_agent(
        "ddpg", env, **SMALL, warmup_steps=50, checkpoint_every=1, eval_every=0, tensorboard=False
    )
    with pytest.raises(NonFiniteLossError, match="last good checkpoint"):
        sorl.train(agent, env, steps=2000, run_dir=tmp_path / "r", progress=False)
    good = sorl.load(tmp_path / "r")
    leaves = [np.asarray(x) for x in __import__("jax").tree.leaves(good.state)]
    assert all(np.all(np.isfinite(x)) for x in leaves)
    assert 0 < good.steps < 400


def test_resume_api_refuses_occupied_dir(tmp_path, pendulum):
    agent = sorl.make_agent("ddpg", pendulum, **SMALL, warmup_steps=20, eval_every=0)
    sorl.train(agent, pendulum, steps=60, run_dir=tmp_path / "r", progress=False)
    with pytest.raises(ResumeError):
        sorl.train(agent, pendulum, steps=60, run_dir=tmp_path / "r", progress=False)


def test_a_checkpoint_of_other_network_sizes_is_refused_in_one_line() -> None:
    """Same number of leaves, other shapes (a wider hidden layer): refused, naming the fix,
    for the base algorithm's networks and for the survival layer's."""
    import gymnasium as gym

    import sorl
    from sorl.errors import CheckpointError

    env = gym.make("InvertedPendulum-v5")
    small = {"ddpg": {"actor_hidden": [16, 16], "critic_hidden": [16, 16]},
             "survival": {"hidden": [8, 8], "danger": "td"}}  # fmt: skip
    saved = sorl.make_agent("so-ddpg", env, seed=0, **small).state_dict()
    wide_base = {**small, "ddpg": {"actor_hidden": [16, 32], "critic_hidden": [16, 16]}}
    wide_d = {**small, "survival": {"hidden": [8, 16], "danger": "td"}}
    for settings, says in ((wide_base, "network shapes differ"),
                           (wide_d, "survival-layer state differs")):  # fmt: skip
        other = sorl.make_agent("so-ddpg", env, seed=0, **settings)
        with pytest.raises(CheckpointError, match=says) as e:
            other.load_state_dict(saved)
        assert "\n" not in str(e.value) and "use the config" in str(e.value)
    env.close()
