"""``CrashyPendulum-v0``: InvertedPendulum-v5 whose reset raises for the first ``crashes``
resets counted across processes in ``counter`` (a file), to test retry and failure handling.
Made with ``gym.make("tests.experiments.crashenv:CrashyPendulum-v0", ...)``."""

from __future__ import annotations

from pathlib import Path
from typing import Any

import gymnasium as gym


class CrashyPendulum(gym.Wrapper):
    def __init__(self, counter: str, crashes: int = 2):
        super().__init__(gym.make("InvertedPendulum-v5"))
        self.counter, self.crashes = Path(counter), crashes

    def reset(self, **kw: Any) -> Any:
        n = int(self.counter.read_text()) if self.counter.exists() else 0
        if n < self.crashes:
            self.counter.write_text(str(n + 1))
            raise RuntimeError(f"simulated crash {n + 1}")
        return self.env.reset(**kw)


if "CrashyPendulum-v0" not in gym.registry:
    gym.register("CrashyPendulum-v0", entry_point=CrashyPendulum, max_episode_steps=40)
