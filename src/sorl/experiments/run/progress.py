"""The one progress view of a grid: runs done / total, training episodes across all runs and
the ETA from the recent episode rate (a rich view on a terminal), and the log lines of the grid
loop (plain lines without a terminal or with ``--no-progress``)."""

from __future__ import annotations

import re
import sys
import time
from collections.abc import Sequence
from pathlib import Path
from typing import Any, Protocol

#: Run states after which a run trains no more episodes in this invocation.
FINISHED = ("done", "skipped", "failed", "stopped", "unstarted")


class _Run(Protocol):  # what the view reads of the grid loop's RunState
    dir: Path
    budget: int
    state: str


def lines(p: Path) -> int:
    """Episodes logged in ``episodes.jsonl`` ``p`` (its lines, less the records of episodes
    cut by a stop, which the resumed run plays again); 0 when it is missing."""
    try:
        data = p.read_bytes()
    except OSError:
        return 0
    return data.count(b"\n") - data.count(b'"cut": "stop"')


class ProgressView:
    """One rich progress view for the grid: runs done/total, episodes across runs, ETA."""

    def __init__(self, states: Sequence[_Run], enabled: bool):
        self.states = states
        self._p: Any = None
        if not enabled:
            return
        from rich.console import Console
        from rich.progress import (
            BarColumn,
            MofNCompleteColumn,
            Progress,
            TextColumn,
            TimeElapsedColumn,
            TimeRemainingColumn,
        )

        self._p = Progress(
            TextColumn("[bold]{task.description}"), BarColumn(), MofNCompleteColumn(),
            TimeElapsedColumn(), TextColumn("ETA"), TimeRemainingColumn(),
            TextColumn("{task.fields[info]}"), console=Console(stderr=True),
        )
        self._p.start()
        runs, eps, total = self._counts()
        self._runs = self._p.add_task("runs", total=len(states), completed=runs, info="")
        self._eps = self._p.add_task("episodes", total=total, completed=eps, info="")

    def _counts(self) -> tuple[int, int, int]:
        runs = eps = total = 0
        for s in self.states:
            n = lines(s.dir / "episodes.jsonl")
            eps += n
            if s.state in FINISHED:
                runs += 1
                total += n  # a finished run's unused budget is not coming
            else:
                total += max(n, s.budget)
        return runs, eps, total

    def update(self) -> None:
        if self._p is None:
            return
        runs, eps, total = self._counts()
        failed = sum(s.state == "failed" for s in self.states)
        running = sum(s.state == "running" for s in self.states)
        self._p.update(self._runs, completed=runs,
                       info=f"{running} running" + (f", {failed} failed" if failed else ""))
        self._p.update(self._eps, completed=eps, total=total, info="")

    def log(self, msg: str) -> None:
        if self._p is not None:
            self._p.console.print(f"[dim]{time.strftime('%H:%M:%S')}[/] {msg}")
        else:  # no live view (not a terminal, or --no-progress): plain lines
            plain = re.sub(r"\[/?[a-z ]*\]", "", msg)
            print(f"{time.strftime('%H:%M:%S')} {plain}", file=sys.stderr, flush=True)

    def close(self) -> None:
        if self._p is not None:
            self.update()
            self._p.stop()
            self._p = None
