import jax
import jax.numpy as jnp
import numpy as np
import pytest

from sorl.config import SurvivalConfig
from sorl.survival import avoid
from sorl.survival.gate import Gate, gate_reward, in_danger


@pytest.mark.parametrize(
    ("rule", "d", "r", "expected"),
    [
        ("paper", 0.9, 0.5, True),
        ("paper", 0.4, 0.5, False),
        ("paper", 0.9, 70.0, False),  # km/h-scale rewards almost never lose to d in [0, 1]
        ("threshold", 0.6, 100.0, True),
        ("threshold", 0.4, -5.0, False),
        ("both", 0.6, 0.5, True),
        ("both", 0.6, 0.7, False),
        ("both", 0.4, 0.1, False),
        ("both", 0.4, 0.5, False),
    ],
)
def test_gate_truth_table(rule, d, r, expected):
    assert bool(in_danger(rule, d, r, threshold=0.5)) is expected


def test_unknown_rule():
    with pytest.raises(ValueError, match="unknown gate rule"):
        in_danger("sometimes", 0.5, 0.5, 0.5)


def test_reflect_is_negation_in_the_normalised_box():
    low, high = np.array([-1.0, 0.0, 0.0]), np.array([1.0, 1.0, 1.0])
    a = np.array([0.3, 0.9, 0.1])
    norm = 2 * (a - low) / (high - low) - 1
    back = low + (avoid.reflect_action(norm) + 1) / 2 * (high - low)
    # about the centre of [low, high]: a throttle of 0.9 becomes 0.1, a brake of 0.1 becomes 0.9
    np.testing.assert_allclose(back, [-0.3, 0.1, 0.9], atol=1e-6)


def test_paper_f_negates_in_env_units_and_clips_to_the_box():
    # TORCS: steer in [-1, 1], throttle and brake in [0, 1]. -a gives negative pedals, which
    # the box (the SCR client's clipping) turns into 0: (-steer, no throttle, no brake).
    low, high = np.array([-1.0, 0.0, 0.0], np.float32), np.array([1.0, 1.0, 1.0], np.float32)
    env_a = np.array([0.3, 0.9, 0.1], np.float32)
    norm = 2 * (env_a - low) / (high - low) - 1
    out = avoid.paper_action(norm, low, high)
    np.testing.assert_allclose(low + (out + 1) / 2 * (high - low), [-0.3, 0.0, 0.0], atol=1e-6)
    # on a symmetric box the literal f and the reflection agree
    sym_lo, sym_hi = -3 * np.ones(2, np.float32), 3 * np.ones(2, np.float32)
    a = np.array([0.2, -0.7], np.float32)
    np.testing.assert_allclose(avoid.paper_action(a, sym_lo, sym_hi), avoid.reflect_action(a),
                               atol=1e-6)


def test_make_dispatches_every_avoidance_and_user_f():
    lo, hi = np.array([-1.0, 0.0], np.float32), np.array([1.0, 1.0], np.float32)
    a, a_min = np.array([0.5, 0.5], np.float32), np.array([0.1, -0.9], np.float32)
    raw = np.array([0.5, 0.5], np.float32)

    def ctx(**kw) -> avoid.Context:
        return avoid.Context(a, raw, a_min, lo, hi, SurvivalConfig(**kw))

    def f(name: str, **kw):
        return avoid.get(SurvivalConfig(avoid=name, **kw)).host(ctx(avoid=name, **kw))

    np.testing.assert_allclose(f("paper"), [-0.5, -1.0])
    np.testing.assert_allclose(f("reflect"), [-0.5, -0.5])
    np.testing.assert_allclose(f("negate"), [-0.5, -0.5])
    np.testing.assert_allclose(f("brake"), [0.5, -1.0])
    np.testing.assert_allclose(f("min-danger"), a_min)
    user = avoid.get(SurvivalConfig(), user=lambda x: 3 * x)
    np.testing.assert_allclose(user.host(ctx()), [1.0, 1.0])  # clipped to the box
    assert user.device is None and avoid.get(SurvivalConfig(avoid="min-danger")).device


