"""``PausingPendulum-v0``: InvertedPendulum-v5 (40 steps) whose ``pause_at``-th reset sleeps
until the Unix time in ``$SORL_TEST_PAUSE_UNTIL`` (when set), so that a time budget runs out
while a run is in flight, mid-run, whatever the worker's start-up took; or, with
``$SORL_TEST_PAUSE_FILE`` naming a file that exists, writes ``FILE.at`` ("NODE PID":
``$SORL_TEST_NODE``, which Ray node pauses, and the pausing process) atomically and sleeps
until the file is gone. Made with
``gym.make("tests.experiments.pauseenv:PausingPendulum-v0")``."""

from __future__ import annotations

import os
import time
from typing import Any

import gymnasium as gym

ENV_VAR = "SORL_TEST_PAUSE_UNTIL"
FILE_VAR = "SORL_TEST_PAUSE_FILE"


class PausingPendulum(gym.Wrapper):
    def __init__(self, pause_at: int = 3):
        super().__init__(gym.make("InvertedPendulum-v5"))
        self.pause_at, self.resets = pause_at, 0

    def reset(self, **kw: Any) -> Any:
        self.resets += 1
        until = float(os.environ.get(ENV_VAR) or 0)
        if self.resets == self.pause_at and until > time.time():
            time.sleep(until - time.time())
        hold = os.environ.get(FILE_VAR)
        if self.resets == self.pause_at and hold and os.path.exists(hold):
            with open(hold + ".at.tmp", "w") as f:
                f.write(f"{os.environ.get('SORL_TEST_NODE', '')} {os.getpid()}")
            os.replace(hold + ".at.tmp", hold + ".at")
            while os.path.exists(hold):
                time.sleep(0.05)
        return self.env.reset(**kw)


if "PausingPendulum-v0" not in gym.registry:
    gym.register("PausingPendulum-v0", entry_point=PausingPendulum, max_episode_steps=40)
