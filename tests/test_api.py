"""The public Python API: make_agent, train, act, save/load."""

from __future__ import annotations

import json
import subprocess
import sys
from pathlib import Path

import numpy as np

import sorl
from sorl.runlog import read_jsonl

from .conftest import SMALL


def check_tensorboard(rd):
    """The run's scalars, the gate's among them, as TensorBoard itself reads them; and
    ``tensorboard --logdir`` as the README prints it (its --inspect mode: no server)."""
    from tensorboard.backend.event_processing.event_accumulator import EventAccumulator

    acc = EventAccumulator(str(rd / "tb"))
    acc.Reload()
    tags = set(acc.Tags()["scalars"])
    assert {"train/return", "train/terminated", "train/gate_activations", "train/mean_danger",
            "eval/return", "eval/return_gated", "eval/gate_activations"} <= tags, tags  # fmt: skip
    assert len(acc.Scalars("train/gate_activations")) == 12
    exe = Path(sys.executable).parent / "tensorboard"
    out = subprocess.run([str(exe), "--inspect", "--logdir", str(rd)], capture_output=True,
                         text=True, timeout=120, check=True).stdout  # fmt: skip
    assert "train/gate_activations" in out and "eval/return_gated" in out, out


def test_train_act_save_load_roundtrip(tmp_path, pendulum):
    agent = sorl.make_agent(
        "so-td3",
        pendulum,
        seed=3,
        **SMALL,
        warmup_steps=100,
        eval_every=5,
        gate="threshold",
        threshold=0.5,
    )
    summary = sorl.train(agent, pendulum, episodes=12, run_dir=tmp_path / "run", progress=False)
    assert summary["episodes"] == 12 and summary["algo"] == "so-td3"
    rd = tmp_path / "run"
    for name in (
        "config.toml",
        "episodes.jsonl",
        "evals.jsonl",
        "summary.json",
        "checkpoints/latest.pkl",
    ):
        assert (rd / name).exists(), name
    assert list((rd / "tb").iterdir()), "tensorboard events written"
    check_tensorboard(rd)
    eps = read_jsonl(rd / "episodes.jsonl")
    assert [e["episode"] for e in eps] == list(range(12))
    for key in (
        "step",
        "return",
        "length",
        "terminated",
        "truncated",
        "gate_activations",
        "mean_danger",
    ):
        assert key in eps[-1], key
    evals = read_jsonl(rd / "evals.jsonl")
    assert len(evals) == 2 and "eval_return" in evals[0] and "eval_return_gated" in evals[0]
    obs, _ = pendulum.reset(seed=0)
    a = agent.act(obs, deterministic=True)
    assert pendulum.action_space.contains(a)
    agent.save(tmp_path / "agent.pkl")
    for path in (tmp_path / "agent.pkl", rd):
        again = sorl.load(path)
        np.testing.assert_allclose(again.act(obs, deterministic=True), a, rtol=1e-6)
    assert json.loads((rd / "summary.json").read_text())["steps"] == summary["steps"]


def test_user_label_and_avoid_callables(pendulum, tmp_path):
    calls = []

    def avoid(a):
        calls.append(1)
        return np.zeros_like(a)

    agent = sorl.make_agent(
        "so-ddpg",
        pendulum,
        **SMALL,
        warmup_steps=50,
        eval_every=0,
        gate="threshold",
        threshold=0.0,
        label=lambda i, n: i / n,
        avoid=avoid,
    )
    sorl.train(agent, pendulum, steps=300, run_dir=tmp_path / "r", progress=False)
    assert calls, "threshold 0 makes the gate fire once D is trained"
    assert agent.layer.labelled.size > 0
    assert float(agent.layer.labelled.label[: agent.layer.labelled.size].max()) < 1.0  # i/n < 1


def test_store_proposed_action(pendulum, tmp_path):
    agent = sorl.make_agent(
        "so-ddpg",
        pendulum,
        **SMALL,
        warmup_steps=50,
        eval_every=0,
        gate="threshold",
        threshold=0.0,
        store="proposed",
    )
    sorl.train(agent, pendulum, steps=300, run_dir=tmp_path / "r", progress=False)
    fired = sum(e["gate_activations"] for e in read_jsonl(tmp_path / "r" / "episodes.jsonl"))
    assert fired > 0
