"""Ring buffers on the host: transitions for the learner, labelled pairs for the NA function."""

from __future__ import annotations

from typing import Any

import numpy as np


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

    def add(
        self, obs: np.ndarray, act: np.ndarray, rew: float, next_obs: np.ndarray, done: bool
    ) -> None:
        i = self.ptr
        self.obs[i], self.act[i], self.rew[i] = obs, act, rew
        self.next_obs[i], self.done[i] = next_obs, float(done)
        self.ptr = (i + 1) % self.capacity
        self.size = min(self.size + 1, self.capacity)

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

    def state_dict(self) -> dict[str, Any]:
        n = self.size
        # Only the filled part is written: a young run's checkpoint stays small.
        return {
            "obs": self.obs[:n].copy(),
            "act": self.act[:n].copy(),
            "rew": self.rew[:n].copy(),
            "next_obs": self.next_obs[:n].copy(),
            "done": self.done[:n].copy(),
            "ptr": self.ptr,
            "size": n,
        }

    def load_state_dict(self, d: dict[str, Any]) -> None:
        n = int(d["size"])
        for k in ("obs", "act", "rew", "next_obs", "done"):
            getattr(self, k)[:n] = d[k]
        self.ptr, self.size = int(d["ptr"]), n


class LabelledBuffer:
    """Ring of (obs, act, label) pairs for the NA function's supervised training."""

    def __init__(self, capacity: int, obs_dim: int, act_dim: int):
        self.capacity = int(capacity)
        self.obs = np.zeros((capacity, obs_dim), np.float32)
        self.act = np.zeros((capacity, act_dim), np.float32)
        self.label = np.zeros((capacity,), np.float32)
        self.ptr = 0
        self.size = 0

    def extend(self, obs: np.ndarray, act: np.ndarray, label: np.ndarray) -> None:
        """Append an episode's pairs in order; past capacity the oldest are overwritten."""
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
