"""Danger labels f_d(i, n) for the pairs of an episode that terminated early at step n.

Proposition 2 of the paper: the danger starts near 0, rises, and reaches 1 at termination. For an
episode of n steps the labelled pairs are (s_i, a_i), i = 0 .. n-1.
"""

from __future__ import annotations

from collections.abc import Callable

import numpy as np

from sorl.errors import ConfigError

LabelFn = Callable[[np.ndarray, int], np.ndarray]


def gaussian(i: np.ndarray, n: int) -> np.ndarray:
    """The paper's label exp(-(n - i)^2 / (2 min(20, n/5)^2)) (section 6)."""
    sigma = min(20.0, n / 5.0)
    i = np.asarray(i, np.float64)
    return np.exp(-((n - i) ** 2) / (2.0 * sigma**2))


def step(i: np.ndarray, n: int) -> np.ndarray:
    """u(i - 4n/5): the final fifth of the pairs are dangerous (section 6.2), u(0) = 1."""
    i = np.asarray(i, np.float64)
    return (i >= 0.8 * n).astype(np.float64)


def ramp(i: np.ndarray, n: int) -> np.ndarray:
    """(i - 4n/5) / (n/5) u(i - 4n/5): rises linearly from 0 to 1 over the final fifth."""
    i = np.asarray(i, np.float64)
    return np.where(i >= 0.8 * n, (i - 0.8 * n) / (n / 5.0), 0.0)


LABELS: dict[str, LabelFn] = {"gaussian": gaussian, "step": step, "ramp": ramp}


def get(label: str | LabelFn) -> LabelFn:
    """The label function for a name, or a user callable f(i, n) unchanged."""
    if callable(label):
        return label
    try:
        return LABELS[label]
    except KeyError:
        raise ConfigError(
            f"unknown label {label!r}; choose one of {', '.join(LABELS)} or pass a callable f(i, n)"
        ) from None


def episode_labels(fn: LabelFn, n: int) -> np.ndarray:
    """Labels of the n pairs of an early-terminated episode, clipped to [0, 1]."""
    if n <= 0:
        return np.zeros((0,), np.float32)
    y = np.asarray(fn(np.arange(n), n), np.float64)
    if y.shape != (n,) or not np.all(np.isfinite(y)):
        raise ConfigError("a label function must return n finite values for i = 0..n-1")
    return np.clip(y, 0.0, 1.0).astype(np.float32)
