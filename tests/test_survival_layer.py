"""The survival layer's bookkeeping, step by step, and common random numbers across arms."""

from __future__ import annotations

import json
import subprocess
import sys

import gymnasium as gym
import jax
import jax.numpy as jnp
import numpy as np
import pytest

import sorl
from sorl.nets import LineageCritic
from sorl.runlog import read_jsonl
from sorl.survival import labels
from tests.conftest import SMALL


class Corridor(gym.Env):
    """A deterministic stand-in with TORCS' action box: obs = (step, episode); an episode ends
    early (terminated) at ``fail_at`` steps, else is truncated at ``n_max``; ``sim_failure``
    marks the truncations of the episodes listed in ``failed``."""

    def __init__(self, fail_at: int | None = 5, n_max: int = 8, failed: tuple[int, ...] = ()):
        self.observation_space = gym.spaces.Box(-np.inf, np.inf, (2,), np.float32)
        self.action_space = gym.spaces.Box(
            np.array([-1, 0, 0], np.float32), np.array([1, 1, 1], np.float32), dtype=np.float32
        )
        self.fail_at, self.n_max, self.failed = fail_at, n_max, failed
        self.t, self.episode = 0, -1

    def _obs(self) -> np.ndarray:
        return np.array([self.t, self.episode], np.float32)

    def reset(self, *, seed=None, options=None):  # type: ignore[no-untyped-def]
        super().reset(seed=seed)
        self.t, self.episode = 0, self.episode + 1
        return self._obs(), {}

    def step(self, a):  # type: ignore[no-untyped-def]
        self.t += 1
        term = self.fail_at is not None and self.t >= self.fail_at
        trunc = not term and self.t >= self.n_max
        info = {"sim_failure": "process_died"} if trunc and self.episode in self.failed else {}
        return self._obs(), 1.0, term, trunc, info


def _agent(env: gym.Env, **kw):  # type: ignore[no-untyped-def]
    settings = {"warmup_steps": 0, "eval_every": 0, "tensorboard": False, **SMALL}
    settings.update(kw)
    algo = settings.pop("algo", "so-ddpg")
    return sorl.make_agent(algo, env, seed=0, **settings)


def _episode(agent, env) -> tuple[list[np.ndarray], list[np.ndarray], list[dict], dict]:  # type: ignore[no-untyped-def]
    """One training episode by hand; returns observations, executed actions, gate facts, stats."""
    obs, _ = env.reset()
    agent.begin_episode()
    seen, executed, facts = [], [], []
    while True:
        act = agent.explore(obs)
        a, g = act.action, act.facts
        nxt, r, term, trunc, info = env.step(agent.to_env(a))
        agent.observe(obs, act, r, nxt, term, trunc)
        seen.append(obs)
        executed.append(a)
        facts.append(g)
        obs = nxt
        if term or trunc:
            return seen, executed, facts, agent.end_episode(term, trunc, info)


def test_label_i_lands_on_pair_i():
    env = Corridor(fail_at=6)
    agent = _agent(env, label="ramp")
    seen, executed, _, stats = _episode(agent, env)
    n = len(seen)
    assert stats["labelled"] == n == 6
    lb = agent.layer.labelled
    np.testing.assert_array_equal(lb.obs[:n, 0], np.arange(n))  # pair i holds s_i ...
    np.testing.assert_allclose(lb.act[:n], np.stack(executed))  # ... and a_i
    np.testing.assert_allclose(lb.label[:n], labels.ramp(np.arange(n), n), atol=1e-6)
    assert lb.label[n - 1] > lb.label[0]


@pytest.mark.parametrize(("survived", "expected"), [("zero", 8), ("skip", 0)])
def test_survived_episodes_zero_or_skip(survived, expected):
    env = Corridor(fail_at=None, n_max=8)
    agent = _agent(env, survived=survived)
    _, _, _, stats = _episode(agent, env)
    assert stats["labelled"] == agent.layer.labelled.size == expected
    assert np.all(agent.layer.labelled.label[: agent.layer.labelled.size] == 0)
    assert agent.layer.terminations == 0


def test_episode_cut_by_a_simulator_failure_gets_no_labels():
    env = Corridor(fail_at=None, n_max=8, failed=(0,))
    agent = _agent(env, survived="zero")
    _, _, _, stats = _episode(agent, env)
    assert stats["labelled"] == 0 and agent.layer.labelled.size == 0
    _, _, _, stats = _episode(agent, env)  # the next episode survives for real
    assert stats["labelled"] == 8


