"""A run killed (SIGKILL) and resumed writes the same episodes as one never stopped."""

from __future__ import annotations

import os
import signal
import subprocess
import sys
import time
from pathlib import Path

from sorl.runlog import read_jsonl

ARGS = [
    "--algo",
    "so-ddpg",
    "--seed",
    "7",
    "--episodes",
    "40",
    "--steps",
    "0",
    "--warmup-steps",
    "100",
    "--checkpoint-every",
    "4",
    "--eval-every",
    "5",
    "--ddpg.actor-hidden",
    "32",
    "32",
    "--ddpg.critic-hidden",
    "32",
    "32",
    "--survival.hidden",
    "16",
    "--survival.gate",
    "threshold",
    "--progress",
    "false",
]


def _sorl(*argv: str) -> subprocess.Popen:
    return subprocess.Popen(
        [sys.executable, "-m", "sorl.cli", "train", *argv],
        stdout=subprocess.DEVNULL,
        stderr=subprocess.PIPE,
        text=True,
    )


def _keys(rows, keys):
    return [{k: r.get(k) for k in keys} for r in rows]


def test_kill_and_resume_is_exact(tmp_path: Path):
    straight, killed = tmp_path / "straight", tmp_path / "killed"
    p = _sorl(*ARGS, "--run-dir", str(straight))
    q = _sorl(*ARGS, "--run-dir", str(killed))
    # kill q once it has checkpointed and gone past the checkpoint
    deadline = time.time() + 300
    while time.time() < deadline:
        if q.poll() is not None:
            raise AssertionError(f"run ended before it could be killed: {q.stderr.read()}")
        n = len(read_jsonl(killed / "episodes.jsonl"))
        if n >= 14 and (killed / "checkpoints" / "latest.pkl").exists():
            os.kill(q.pid, signal.SIGKILL)
            break
        time.sleep(0.05)
    q.wait()
    assert q.returncode == -signal.SIGKILL
    assert p.wait(timeout=300) == 0, p.stderr.read()
    r = _sorl("--resume", str(killed))
    assert r.wait(timeout=300) == 0, r.stderr.read()
    keys = [
        "episode",
        "step",
        "return",
        "length",
        "terminated",
        "gate_activations",
        "mean_danger",
        "danger_loss",
        "critic_loss",
    ]
    a = read_jsonl(straight / "episodes.jsonl")
    b = read_jsonl(killed / "episodes.jsonl")
    assert len(a) == len(b) == 40
    assert _keys(a, keys) == _keys(b, keys)
    ea, eb = read_jsonl(straight / "evals.jsonl"), read_jsonl(killed / "evals.jsonl")
    assert len(ea) == len(eb) == 8
    assert _keys(ea, ["eval", "step", "eval_return", "eval_return_gated"]) == _keys(
        eb, ["eval", "step", "eval_return", "eval_return_gated"]
    )


def test_a_stop_during_an_evaluation_redoes_it_on_resume(tmp_path: Path, monkeypatch) -> None:
    """Ctrl-C or SIGTERM inside an evaluation (the episode before it is logged, the checkpoint
    written at the stop holds it): the resumed run does that evaluation before its next
    episode, and its evaluations and episodes are those of a run never stopped."""
    import gymnasium as gym
    import pytest

    import sorl
    from sorl.training import evaluation
    from tests.conftest import SMALL

    def fresh(rd: Path) -> tuple[object, gym.Env]:
        env = gym.make("InvertedPendulum-v5")
        agent = sorl.make_agent("so-ddpg", env, seed=5, **SMALL, warmup_steps=50, eval_every=2,
                                checkpoint_every=0, gate="threshold", threshold=0.5)
        return agent, env

    agent, env = fresh(tmp_path / "straight")
    sorl.train(agent, env, episodes=8, run_dir=tmp_path / "straight", progress=False)
    real, calls = evaluation.Evaluations._evaluate, []

    def stop_in_the_second(*a, **kw):
        calls.append(1)
        if len(calls) == 2:
            raise KeyboardInterrupt  # as a stop that lands in the evaluation's episode
        return real(*a, **kw)

    monkeypatch.setattr(evaluation.Evaluations, "_evaluate", stop_in_the_second)
    agent, env = fresh(tmp_path / "stopped")
    with pytest.raises(KeyboardInterrupt):
        sorl.train(agent, env, episodes=8, run_dir=tmp_path / "stopped", progress=False)
    monkeypatch.setattr(evaluation.Evaluations, "_evaluate", real)
    assert len(read_jsonl(tmp_path / "stopped" / "episodes.jsonl")) == 4
    assert len(read_jsonl(tmp_path / "stopped" / "evals.jsonl")) == 1
    agent, env = fresh(tmp_path / "stopped")
    sorl.train(agent, env, episodes=8, run_dir=tmp_path / "stopped", resume=True,
               progress=False)
    keys = ("episode", "step", "eval_return", "return", "length")
    for f in ("evals.jsonl", "episodes.jsonl"):
        assert _keys(read_jsonl(tmp_path / "stopped" / f), keys) == \
            _keys(read_jsonl(tmp_path / "straight" / f), keys), f
