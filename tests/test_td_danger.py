"""The TD danger critic and the recovery actor (sorl's additions to the survival layer)."""

from __future__ import annotations

import gymnasium as gym
import jax
import jax.numpy as jnp
import numpy as np
import pytest

import sorl
from sorl import checkpoint
from sorl.config import SurvivalConfig
from sorl.nets import Danger
from sorl.survival import recovery, td
from tests.drive import short_episode

GAMMA = 0.5  # far from 1, so that 1, gamma and gamma^2 are far apart


def test_the_td_target_of_a_failure_a_truncation_and_a_safe_step() -> None:
    fail = jnp.array([1.0, 0.0, 0.0])
    d_next = jnp.array([0.9, 0.8, 0.0])
    np.testing.assert_allclose(td.td_target(fail, d_next, 0.9), [1.0, 0.72, 0.0])


def _chain_batch() -> dict[str, np.ndarray]:
    """A failure three transitions ahead (s0 -> s1 -> s2 -> failure) and a run that is cut by
    the time limit (s3 -> s4, truncated: not a failure; s4 -> s4, safe for ever)."""
    eye = np.eye(5, dtype=np.float32)
    obs = eye[[0, 1, 2, 3, 4]]
    nxt = eye[[1, 2, 2, 4, 4]]
    done = np.array([0, 0, 1, 0, 0], np.float32)  # the truncation is no failure
    return {"obs": obs, "act": np.zeros((5, 1), np.float32), "rew": np.zeros(5, np.float32),
            "next_obs": nxt, "done": done}  # fmt: skip


def test_td_danger_learns_discounted_failure_probabilities() -> None:
    sc = SurvivalConfig(danger="td", gamma_danger=GAMMA, danger_tau=0.05, lr=1e-2,
                        hidden=(32, 32))  # fmt: skip
    model = td.make(sc, 5, 1, lambda actor, o: jnp.zeros((o.shape[0], 1)))  # a fixed policy
    state = model.init(jax.random.PRNGKey(0))
    b = {k: jnp.asarray(v) for k, v in _chain_batch().items()}
    update = jax.jit(lambda s: model.update(s, b, None))
    for _ in range(3000):
        state, loss = update(state)
    d = np.asarray(model.predict(state.params, b["obs"], b["act"]))
    # the failing pair 1, then gamma and gamma^2 before it; the truncated run 0 throughout
    np.testing.assert_allclose(d[[2, 1, 0]], [1.0, GAMMA, GAMMA**2], atol=0.03)
    np.testing.assert_allclose(d[[3, 4]], [0.0, 0.0], atol=0.03)
    assert np.isfinite(float(loss))


def test_a_gated_target_follows_the_recovery_where_the_task_action_is_dangerous() -> None:
    """s0 -> s1 under any action; at s1 the task's action (a = +1) fails, the recovery's
    (a = -1) is safe for ever. Under the task policy D(s0) = gamma; following the layer as it
    acts (danger_policy gated), the recovery takes over at s1 and D(s0) = 0. s2 is safe under
    either action."""
    eye = np.eye(3, dtype=np.float32)
    b = {"obs": eye[[0, 1, 1, 2, 2]], "next_obs": eye[[1, 1, 2, 2, 2]],
         "act": np.array([[1.0], [1.0], [-1.0], [-1.0], [1.0]], np.float32),
         "done": np.array([0, 1, 0, 0, 0], np.float32), "rew": np.zeros(5, np.float32)}  # fmt: skip
    b = {k: jnp.asarray(v) for k, v in b.items()}

    def task(actor, o):  # type: ignore[no-untyped-def]
        return jnp.ones((o.shape[0], 1))

    def recover(params, o):  # type: ignore[no-untyped-def]
        return -jnp.ones((o.shape[0], 1))

    d0 = {}
    for policy in ("task", "gated"):
        sc = SurvivalConfig(danger="td", gamma_danger=GAMMA, danger_tau=0.05, lr=1e-2,
                            hidden=(32, 32), danger_policy=policy, avoid="recovery",
                            gate="threshold", threshold=0.5)  # fmt: skip
        model = td.make(sc, 3, 1, task, recover if policy == "gated" else None)
        state = model.init(jax.random.PRNGKey(0))
        actor = (None, None) if policy == "gated" else None
        update = jax.jit(lambda s, m=model, a=actor: m.update(s, b, a))
        for _ in range(5000):
            state, _ = update(state)
        d = np.asarray(model.predict(state.params, b["obs"], b["act"]))
        np.testing.assert_allclose(d[1:], [1.0, 0.0, 0.0, 0.0], atol=0.03)
        d0[policy] = float(d[0])
    assert d0["task"] == pytest.approx(GAMMA, abs=0.03)
    assert d0["gated"] == pytest.approx(0.0, abs=0.03)


