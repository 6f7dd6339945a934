"""What someone watching a run sees: a rich bar on a terminal or plain status lines, and
``progress.csv``, one row per episode."""

from __future__ import annotations

import math
import sys
import time
from collections import deque
from pathlib import Path
from typing import Any

from sorl.runlog import CsvLog
from sorl.training import records
from sorl.training.records import Progress

#: ``progress.csv``'s first columns; the agent's own (its layer's, its losses) and one
#: evaluation return per evaluation mode follow (:meth:`Monitor.csv_columns`).
CSV_COLUMNS = ("episode", "step", "wall_s", "steps_per_s", "return", "length", "terminated",
               "truncated")  # fmt: skip


def clock(s: float) -> str:
    s = int(max(s, 0))
    h, m = divmod(s // 60, 60)
    return f"{h}:{m:02d}:{s % 60:02d}" if h else f"{m}:{s % 60:02d}"


class Monitor:
    """What someone watching a run sees, by steps (episode lengths vary ten-fold): a rich bar
    on a terminal; otherwise a plain status line at the first episode end, then at least every
    ``log_every_s`` and at the end (as SB3's ``verbose=1`` does for logs and schedulers). Also
    ``progress.csv``, one row per episode."""

    def __init__(self, agent: Any, prog: Progress, rd: Path, resume: bool):
        self.cfg = cfg = agent.cfg
        self.layer = agent.layer
        self.modes = agent.eval_modes[1:]
        self._t0, self._step0 = time.perf_counter(), prog.step
        self._returns: deque[float] = deque(maxlen=10)
        self._last_line = -math.inf
        self._lined_step = -1
        self._evals_seen = prog.evals
        self._rec: dict[str, Any] | None = None
        self._ev: dict[str, Any] | None = prog.last_eval
        self._prog = prog
        self.csv: CsvLog | None = CsvLog(rd / records.PROGRESS_CSV, self.csv_columns(agent))
        self.csv.truncate(prog.episode if resume else 0)
        self._p: Any = None
        self._plain = False
        if cfg.progress and sys.stdout.isatty():
            from rich.progress import BarColumn, TextColumn
            from rich.progress import Progress as Bar
            from rich.table import Column

            self._p = Bar(
                TextColumn(f"[bold]{cfg.algo}[/] s{cfg.seed}"),
                BarColumn(bar_width=16),
                # wrapped, not cut: a narrow terminal still shows the agent's parts and the ETA
                TextColumn("{task.fields[info]}", table_column=Column(overflow="fold")),
                transient=False,
            )
            self._p.start()
            total = self._total(prog)
            self._task = self._p.add_task(
                "train", total=total, completed=prog.step, info=self._status(prog, bar=True)
            )
        else:
            self._plain = cfg.log_every_s > 0

    @staticmethod
    def csv_columns(agent: Any) -> tuple[str, ...]:
        """``progress.csv``'s columns for ``agent``."""
        modes = tuple(f"eval_return_{m}" for m in agent.eval_modes[1:])
        return (*CSV_COLUMNS, *agent.episode_columns, "eval_return", *modes)

    # -- arithmetic ----------------------------------------------------------------------------
    def steps_per_s(self, prog: Progress) -> float:
        """Environment steps per second of this session (a resumed run counts from the resume)."""
        dt = time.perf_counter() - self._t0
        return (prog.step - self._step0) / dt if dt > 0 else 0.0

    def _total(self, prog: Progress) -> int | None:
        """The step at which the run will stop: the step budget, or, under an episode budget,
        the mean episode length so far times the episodes (whichever comes first)."""
        cfg = self.cfg
        est = None
        if cfg.episodes and prog.episode:
            est = round(prog.step / prog.episode * cfg.episodes)
        if cfg.steps:
            return min(cfg.steps, est) if est else cfg.steps
        return est

    def _status(self, prog: Progress, bar: bool = False) -> str:
        """One status line; ``bar``: the short spelling that fits beside a bar."""
        total = self._total(prog)
        rate = self.steps_per_s(prog)
        eps = f"/{self.cfg.episodes}" if self.cfg.episodes else ""
        of = f"/{total:,}" if total else ""
        parts = [f"step {prog.step:,}{of}", f"{rate:,.0f} steps/s",
                 f"{'ep' if bar else 'episode'} {prog.episode}{eps}"]
        rec = self._rec
        if rec is not None:
            mean, n = sum(self._returns) / len(self._returns), len(self._returns)
            parts.append(f"ret {rec['return']:.1f} avg{n} {mean:.1f}" if bar else
                         f"return {rec['return']:.1f} (mean of last {n}: {mean:.1f})")
            parts += self.layer.status(rec, prog.totals, bar)
        if self._ev is not None:
            ev = f"eval {self._ev['return']:.1f}"
            for m in self.modes:
                if self._ev.get(f"return_{m}") is not None:
                    ev += f"{'/' if bar else f' {m} '}{self._ev[f'return_{m}']:.1f}"
            parts.append(ev)
        if prog.frozen_episode is not None:
            parts.append(f"FROZEN since ep {prog.frozen_episode}")
        elif prog.collapsed_episode is not None:
            parts.append(f"COLLAPSED since ep {prog.collapsed_episode}")
        # no ETA from the first steps: their time is mostly JAX compiling, not the run's pace
        settled = prog.step - self._step0 >= 1000
        left = None if total is None or not settled else max(total - prog.step, 0) / rate
        eta = "" if left is None else f" eta {clock(left)}"
        parts.append(("" if bar else "elapsed ") + f"{clock(prog.wall_s)}{eta}")
        return ("  " if bar else " | ").join(parts)

    # -- events --------------------------------------------------------------------------------
    def _line(self, prog: Progress) -> None:
        self._last_line, self._lined_step = time.perf_counter(), prog.step
        print(f"sorl: {self._status(prog)}", flush=True)

    def tick(self, prog: Progress) -> None:
        """Within an episode: a status line if one is due (plain output only)."""
        if self._plain and time.perf_counter() - self._last_line >= self.cfg.log_every_s:
            self._line(prog)

    def update(self, rec: dict[str, Any], ev: dict[str, Any] | None, prog: Progress) -> None:
        """After an episode (and its evaluation, if one was due)."""
        self._rec, self._ev, self._prog = rec, ev, prog
        self._returns.append(float(rec["return"]))
        new_eval = prog.evals != self._evals_seen
        self._evals_seen = prog.evals
        if self.csv is not None:
            row = {**rec, "steps_per_s": round(self.steps_per_s(prog), 2)}
            if new_eval and ev is not None:
                row["eval_return"] = ev["return"]
                row.update({f"eval_return_{m}": ev.get(f"return_{m}") for m in self.modes})
            self.csv.write(row)
        if self._p is not None:
            self._p.update(self._task, completed=prog.step, total=self._total(prog),
                           info=self._status(prog, bar=True))
        elif self._plain and (
            time.perf_counter() - self._last_line >= self.cfg.log_every_s or self._lined_step < 0
        ):
            self._line(prog)

    def sync(self) -> None:
        if self.csv is not None:
            self.csv.sync()

    def close(self) -> None:
        if self._p is not None:
            self._p.stop()
            self._p = None
        if self._plain and self._lined_step not in (-1, self._prog.step):
            self._line(self._prog)  # where the run stopped
        self._plain = False
        if self.csv is not None:
            self.csv.close()
            self.csv = None
