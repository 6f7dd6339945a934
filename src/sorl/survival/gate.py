"""When the agent counts as "in danger" (section 4, learning process steps 3-4).

- ``paper``: d > r, the danger of the previous state-action above the previous reward. d is in
  [0, 1] and the reward is not: with r = v_x cos θ in km/h this fires only when the car is slow or
  badly oriented. It is the default for the reproduction.
- ``threshold``: d > D_threshold.
- ``both``: d > r and d > D_threshold (the paper's two conditions together).
"""

from __future__ import annotations

from typing import Any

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