def test_a_gated_danger_policy_needs_the_recovery_and_the_threshold_gate() -> None:
    from sorl.config import ConfigError, TrainConfig, validate

    cfg = TrainConfig()
    cfg.survival.danger, cfg.survival.danger_policy = "td", "gated"
    with pytest.raises(ConfigError, match="avoid = recovery"):
        validate(cfg)


def test_the_recovery_actor_lowers_danger_on_a_fixed_critic() -> None:
    obs_dim, act_dim = 4, 2
    net = Danger((32,))
    theta = net.init(jax.random.PRNGKey(1), jnp.zeros((1, obs_dim)), jnp.zeros((1, act_dim)))

    def predict(params, o, a):  # type: ignore[no-untyped-def]
        return jax.nn.sigmoid(net.apply(params, o, a))

    rec = recovery.make(SurvivalConfig(recovery_lr=1e-2), obs_dim, act_dim, predict)
    rs = rec.init(jax.random.PRNGKey(2))
    obs = jax.random.normal(jax.random.PRNGKey(3), (256, obs_dim))
    before = float(jnp.mean(predict(theta, obs, rec.act(rs.params, obs))))
    update = jax.jit(lambda s: rec.update(s, theta, obs))
    for _ in range(300):
        rs, _ = update(rs)
    after = float(jnp.mean(predict(theta, obs, rec.act(rs.params, obs))))
    rand = jax.random.uniform(jax.random.PRNGKey(4), (256, act_dim), minval=-1, maxval=1)
    assert after < before - 0.05 and after < float(jnp.mean(predict(theta, obs, rand)))
    assert np.all(np.abs(np.asarray(rec.act(rs.params, obs))) <= 1.0)  # in the action box


RECOVERY = {"danger": "td", "avoid": "recovery", "gate": "threshold", "threshold": 0.0,
            "store": "proposed", "min_terminations": 1}  # fmt: skip
SMALL = {"ddpg": {"actor_hidden": [16, 16], "critic_hidden": [16, 16], "batch_size": 16},
         "survival": {"hidden": [16, 16], "batch_size": 16, **RECOVERY}}  # fmt: skip


def test_the_replay_holds_the_proposal_and_d_the_executed_action() -> None:
    env = gym.make("InvertedPendulum-v5")
    agent = sorl.make_agent("so-ddpg", env, seed=0, warmup_steps=20, **SMALL)
    fired = 0
    for ep in range(30):
        obs, _ = env.reset(seed=ep)
        agent.begin_episode()
        while True:
            act = agent.explore(obs)
            nxt, r, te, tr, _ = env.step(agent.to_env(act.action))
            nxt = np.asarray(nxt, np.float32)
            i = agent.replay.ptr
            agent.observe(obs, act, float(r), nxt, te, tr)
            # the task policy learns from its proposal; D from what was executed, and both see
            # the executed action's consequences
            np.testing.assert_array_equal(agent.replay.act[i], act.proposed)
            np.testing.assert_array_equal(agent.layer.transitions.act[i], act.action)
            np.testing.assert_array_equal(agent.replay.next_obs[i], nxt)
            np.testing.assert_array_equal(agent.layer.transitions.next_obs[i], nxt)
            assert agent.layer.transitions.done[i] == float(te)
            if act.facts["fired"]:
                fired += 1
                assert not np.allclose(act.action, act.proposed)
            agent.train_step()
            obs = nxt
            if te or tr:
                agent.end_episode(te, tr, {})
                break
    assert fired > 0 and agent.layer.terminations > 0
    env.close()


