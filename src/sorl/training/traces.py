"""Per-step traces of episodes (``traces/*.npz``): when the loop records one, and its format."""

from __future__ import annotations

import io
from collections.abc import Mapping
from pathlib import Path
from typing import Any

import numpy as np

from sorl.checkpoint import write_bytes_atomic
from sorl.training import records


class Trace:
    """Per-step record of one episode: reward, the agent's per-step facts (``columns``), and
    where the env reports them
    (TORCS's sensors), position, distance from the start line (``dist``) and raced
    (``raced``), speed (km/h), gear, damage and track position; the executed and the proposed
    action in the env's units (``action``, ``proposed``; for 3-d actions also by name:
    ``steer``, ``throttle``, ``brake`` and ``p_steer`` ...)."""

    ENV_FIELDS = ("x", "y", "dist", "raced", "speed", "gear", "damage", "track_pos")
    _SENSORS = ("x", "y", "distFromStart", "distRaced", "speedX", "gear", "damage", "trackPos")
    ACTION_NAMES = ("steer", "throttle", "brake")

    def __init__(self, columns: Mapping[str, float] | None = None) -> None:
        #: the agent's columns, each with its value at a step without it
        self.columns = dict(columns or {})
        self.fields = ("reward", *self.columns, *self.ENV_FIELDS)
        self.rows: list[tuple[float, ...]] = []
        self.actions: list[np.ndarray] = []
        self.proposed: list[np.ndarray] = []

    def add(self, r: float, g: dict[str, Any], info: dict[str, Any], executed: np.ndarray,
            proposed: np.ndarray) -> None:  # fmt: skip
        s = info.get("sensors") or {}
        self.rows.append((r, *(float(g.get(k, v)) for k, v in self.columns.items()),
                          *(float(s.get(k, np.nan)) for k in self._SENSORS)))  # fmt: skip
        self.actions.append(np.asarray(executed, np.float32))
        self.proposed.append(np.asarray(proposed, np.float32))

    def save(self, path: Path) -> None:
        arr = np.asarray(self.rows, np.float64).reshape(-1, len(self.fields))
        cols: dict[str, np.ndarray] = {k: arr[:, i] for i, k in enumerate(self.fields)}
        if self.actions:
            cols["action"] = np.stack(self.actions)
            cols["proposed"] = np.stack(self.proposed)
            if cols["action"].shape[1] == len(self.ACTION_NAMES):
                for i, k in enumerate(self.ACTION_NAMES):
                    cols[k] = cols["action"][:, i]
                    cols[f"p_{k}"] = cols["proposed"][:, i]
        buf = io.BytesIO()
        np.savez_compressed(buf, **cols)
        write_bytes_atomic(path, buf.getvalue())


class Traces:
    """The loop's traces: every ``trace_every``-th training episode, and the first episode of
    the best evaluation so far (``"policy"`` mode); none without a run directory or
    ``trace_every``."""

    def __init__(self, every: int, run_dir: Path | None):
        self.every, self.dir = (every, run_dir) if run_dir is not None else (0, None)

    @property
    def evaluations(self) -> bool:
        """Whether evaluations record the trace of their first episode."""
        return bool(self.every)

    def for_episode(self, episode: int, columns: Mapping[str, float]) -> Trace | None:
        """A trace to fill for training episode ``episode`` with the agent's ``columns``, or
        None when it is not traced."""
        return Trace(columns) if self.every and episode % self.every == 0 else None

    def save_episode(self, trace: Trace | None, episode: int) -> None:
        if trace is not None and self.dir is not None:
            trace.save(self.dir / records.episode_trace(episode))

    def save_best_eval(self, trace: Trace | None) -> None:
        if trace is not None and self.dir is not None:
            trace.save(self.dir / records.BEST_EVAL_TRACE)
