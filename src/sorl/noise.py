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


class Lineage(Gaussian):
    """The exploration of the DDPG-Keras-Torcs code the paper's setting comes from.

    Not an Ornstein-Uhlenbeck process: each step it adds ``θ (μ − a) + σ N(0, 1)`` computed from
    the *current action* a, scaled by ε (decayed by the agent). At ε = 1 and θ = 1 the executed
    value is μ ± σ whatever the policy says. ``theta``, ``mu``, ``sigma`` are given in the
    environment's action units, as the lineage writes them, and converted here to the normalised
    box [-1, 1]^k that the agent acts in (the map is affine, so the formula keeps its shape).
    The mean reversion needs the policy's action, so the agent applies ``pull`` to it on the
    device; ``sample`` is only the additive part ε σ N(0, 1).
    """

    def __init__(
        self,
        dim: int,
        theta: Any,
        mu: Any,
        sigma: Any,
        low: np.ndarray,
        high: np.ndarray,
        rng: np.random.Generator,
    ):
        half = (np.asarray(high, np.float64) - np.asarray(low, np.float64)) / 2.0
        super().__init__(dim, np.broadcast_to(np.asarray(sigma, np.float64), (dim,)) / half, rng)
        self.theta = np.broadcast_to(np.asarray(theta, np.float64), (dim,)).copy()
        mu_env = np.broadcast_to(np.asarray(mu, np.float64), (dim,))
        self.mu = ((mu_env - np.asarray(low, np.float64)) / half - 1.0).astype(np.float32)

    def pull(self, scale: float = 1.0) -> np.ndarray:
        """ε θ: the weight of the pull of the action towards μ."""
        return (scale * self.theta).astype(np.float32)
