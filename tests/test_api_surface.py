"""The API as a user meets it: what dir() lists, evaluation with mean and std, run names that
say the variant, `sorl evaluate`."""

from __future__ import annotations

import re

import numpy as np
import pytest

import sorl
from sorl import api, cli
from sorl.errors import ConfigError

from .conftest import SMALL


def test_dir_lists_the_lazy_api():
    names = dir(sorl)
    for n in ("make_env", "make_agent", "make_config", "train", "evaluate", "load", "Agent",
              "TrainConfig"):
        assert n in names and n in sorl.__all__, n
    for n in sorl.__all__:
        assert getattr(sorl, n) is not None


def test_run_name_says_the_variant():
    so = api.default_run_dir(api.make_config("so-ddpg", gate="threshold", avoid="negate",
                                             env="sorl/TorcsLaneKeeping-v0", seed=2))
    name = so.split("/")[-1]
    assert name.startswith("so-ddpg-threshold-fnegate-sorl-TorcsLaneKeeping-v0-s2-"), name
    assert re.fullmatch(r"[A-Za-z0-9._-]+", name)
    assert api.default_run_dir(api.make_config("td3")).split("/")[-1].startswith(
        "td3-InvertedPendulum-v5-s0-"
    )


def _trained(env, tmp_path):
    agent = sorl.make_agent("so-ddpg", env, seed=0, **SMALL, warmup_steps=100,
                            eval_every=0, gate="threshold", threshold=0.0)
    sorl.train(agent, env, steps=400, run_dir=tmp_path / "r", progress=False)
    return agent


def test_evaluate_mean_and_std(pendulum, tmp_path, capsys):
    agent = _trained(pendulum, tmp_path)
    ev = sorl.evaluate(agent, pendulum, episodes=3)
    assert len(ev["returns"]) == 3
    assert ev["mean_return"] == pytest.approx(np.mean(ev["returns"]))
    assert ev["std_return"] == pytest.approx(np.std(ev["returns"]))
    evg = sorl.evaluate(agent, pendulum, episodes=2, gate=True)
    assert evg["gate"] and evg["gate_activations"] >= 0
    assert sorl.evaluate(agent, pendulum, episodes=3) == ev  # seeded resets: repeatable
    base = sorl.make_agent("ddpg", pendulum, **SMALL)
    with pytest.raises(ConfigError, match="survival agent"):
        sorl.evaluate(base, pendulum, episodes=1, gate=True)

    capsys.readouterr()
    assert cli.main(["evaluate", str(tmp_path / "r"), "--episodes", "2"]) == 0
    out = capsys.readouterr().out
    assert re.search(r"return -?[\d.]+ \+/- [\d.]+ over 2 episode", out), out


def test_act_through_the_gate(pendulum, tmp_path):
    agent = _trained(pendulum, tmp_path)
    obs, _ = pendulum.reset(seed=0)
    a = agent.act(obs, deterministic=True, gate=True)
    assert pendulum.action_space.contains(a)
    own = agent.layer.new_gate()
    b = agent.act(obs, gate=own)
    own.reward(1.0)
    assert pendulum.action_space.contains(b)
    assert own.obs is not None  # the gate remembered this step for the next
    base = sorl.make_agent("ddpg", pendulum, **SMALL)
    with pytest.raises(ConfigError, match="no survival gate"):
        base.act(obs, gate=True)
