import jax
import numpy as np
import pytest

from sorl.config import SurvivalConfig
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
