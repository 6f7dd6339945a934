"""An episode cut by a stop is logged with ``cut: "stop"`` and played again by the resumed run; one
ended by the step budget has ``cut: "budget"``; both count as exposure only (sorl.safety).

Pendulum-v1 limited to 40 steps never terminates, so every complete episode is 40 steps long and
where a stop or the budget lands is known exactly."""

from __future__ import annotations

import json
from pathlib import Path
from typing import Any

import gymnasium as gym
import pytest

import sorl
import sorl.checkpoint as checkpoint
from sorl import interrupt
from sorl.experiments.analysis import metrics
from sorl.runlog import read_jsonl

from .conftest import SMALL, InterruptAt

EP = 40  # steps of every complete episode


def _env(stop_at: int = 0) -> gym.Env:
    env = gym.make("Pendulum-v1", max_episode_steps=EP)
    return InterruptAt(env, stop_at) if stop_at else env


def _agent(env: gym.Env) -> sorl.Agent:
    return sorl.make_agent("ddpg", env, seed=3, **SMALL, warmup_steps=50, eval_every=2,
                           checkpoint_every=0)  # fmt: skip


def _train(rd: Path, stop_at: int = 0, resume: bool = False, **budget: int) -> dict[str, Any]:
    """Train (or resume) the run in ``rd``, stopped in its ``stop_at``-th training step (the
    evaluations have an env of their own, whose steps are not counted)."""
    env, eval_env = _env(stop_at), _env()
    try:
        return sorl.train(_agent(env), env, run_dir=rd, resume=resume, progress=False,
                          eval_env=eval_env, **budget)  # fmt: skip
    finally:
        env.close()
        eval_env.close()


def _stopped(rd: Path, stop_at: int, **budget: int) -> None:
    with pytest.raises(KeyboardInterrupt):
        _train(rd, stop_at, **budget)


def _progress(rd: Path) -> dict[str, Any]:
    return checkpoint.load(rd / "checkpoints" / "latest.pkl")["progress"]


def _check_steps(rows: list[dict[str, Any]]) -> None:
    """Every record's ``step`` is the total of the lengths up to it: no step lost or doubled."""
    total = 0
    for r in rows:
        total += r["length"]
        assert r["step"] == total, rows


def test_a_stopped_episode_is_logged_cut_and_played_again(tmp_path: Path) -> None:
    rd = tmp_path / "run"
    # the 100th step call raises: episodes 0 and 1 done (80 steps), episode 2 cut after 19
    _stopped(rd, 100, episodes=5)
    assert not (rd / "summary.json").exists()
    rows = read_jsonl(rd / "episodes.jsonl")
    assert [(r["episode"], r["length"], r.get("cut")) for r in rows] == [
        (0, EP, None), (1, EP, None), (2, 19, "stop")]  # fmt: skip
    cut = rows[-1]
    assert cut["step"] == 99 and not cut["terminated"] and not cut["truncated"]
    assert "interrupted" not in cut  # the loop's flag, not the log's
    prog = _progress(rd)
    assert prog["episode_lines"] == len(rows) == 3
    assert prog["episode"] == 2 and prog["step"] == 99 and prog["stop_reason"] == "interrupted"
    assert [e["episode"] for e in read_jsonl(rd / "evals.jsonl")] == [2]

    summary = _train(rd, resume=True, episodes=5)
    rows = read_jsonl(rd / "episodes.jsonl")
    # the cut record stays, followed by episode 2 played again in full; every other index once
    assert [(r["episode"], r["length"], r.get("cut")) for r in rows] == [
        (0, EP, None), (1, EP, None), (2, 19, "stop"), (2, EP, None), (3, EP, None),
        (4, EP, None)]  # fmt: skip
    _check_steps(rows)
    on_disk = json.loads((rd / "summary.json").read_text())
    assert on_disk["steps"] == summary["steps"] == sum(r["length"] for r in rows) == 219
    assert on_disk["episodes"] == 5 and on_disk["stop_reason"] == "budget"
    s = on_disk["safety"]
    assert s["censored"] == 1 and s["steps"] == 219 and s["crashes"] == 0
    assert s["per_1000_episodes"] == 0.0  # 0 crashes in the 5 uncut episodes
    assert _progress(rd)["episode_lines"] == len(rows) == 6
    # the agent saw as many transitions as the counters say
    assert checkpoint.load(rd / "checkpoints" / "latest.pkl")["agent"]["steps"] == 219
    # the report's metrics see 5 episodes: the cut one is left out
    m = metrics.run_metrics(rows, read_jsonl(rd / "evals.jsonl"), 0.0, 5)
    assert m["episodes"] == 5 and m["survival_rate"] == 1.0
    assert len(metrics.episode_returns(rows)) == 5
    assert [e["episode"] for e in read_jsonl(rd / "evals.jsonl")] == [2, 4]
    with (rd / "progress.csv").open() as f:
        assert [ln.split(",")[0] for ln in f.read().splitlines()[1:]] == ["0", "1", "2", "3", "4"]


def _stop_in_update(rd: Path, k: int, monkeypatch: pytest.MonkeyPatch) -> None:
    """Train 5 episodes in ``rd``, stopped as a SIGINT or SIGTERM would in the update of the
    ``k``-th step: inside train_episode's atomic block, so raised as that block ends."""
    monkeypatch.setattr(interrupt, "_stopping", interrupt._stopping)  # restored afterwards
    env = _env()
    agent = _agent(env)
    real, calls = agent.train_step, []

    def stopped_inside(*a: Any, **kw: Any) -> Any:
        calls.append(1)
        if len(calls) == k:
            interrupt._stop()  # what the SIGINT and SIGTERM handlers do
        return real(*a, **kw)

    monkeypatch.setattr(agent, "train_step", stopped_inside)
    with pytest.raises(KeyboardInterrupt):
        sorl.train(agent, env, episodes=5, run_dir=rd, progress=False)
    env.close()


