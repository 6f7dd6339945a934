"""Runs that explain themselves: the saturation of actions, where episodes end, the traces'
actions and speed, and the frozen mark, on constructed runs."""

from __future__ import annotations

import json
from pathlib import Path
from typing import Any

import gymnasium as gym
import jax
import jax.numpy as jnp
import numpy as np
import pytest

import sorl
from sorl.runlog import read_jsonl

from .conftest import SMALL


class Corridor(gym.Env):
    """A car on a 1-d corridor with TORCS's action box ([steer, throttle, brake]): the throttle
    pushes it forward, the steer sideways; it crashes (terminates) past |y| > 1 and stops at
    ``n`` steps. Every reset starts at the same state, as a TORCS race does."""

    def __init__(self, n: int = 40) -> None:
        self.n = n
        self.observation_space = gym.spaces.Box(-np.inf, np.inf, (3,), np.float32)
        self.action_space = gym.spaces.Box(
            np.array([-1, 0, 0], np.float32), np.array([1, 1, 1], np.float32)
        )

    def reset(self, *, seed: int | None = None, options: Any = None):  # type: ignore[override]
        super().reset(seed=seed)
        self.t, self.x, self.y, self.v = 0, 0.0, 0.0, 0.0
        return self._obs(), {}

    def _obs(self) -> np.ndarray:
        return np.array([self.y, self.v / 10, self.t / self.n], np.float32)

    def step(self, a):  # type: ignore[no-untyped-def]
        a = np.clip(a, self.action_space.low, self.action_space.high)
        self.t += 1
        self.v = max(0.0, self.v + 2.0 * float(a[1]) - 3.0 * float(a[2]))
        self.x += self.v * 0.1
        self.y += 0.1 * float(a[0])
        term = abs(self.y) > 1.0
        sensors = {"speedX": self.v, "gear": 1.0, "damage": 0.0, "trackPos": self.y,
                   "distRaced": self.x, "distFromStart": self.x, "x": self.x, "y": self.y}
        info = {"sensors": sensors, "distance": self.x}
        return self._obs(), self.v, term, self.t >= self.n and not term, info


def _agent(env: gym.Env, algo: str = "ddpg", **kw: Any) -> sorl.Agent:
    settings = {**SMALL, "ddpg": {**SMALL["ddpg"], "noise_decay_steps": 200}, **kw}
    return sorl.make_agent(algo, env, seed=0, **settings, warmup_steps=0, eval_every=2,
                           trace_every=3, checkpoint_every=5, tensorboard=False)  # fmt: skip


def _saturate(agent: sorl.Agent, bias: tuple[float, ...]) -> None:
    """Push the actor's output layer into tanh's flat tails: a saturated actor."""
    def push(path: Any, x: jax.Array) -> jax.Array:
        names = [getattr(p, "key", "") for p in path]
        if names[-2:] == ["Dense_2", "bias"]:
            return jnp.asarray(bias, x.dtype)
        if names[-2:] == ["Dense_2", "kernel"]:
            return jnp.zeros_like(x)
        return x

    actor = jax.tree_util.tree_map_with_path(push, agent.state.actor)
    agent.state = agent.state._replace(actor=actor, actor_target=jax.tree.map(jnp.copy, actor))


def test_saturated_actor_is_counted_and_its_run_marked_frozen(tmp_path: Path) -> None:
    env = Corridor()
    agent = _agent(env)
    _saturate(agent, (-20.0, 20.0, 20.0))  # the lineage's "actions stuck at [-1, 1, 1]"
    summary = sorl.train(agent, env, episodes=40, run_dir=tmp_path, progress=False)
    eps = read_jsonl(tmp_path / "episodes.jsonl")
    evs = read_jsonl(tmp_path / "evals.jsonl")
    # once the noise has decayed (200 steps), every step's raw action is at the corners
    late = [e for e in eps if e["step"] - e["length"] >= 200]
    assert late and all(e["saturated"] == [1.0, 1.0, 1.0] for e in late)
    assert all(0.0 <= f <= 1.0 for e in eps for f in e["saturated"])
    assert all(ev["eval_saturated"] == [1.0, 1.0, 1.0] for ev in evs)
    # which edge: steer at the lower, throttle and brake at the upper (both pedals pressed)
    assert all(e["saturated_high"] == [0.0, 1.0, 1.0] for e in late)
    assert all(ev["eval_saturated_high"] == [0.0, 1.0, 1.0] for ev in evs)
    assert all(h <= f for e in eps for h, f in zip(e["saturated_high"], e["saturated"],
                                                           strict=True))
    assert len({ev["eval_digest"] for ev in evs}) == 1
    # frozen since the first evaluation after exploration ended
    first_after = min(ev["episode"] for ev in evs if ev["step"] >= 200)
    assert summary["frozen"] is True and summary["frozen_episode"] == first_after
    assert json.loads((tmp_path / "summary.json").read_text())["frozen_episode"] == first_after


