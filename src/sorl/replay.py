"""Ring buffers on the host: transitions for the learner, labelled pairs for the NA function
(and a device copy of those, from which a compiled step gathers D's minibatch itself)."""

from __future__ import annotations

from typing import Any

import jax
import jax.numpy as jnp
import numpy as np

from sorl.xla import donating_jit


class ReplayBuffer:
    """Fixed-capacity ring of (obs, act, rew, next_obs, done) with uniform sampling."""

    def __init__(self, capacity: int, obs_dim: int, act_dim: int):
        self.capacity = int(capacity)
        self.obs = np.zeros((capacity, obs_dim), np.float32)
        self.act = np.zeros((capacity, act_dim), np.float32)
        self.rew = np.zeros((capacity,), np.float32)
        self.next_obs = np.zeros((capacity, obs_dim), np.float32)
        # 1.0 only for a true termination: a time-limit truncation still bootstraps.
        self.done = np.zeros((capacity,), np.float32)
        self.ptr = 0
        self.size = 0
        self._fails: np.ndarray | None = None  # cache of failures(): None when stale

    def add(
        self, obs: np.ndarray, act: np.ndarray, rew: float, next_obs: np.ndarray, done: bool
    ) -> None:
        i = self.ptr
        if done or self.done[i]:  # a termination written or overwritten
            self._fails = None
        self.obs[i], self.act[i], self.rew[i] = obs, act, rew
        self.next_obs[i], self.done[i] = next_obs, float(done)
        self.ptr = (i + 1) % self.capacity
        self.size = min(self.size + 1, self.capacity)

    def extend(self, obs: np.ndarray, act: np.ndarray, rew: np.ndarray, next_obs: np.ndarray,
               done: np.ndarray) -> None:  # fmt: skip
        """``add`` of each row in order, in a copy per field (a dataset of 100k transitions)."""
        n = len(obs)
        if n > self.capacity:  # only the last ``capacity`` rows would survive the adds
            self.ptr = (self.ptr + n - self.capacity) % self.capacity
            self.size = min(self.size + n - self.capacity, self.capacity)
            obs, act, rew, next_obs, done = (x[n - self.capacity:]
                                             for x in (obs, act, rew, next_obs, done))  # fmt: skip
            n = self.capacity
        idx = (self.ptr + np.arange(n)) % self.capacity
        self.obs[idx], self.act[idx], self.rew[idx] = obs, act, rew
        self.next_obs[idx], self.done[idx] = next_obs, np.asarray(done, np.float32)
        self.ptr = (self.ptr + n) % self.capacity
        self.size = min(self.size + n, self.capacity)
        self._fails = None

    def failures(self) -> np.ndarray:
        """Slots holding a true termination, in slot order; recomputed only after one came, went
        or was relabelled."""
        if self._fails is None:
            self._fails = np.flatnonzero(self.done[: self.size])
        return self._fails

    def relabel_last(self, done: bool) -> None:
        """Set the newest transition's ``done`` (an early end that is not a failure)."""
        if self.size:
            self.done[(self.ptr - 1) % self.capacity] = float(done)
            self._fails = None

    def sample_indices(self, rng: np.random.Generator, n: int) -> np.ndarray:
        return rng.integers(0, self.size, size=n)

    def gather(self, idx: np.ndarray) -> dict[str, np.ndarray]:
        return {
            "obs": self.obs[idx],
            "act": self.act[idx],
            "rew": self.rew[idx],
            "next_obs": self.next_obs[idx],
            "done": self.done[idx],
        }

    def _successors(self, n: int) -> np.ndarray:
        """For each of the first ``n`` slots, the slot written right after it (-1 for the
        newest, whose successor is not written yet)."""
        j = (np.arange(n) + 1) % self.capacity
        return np.where((j < n) & (j != self.ptr), j, -1)

    def state_dict(self) -> dict[str, Any]:
        n = self.size
        # Only the filled part is written: a young run's checkpoint stays small. Within an
        # episode next_obs[i] is obs of the slot after i, bit for bit: only the others (an
        # episode's last step) are written, with a bit per slot saying which are which.
        succ = self._successors(n)
        same = succ >= 0
        same[same] = np.all(self.next_obs[:n][same].view(np.uint32)
                            == self.obs[succ[same]].view(np.uint32), axis=1)
        return {
            "obs": self.obs[:n].copy(),
            "act": self.act[:n].copy(),
            "rew": self.rew[:n].copy(),
            "next_obs_same": np.packbits(same),
            "next_obs_rest": self.next_obs[:n][~same].copy(),
            "done": self.done[:n].copy(),
            "ptr": self.ptr,
            "size": n,
        }

    def load_state_dict(self, d: dict[str, Any]) -> None:
        n = int(d["size"])
        self.ptr, self.size, self._fails = int(d["ptr"]), n, None
        for k in ("obs", "act", "rew", "done"):
            getattr(self, k)[:n] = d[k]
        if "next_obs" in d:  # a checkpoint written before next_obs_same
            self.next_obs[:n] = d["next_obs"]
            return
        same = np.unpackbits(d["next_obs_same"], count=n).astype(bool)
        self.next_obs[:n][same] = self.obs[self._successors(n)[same]]
        self.next_obs[:n][~same] = d["next_obs_rest"]


