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


def test_failures_follow_every_write_that_adds_removes_or_relabels_one() -> None:
    """The cached failure slots equal a fresh scan after adds (wrapping over old failures), an
    extend, a relabel of the newest transition and a checkpoint load."""
    buf = ReplayBuffer(16, 2, 1)

    def scan() -> list[int]:
        return np.flatnonzero(buf.done[: buf.size]).tolist()

    rng = np.random.default_rng(3)
    for _ in range(5):  # 5 x 13 adds wrap the 16-slot ring several times
        for _ in range(13):
            buf.add(np.zeros(2), np.zeros(1), 0.0, np.zeros(2), bool(rng.random() < 0.3))
            assert buf.failures().tolist() == scan()
    buf.extend(np.zeros((5, 2)), np.zeros((5, 1)), np.zeros(5), np.zeros((5, 2)),
               np.array([1, 0, 0, 1, 1], bool))  # fmt: skip
    assert buf.failures().tolist() == scan()
    assert buf.done[(buf.ptr - 1) % 16] == 1
    buf.relabel_last(False)
    assert buf.done[(buf.ptr - 1) % 16] == 0 and buf.failures().tolist() == scan()
    back = ReplayBuffer(16, 2, 1)
    back.failures()  # an empty cache that the load must drop
    back.load_state_dict(buf.state_dict())
    assert back.failures().tolist() == scan()
