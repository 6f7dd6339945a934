"""What every base algorithm provides: pure functions of (state, batch, key), and a config
class that owns its settings, its exploration noise and its checks, registered by name."""

from __future__ import annotations

from collections.abc import Callable
from dataclasses import dataclass
from typing import Any, ClassVar, Protocol, TypeVar

import jax
import numpy as np

from sorl.errors import ConfigError

Batch = dict[str, jax.Array]
Metrics = dict[str, jax.Array]


@dataclass(frozen=True)
class Algorithm:
    """A base RL algorithm in normalised action space [-1, 1]^k.

    ``init(key) -> state``; ``act(state.actor, obs, key) -> action`` (exploring),
    ``policy(state.actor, obs) -> action`` (deterministic): acting takes only the actor's
    parameters, so a compiled call does not flatten the whole training state;
    ``update(state, batch, key) -> (state, metrics)``. All are pure and jit-compatible.
    """

    name: str
    init: Callable[[jax.Array], Any]
    act: Callable[[Any, jax.Array, jax.Array], jax.Array]
    policy: Callable[[Any, jax.Array], jax.Array]
    update: Callable[[Any, Batch, jax.Array], tuple[Any, Metrics]]
    batch_size: int
    buffer_size: int


class Noise(Protocol):
    """Host-side exploration noise (``sorl.noise``): one draw per step, reset per episode."""

    def reset(self) -> None: ...
    def sample(self, scale: float = 1.0) -> np.ndarray: ...
    def state_dict(self) -> dict[str, Any]: ...
    def load_state_dict(self, d: dict[str, Any]) -> None: ...


@dataclass
class OffPolicyConfig:
    """Settings every off-policy actor-critic here shares (defaults: TD3's and SAC's published
    ones; an algorithm redeclares a field to change its default)."""

    #: the algorithm's name, its config section and its ``--NAME.`` options (set by register)
    name: ClassVar[str] = ""

    actor_hidden: tuple[int, ...] = (256, 256)
    """Hidden layer sizes of the actor network."""
    critic_hidden: tuple[int, ...] = (256, 256)
    """Hidden layer sizes of each critic network."""
    actor_lr: float = 3e-4
    """Adam learning rate of the actor."""
    critic_lr: float = 3e-4
    """Adam learning rate of the critic(s)."""
    gamma: float = 0.99
    """Discount factor, in (0, 1]."""
    tau: float = 5e-3
    """Target-network update rate per gradient update (Polyak), in (0, 1]."""
    batch_size: int = 256
    """Transitions per gradient update."""
    buffer_size: int = 1_000_000
    """Replay buffer capacity, in transitions."""

    def build(self, obs_dim: int, act_dim: int) -> Algorithm:
        """The algorithm's pure functions for these sizes."""
        raise NotImplementedError

    def make_noise(self, act_dim: int, low: np.ndarray, high: np.ndarray,
              rng: np.random.Generator) -> Noise | None:  # fmt: skip
        """The host's exploration noise, drawing from ``rng``; None where ``act`` samples its
        own (SAC)."""
        return None

    def noise_scale(self, steps: int) -> float:
        """The noise's scale after ``steps`` environment steps (1: no decay)."""
        return 1.0

    def stores_unclipped(self) -> bool:
        """Whether the replay stores the exploring action before its clip to the box."""
        return False

    def check(self) -> None:
        """Raise :class:`ConfigError` naming the fix for a value the types cannot refuse."""
        section = self.name
        for f, v in vars(self).items():
            if f.endswith("hidden"):
                if not v or any(h <= 0 for h in v):
                    raise ConfigError(f"{section}.{f} must be positive sizes, got {v}")
            elif f.endswith(("batch_size", "buffer_size")) and v <= 0:
                raise ConfigError(f"{section}.{f} must be > 0, got {v}")
            elif f.endswith("_lr") and not (v > 0 and np.isfinite(v)):
                raise ConfigError(f"{section}.{f} must be a positive number, got {v}")
            elif f in ("gamma", "tau") and not 0 < v <= 1:
                raise ConfigError(f"{section}.{f} must be in (0, 1], got {v}")

    def check_env(self, act_dim: int) -> None:
        """Raise :class:`ConfigError` for a setting that does not fit a ``act_dim``-d action."""


C = TypeVar("C", bound=type[OffPolicyConfig])

#: name -> config class, in registration order (the order of ``ALGORITHMS`` in sorl.algorithms)
REGISTRY: dict[str, type[OffPolicyConfig]] = {}


def register(name: str) -> Callable[[C], C]:
    """Class decorator: ``@register("ddpg")`` makes the config class the algorithm ``name``."""

    def deco(cls: C) -> C:
        if name in REGISTRY and REGISTRY[name] is not cls:
            raise ValueError(f"algorithm {name!r} is registered twice")
        cls.name = name
        REGISTRY[name] = cls
        return cls

    return deco
