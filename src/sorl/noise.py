"""Exploration noise on the host, with state that checkpoints restore exactly."""

from __future__ import annotations

from typing import Any

import numpy as np


class OrnsteinUhlenbeck:
    """x ← x + θ(μ − x) + σ N(0, 1), per action dimension (dt = 1, as in DDPG for TORCS)."""

    def __init__(self, dim: int, theta: Any, mu: Any, sigma: Any, rng: np.random.Generator):
        self.theta = np.broadcast_to(np.asarray(theta, np.float64), (dim,)).copy()
        self.mu = np.broadcast_to(np.asarray(mu, np.float64), (dim,)).copy()
        self.sigma = np.broadcast_to(np.asarray(sigma, np.float64), (dim,)).copy()
        self.rng = rng
        self.x = self.mu.copy()

    def reset(self) -> None:
        self.x = self.mu.copy()

    def sample(self, scale: float = 1.0) -> np.ndarray:
        self.x = (
            self.x
            + self.theta * (self.mu - self.x)
            + self.sigma * self.rng.standard_normal(self.x.shape)
        )
        return (scale * self.x).astype(np.float32)

    def state_dict(self) -> dict[str, Any]:
        return {"x": self.x.copy()}

    def load_state_dict(self, d: dict[str, Any]) -> None:
        self.x = np.asarray(d["x"], np.float64).copy()


class Gaussian:
    """Independent N(0, σ²) per dimension."""

    def __init__(self, dim: int, sigma: Any, rng: np.random.Generator):
        self.sigma = np.broadcast_to(np.asarray(sigma, np.float64), (dim,)).copy()
        self.rng = rng

    def reset(self) -> None:
        pass

    def sample(self, scale: float = 1.0) -> np.ndarray:
        return (scale * self.sigma * self.rng.standard_normal(self.sigma.shape)).astype(np.float32)

    def state_dict(self) -> dict[str, Any]:
        return {}

    def load_state_dict(self, d: dict[str, Any]) -> None:
        pass
