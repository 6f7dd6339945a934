import math

import numpy as np
import pytest

from sorl.errors import ConfigError
from sorl.survival import labels


def test_gaussian_exact_values():
    n = 200  # sigma = min(20, 40) = 20
    f = labels.gaussian
    assert f(np.array(n), n) == pytest.approx(1.0)
    assert f(np.array(n - 1), n) == pytest.approx(math.exp(-1 / 800))
    assert f(np.array(0), n) == pytest.approx(math.exp(-(200**2) / 800))
    n = 50  # sigma = n/5 = 10
    assert f(np.array(40), n) == pytest.approx(math.exp(-100 / 200))


def test_step_boundary():
    n = 100
    y = labels.step(np.arange(n + 1), n)
    assert y[79] == 0.0 and y[80] == 1.0 and y[0] == 0.0 and y[n - 1] == 1.0 and y[n] == 1.0


def test_ramp_boundary_and_end():
    n = 100
    y = labels.ramp(np.arange(n + 1), n)
    assert y[0] == 0.0 and y[79] == 0.0 and y[80] == 0.0
    assert y[90] == pytest.approx(0.5)
    assert y[n - 1] == pytest.approx(0.95)
    assert y[n] == pytest.approx(1.0)


def test_labels_rise_towards_termination():
    for name in ("gaussian", "step", "ramp"):
        y = labels.episode_labels(labels.get(name), 60)
        assert y.shape == (60,)
        assert np.all(np.diff(y) >= 0), name
        assert y[0] < 0.05 and y[-1] > 0.9, name


def test_user_callable_and_unknown_name():
    fn = labels.get(lambda i, n: np.where(i == n - 1, 1.0, 0.0))
    y = labels.episode_labels(fn, 5)
    assert list(y) == [0, 0, 0, 0, 1]
    with pytest.raises(ConfigError, match="unknown label 'bogus'"):
        labels.get("bogus")


def test_label_fn_with_wrong_shape_is_rejected():
    with pytest.raises(ConfigError):
        labels.episode_labels(lambda i, n: np.zeros(3), 5)
