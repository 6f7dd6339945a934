import jax
import jax.numpy as jnp
import numpy as np
import pytest

from sorl.survival import avoid
from sorl.survival.gate import in_danger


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


def test_negate_is_reflection_about_box_centre():
    low, high = np.array([-1.0, 0.0, 0.0]), np.array([1.0, 1.0, 1.0])
    a = np.array([0.3, 0.9, 0.1])
    np.testing.assert_allclose(avoid.reflect(a, low, high), [-0.3, 0.1, 0.9])
    # in normalised units the same reflection is negation
    norm = 2 * (a - low) / (high - low) - 1
    back = low + (avoid.negate(norm) + 1) / 2 * (high - low)
    np.testing.assert_allclose(back, avoid.reflect(a, low, high), atol=1e-7)


def test_brake_keeps_steering_cuts_throttle_presses_brake():
    a = jnp.array([0.4, 0.8, -1.0])  # steer, accel, brake (normalised)
    out = np.asarray(avoid.brake(a, throttle_dims=(1,), brake_dims=(2,), brake_value=0.5))
    np.testing.assert_allclose(out, [0.4, -1.0, 0.0])
    two_d = np.asarray(avoid.brake(jnp.array([-0.2, 0.7]), (1,), (), 0.0))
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