@pytest.mark.parametrize(
    ("how", "r", "expected"),
    [("raw", 150.0, 150.0), ("scaled", 150.0, 0.5), ("tanh", 0.0, 0.0)],
)
def test_gate_reward_units(how, r, expected):
    assert gate_reward(r, how, 300.0) == pytest.approx(expected)


def test_scaled_gate_fires_where_the_raw_rule_cannot():
    # a car at 150 km/h with d = 0.6: d > r never holds in km/h, d > r / 300 does
    raw = Gate(SurvivalConfig(gate="paper"), 2, 1)
    scaled = Gate(SurvivalConfig(gate="paper", gate_reward="scaled"), 2, 1)
    for g in (raw, scaled):
        g.remember(np.zeros(2, np.float32), np.zeros(1, np.float32))
        g.reward(150.0)
    assert raw.decide(0.6, 0.0, ready=True) == (False, 0.6)
    assert scaled.decide(0.6, 0.0, ready=True) == (True, 0.6)


def test_gate_first_step_has_no_previous_pair():
    g = Gate(SurvivalConfig(gate="threshold", threshold=0.1, gate_on="previous"), 2, 1)
    fired, d = g.decide(0.9, 0.9, ready=True)
    assert not fired and np.isnan(d)
    np.testing.assert_array_equal(g.previous()[0], np.zeros(2))
    g.remember(np.ones(2, np.float32), np.full(1, 0.5, np.float32))
    assert g.decide(0.9, 0.0, ready=True) == (True, 0.9)
    np.testing.assert_array_equal(g.previous()[1], [0.5])
    g.reset()
    assert not g.decide(0.9, 0.9, ready=True)[0]
    # rating the proposal needs no previous pair
    p = Gate(SurvivalConfig(gate="threshold", threshold=0.1, gate_on="proposed"), 2, 1)
    assert p.decide(0.0, 0.9, ready=True) == (True, 0.9)


def test_gate_closed_until_ready():
    g = Gate(SurvivalConfig(gate="threshold", threshold=0.1, gate_on="proposed"), 2, 1)
    assert g.decide(0.0, 0.99, ready=False) == (False, 0.99)


def test_brake_keeps_steering_cuts_throttle_presses_brake():
    a = jnp.array([0.4, 0.8, -1.0])  # steer, accel, brake (normalised)
    out = np.asarray(avoid.brake_action(a, throttle_dims=(1,), brake_dims=(2,), brake_value=0.5))
    np.testing.assert_allclose(out, [0.4, -1.0, 0.0])
    two_d = np.asarray(avoid.brake_action(jnp.array([-0.2, 0.7]), (1,), (), 0.0))
    np.testing.assert_allclose(two_d, [-0.2, -1.0])


def test_min_danger_picks_lowest_candidate():
    # D is the distance to a safe action (0.5, -0.5): the negation of (-0.5, 0.5) is exactly it.
    safe = jnp.array([0.5, -0.5])

    def predict(obs, acts):
        return jnp.sum((acts - safe) ** 2, -1)

    a = jnp.array([-0.5, 0.5])
    out = avoid.min_danger(predict, jnp.zeros(3), a, jax.random.PRNGKey(0), k=8, sigma=0.3)
    np.testing.assert_allclose(np.asarray(out), [0.5, -0.5])
    # with a danger that is lowest at the proposal itself, the proposal is kept
    out = avoid.min_danger(
        lambda o, c: jnp.sum((c - a) ** 2, -1),
        jnp.zeros(3),
        a,
        jax.random.PRNGKey(1),
        k=8,
        sigma=0.3,
    )
    np.testing.assert_allclose(np.asarray(out), np.asarray(a))
