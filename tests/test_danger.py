import jax
import numpy as np
import pytest

from sorl.config import SurvivalConfig
from sorl.nets import Danger
from sorl.survival import danger


@pytest.mark.parametrize("loss", ["mse", "bce"])
def test_danger_fits_synthetic_labels(loss):
    """D learns a smooth danger map: MSE below 0.01 on held-out pairs."""
    rng = np.random.default_rng(0)

    def target(o, a):
        # dangerous near the edge |o0| -> 1, more so when the action pushes outwards
        return 1 / (1 + np.exp(-8 * (np.abs(o[:, 0]) + 0.3 * o[:, 0] * a[:, 0] - 0.6)))

    obs = rng.uniform(-1, 1, (4096, 4)).astype(np.float32)
    act = rng.uniform(-1, 1, (4096, 1)).astype(np.float32)
    y = target(obs, act).astype(np.float32)
    m = danger.make(SurvivalConfig(hidden=(64, 64), lr=3e-3, loss=loss), 4, 1)
    st = m.init(jax.random.PRNGKey(0))
    upd = jax.jit(m.update)
    for _ in range(3000):
        i = rng.integers(0, 4096, 128)
        st, _ = upd(st, {"obs": obs[i], "act": act[i], "label": y[i]})
    to = rng.uniform(-1, 1, (1000, 4)).astype(np.float32)
    ta = rng.uniform(-1, 1, (1000, 1)).astype(np.float32)
    pred = np.asarray(m.predict(st.params, to, ta))
    assert pred.min() >= 0 and pred.max() <= 1
    assert np.mean((pred - target(to, ta)) ** 2) < 0.01


def _per_leaf(m: danger.DangerModel, st: danger.DangerState) -> danger.DangerState:
    """``st`` in the layout checkpoints had before D was flat: each layer's arrays apart."""
    adam, rest = st.opt[0], st.opt[1:]
    return danger.DangerState(
        m.unflatten(st.params),
        (adam._replace(mu=m.unflatten(adam.mu), nu=m.unflatten(adam.nu)), *rest),
    )


def test_flat_update_is_the_per_leaf_adam_update():
    """D's flat update is optax's Adam on the network's own parameter tree: the same initial
    network, and from the same state the same update to float32 rounding. (Not a whole
    trajectory: rounding apart, a ReLU input near 0 flips, and the runs part.)"""
    import optax

    cfg = SurvivalConfig(hidden=(64, 64), lr=1e-3)
    m = danger.make(cfg, 29, 3)
    st = m.init(jax.random.PRNGKey(1))
    assert set(m.unflatten(st.params)["params"]) == {"Dense_0", "Dense_1", "Dense_2"}
    tx = optax.adam(cfg.lr)
    net = Danger(cfg.hidden)

    def ref_step(p, opt, b):
        def loss_fn(q):
            return jax.numpy.mean((jax.nn.sigmoid(net.apply(q, b["obs"], b["act"]))
                                   - b["label"]) ** 2)

        loss, g = jax.value_and_grad(loss_fn)(p)
        u, opt = tx.update(g, opt, p)
        return optax.apply_updates(p, u), opt, loss

    upd, ref_upd = jax.jit(m.update), jax.jit(ref_step)
    rng = np.random.default_rng(0)
    for i in range(60):
        b = {"obs": rng.standard_normal((64, 29)).astype(np.float32),
             "act": rng.uniform(-1, 1, (64, 3)).astype(np.float32),
             "label": rng.uniform(0, 1, 64).astype(np.float32)}
        old = _per_leaf(m, st)
        new, loss = upd(st, b)
        ref, ref_opt, ref_loss = ref_upd(old.params, old.opt, b)
        want = _per_leaf(m, new)
        for x, y in zip(jax.tree.leaves((ref, ref_opt)), jax.tree.leaves(want), strict=True):
            np.testing.assert_allclose(np.asarray(x), np.asarray(y), rtol=1e-5, atol=1e-7,
                                       err_msg=f"update {i}")
        np.testing.assert_allclose(float(loss), float(ref_loss), rtol=1e-6)
        st = new


def test_checkpoint_of_the_per_leaf_layout_restores():
    """A D state saved before D was flat resumes as the same numbers; a size mismatch is a
    one-line CheckpointError."""
    from sorl.errors import CheckpointError

    m = danger.make(SurvivalConfig(), 29, 3)
    st = m.init(jax.random.PRNGKey(2))
    st, _ = jax.jit(m.update)(st, {"obs": np.ones((64, 29), np.float32),
                                   "act": np.zeros((64, 3), np.float32),
                                   "label": np.full(64, 0.5, np.float32)})
    old = jax.device_get(_per_leaf(m, st))
    back = danger.restore(old, st)
    for x, y in zip(jax.tree.leaves(back), jax.tree.leaves(st), strict=True):
        np.testing.assert_array_equal(np.asarray(x), np.asarray(y))
    other = danger.make(SurvivalConfig(hidden=(32, 32)), 29, 3).init(jax.random.PRNGKey(0))
    for saved in (old, jax.device_get(st)):  # either layout, into a D of other sizes
        with pytest.raises(CheckpointError, match=r"survival\.hidden"):
            danger.restore(saved, other)