def test_gate_closed_until_min_terminations():
    env = Corridor(fail_at=4)
    # threshold 0 and gate_on proposed: once open, the gate fires on every step
    agent = _agent(env, gate="threshold", threshold=0.0, gate_on="proposed", min_terminations=2)
    fired = []
    for _ in range(3):
        _, _, facts, _ = _episode(agent, env)
        fired.append([f["fired"] for f in facts])
    assert not any(fired[0]) and not any(fired[1])
    assert all(fired[2])


def test_first_step_with_gate_on_previous_never_fires():
    env = Corridor(fail_at=4)
    agent = _agent(env, gate="threshold", threshold=0.0, gate_on="previous")
    _episode(agent, env)  # one termination opens the gate
    _, _, facts, stats = _episode(agent, env)
    assert not facts[0]["fired"] and np.isnan(facts[0]["danger"])
    assert all(f["fired"] for f in facts[1:]), facts
    assert stats["gate_activations"] == len(facts) - 1


@pytest.mark.parametrize("store", ["proposed", "executed"])
def test_replay_stores_what_store_says(store):
    env = Corridor(fail_at=4)
    agent = _agent(env, gate="threshold", threshold=0.0, gate_on="proposed", avoid="reflect",
                   store=store)
    _episode(agent, env)
    start = agent.replay.size
    obs, _ = env.reset()
    agent.begin_episode()
    act = agent.explore(obs)
    a, g = act.action, act.facts
    assert g["fired"]
    proposed = act.proposed
    np.testing.assert_allclose(a, -proposed, atol=1e-6)  # reflect executed
    nxt, r, term, trunc, _ = env.step(agent.to_env(a))
    agent.observe(obs, act, r, nxt, term, trunc)
    want = proposed if store == "proposed" else a
    np.testing.assert_allclose(agent.replay.act[start], want, atol=1e-6)


def test_lineage_noise_pulls_the_throttle_to_its_mean_whatever_the_policy():
    # eps = 1, theta = 1 for the pedals: executed throttle ~ 0.5 +- 0.1, brake ~ max(0, N(-0.1,
    # 0.05)), in the environment's units; the unclipped noisy action is what is stored.
    env = Corridor(fail_at=None, n_max=10_000)
    agent = _agent(
        env, algo="ddpg",
        ddpg={**SMALL["ddpg"], "noise": "lineage", "ou_theta": [0.6, 1.0, 1.0],
              "ou_mu": [0.0, 0.5, -0.1], "ou_sigma": [0.3, 0.1, 0.05],
              "noise_decay_steps": 10**9, "store_unclipped": True},
    )
    obs, _ = env.reset()
    agent.begin_episode()
    acts = []
    for _ in range(2000):
        act = agent.explore(obs)
        a, _ = act.action, act.facts
        nxt, r, term, trunc, _ = env.step(agent.to_env(a))
        agent.observe(obs, act, r, nxt, term, trunc)
        acts.append(agent.to_env(a))
    acts = np.stack(acts)
    assert abs(acts[:, 1].mean() - 0.5) < 0.01 and abs(acts[:, 1].std() - 0.1) < 0.01
    assert np.mean(acts[:, 2] == 0.0) > 0.95  # brake clipped at 0 almost always
    stored = agent.to_env(agent.replay.act[: agent.replay.size])
    assert stored[:, 2].min() < -0.1  # below the box: stored before clipping


def test_lineage_critic_shape():
    net = LineageCritic((300, 600))
    p = net.init(jax.random.PRNGKey(0), jnp.zeros((4, 29)), jnp.zeros((4, 3)))
    shapes = sorted(tuple(x.shape) for x in jax.tree.leaves(p) if x.ndim == 2)
    # s -> 300, 300 -> 600, a -> 600, 600 -> 600, 600 -> 1
    assert shapes == sorted([(29, 300), (300, 600), (3, 600), (600, 600), (600, 1)])
    assert net.apply(p, jnp.zeros((4, 29)), jnp.zeros((4, 3))).shape == (4,)


