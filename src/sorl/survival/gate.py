"""When the agent counts as "in danger" (section 4, learning process steps 3-4).

- ``paper``: d > r, the danger of the previous state-action above the previous reward. d is in
  [0, 1] and the reward is not: with r = v_x cos θ in km/h this fires only when the car is slow or
  badly oriented. It is the default for the reproduction; ``gate_reward`` = ``scaled`` or
  ``tanh`` compares d with the reward in comparable units instead (a departure, docs/survival.md).
- ``threshold``: d > D_threshold.
- ``both``: d > r and d > D_threshold (the paper's two conditions together).

:class:`Gate` owns what the rule needs from the previous step (s_{t-1}, a_{t-1}, r_{t-1}) and the
decision; the agent computes the D values (on the device, with its action) and asks it.
"""

from __future__ import annotations

import math
from typing import Any

import numpy as np

from sorl.config import SurvivalConfig

RULES = ("paper", "threshold", "both")


def in_danger(rule: str, d: Any, reward: Any, threshold: float) -> Any:
    """Truth value of the gate for danger ``d`` and previous reward ``reward``: a bool for
    floats, an elementwise array for NumPy or JAX arrays."""
    # Plain operators, no jnp.asarray: on the host's per-step floats a JAX dispatch would cost
    # more than the rest of the survival layer's step.
    above_reward = d > reward
    above_threshold = d > threshold
    if rule == "paper":
        return above_reward
    if rule == "threshold":
        return above_threshold
    if rule == "both":
        return above_reward & above_threshold
    raise ValueError(f"unknown gate rule {rule!r}; choose one of {', '.join(RULES)}")


def gate_reward(r: float, how: str, scale: float) -> float:
    """The previous reward in the units the gate compares with d (``gate_reward``)."""
    if how == "raw":
        return r
    if how == "scaled":
        return r / scale
    if how == "tanh":
        return math.tanh(r / scale)
    raise ValueError(f"unknown gate_reward {how!r}; choose raw, scaled or tanh")


class Gate:
    """The gate's memory of the previous step and its decision, for one stream of episodes.

    Training and each evaluation use a gate of their own, so that an evaluation never changes what
    the training gate remembers.
    """

    def __init__(self, cfg: SurvivalConfig, obs_dim: int, act_dim: int):
        self.cfg = cfg
        self._zero_obs = np.zeros(obs_dim, np.float32)
        self._zero_act = np.zeros(act_dim, np.float32)
        self.reset()

    def reset(self) -> None:
        """A new episode: no previous pair, previous reward 0."""
        self.obs: np.ndarray | None = None
        self.act: np.ndarray | None = None
        self.prev_reward = 0.0

    def previous(self) -> tuple[np.ndarray, np.ndarray]:
        """(s_{t-1}, a_{t-1}) to rate; zeros on the first step (the rating is then unused)."""
        if self.obs is None or self.act is None:
            return self._zero_obs, self._zero_act
        return self.obs, self.act

    def decide(self, d_prev: float, d_prop: float, ready: bool) -> tuple[bool, float]:
        """(fired, d): whether the agent is in danger, and the danger the rule read (NaN on the
        first step of an episode with ``gate_on = "previous"``, where there is no previous pair).
        ``ready``: D has seen ``min_terminations`` labelled early terminations."""
        sc = self.cfg
        if sc.gate_on == "previous":
            if self.obs is None:
                return False, float("nan")
            d = d_prev
        else:
            d = d_prop
        if not ready:
            return False, d
        r = gate_reward(self.prev_reward, sc.gate_reward, sc.gate_reward_scale)
        return bool(in_danger(sc.gate, d, r, sc.threshold)), d

    def remember(self, obs: np.ndarray, proposed: np.ndarray) -> None:
        """This step's state and proposed action: the next step's (s_{t-1}, a_{t-1})."""
        self.obs, self.act = obs, proposed

    def reward(self, r: float) -> None:
        """This step's reward: the next step's r(s_{t-1}, a_{t-1})."""
        self.prev_reward = float(r)
