"""The replay buffer's checkpoint form: next observations that repeat the next slot's
observation are written once, and a buffer loads back bit for bit (young, full and wrapped, and
from a checkpoint written before that form)."""

from __future__ import annotations

import pickle

import numpy as np
import pytest

from sorl.replay import ReplayBuffer


def _fill(buf: ReplayBuffer, steps: int, seed: int = 0) -> None:
    """Episodes of 1-12 steps; within one, each next observation is the next step's."""
    rng = np.random.default_rng(seed)
    obs = rng.normal(size=buf.obs.shape[1]).astype(np.float32)
    left = 0
    for _ in range(steps):
        if left == 0:
            left = int(rng.integers(1, 13))
            obs = rng.normal(size=buf.obs.shape[1]).astype(np.float32)  # a reset
        nxt = rng.normal(size=buf.obs.shape[1]).astype(np.float32)
        left -= 1
        buf.add(obs, rng.normal(size=buf.act.shape[1]).astype(np.float32), float(rng.normal()),
                nxt, left == 0 and bool(rng.integers(2)))
        obs = nxt


def _same(a: ReplayBuffer, b: ReplayBuffer) -> None:
    assert (a.ptr, a.size) == (b.ptr, b.size)
    for k in ("obs", "act", "rew", "next_obs", "done"):
        x, y = getattr(a, k)[: a.size], getattr(b, k)[: b.size]
        assert x.tobytes() == y.tobytes(), k


@pytest.mark.parametrize("steps", [0, 1, 37, 64, 65, 200, 1000])
def test_round_trip_is_bit_exact(steps: int) -> None:
    buf = ReplayBuffer(64, 5, 3)
    _fill(buf, steps)
    buf.next_obs[3, 2] = np.float32(-0.0)  # -0.0 == 0.0, but not the same bits: kept apart
    buf.obs[4, 2] = np.float32(0.0)
    d = pickle.loads(pickle.dumps(buf.state_dict()))
    assert "next_obs" not in d
    back = ReplayBuffer(64, 5, 3)
    back.load_state_dict(d)
    _same(buf, back)
    if steps >= 200:  # most next observations are the next slot's: a fraction is written
        assert len(d["next_obs_rest"]) < buf.size / 3


def test_a_checkpoint_of_the_earlier_form_loads() -> None:
    buf = ReplayBuffer(64, 5, 3)
    _fill(buf, 100)
    n = buf.size
    old = {"obs": buf.obs[:n].copy(), "act": buf.act[:n].copy(), "rew": buf.rew[:n].copy(),
           "next_obs": buf.next_obs[:n].copy(), "done": buf.done[:n].copy(), "ptr": buf.ptr,
           "size": n}
    back = ReplayBuffer(64, 5, 3)
    back.load_state_dict(old)
    _same(buf, back)


@pytest.mark.parametrize(("start", "n"), [(0, 3), (5, 4), (2, 7), (0, 19)])
def test_extend_is_add_row_by_row_as_the_ring_wraps(start: int, n: int) -> None:
    rng = np.random.default_rng(start + n)
    a, b = ReplayBuffer(7, 2, 1), ReplayBuffer(7, 2, 1)
    for buf in (a, b):  # the same history before the extend
        for i in range(start):
            buf.add(np.full(2, -i, np.float32), np.zeros(1), 0.0, np.zeros(2), False)
    rows = (rng.normal(size=(n, 2)).astype(np.float32), rng.normal(size=(n, 1)).astype(np.float32),
            rng.normal(size=n).astype(np.float32), rng.normal(size=(n, 2)).astype(np.float32),
            rng.random(n) < 0.3)  # fmt: skip
    for i in range(n):
        a.add(rows[0][i], rows[1][i], float(rows[2][i]), rows[3][i], bool(rows[4][i]))
    b.extend(*rows)
    assert (a.ptr, a.size) == (b.ptr, b.size)
    for f in ("obs", "act", "rew", "next_obs", "done"):
        np.testing.assert_array_equal(getattr(a, f), getattr(b, f))
