"""When the agent counts as "in danger" (section 4, learning process steps 3-4).

- ``paper``: d > r, the danger of the previous state-action above the previous reward. d is in
  [0, 1] and the reward is not: with r = v_x cos θ in km/h this fires only when the car is slow or
  badly oriented. It is the default for the reproduction.
- ``threshold``: d > D_threshold.
- ``both``: d > r and d > D_threshold (the paper's two conditions together).
"""

from __future__ import annotations

import jax.numpy as jnp

RULES = ("paper", "threshold", "both")


def in_danger(
    rule: str, d: jnp.ndarray | float, reward: jnp.ndarray | float, threshold: float
) -> jnp.ndarray:
    """Truth value of the gate for danger ``d`` and previous reward ``reward``."""
    above_reward = jnp.asarray(d) > jnp.asarray(reward)
    above_threshold = jnp.asarray(d) > threshold
    if rule == "paper":
        return above_reward
    if rule == "threshold":
        return above_threshold
    if rule == "both":
        return above_reward & above_threshold
    raise ValueError(f"unknown gate rule {rule!r}; choose one of {', '.join(RULES)}")