def test_a_learning_run_is_not_frozen_and_ends_where_it_ended(tmp_path: Path) -> None:
    env = Corridor()
    summary = sorl.train(_agent(env), env, episodes=20, run_dir=tmp_path, progress=False)
    assert summary["frozen"] is False and summary["frozen_episode"] is None
    eps = read_jsonl(tmp_path / "episodes.jsonl")
    for e in eps:
        assert len(e["saturated"]) == 3
        assert e["end_distance"] == e["end_from_start"] >= 0.0
    evs = read_jsonl(tmp_path / "evals.jsonl")
    assert all("eval_distance" in ev and len(ev["eval_digest"]) == 16 for ev in evs)


def test_frozen_mark_needs_the_noise_to_be_over(tmp_path: Path) -> None:
    """Identical evaluations while the training noise still explores are not a frozen run."""
    env = Corridor()
    agent = _agent(env, ddpg={**SMALL["ddpg"], "noise_decay_steps": 100_000})
    _saturate(agent, (-20.0, 20.0, 20.0))
    summary = sorl.train(agent, env, episodes=20, run_dir=tmp_path, progress=False)
    assert len({ev["eval_digest"] for ev in read_jsonl(tmp_path / "evals.jsonl")}) == 1
    assert summary["frozen"] is False


@pytest.mark.parametrize("algo", ["ddpg", "so-ddpg"])
def test_traces_hold_actions_speed_and_the_gate(tmp_path: Path, algo: str) -> None:
    env = Corridor()
    kw = {"gate": "threshold", "threshold": 0.0} if algo == "so-ddpg" else {}
    agent = _agent(env, algo, **kw)
    sorl.train(agent, env, episodes=10, run_dir=tmp_path, progress=False)
    paths = sorted((tmp_path / "traces").glob("episode-*.npz"))
    any_fired = False
    assert [p.name for p in paths] == [f"episode-{k:06d}.npz" for k in (0, 3, 6, 9)]
    for p in paths:
        t = np.load(p)
        n = len(t["reward"])
        # the agent's own columns (the survival layer's danger and gate) beside the env's
        own = ("danger", "fired") if algo == "so-ddpg" else ()
        for k in ("steer", "throttle", "brake", "p_steer", "p_throttle", "p_brake", "speed",
                  "gear", "damage", "dist", "raced", "track_pos", *own):
            assert t[k].shape == (n,), k
        assert t["action"].shape == t["proposed"].shape == (n, 3)
        assert np.all((t["throttle"] >= 0) & (t["throttle"] <= 1) & (np.abs(t["steer"]) <= 1))
        assert np.all(np.diff(t["raced"]) >= 0) and np.all(t["speed"] >= 0)
        if algo == "ddpg":
            assert "danger" not in t and "fired" not in t
            assert np.array_equal(t["action"], t["proposed"])
            continue
        fired = t["fired"] > 0
        if fired.any():
            any_fired = True
            # the literal f: the executed action is the proposal's steer reversed, no pedals
            assert np.allclose(t["steer"][fired], -t["p_steer"][fired], atol=1e-6)
            assert np.all(t["throttle"][fired] == 0) and np.all(t["brake"][fired] == 0)
    assert any_fired == (algo == "so-ddpg")  # with threshold 0 the gate fires once D is trained
    best = np.load(tmp_path / "traces" / "eval-best.npz")
    evs = read_jsonl(tmp_path / "evals.jsonl")
    top = max(evs, key=lambda e: e["eval_return"])
    assert len(best["reward"]) == top["eval_length"]
    assert float(best["reward"].sum()) == pytest.approx(top["eval_return"], rel=1e-5)


def test_eval_marks_record_return_and_survival_at_shorter_limits(tmp_path: Path) -> None:
    env = Corridor(n=40)
    agent = _agent(env, eval_marks=(10, 40, 60))
    sorl.train(agent, env, episodes=6, run_dir=tmp_path, progress=False)
    for ev in read_jsonl(tmp_path / "evals.jsonl"):
        n, at, alive = ev["eval_length"], ev["eval_return_at"], ev["eval_survived_at"]
        assert set(at) == set(alive) == {"10", "40", "60"}
        assert alive["60"] == 0.0  # the episode ends at 40 steps
        assert alive["10"] == float(n > 10 or (n == 10 and ev["eval_survived"] > 0))
        assert at["10"] <= at["40"] == pytest.approx(ev["eval_return"])