def test_a_stop_during_the_training_step_counts_that_step(
    tmp_path: Path, monkeypatch: pytest.MonkeyPatch
) -> None:
    """A Ctrl-C or SIGTERM that lands in the update (where a step spends most of its time) waits
    for the atomic block's end, as the signal handlers of sorl.interrupt make it: the step was
    taken, observed (replay) and trained on, so the record and the counters count it."""
    rd = tmp_path / "run"
    _stop_in_update(rd, 100, monkeypatch)
    rows = read_jsonl(rd / "episodes.jsonl")
    payload = checkpoint.load(rd / "checkpoints" / "latest.pkl")
    # 100 steps taken and stored: 40 + 40 + 20 of episode 2
    assert payload["agent"]["steps"] == 100
    assert payload["progress"]["step"] == 100
    assert (rows[-1]["length"], rows[-1].get("cut")) == (20, "stop")


def test_a_checkpoint_from_before_episode_lines_resumes(tmp_path: Path) -> None:
    """A checkpoint whose progress has no ``episode_lines`` (written before cut episodes were
    logged: one line per episode) resumes, its log cut back to ``episode`` lines."""
    rd = tmp_path / "run"
    _stopped(rd, 100, episodes=5)
    before = read_jsonl(rd / "episodes.jsonl")
    assert len(before) == 3 and before[-1]["cut"] == "stop"
    # and a line written after the checkpoint by a run killed later
    with (rd / "episodes.jsonl").open("a") as f:
        f.write(json.dumps({"episode": 2, "step": 139, "length": 40, "return": 0.0,
                            "terminated": False, "truncated": True}) + "\n")  # fmt: skip
    path = rd / "checkpoints" / "latest.pkl"
    payload = checkpoint.load(path)
    del payload["progress"]["episode_lines"]
    checkpoint.save(path, payload)
    assert "episode_lines" not in checkpoint.load(path)["progress"]

    summary = _train(rd, resume=True, episodes=5)
    rows = read_jsonl(rd / "episodes.jsonl")
    # cut back to the checkpoint's 2 episodes, then episodes 2, 3, 4 from its counters
    assert rows[:2] == before[:2]
    assert [(r["episode"], r.get("cut")) for r in rows] == [(i, None) for i in range(5)]
    assert summary["episodes"] == 5 and summary["steps"] == 99 + 3 * EP
    assert summary["safety"]["censored"] == 0
    assert _progress(rd)["episode_lines"] == 5


def test_the_step_budget_ends_the_last_episode_as_censored(tmp_path: Path) -> None:
    rd = tmp_path / "run"
    summary = _train(rd, steps=100)
    rows = read_jsonl(rd / "episodes.jsonl")
    assert [(r["length"], r.get("cut")) for r in rows] == [(EP, None), (EP, None),
                                                           (20, "budget")]  # fmt: skip
    assert not rows[-1]["terminated"] and not rows[-1]["truncated"]
    _check_steps(rows)
    assert summary["steps"] == 100 and summary["episodes"] == 3
    assert summary["stop_reason"] == "budget"
    s = json.loads((rd / "summary.json").read_text())["safety"]
    assert s["censored"] == 1 and s["steps"] == 100
    # censored: neither a survival nor a crash; its return stays (the index is not played again)
    assert metrics.survival_rate(rows) == 1.0 and metrics.crashes_per_1000(rows) == 0.0
    assert len(metrics.episode_returns(rows)) == 3


def test_a_stop_then_the_budget(tmp_path: Path) -> None:
    """Stopped 9 steps into episode 2, resumed: episode 2 again, cut by the budget after the
    11 steps left."""
    rd = tmp_path / "run"
    _stopped(rd, 90, steps=100)
    summary = _train(rd, resume=True, steps=100)
    rows = read_jsonl(rd / "episodes.jsonl")
    assert [(r["episode"], r["length"], r.get("cut")) for r in rows] == [
        (0, EP, None), (1, EP, None), (2, 9, "stop"), (2, 11, "budget")]  # fmt: skip
    _check_steps(rows)
    assert summary["steps"] == sum(r["length"] for r in rows) == 100
    assert summary["episodes"] == 3 and summary["safety"]["censored"] == 2


def test_a_stop_in_an_episodes_last_step_keeps_it_whole(
    tmp_path: Path, monkeypatch: pytest.MonkeyPatch
) -> None:
    """A stop that lands in the update of an episode's last step leaves a whole episode: logged
    without ``cut``, counted, and the evaluation due after it done first by the resumed run."""
    rd = tmp_path / "run"
    _stop_in_update(rd, 2 * EP, monkeypatch)  # the last step of episode 1: an evaluation is due
    rows = read_jsonl(rd / "episodes.jsonl")
    assert [(r["episode"], r["length"], r.get("cut")) for r in rows] == [(0, EP, None),
                                                                        (1, EP, None)]
    payload = checkpoint.load(rd / "checkpoints" / "latest.pkl")
    assert payload["progress"]["episode"] == 2 and payload["progress"]["eval_pending"]
    monkeypatch.setattr(interrupt, "_terminated", False)
    monkeypatch.setattr(interrupt, "_stopping", False)
    summary = _train(rd, resume=True, episodes=5)
    assert [e["episode"] for e in read_jsonl(rd / "evals.jsonl")] == [2, 4]
    assert summary["steps"] == 5 * EP and summary["safety"]["censored"] == 0