@pytest.mark.parametrize("base", ["ddpg", "td3", "sac"])
def test_so_run_whose_gate_never_fires_is_the_base_run(base, tmp_path, pendulum):
    """Common random numbers: D trains (its own streams), the gate cannot fire (threshold 1,
    D <= 1): every episode return equals the base agent's with the same seed."""
    kw = {"warmup_steps": 200, "eval_every": 0, "tensorboard": False, **SMALL}
    runs = {}
    for algo in (base, "so-" + base):
        extra = {"gate": "threshold", "threshold": 1.0} if algo.startswith("so-") else {}
        agent = sorl.make_agent(algo, pendulum, seed=3, **kw, **extra)
        sorl.train(agent, pendulum, steps=1500, run_dir=tmp_path / algo, progress=False)
        runs[algo] = read_jsonl(tmp_path / algo / "episodes.jsonl")
    so = runs["so-" + base]
    assert sum(e["labelled"] for e in so) > 0 and so[-1]["danger_loss"] is not None  # D trained
    assert sum(e["gate_activations"] for e in so) == 0
    assert [e["return"] for e in so] == [e["return"] for e in runs[base]]
    assert len(so) > 20


def test_common_random_numbers_through_the_cli(tmp_path):
    returns = {}
    for algo in ("ddpg", "so-ddpg"):
        args = [
            sys.executable, "-m", "sorl.cli", "train", "--algo", algo, "--seed", "5",
            "--steps", "1200", "--warmup-steps", "200", "--eval-every", "0",
            "--tensorboard", "false", "--progress", "false", "--run-dir", str(tmp_path / algo),
            "--ddpg.actor-hidden", "32", "32", "--ddpg.critic-hidden", "32", "32",
            "--survival.hidden", "16", "16", "--survival.gate", "threshold",
            "--survival.threshold", "1.0",
        ]
        subprocess.run(args, check=True, capture_output=True, timeout=300)
        lines = (tmp_path / algo / "episodes.jsonl").read_text().splitlines()
        returns[algo] = [json.loads(x)["return"] for x in lines]
    assert len(returns["ddpg"]) > 10
    assert returns["so-ddpg"] == returns["ddpg"]


def test_labelled_buffer_extend_is_pair_by_pair_in_order():
    """An episode's pairs enter the ring in order, wrapping and overwriting the oldest, as
    appending them one by one would; lengths that disagree are refused."""
    from sorl.replay import LabelledBuffer

    rng = np.random.default_rng(0)
    buf, ref = LabelledBuffer(7, 2, 1), {"obs": np.zeros((7, 2)), "act": np.zeros((7, 1)),
                                         "label": np.zeros(7)}
    ptr = size = 0
    for n in (3, 5, 0, 16, 2):  # wraps, and one episode longer than the ring
        o, a, y = rng.standard_normal((n, 2)), rng.standard_normal((n, 1)), rng.uniform(0, 1, n)
        buf.extend(o.astype(np.float32), a.astype(np.float32), y.astype(np.float32))
        for i in range(n):
            ref["obs"][ptr], ref["act"][ptr], ref["label"][ptr] = o[i], a[i], y[i]
            ptr, size = (ptr + 1) % 7, min(size + 1, 7)
        assert (buf.ptr, buf.size) == (ptr, size)
        for k, v in ref.items():
            np.testing.assert_array_equal(getattr(buf, k), v.astype(np.float32))
    with pytest.raises(ValueError, match="one of each per pair"):
        buf.extend(np.zeros((2, 2), np.float32), np.zeros((3, 1), np.float32), np.zeros(2))


def test_device_rows_are_the_labelled_buffer_on_the_device():
    """D's minibatch gathered on the device is the host gather, bit for bit: across wraps,
    episodes longer than a write chunk and than the ring, and after a checkpoint's load."""
    from sorl.replay import DeviceRows, LabelledBuffer

    rng = np.random.default_rng(1)
    buf = LabelledBuffer(300, 3, 2)
    dev = DeviceRows(buf)
    for n in (5, 260, 0, 400, 7):  # one chunk; two chunks and a wrap; longer than the ring
        o, a = rng.standard_normal((n, 3)), rng.standard_normal((n, 2))
        pos = buf.extend(o.astype(np.float32), a.astype(np.float32),
                         rng.uniform(0, 1, n).astype(np.float32))
        assert len(pos) == min(n, buf.capacity)
        dev.write(buf, pos)
        np.testing.assert_array_equal(np.asarray(dev.rows), buf.rows(np.arange(buf.capacity)))
    idx = rng.integers(0, buf.size, 64).astype(np.int32)
    got, want = jax.jit(dev.split)(dev.rows, idx), buf.gather(idx)
    for k in ("obs", "act", "label"):
        np.testing.assert_array_equal(np.asarray(got[k]), want[k])
    again = LabelledBuffer(300, 3, 2)
    again.load_state_dict(buf.state_dict())
    loaded = DeviceRows(again)
    loaded.load(again)
    np.testing.assert_array_equal(np.asarray(loaded.rows), np.asarray(dev.rows))
