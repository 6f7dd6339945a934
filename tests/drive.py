"""Drive an agent through hand-sized episodes on a real environment, for tests of the layer."""

from __future__ import annotations

from typing import Any

import numpy as np


def short_episode(agent: Any, env: Any, steps: int) -> None:
    """``steps`` explored steps from ``env.reset(seed=0)``, the last one observed as a
    termination (whatever the environment said); ``end_episode`` is left to the caller."""
    obs, _ = env.reset(seed=0)
    agent.begin_episode()
    for t in range(steps):
        act = agent.explore(obs)
        nxt, r, _, _, _ = env.step(agent.to_env(act.action))
        agent.observe(obs, act, float(r), np.asarray(nxt, np.float32), t == steps - 1, False)
        obs = np.asarray(nxt, np.float32)