@pytest.mark.parametrize("avoid", ["recovery", "reflect"])
def test_a_td_run_resumes_from_its_checkpoint(tmp_path, avoid: str) -> None:  # type: ignore[no-untyped-def]
    env = gym.make("InvertedPendulum-v5")
    settings = {**SMALL, "survival": {**SMALL["survival"], "avoid": avoid}}
    agent = sorl.make_agent("so-ddpg", env, seed=1, warmup_steps=20, **settings)
    sorl.train(agent, env, episodes=8, run_dir=tmp_path / "run", progress=False)
    again = sorl.load(tmp_path / "run")
    a, b = agent.state_dict(), again.state_dict()
    for x, y in zip(jax.tree.leaves(a), jax.tree.leaves(b), strict=True):
        np.testing.assert_array_equal(np.asarray(x), np.asarray(y))
    assert checkpoint.load(tmp_path / "run")["agent"]["survival"]["transitions"]["size"] > 0
    env.close()


def test_danger_prior_sets_where_d_starts_and_0_5_is_the_old_init() -> None:
    obs = jax.random.normal(jax.random.PRNGKey(5), (512, 4))
    act = jax.random.uniform(jax.random.PRNGKey(6), (512, 2), minval=-1, maxval=1)
    mean = {}
    for prior in (0.5, 0.01):
        sc = SurvivalConfig(danger="td", danger_prior=prior)
        model = td.make(sc, 4, 2, lambda actor, o: jnp.zeros((o.shape[0], 2)))
        st = model.init(jax.random.PRNGKey(0))
        np.testing.assert_array_equal(np.asarray(st.params), np.asarray(st.target))
        mean[prior] = float(jnp.median(model.predict(st.params, obs, act)))
        if prior == 0.5:  # the init as it was before the option: the flat net's own
            from sorl.survival.danger import flat_net

            plain = flat_net(sc.hidden, 4, 2).init(jax.random.PRNGKey(0))
            np.testing.assert_array_equal(np.asarray(st.params), np.asarray(plain))
    assert 0.3 < mean[0.5] < 0.7 and mean[0.01] < 0.05


def test_a_termination_named_in_not_failures_is_no_failure_for_d() -> None:
    """TORCS's "stuck" ends the episode for the base algorithm, but D neither learns it as a
    failure nor counts it toward opening the gate."""
    env = gym.make("InvertedPendulum-v5")
    for excused in ((), ("stuck",)):
        sv = {**SMALL["survival"], "not_failures": list(excused), "min_terminations": 1}
        agent = sorl.make_agent("so-ddpg", env, seed=0, warmup_steps=5,
                                **{**SMALL, "survival": sv})  # fmt: skip
        short_episode(agent, env, 3)
        agent.end_episode(True, False, {"termination": "stuck"})
        tr = agent.layer.transitions
        assert tr.size == 3
        assert tr.done[2] == (0.0 if excused else 1.0)
        assert agent.layer.terminations == (0 if excused else 1)
    env.close()


def test_failures_are_drawn_from_the_positions_that_failed_as_the_ring_wraps() -> None:
    env = gym.make("InvertedPendulum-v5")
    sv = {**SMALL["survival"], "buffer_size": 40, "failure_fraction": 0.5}
    agent = sorl.make_agent("so-ddpg", env, seed=0, warmup_steps=10, **{**SMALL, "survival": sv})
    layer, seen = agent.layer, 0
    obs, _ = env.reset(seed=0)
    agent.begin_episode()
    for _ in range(300):  # InvertedPendulum's random start falls within a few dozen steps
        act = agent.explore(obs)
        nxt, r, te, tr, _ = env.step(agent.to_env(act.action))
        nxt = np.asarray(nxt, np.float32)
        agent.observe(obs, act, float(r), nxt, te, tr)
        b = layer.batch()
        if layer.transitions.done.any():  # half of D's batch (8 of 16) is failures, the rest
            assert b["done"][:8].all()    # drawn uniformly
        seen += int(b["done"].sum() > 0)
        obs = nxt
        if te or tr:
            agent.end_episode(te, tr, {})
            obs, _ = env.reset()
            agent.begin_episode()
    assert layer.transitions.size == 40 and seen > 100
    env.close()