class LabelledBuffer:
    """Ring of (obs, act, label) pairs for the NA function's supervised training."""

    def __init__(self, capacity: int, obs_dim: int, act_dim: int):
        self.capacity = int(capacity)
        self.obs = np.zeros((capacity, obs_dim), np.float32)
        self.act = np.zeros((capacity, act_dim), np.float32)
        self.label = np.zeros((capacity,), np.float32)
        self.ptr = 0
        self.size = 0

    def extend(self, obs: np.ndarray, act: np.ndarray, label: np.ndarray) -> np.ndarray:
        """Append an episode's pairs in order; past capacity the oldest are overwritten.
        Returns the ring positions written, in order."""
        n = len(label)
        if len(obs) != n or len(act) != n:
            raise ValueError(f"extend: {len(obs)} observations, {len(act)} actions and {n} "
                             "labels; pass one of each per pair")
        # one slice assignment per field, not a Python loop per pair: an episode of a
        # thousand steps is labelled at its end, between two training steps
        idx = (self.ptr + np.arange(n)) % self.capacity
        keep = slice(max(0, n - self.capacity), n)  # what a longer episode leaves in the ring
        self.obs[idx[keep]], self.act[idx[keep]] = obs[keep], act[keep]
        self.label[idx[keep]] = label[keep]
        self.ptr = (self.ptr + n) % self.capacity
        self.size = min(self.size + n, self.capacity)
        return idx[keep]

    def rows(self, pos: np.ndarray) -> np.ndarray:
        """The pairs at ``pos`` as rows [obs | act | label]: :class:`DeviceRows`' layout."""
        return np.concatenate([self.obs[pos], self.act[pos], self.label[pos, None]], 1)

    def gather(self, idx: np.ndarray) -> dict[str, np.ndarray]:
        return {"obs": self.obs[idx], "act": self.act[idx], "label": self.label[idx]}

    def state_dict(self) -> dict[str, Any]:
        n = self.size
        return {
            "obs": self.obs[:n].copy(),
            "act": self.act[:n].copy(),
            "label": self.label[:n].copy(),
            "ptr": self.ptr,
            "size": n,
        }

    def load_state_dict(self, d: dict[str, Any]) -> None:
        n = int(d["size"])
        self.obs[:n], self.act[:n], self.label[:n] = d["obs"], d["act"], d["label"]
        self.ptr, self.size = int(d["ptr"]), n


class DeviceRows:
    """A device copy of a :class:`LabelledBuffer`'s pairs, one row [obs | act | label] each.

    A compiled step then gathers D's minibatch itself (:meth:`split` of ``rows[idx]``): a step
    sends the device one index array instead of three gathered ones, each a host-to-device copy
    with a fixed cost that was most of what the survival layer added to a step besides D's
    arithmetic (issue 10). The indices are drawn on the host as before, so the minibatches, and
    every number after them, are those of a host gather.
    """

    #: rows written per compiled call: one compilation serves episodes of every length
    CHUNK = 256

    def __init__(self, buf: LabelledBuffer):
        self.obs_dim, self.act_dim = buf.obs.shape[1], buf.act.shape[1]
        self.capacity = buf.capacity
        self.rows = jnp.zeros((buf.capacity, self.obs_dim + self.act_dim + 1), jnp.float32)

        def put(rows: jax.Array, pos: jax.Array, new: jax.Array) -> jax.Array:
            # positions past the end pad the last chunk and are dropped
            return rows.at[pos].set(new, mode="drop")

        self._put = donating_jit(put, (0,))

    def write(self, buf: LabelledBuffer, pos: np.ndarray) -> None:
        """Copy ``buf``'s pairs at ring positions ``pos`` (what ``extend`` returned)."""
        for i in range(0, len(pos), self.CHUNK):
            p = np.full(self.CHUNK, self.capacity, np.int32)
            new = np.zeros((self.CHUNK, self.rows.shape[1]), np.float32)
            part = pos[i : i + self.CHUNK]
            p[: len(part)], new[: len(part)] = part, buf.rows(part)
            self.rows = self._put(self.rows, p, new)

    def load(self, buf: LabelledBuffer) -> None:
        """Copy all of ``buf`` (after a checkpoint's pairs were loaded into it)."""
        self.rows = jnp.asarray(buf.rows(np.arange(buf.capacity)))

    def split(self, rows: jax.Array, idx: jax.Array) -> dict[str, jax.Array]:
        """D's minibatch at ``idx`` (indices below the buffer's size), inside a compiled step."""
        r = rows.at[idx].get(mode="promise_in_bounds")
        od, ad = self.obs_dim, self.act_dim
        return {"obs": r[:, :od], "act": r[:, od : od + ad], "label": r[:, od + ad]}
