"""The fused step (``train_step(next_obs)``: the update and the next exploring action in one
compiled call, returned for the next ``explore``) computes what the two calls compute: the same
actions, bit for bit."""

from __future__ import annotations

import gymnasium as gym
import jax
import numpy as np
import pytest

import sorl

SMALL = {"ddpg": "ddpg", "td3": "td3", "sac": "sac"}  # the config section of each


def _run(algo: str, fused: bool, steps: int = 400) -> tuple[list[np.ndarray], object, list]:
    env = gym.make("InvertedPendulum-v5")
    base = algo.removeprefix("so-")
    kw = {SMALL[base]: {"actor_hidden": [32, 32], "critic_hidden": [32, 32], "batch_size": 16}}
    if algo.startswith("so-"):  # a gate that fires, so that avoidance is in the comparison
        kw.update(gate="threshold", threshold=0.05, min_terminations=1)
    agent = sorl.make_agent(algo, env, seed=3, warmup_steps=50, **kw)
    obs, _ = env.reset(seed=3)
    agent.begin_episode()
    actions, gated, prepared = [], [], None
    for _ in range(steps):
        obs = np.asarray(obs, np.float32)
        act = agent.explore(obs, prepared)
        a, g = act.action, act.facts
        actions.append(a.copy())
        gated.append((g["fired"], g["danger"]) if g else None)
        nxt, r, te, tr, _ = env.step(agent.to_env(a))
        nxt = np.asarray(nxt, np.float32)
        agent.observe(obs, act, float(r), nxt, te, tr)
        prepared = agent.train_step(nxt if fused and not (te or tr) else None)
        assert (prepared is not None) == (fused and agent.ready() and not (te or tr))
        obs = nxt
        if te or tr:
            agent.end_episode(te, tr, {})
            agent.begin_episode()
            obs, _ = env.reset()
    env.close()
    return actions, agent, gated


@pytest.mark.parametrize("algo", ["ddpg", "td3", "sac", "so-ddpg", "so-td3", "so-sac"])
def test_fused_step_is_the_same_computation(algo: str) -> None:
    a_sep, ag_sep, g_sep = _run(algo, fused=False)
    a_fus, ag_fus, g_fus = _run(algo, fused=True)
    assert ag_fus.updates == ag_sep.updates > 300
    np.testing.assert_array_equal(np.stack(a_fus), np.stack(a_sep))
    for x, y in zip(jax.tree.leaves(ag_fus.state), jax.tree.leaves(ag_sep.state), strict=True):
        np.testing.assert_array_equal(np.asarray(x), np.asarray(y))
    if algo.startswith("so-"):
        assert ag_fus.layer.labelled.size > 0  # D trained in the fused calls too
        # the gate saw the same dangers (NaN on each episode's first step) and fired alike
        np.testing.assert_array_equal(np.array(g_fus, float), np.array(g_sep, float))
        assert any(f for f, _ in g_fus)
        for x, y in zip(jax.tree.leaves(ag_fus.carry.layer), jax.tree.leaves(ag_sep.carry.layer),
                        strict=True):
            np.testing.assert_array_equal(np.asarray(x), np.asarray(y))


def test_a_prepared_action_for_another_observation_is_refused() -> None:
    env = gym.make("InvertedPendulum-v5")
    agent = sorl.make_agent("ddpg", env, seed=0, warmup_steps=0, ddpg={"batch_size": 4})
    obs, _ = env.reset(seed=0)
    obs = np.asarray(obs, np.float32)
    for _ in range(5):
        act = agent.explore(obs)
        a, _ = act.action, act.facts
        agent.observe(obs, act, 1.0, obs, False, False)
    nxt = obs + 1
    prepared = agent.train_step(nxt)
    assert prepared is not None and prepared.obs is nxt
    with pytest.raises(RuntimeError, match="another observation"):
        agent.explore(obs + 2, prepared)
    prepared = agent.train_step((nxt + 1).astype(np.float64))  # the same values in another dtype
    a = agent.explore(nxt + 1, prepared).action  # used, not refused
    np.testing.assert_array_equal(a, np.asarray(prepared.packed)[: agent.act_dim])
    env.close()
